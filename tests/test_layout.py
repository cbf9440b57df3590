"""The package's import graph: no cycle among credtorch's modules at module level.

Each module's module-level imports (function-level imports and ``if TYPE_CHECKING:`` blocks excluded) are
read with ``ast``; importing ``a.b.c`` also runs the packages ``a.b`` and ``a`` above it, so those are edges
too, unless they are packages the importing module lies in (which Python has run already)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "credtorch"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _module_level_imports(tree: ast.Module):
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.dump(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            yield node.module
            yield from (f"{node.module}.{a.name}" for a in node.names)
        else:
            stack.extend(c for c in ast.iter_child_nodes(node) if isinstance(c, ast.stmt))


def import_graph() -> dict[str, set[str]]:
    """Module -> the credtorch modules it runs when imported (module-level imports, their parent packages)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        own = {name.rsplit(".", k)[0] for k in range(name.count(".") + 1)}  # itself and its packages
        for target in _module_level_imports(ast.parse(path.read_text(encoding="utf-8"))):
            if not target.startswith("credtorch"):
                continue
            parts = target.split(".")
            for k in range(1, len(parts) + 1):
                t = ".".join(parts[:k])
                if t in mods and t not in own:
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first repeated last), or ``None``."""
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (c := visit(w)) is not None:
                return c
        state[v] = 2
        path.pop()
        return None

    for v in sorted(graph):
        if v not in state and (c := visit(v)) is not None:
            return c
    return None


def test_no_import_cycle_among_credtorch_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_exact_planners_lie_below_the_networks():
    """planning/ (problem, policy evaluation, Dijkstra, value iteration) imports nothing of nn/ or learned/;
    nn/ nothing of learned/."""
    graph = import_graph()

    def reach(v: str, seen: set[str]) -> set[str]:
        for w in graph[v]:
            if w not in seen:
                seen.add(w)
                reach(w, seen)
        return seen

    for name in graph:
        below = reach(name, set())
        if name.startswith("credtorch.planning"):
            assert not {m for m in below if m.startswith(("credtorch.nn", "credtorch.learned"))}, name
        if name.startswith("credtorch.nn"):
            assert not {m for m in below if m.startswith("credtorch.learned")}, name
