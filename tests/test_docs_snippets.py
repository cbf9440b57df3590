"""The Python snippets of the README and docs/ run as written: each document's ``python`` blocks in order,
in one namespace, in a fresh folder (where a snippet reads a run, the README's ``cred run`` writes it first,
with fewer iterations)."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

from credtorch.apps.cli import main
from credtorch.envs import registry

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
#: Commands a document's snippets assume have run (the run they read), as the document says.
BEFORE = {"README.md": ["run", "--map", "arid_highlands", "--method", "rr", "--true-weights", "-0.45,0.21,-0.45,0.03",
                        "--iterations", "3", "--out", "runs/u0", "--quiet"]}
BEFORE["person-in-the-loop.md"] = BEFORE["README.md"]


def blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text(encoding="utf-8"))


def test_the_documents_have_snippets():
    assert sum(len(blocks(p)) for p in DOCS) >= 5


@pytest.mark.parametrize("path", [p for p in DOCS if blocks(p)], ids=lambda p: p.name)
def test_snippets_run_as_written(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if path.name in BEFORE:
        assert main(BEFORE[path.name]) == 0
    module = types.ModuleType("docs_snippet")  # a module of its own, as a user's script is
    monkeypatch.setitem(sys.modules, module.__name__, module)
    names = set(registry._DOMAINS)
    try:
        for i, code in enumerate(blocks(path)):
            exec(compile(code, f"{path.name} block {i + 1}", "exec"), module.__dict__)
    finally:
        for name in set(registry._DOMAINS) - names:  # what a snippet registered
            registry.unregister_domain(name)
