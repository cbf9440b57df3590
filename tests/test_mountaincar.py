"""``mo:mo-mountaincar-v0``: a second continuous environment through the same path as minecart (search in
the copied simulator, plan distillation, the meta-policy serving RR / MBP / CR), checked against what its
checkpoint records."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("mo_gymnasium")

ENV = "mo-mountaincar-v0"
DOMAIN = "mo:" + ENV


def test_the_recorded_front_and_the_plan_library_are_real_episodes():
    """The reference front holds the features of real episodes (never pushing: 200 time penalties), and the
    shipped library's plans replay in MO-Gymnasium itself to the features they record."""
    from credtorch.checkpoints import checkpoint_dir
    from credtorch.envs.mo_rollout import make_mo_env, recorded_front
    from credtorch.learned.rollout_policy import library_plans

    front = recorded_front(ENV)
    assert front is not None and front.shape[1] == 3
    assert ((front[:, 1:] <= 0).all(1) & (front[:, 0] >= -200) & (front[:, 0] <= 0)).all()
    assert [-200.0, 0.0, 0.0] in front.tolist()
    assert (front[:, 0] > -200).sum() >= 10  # plans that reach the goal (no time penalty on the last move)
    plans = library_plans(checkpoint_dir("mo_policy", ENV))
    for plan in plans[::10]:
        env = make_mo_env(ENV)
        env.reset(seed=0)
        total, term = np.zeros(3), False
        for a in plan.actions:
            _, r, term, trunc, _ = env.step(a)
            total += r
            if term or trunc:
                break
        assert total.tolist() == list(plan.phi) and term == plan.terminated


def test_the_shipped_meta_policy_s_recorded_quality_is_what_it_does():
    """The exact check of the shipped checkpoint: its quality against the recorded reference, recomputed."""
    from credtorch.learned.mo_domains import shipped_meta_policy
    from credtorch.study.front import front_quality

    from credtorch.checkpoints import checkpoint_dir
    from credtorch.learned.rollout_policy import library_plans

    net, doc = shipped_meta_policy(ENV)
    served = front_quality(ENV, net, library=library_plans(checkpoint_dir("mo_policy", ENV)))
    alone = front_quality(ENV, net)
    for got, want in ((served, doc["quality"]), (alone, doc["quality"]["network_alone"])):
        for k in ("within_1pct", "terminated"):
            assert got[k] == want[k]
        assert got["mean_regret_pct"] == pytest.approx(want["mean_regret_pct"], abs=1e-9)
    assert served["within_1pct"] >= 95  # what the domain serves meets the bar; the network alone does not


def test_the_served_action_is_the_argmax_of_w_dot_q():
    from credtorch.learned.mo_domains import policy_of, shipped_meta_policy
    from credtorch.nn.mo_q_network import serve_weights
    from credtorch.study.front import random_simplex

    net, _ = shipped_meta_policy(ENV)
    gen = np.random.default_rng(3)
    obs = torch.tensor(np.stack([gen.uniform(-1.2, 0.5, 40), gen.uniform(-0.07, 0.07, 40)], 1), dtype=torch.float32)
    W = torch.from_numpy(random_simplex(40, 3, seed=9))
    served = policy_of(net)(obs, W)
    ws = serve_weights(W)
    q = net(obs, ws).double()
    by_hand = torch.tensor([max(range(3), key=lambda a: float(q[i, a] @ ws[i].double())) for i in range(40)])
    assert torch.equal(served, by_hand)


def test_cred_run_cr_on_mountain_car(tmp_path, capsys):
    from credtorch.apps.cli import main

    out = tmp_path / "run"
    code = main(["run", "--map", DOMAIN, "--method", "cr", "--iterations", "2", "--true-weights", "0.6,0.1,0.3",
                 "--seed", "0", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["horizon"]["moves"] == {DOMAIN: 200}
    for rec in run["log"][1:]:
        q = rec["query"]
        assert q["a"]["features"] != q["b"]["features"]
        assert len(q["a"]["states"]) - 1 <= 200
        m = rec["metrics"][DOMAIN]
        assert np.isfinite(m["normalised_regret_pct"])


def test_cred_bench_mo_front_refuses_an_unknown_environment_in_one_line(capsys):
    from credtorch.apps.cli import main

    assert main(["bench", "--mo-front", "--mo-env", "mo-nothing-v0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a continuous MO domain" in err
