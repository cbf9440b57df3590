"""The package's import graph: no cycle among credtorch's modules, and no import that points up the pipeline.

Every import of a module counts, at module level or inside a function (a function-level import that closes
a circle is a circle all the same: it runs the first time the function does); only ``if TYPE_CHECKING:``
blocks are left out, since they never run. Importing ``a.b.c`` also runs the packages ``a.b`` and ``a``
above it, so those are edges too, unless they are packages the importing module lies in (which Python has
run already)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "credtorch"

#: The pipeline's floors, lowest first: a module may import its own floor and those below it. The value
#: types and helpers every floor reads; the environments; exact planning; the belief; the measures and the
#: users (over planning and the belief); the networks; the planners built on them; the query generators; the
#: loop that asks them; the studies; the applications. The longest prefix names a module's floor.
FLOORS = {"credtorch": 0, "credtorch.errors": 0, "credtorch.safeio": 0, "credtorch.checkpoints": 0,
          "credtorch.core": 0, "credtorch.core.types": 0,
          "credtorch.envs": 1, "credtorch.planning": 2, "credtorch.belief": 3,
          "credtorch.core.metrics": 4, "credtorch.core.users": 4, "credtorch.core.demonstrations": 4,
          "credtorch.nn": 5, "credtorch.learned": 6, "credtorch.queries": 7, "credtorch.core.loop": 8,
          "credtorch.study": 9, "credtorch.apps": 10}


def _modules(package: Path = PACKAGE) -> dict[str, Path]:
    out = {}
    for path in package.rglob("*.py"):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(tree: ast.Module):
    """``(module name, line)`` of every absolute import in ``tree``, at any depth, but for ``if
    TYPE_CHECKING:`` blocks (their ``else`` counts)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.dump(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            yield from ((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            yield node.module, node.lineno
            yield from ((f"{node.module}.{a.name}", node.lineno) for a in node.names)
        stack.extend(ast.iter_child_nodes(node))


def import_graph(package: Path = PACKAGE) -> dict[str, dict[str, int]]:
    """Module -> {the package's modules it runs when imported or called: the line of the import}."""
    mods = _modules(package)
    root = package.name
    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for name, path in mods.items():
        own = {name.rsplit(".", k)[0] for k in range(name.count(".") + 1)}  # itself and its packages
        for target, line in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if target != root and not target.startswith(root + "."):
                continue
            parts = target.split(".")
            for k in range(1, len(parts) + 1):
                t = ".".join(parts[:k])
                if t in mods and t not in own:
                    graph[name].setdefault(t, line)
    return graph


def floor(module: str) -> int:
    """The pipeline floor of ``module`` (:data:`FLOORS`, longest prefix)."""
    best = max((p for p in FLOORS if module == p or module.startswith(p + ".")), key=len)
    return FLOORS[best]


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


def test_no_import_points_up_the_pipeline():
    up = [f"{a}:{line} imports {b}" for a, targets in import_graph().items() for b, line in targets.items()
          if floor(b) > floor(a)]
    assert not up, "imports that point up the pipeline (tests/test_layout.py FLOORS):\n" + "\n".join(up)


def test_a_circle_closed_inside_a_function_is_found(tmp_path):
    """A package whose ``a`` imports ``b`` at module level and whose ``b`` imports ``a`` inside a function:
    the graph has the circle; with the import under ``if TYPE_CHECKING:`` (never run) it has not."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import g\n\ndef f():\n    return g()\n")
    (pkg / "b.py").write_text("def g():\n    from pkg.a import f\n    return f\n")
    assert find_cycle({k: set(v) for k, v in import_graph(pkg).items()}) == ["pkg.a", "pkg.b", "pkg.a"]
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.a import f\n"
                              "def g():\n    return 1\n")
    assert find_cycle({k: set(v) for k, v in import_graph(pkg).items()}) is None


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
