"""``cred experiment --user-demonstrations N``: each simulated user first shows N demonstrations drawn from
their own Boltzmann demonstration distribution; the routes are recorded, the same for every method of the
user, drawn apart from the answers' stream; bad input is one line and exit 2."""

import json

import pytest
import torch

from credtorch.apps.cli import main
from credtorch.belief.evidence import DemonstrationLikelihood
from credtorch.envs import load_environment
from credtorch.errors import CredError
from credtorch.study.experiment import (ExperimentSpec, RunSpec, check_user_demonstrations, demonstration_generator,
                                        execute_run, plan_runs)

W = (-0.5, -0.2, -0.3)


def spec(method, d, **kw):
    return RunSpec(method, "street_3x3", W, 2, 0, ("street_3x3",), 0, sampler="smc", user_demonstrations=d, **kw)


def test_a_run_observes_the_users_demonstrations_before_the_first_query():
    with_demos, _ = execute_run(spec("rr", 2))
    again, _ = execute_run(spec("cr", 2))
    none, _ = execute_run(spec("rr", 0))
    shown = with_demos["user_demonstrations"]
    assert len(shown) == 2 and shown == again["user_demonstrations"] and "user_demonstrations" not in none
    mdp = load_environment("street_3x3").to_mdp()
    lik = DemonstrationLikelihood(mdp, 1.0, with_demos["horizon"]["moves"]["street_3x3"])
    expect = lik.sample(torch.tensor(W, dtype=torch.float64), 2, demonstration_generator(0, 0))
    assert shown == [list(t.labels()) for t in expect]
    # the demonstrations moved the belief before any query; the answers' stream is the run's own
    assert with_demos["log"][0]["entropy"] < none["log"][0]["entropy"]
    assert with_demos["spec"]["user_demonstrations"] == 2


def test_the_experiment_carries_the_count_and_refuses_bad_input(tmp_path, capsys):
    _, runs = plan_runs(ExperimentSpec("street", users=2, user_demonstrations=3).resolved())
    assert {r.user_demonstrations for r in runs} == {3}
    with pytest.raises(CredError, match=r"--user-demonstrations must lie in 0\.\.1,000, got -1"):
        check_user_demonstrations(-1, "street", "street_3x3")
    assert check_user_demonstrations(0, "mo:minecart-deterministic-v0", "mo:minecart-deterministic-v0") == 0
    with pytest.raises(CredError, match="needs a compiled map"):
        check_user_demonstrations(1, "mo:minecart-deterministic-v0", "mo:minecart-deterministic-v0")
    out = tmp_path / "x"
    assert main(["experiment", "--domain", "street", "--user-demonstrations", "-2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--user-demonstrations must lie in" in err and not out.exists()


def test_a_run_stored_before_the_setting_reads_as_none():
    from credtorch.study.experiment import SPEC_DEFAULTS

    assert SPEC_DEFAULTS["user_demonstrations"] == 0 and SPEC_DEFAULTS["sampler"] == "am"
