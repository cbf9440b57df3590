"""evaluate/: the studies behind the committed results, one command each (``python -m evaluate.<study>``), and
the committed results/ folder they write (what git keeps of it, and its size)."""

from __future__ import annotations

import ast
import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("reproduction", "sensitivity", "test_maps", "design", "learned_planner", "queries", "mo", "mutation")


def study(name: str):
    return importlib.import_module(f"evaluate.{name}").STUDY


def test_every_study_package_is_listed():
    on_disk = {p.parent.name for p in (ROOT / "evaluate").glob("*/__main__.py")}
    assert on_disk == set(STUDIES)
    assert not list((ROOT / "evaluate").glob("[!_]*.py")), "evaluate/ holds studies (packages), not scripts"


@pytest.mark.parametrize("name", STUDIES)
def test_parts_and_steps_resolve(name):
    s = study(name)
    assert s.name == name and s.steps
    for part, module in s.parts.items():
        path = ROOT / "evaluate" / name / f"{module}.py"
        assert path.is_file(), path
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), f"{path} has no main()"
    from credtorch.apps.cli import build_parser

    for step in s.steps:
        if step.kind == "part":
            assert step.name in s.parts, step
        elif step.kind == "python":
            assert (ROOT / step.name).is_file(), step
        else:
            build_parser().parse_args([step.name, *step.args])  # a cred command that parses


@pytest.mark.parametrize("name", STUDIES)
def test_list_prints_every_step(name, capsys):
    s = study(name)
    assert s.main(["--list"]) == 0
    out = capsys.readouterr().out
    assert s.folder in out
    for step in s.steps:
        assert step.shell(name) in out


def test_unknown_part_is_refused():
    with pytest.raises(SystemExit, match="no part 'nope'; the parts: routes"):
        study("test_maps").main(["--part", "nope"])
    with pytest.raises(SystemExit, match="unknown arguments"):
        study("test_maps").main(["--users", "3"])


def test_a_part_runs_with_its_own_options(tmp_path):
    """``python -m evaluate.test_maps --part routes`` as a command line, on one small map."""
    proc = subprocess.run([sys.executable, "-m", "evaluate.test_maps", "--part", "routes", "--maps", "street_3x3",
                           "--seeds", "0", "--weights", "5", "--out", str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    assert "Written by `python -m evaluate.test_maps --part routes`" in (tmp_path / "routes.md").read_text()
    proc = subprocess.run([sys.executable, "-m", "evaluate.test_maps", "--part", "routes", "--help"], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "python -m evaluate.test_maps --part routes" in proc.stdout


def test_reproduction_md_lists_every_study():
    text = (ROOT / "docs" / "reproduction.md").read_text()
    for name in STUDIES:
        assert f"python -m evaluate.{name}" in text, name
        assert study(name).folder.split(" ")[0] in text, name


# -- the committed results/ ----------------------------------------------------------------------------
needs_git = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                               reason="needs a git checkout")


def _tracked_results() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z", "results"], cwd=ROOT, capture_output=True, check=True).stdout
    return [ROOT / p for p in out.decode().split("\0") if p]


@needs_git
def test_committed_results_are_under_10_mb():
    sizes = [p.stat().st_size for p in _tracked_results() if p.exists()]
    assert sizes and sum(sizes) < 10 * 2**20, f"{sum(sizes) / 2**20:.1f} MiB tracked under results/"


@needs_git
def test_no_committed_result_matches_an_ignore_pattern():
    """The patterns that keep raw run files out of git must not cover a file git keeps (a rerun would leave
    that file's new version unstaged)."""
    out = subprocess.run(["git", "ls-files", "-ci", "--exclude-standard", "results"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    assert out == ""


@needs_git
@pytest.mark.parametrize("path", ["results/fair/gridworld/results.json", "results/fair/gridworld/results.json.gz",
                                  "results/fair/gridworld/seed0/timings.json", "results/fair/gridworld/runs/r.json",
                                  "results/sensitivity/shortest/street/seed1/entropy.png",
                                  "results/design/search/gridworld.log", "results/meta_policy/coarse/model.pt"])
def test_raw_run_files_are_ignored(path):
    assert subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=ROOT).returncode == 0, path
