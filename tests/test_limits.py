"""Every count a user sets has bounds (credtorch.limits): a value outside them is refused in one line, exit
status 2, by every command that takes it, before anything runs or is written."""

from __future__ import annotations

import pytest

from credtorch.apps import cli
from credtorch.errors import CredError
from credtorch.limits import BOUNDS, check_count

HUGE = "99999999999999999999"


def test_check_count_takes_whole_numbers_within_the_bounds():
    assert check_count("--iterations", 30) == 30
    assert check_count("--iterations", 1000) == 1000
    for bad in (0, 1001, 10**20, True, 2.5, "3"):
        with pytest.raises(CredError, match="--iterations"):
            check_count("--iterations", bad)
    assert check_count("--seed", 0) == 0
    with pytest.raises(CredError, match=r"0\.\.2,147,483,647"):
        check_count("--seed", -1)


@pytest.mark.parametrize("argv,option", [
    (["run", "--map", "arid_highlands", "--method", "rr", "--true-weights", "0.1,0.2,0.3,0.4", "--iterations", HUGE],
     "--iterations"),
    (["run", "--map", "arid_highlands", "--method", "rr", "--true-weights", "0.1,0.2,0.3,0.4", "--seed", HUGE],
     "--seed"),
    (["experiment", "--domain", "gridworld", "--iterations", HUGE], "--iterations"),
    (["experiment", "--domain", "gridworld", "--seeds", "0", HUGE], "--seed"),
    (["experiment", "--domain", "gridworld", "--workers", HUGE], "--workers"),
    (["experiment", "--domain", "gridworld", "--candidates", HUGE], "--candidates"),
    (["experiment", "--domain", "gridworld", "--user-demonstrations", HUGE], "--user-demonstrations"),
    (["compare-queries", "--domain", "gridworld", "--answers", HUGE], "--answers"),
    (["compare-queries", "--domain", "gridworld", "--seed", HUGE], "--seed"),
    (["ask", "--map", "arid_highlands", "--method", "rr", "--rounds", HUGE], "--rounds"),
    (["ask", "--map", "arid_highlands", "--method", "rr", "--seed", HUGE], "--seed"),
])
def test_every_command_refuses_a_count_out_of_bounds_in_one_line(argv, option, tmp_path, capsys):
    folder = tmp_path / "out"
    where = {"ask": ["--session", str(folder)], "compare-queries": []}.get(argv[0], ["--out", str(folder)])
    try:
        rc = cli.main([*argv, *where])
    except SystemExit as e:  # argparse's own type check (cred ask)
        rc = e.code
    err = capsys.readouterr().err
    lo, hi = BOUNDS[option]
    assert rc == 2 and err.count("\n") == 1 and f"{option} must lie in {lo}..{hi:,}" in err, err
    assert not folder.exists() or not any(folder.iterdir())
