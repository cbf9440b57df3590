"""The bounds of every count a user sets, in one place: a value outside them is refused in one line
(:func:`check_count`, a :class:`~credtorch.errors.CredError`, exit status 2 from the CLI) before anything
runs or is written, so that ``--iterations 99999999999999999999`` does not run until killed.

The upper bounds are far above what a study needs (the paper asks 30 questions of 10 users) and below
what would exhaust this machine's memory or time before a first result is written.
"""

from __future__ import annotations

from credtorch.errors import CredError

#: ``(low, high)`` of each count, by the option that sets it.
BOUNDS: dict[str, tuple[int, int]] = {
    "--iterations": (1, 1000),  # questions (rounds) of one run; each answer enters every later belief update
    "--rounds": (1, 1000),  # a person's session: as --iterations
    "--seed": (0, 2**31 - 1),  # every generator of a run is seeded from it (torch, numpy, BoTorch's Sobol)
    "--candidates": (2, 5000),  # trajectories per query: B (B - 1) / 2 pairs scored per query
    "--workers": (1, 1024),  # processes or Ray CPUs
    "--samples": (1, 100_000),  # belief samples per metric
    "--user-demonstrations": (0, 1000),  # demonstrations per simulated user
    "--answers": (0, 1000),  # answers before a same-belief comparison
    "--weights": (1, 100_000),  # weight vectors per map of a benchmark
}


def check_count(option: str, value, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an int if it is a whole number within ``option``'s :data:`BOUNDS` (or ``low`` /
    ``high`` where given), else a one-line :class:`CredError` naming the option, the bounds and the value."""
    lo, hi = BOUNDS[option]
    lo, hi = lo if low is None else low, hi if high is None else high
    if isinstance(value, bool) or not isinstance(value, int):
        raise CredError(f"{option} is a whole number in {lo}..{hi}, got {value!r}")
    if not lo <= value <= hi:
        raise CredError(f"{option} must lie in {lo}..{hi:,}, got {value}")
    return int(value)
