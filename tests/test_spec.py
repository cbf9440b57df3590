"""A run's settings are checked in one place (credtorch.study.spec.RunSpec): every bad value is refused by
RunSpec itself in one line, and every command that takes the setting refuses it with that same line (exit
status 2, nothing written); RunSpec is run.json's config, read back from old files too."""

from __future__ import annotations

import json
import re
from dataclasses import fields

import pytest

from credtorch.apps.cli import main
from credtorch.errors import CredError
from credtorch.study.spec import RunSpec
from credtorch.queries.methods import DEFAULT_TEST_MAPS

#: (the setting, a bad value as RunSpec takes it, the option and the value as a command takes them)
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
    ("method", "nosuch", "--method", "nosuch"),
    ("candidates", 1, "--candidates", "1"),
    ("user_demonstrations", -2, "--user-demonstrations", "-2"),
    ("true_weights", (0.9, 0.9, 0.9, 0.9), "--true-weights", "0.9,0.9,0.9,0.9"),
]
#: Settings whose options take a fixed list (argparse refuses another value in one line, suggesting the
#: closest); the RunSpec refuses it when built from Python.
CHOICES = [("model", "nosuch", "--model"), ("planner", "nosuch", "--planner"), ("diversity", "nosuch", "--diversity")]
COMMANDS = {
    "run": ["run", "--map", "arid_highlands", "--method", "cr", "--true-weights", "0.1,0.2,0.3,0.4"],
    "experiment": ["experiment", "--domain", "gridworld"],
    "ask": ["ask", "--map", "arid_highlands", "--method", "cr"],
    "serve": ["serve", "--map", "arid_highlands", "--method", "cr", "--port", "0"],
    "compare-queries": ["compare-queries", "--domain", "gridworld", "--answers", "1", "--users", "1"],
}
#: Options a command does not take (a session counts --rounds; cred compare-queries takes the model, the
#: horizon and seeds).
SESSION_NOT_TAKEN = {"--iterations", "--acquisition", "--candidates", "--user-demonstrations", "--true-weights"}
NOT_TAKEN = {"run": {"--candidates", "--user-demonstrations"}, "experiment": {"--method", "--true-weights"},
             "ask": SESSION_NOT_TAKEN, "serve": SESSION_NOT_TAKEN,
             "compare-queries": {b[2] for b in BAD} - {"--horizon", "--seed"}}
SESSION = ("ask", "serve")


def message(setting: str, value) -> str:
    with pytest.raises(CredError) as e:
        RunSpec(**{setting: value, **({"query_type": "choice"} if setting == "k" else {})})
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
    where = (["--session", str(folder)] if command in SESSION else [] if command == "compare-queries"
             else ["--out", str(folder)])
    rc = main([*COMMANDS[command], option, text, *extra, *where])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"cred: error: {message(setting, value)}\n", err
    assert not folder.exists() or not any(folder.iterdir())


@pytest.mark.parametrize("setting,value,option", CHOICES)
def test_a_setting_of_a_fixed_list_is_refused_in_one_line(setting, value, option, capsys, tmp_path):
    msg = message(setting, value)
    assert "\n" not in msg and value in msg
    folder = tmp_path / "out"
    with pytest.raises(SystemExit) as e:  # argparse's
        main([*COMMANDS["run"], option, value, "--out", str(folder)])
    rc, err = e.value.code, capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "invalid choice: 'nosuch'" in err and not folder.exists()


@pytest.mark.parametrize("command", ["run", "experiment"])
def test_a_design_space_of_another_domain_is_refused_by_the_domain_rules(command, capsys, tmp_path):
    folder = tmp_path / "out"
    args = COMMANDS[command] + (["--method", "cred"] if command == "run" else [])
    assert main([*args, "--design-space", "street_params", "--out", str(folder)]) == 2
    err = capsys.readouterr().err
    with pytest.raises(CredError) as e:
        RunSpec(method="cred", design_space="street_params").for_domain("gridworld")
    assert err == f"cred: error: {e.value}\n" and not folder.exists()


def test_the_settings_are_normalised():
    s = RunSpec(query_type="ranking", horizon="s-1", equal_band=1)
    assert (s.k, s.horizon, s.equal_band) == (3, "S-1", 1.0)
    assert RunSpec().k == 2


def test_for_domain_applies_the_domain_rules():
    s = RunSpec(method="rr", design_space="", diversity="routes").for_domain("gridworld")
    assert s.design_space == "" and s.diversity == "cosine"  # RR designs nothing, draws no weights
    with pytest.raises(CredError, match="design space"):
        RunSpec(method="cred", design_space="street_params").for_domain("gridworld")
    with pytest.raises(CredError, match="no design space"):
        RunSpec(method="cred").for_domain("mo:fruit-tree-v0")


def test_the_experiment_runs_the_same_run_spec():
    from credtorch.study import experiment

    assert experiment.RunSpec is RunSpec
    spec = RunSpec("cr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 3, 0)
    assert spec.k == 2 and spec.test_maps == ()
    with pytest.raises(CredError, match=re.escape(message("acquisition", "nosuch"))):
        RunSpec("cr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 3, 0, acquisition="nosuch")


@pytest.mark.parametrize("bad,match", [((0.9, 0.9), "norm <= 1"), ((float("nan"),), "finite"),
                                       (("a",), "numbers")])
def test_the_true_weights_are_checked_when_built(bad, match):
    with pytest.raises(CredError, match=match):
        RunSpec(true_weights=bad)


def test_json_round_trip_and_old_files():
    spec = RunSpec("cred", "arid_highlands", (0.1, -0.2, 0.3, 0.4), 3, 1, ("crossroads_pass",), 2,
                   query_type="ranking", horizon="s-1", demonstrations=[[[0, 0], [0, 1]]])
    data = json.loads(json.dumps(spec.to_json()))
    assert list(data) == [f.name for f in fields(RunSpec)]  # run.json's config, in field order
    assert RunSpec.from_json(data) == spec
    # a run stored before the newer settings existed: their values then
    old = {k: data[k] for k in ("method", "train_map", "true_weights", "iterations", "seed", "test_maps", "user",
                                "metric_samples", "model")}
    back = RunSpec.from_json(old)
    assert (back.horizon, back.k, back.planner, back.demonstrations) == ("S-1", 2, "exact", ())
    with pytest.raises(CredError, match="no 'colour'"):
        RunSpec.from_json({**data, "colour": "red"})


def test_a_session_s_run_file_reads_back_as_its_settings(tmp_path):
    """A person's session writes run.json's config as a run's settings (no true weights, no simulated user)
    beside its own extras; it reads back as the session's RunSpec, and a file naming no planning model is a
    run of the undiscounted model that preceded the setting."""
    from credtorch.apps.session import Session
    from credtorch.apps.session_config import SessionConfig
    from credtorch.study.spec import read_run_config

    with Session.open(tmp_path / "s", SessionConfig("street_3x3", "cr", seed=2, query_type="choice", k=3)) as s:
        pass
    config = json.loads((tmp_path / "s" / "run.json").read_text())["config"]
    spec, extras = read_run_config(config)
    assert spec == s.config.spec and spec.true_weights == () and (spec.query_type, spec.k, spec.seed) == ("choice", 3, 2)
    assert set(extras) == {"temperature", "session", "feature_names"}
    assert read_run_config({"method": "rr", "train_map": "street_3x3"})[0].model == "undiscounted"
    with pytest.raises(CredError, match="unknown method"):
        read_run_config({**config, "method": "nope"})


def test_stored_runs_read_back():
    """Every run kept under results/ reads back as the RunSpec it was made with."""
    from pathlib import Path

    stored = sorted((Path(__file__).resolve().parents[1] / "results").glob("**/runs/*.json"))
    for path in stored:
        spec = json.loads(path.read_text())["spec"]
        assert RunSpec.from_json(spec).to_json() == {**spec, "true_weights": tuple(spec["true_weights"]),
                                                     "test_maps": tuple(spec["test_maps"]),
                                                     "demonstrations": tuple(spec["demonstrations"])}


def test_for_map_checks_the_settings_against_the_map():
    from credtorch.envs import load_environment

    mdp = load_environment("arid_highlands").to_mdp()
    spec = RunSpec("rr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), test_maps=None, diversity="routes").for_map(mdp)
    assert spec.test_maps == DEFAULT_TEST_MAPS["gridworld"] and spec.diversity == "cosine"
    assert spec.test_maps[2:] == ("crossroads_pass", "coastal_village", "forest_desert")
    with pytest.raises(CredError, match="the weights need 4 components for this map, got 3"):
        RunSpec("rr", "arid_highlands", (0.1, 0.2, 0.3)).for_map(mdp)
    with pytest.raises(CredError, match="test map street_3x3 has 3 features"):
        RunSpec("rr", "arid_highlands", test_maps=("street_3x3",)).for_map(mdp)
    with pytest.raises(CredError):
        RunSpec("rr", "arid_highlands", horizon="1").for_map(mdp)  # the goal is farther than one move


#: The options that set a RunSpec, as ``cred run`` defines them, and the commands that take each.
SHARED = {"--map": ("run", "ask", "serve"), "--method": ("run", "ask", "serve"), "--seed": ("run", "experiment", "ask"),
          "--equal-band": ("run", "experiment", "ask", "serve"), "--horizon": ("run", "experiment", "ask", "serve",
                                                                               "compare-queries"),
          "--model": ("run", "experiment", "compare-queries"), "--sampler": ("run", "experiment", "ask", "serve"),
          "--query-type": ("run", "experiment", "ask", "serve"), "--k": ("run", "experiment", "ask", "serve"),
          "--batch": ("run", "experiment", "ask", "serve"), "--batch-method": ("run", "experiment", "ask", "serve"),
          "--demonstrations": ("run", "ask", "serve"), "--planner": ("run", "experiment"),
          "--design-space": ("run", "experiment"), "--diversity": ("run", "experiment"),
          "--acquisition": ("run", "experiment"), "--iterations": ("run", "experiment")}


def _action(command: str, option: str):
    from credtorch.apps.cli import build_parser

    sub = next(a for a in build_parser(command)._actions if a.dest == "command").choices[command]
    return next(a for a in sub._actions if option in a.option_strings)


@pytest.mark.parametrize("option", list(SHARED))
def test_every_command_defines_an_option_the_same_way(option):
    """One definition of each option: the same type, choices, metavar and destination in every command."""
    first = _action("run", option) if "run" in SHARED[option] else _action(SHARED[option][0], option)
    for command in SHARED[option]:
        a = _action(command, option)
        assert (a.dest, a.type, a.choices, a.metavar) == (first.dest, first.type, first.choices, first.metavar), command


def test_run_spec_of_each_command(tmp_path):
    """``credtorch.apps.options.run_spec`` builds the same RunSpec from every command's options."""
    from credtorch.apps.cli import build_parser
    from credtorch.apps.options import run_spec

    common = ["--horizon", "s-1", "--sampler", "smc", "--query-type", "choice"]
    run = build_parser("run").parse_args(["run", "--map", "arid_highlands", "--method", "cr", "--true-weights",
                                          "0.1,0.2,0.3,0.4", "--out", str(tmp_path), *common])
    ask = build_parser("ask").parse_args(["ask", "--session", str(tmp_path), "--map", "arid_highlands",
                                          "--method", "cr", "--rounds", "30", *common])
    experiment = build_parser("experiment").parse_args(["experiment", "--domain", "gridworld", "--out",
                                                        str(tmp_path), *common])
    a, b = run_spec(run), run_spec(ask)
    c = run_spec(experiment, method="cr", iterations=30, seed=0)
    assert (a.horizon, a.sampler, a.k) == ("S-1", "smc", 3)
    for other in (b, c):
        assert (other.horizon, other.sampler, other.query_type, other.k, other.iterations, other.seed) == \
            (a.horizon, a.sampler, a.query_type, a.k, a.iterations, a.seed)


def test_cred_run_parses_the_horizon_once(tmp_path, monkeypatch, capsys):
    """The RunSpec parses ``--horizon``; below it the planners get the parsed rule, nothing parses it again."""
    import credtorch.queries.base
    import credtorch.queries.methods
    import credtorch.study.spec
    from credtorch.planning.horizon import Horizon

    seen = []
    for module in (credtorch.study.spec, credtorch.queries.methods, credtorch.queries.base):
        parse = module.parse_horizon

        def spy(text, parse=parse, name=module.__name__):
            seen.append((name, isinstance(text, Horizon)))
            return parse(text)

        monkeypatch.setattr(module, "parse_horizon", spy)
    assert main([*COMMANDS["run"][:4], "rr", *COMMANDS["run"][5:], "--iterations", "1", "--horizon", "s-1",
                 "--out", str(tmp_path / "u"), "--quiet"]) == 0, capsys.readouterr().err
    parsed = {name for name, given_a_rule in seen if not given_a_rule}
    assert parsed == {"credtorch.study.spec"} and len(seen) > 1
