"""The command line every study shares (``python -m evaluate.<study>``), run from the repository root.

    python -m evaluate.<study>                         # every step, in order: writes the study's results folder
    python -m evaluate.<study> --list                  # the steps as shell commands, nothing run
    python -m evaluate.<study> --part NAME [OPTIONS]   # one part with its own options (--part NAME --help)

A study is a package of *parts* (modules with a ``main(argv)``) and an ordered list of *steps*: the commands
that write its results folder, each a part with its arguments, a ``cred`` command or a script of
``train/``. The steps are the settings the committed results were made with; a part alone takes any.
"""

from __future__ import annotations

import importlib
import json
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def write_result(out: Path, stem: str, result: dict, table: str) -> None:
    """A part's result in ``out``: ``<stem>.json`` (``result``) and ``<stem>.md`` (``table``, also printed),
    each written atomically."""
    from credtorch.safeio import write_atomic  # lazy: keeps --list from importing torch

    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / f"{stem}.json", json.dumps(result, indent=1) + "\n")
    write_atomic(out / f"{stem}.md", table)
    print(table, end="")


@dataclass(frozen=True)
class Step:
    """One command of a study: ``kind`` is ``"part"`` (``name`` a part of the study), ``"cred"`` (``name``
    a ``cred`` subcommand) or ``"python"`` (``name`` a script's path relative to the repository root)."""

    kind: str
    name: str
    args: tuple[str, ...] = ()

    def shell(self, study: str) -> str:
        """The step as one shell command line."""
        head = {"part": ["python", "-m", f"evaluate.{study}", "--part", self.name],
                "cred": ["cred", self.name], "python": ["python", self.name]}[self.kind]
        return shlex.join([*head, *self.args])


def part(name: str, *args: str) -> Step:
    return Step("part", name, tuple(args))


def cred(command: str, *args: str) -> Step:
    return Step("cred", command, tuple(args))


def script(path: str, *args: str) -> Step:
    return Step("python", path, tuple(args))


@dataclass(frozen=True)
class Study:
    """``name``: the package (``evaluate.<name>``); ``parts``: part name -> module name inside the package;
    ``steps``: what ``python -m evaluate.<name>`` runs; ``folder``: the results folder the steps write;
    ``notes``: lines ``--list`` prints after the steps (what the steps leave out, and why)."""

    name: str
    summary: str
    folder: str
    parts: dict[str, str]
    steps: tuple[Step, ...]
    notes: tuple[str, ...] = field(default=())

    def module(self, part_name: str):
        key = part_name.replace("-", "_")
        if key not in self.parts:
            raise SystemExit(f"evaluate.{self.name}: no part {part_name!r}; the parts: {', '.join(self.parts)}")
        return importlib.import_module(f"evaluate.{self.name}.{self.parts[key]}")

    def listing(self) -> str:
        lines = [f"evaluate.{self.name}: {self.summary}", f"results folder: {self.folder}", "",
                 "parts: " + ", ".join(self.parts), "",
                 f"steps (python -m evaluate.{self.name} runs them in order):"]
        lines += [f"  {s.shell(self.name)}" for s in self.steps]
        if self.notes:
            lines += [""] + [f"  {n}" for n in self.notes]
        return "\n".join(lines) + "\n"

    def run_part(self, part_name: str, argv: list[str]) -> int:
        mod = self.module(part_name)
        prog = sys.argv[0]
        sys.argv[0] = f"python -m evaluate.{self.name} --part {part_name}"  # argparse's prog in --help
        try:
            rc = mod.main(list(argv))
        finally:
            sys.argv[0] = prog
        return rc if isinstance(rc, int) else 0

    def run_step(self, step: Step) -> int:
        print(f"== {step.shell(self.name)}", file=sys.stderr, flush=True)
        if step.kind == "part":
            return self.run_part(step.name, list(step.args))
        if step.kind == "cred":
            from credtorch.apps.cli import main as cred_main

            return int(cred_main([step.name, *step.args]) or 0)
        return subprocess.run([sys.executable, str(ROOT / step.name), *step.args], cwd=ROOT).returncode

    def main(self, argv: list[str] | None = None) -> int:
        argv = list(sys.argv[1:] if argv is None else argv)
        if argv[:1] in (["-h"], ["--help"]):
            print(sys.modules[f"evaluate.{self.name}"].__doc__.strip() + "\n\n" + self.listing(), end="")
            return 0
        if argv[:1] == ["--list"]:
            print(self.listing(), end="")
            return 0
        if argv[:1] == ["--part"] or (argv and argv[0].startswith("--part=")):
            name, rest = (argv[1], argv[2:]) if argv[0] == "--part" and len(argv) > 1 else \
                (argv[0].partition("=")[2], argv[1:])
            if not name:
                raise SystemExit(f"evaluate.{self.name}: --part needs a name: {', '.join(self.parts)}")
            return self.run_part(name, rest)
        if argv:
            raise SystemExit(f"evaluate.{self.name}: unknown arguments {' '.join(argv)} (try --help, --list, "
                             "--part NAME)")
        for step in self.steps:
            rc = self.run_step(step)
            if rc:
                print(f"evaluate.{self.name}: step failed (exit {rc}): {step.shell(self.name)}", file=sys.stderr)
                return rc
        return 0
