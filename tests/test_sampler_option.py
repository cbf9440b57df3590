"""``--sampler`` on cred run, cred experiment, cred ask and cred serve: the belief's sampler is a setting,
recorded, kept by a session, and a bad name is one line, exit 2, nothing written."""

import io
import json
import sys

import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.session import Session, SessionConfig
from credtorch.belief import SAMPLERS, SMCConfig, check_sampler, prior_for
from credtorch.belief.belief import SMC_PARTICLES
from credtorch.errors import CredError
from credtorch.study.experiment import ExperimentSpec, plan_runs

RUN = ["run", "--map", "arid_highlands", "--method", "cr", "--true-weights", "-0.5,-0.2,-0.6,-0.3",
       "--iterations", "2", "--quiet", "--test-map", "mill_creek"]


def test_prior_for_each_sampler():
    g = torch.Generator().manual_seed(0)
    am, smc = prior_for("am", 4, g), prior_for("smc", 4, g)
    assert am.sampler is None and am.samples.shape == (50_000, 4)
    assert smc.sampler == SMCConfig() and smc.samples.shape == (SMC_PARTICLES, 4)
    assert SAMPLERS == ("am", "smc")
    with pytest.raises(CredError, match="unknown sampler 'mh'"):
        check_sampler("mh")


def test_cred_run_records_the_sampler_and_smc_updates_by_reweighting(tmp_path, capsys):
    assert cli.main(RUN + ["--out", str(tmp_path / "smc"), "--sampler", "smc"]) == 0
    run = json.loads((tmp_path / "smc" / "run.json").read_text())
    assert run["config"]["sampler"] == "smc"
    samples = __import__("numpy").load(tmp_path / "smc" / "belief_samples.npy")
    assert samples.shape[0] == SMC_PARTICLES
    assert cli.main(RUN + ["--out", str(tmp_path / "am")]) == 0
    assert json.loads((tmp_path / "am" / "run.json").read_text())["config"]["sampler"] == "am"
    capsys.readouterr()
    assert cli.main(RUN + ["--out", str(tmp_path / "bad"), "--sampler", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown sampler 'nope'" in err and not (tmp_path / "bad").exists()


def test_an_experiment_carries_the_sampler_to_every_run():
    _, runs = plan_runs(ExperimentSpec("gridworld", users=2, sampler="smc").resolved())
    assert {r.sampler for r in runs} == {"smc"}
    _, runs = plan_runs(ExperimentSpec("gridworld", users=1).resolved())
    assert {r.sampler for r in runs} == {"am"}
    with pytest.raises(CredError, match="unknown sampler"):
        ExperimentSpec("gridworld", sampler="gibbs").resolved()


def test_a_session_keeps_its_sampler(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    cfg = SessionConfig("arid_highlands", "mbp", rounds=2, sampler="smc")
    with Session.open(d, cfg) as s:
        assert s.belief.sampler == SMCConfig() and s.belief.samples.shape[0] == SMC_PARTICLES
        s.submit("a")
        assert s.belief.sampler == SMCConfig()
    run = json.loads((d / "run.json").read_text())
    assert run["config"]["sampler"] == "smc"
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    rc = cli.main(["ask", "--session", str(d), "--sampler", "am"])
    err = capsys.readouterr().err
    assert rc == 2 and "started with --sampler smc, not am" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("command", ["ask", "serve"])
def test_a_bad_sampler_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, command):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    d = tmp_path / "s"
    rc = cli.main([command, "--session", str(d), "--map", "arid_highlands", "--method", "mbp", "--sampler", "x",
                   *(["--port", "0"] if command == "serve" else [])])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown sampler 'x'" in err and len(err.strip().splitlines()) == 1
    assert not d.exists()
