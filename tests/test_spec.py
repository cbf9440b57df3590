"""A run's settings are checked in one place (credtorch.study.spec.RunSettings): every bad value is refused
by RunSettings itself in one line, and every command that takes the setting refuses it with that same line
(exit status 2, nothing written)."""

from __future__ import annotations

import re

import pytest

from credtorch.apps.cli import main
from credtorch.errors import CredError
from credtorch.study.spec import RunSettings

#: (the setting, a bad value as RunSettings takes it, the option and the value as a command takes them)
BAD = [
    ("acquisition", "nosuch", "--acquisition", "nosuch"),
    ("sampler", "gibbs", "--sampler", "gibbs"),
    ("batch_method", "nosuch", "--batch-method", "nosuch"),
    ("query_type", "poll", "--query-type", "poll"),
    ("horizon", "sideways", "--horizon", "sideways"),
    ("equal_band", -1.0, "--equal-band", "-1"),
    ("batch", 0, "--batch", "0"),
    ("batch", 11, "--batch", "11"),
    ("iterations", 0, "--iterations", "0"),
    ("iterations", 10**20, "--iterations", str(10**20)),
    ("seed", -3, "--seed", "-3"),
    ("k", 7, "--k", "7"),
]
COMMANDS = {
    "run": ["run", "--map", "arid_highlands", "--method", "cr", "--true-weights", "0.1,0.2,0.3,0.4"],
    "experiment": ["experiment", "--domain", "gridworld"],
    "ask": ["ask", "--map", "arid_highlands", "--method", "cr"],
}
#: Options a command does not take (a session counts --rounds and checks --seed as it parses).
NOT_TAKEN = {"ask": {"--iterations", "--seed", "--acquisition"}}


def message(setting: str, value) -> str:
    with pytest.raises(CredError) as e:
        RunSettings(**{setting: value, **({"query_type": "choice"} if setting == "k" else {})})
    return str(e.value)


@pytest.mark.parametrize("setting,value,option,text", BAD, ids=[f"{b[0]}={b[1]}" for b in BAD])
def test_run_settings_refuse_each_bad_value_in_one_line(setting, value, option, text):
    msg = message(setting, value)
    assert "\n" not in msg and msg


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("setting,value,option,text", BAD, ids=[f"{b[0]}={b[1]}" for b in BAD])
def test_every_command_refuses_it_with_the_same_line(command, setting, value, option, text, tmp_path, capsys):
    if option in NOT_TAKEN.get(command, ()):
        pytest.skip(f"cred {command} takes no {option}")
    folder = tmp_path / "out"
    extra = ["--query-type", "choice"] if setting == "k" else []
    where = ["--session", str(folder)] if command == "ask" else ["--out", str(folder)]
    rc = main([*COMMANDS[command], option, text, *extra, *where])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"cred: error: {message(setting, value)}\n", err
    assert not folder.exists() or not any(folder.iterdir())


def test_the_settings_are_normalised():
    s = RunSettings(query_type="ranking", horizon="s-1", equal_band=1)
    assert (s.k, s.horizon, s.equal_band) == (3, "S-1", 1.0)
    assert RunSettings().k == 2


def test_for_domain_applies_the_domain_rules():
    s = RunSettings(method="rr", design_space="", diversity="routes").for_domain("gridworld")
    assert s.design_space == "" and s.diversity == "cosine"  # RR designs nothing, draws no weights
    with pytest.raises(CredError, match="design space"):
        RunSettings(method="cred", design_space="street_params").for_domain("gridworld")
    with pytest.raises(CredError, match="no design space"):
        RunSettings(method="cred").for_domain("mo:fruit-tree-v0")


def test_a_run_spec_is_checked_by_its_settings():
    from credtorch.study.experiment import RunSpec

    spec = RunSpec("cr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 3, 0)
    assert spec.settings().method == "cr" and spec.settings().k == 2
    with pytest.raises(CredError, match=re.escape(message("acquisition", "nosuch"))):
        RunSpec("cr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 3, 0, acquisition="nosuch")
