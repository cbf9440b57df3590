"""What the ``cred`` commands print and where they write: JSON on stdout (rounded on a terminal), JSON
files written atomically, output folders checked before anything is written."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from credtorch.errors import CredError


#: Significant digits of the floats in JSON printed to a terminal (``--json``): ``21.0`` rather than
#: ``20.999999999999986``. Output into a pipe or a file (``--json > out.json``, a script reading it) and the
#: files the commands write (results.json, run.json, ...) keep every digit.
PRINT_DIGITS = 6


def _rounded(data: Any, digits: int = PRINT_DIGITS) -> Any:
    """``data`` with every float rounded to ``digits`` significant digits (ints, strings, NaN kept)."""
    if isinstance(data, float):
        return float(f"{data:.{digits}g}")
    if isinstance(data, dict):
        return {k: _rounded(v, digits) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_rounded(v, digits) for v in data]
    return data


def _stdout_is_terminal() -> bool:
    try:
        return sys.stdout.isatty()
    except (AttributeError, ValueError):  # replaced or closed stdout
        return False


def _print_json(data: Any, indent: int | None = None) -> None:
    """``data`` as JSON on stdout; on a terminal its floats to :data:`PRINT_DIGITS` significant digits."""
    print(json.dumps(_rounded(data) if _stdout_is_terminal() else data, indent=indent))


def _write_json(path: Path, data) -> None:
    from credtorch.safeio import write_atomic  # lazy: keeps 'cred --help' from importing torch

    write_atomic(path, json.dumps(data, indent=1))  # an interrupted run never leaves half a file


def _check_out_dir(text: str) -> Path:
    """``--out`` as a folder that exists or can be made (missing parents are made too); nothing is created."""
    out = Path(text)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise CredError(f"--out {out}: {p} exists and is not a folder")
            break
    return out


def _out_dir(text: str) -> Path:
    """``--out``, created with its missing parent folders."""
    out = _check_out_dir(text)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CredError(f"cannot create the folder {out}: {e.strerror or e}") from None
    return out
