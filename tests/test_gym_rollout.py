"""Rollout domains: any Gymnasium environment plus a feature function, run (not compiled), with RR, MBP and
CR on its episodes, and the continuous MO-Gymnasium environment run through its meta-policy."""

import random

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

from credtorch.belief.belief import Belief  # noqa: E402
from credtorch.core.loop import LoopConfig, active_preference_learning  # noqa: E402
from credtorch.core.users import SimulatedUser  # noqa: E402
from credtorch.envs.gym_rollout import (Episode, RolloutEnvironment,  # noqa: E402
                                        register_gym_domain)
from credtorch.envs.registry import unregister_domain  # noqa: E402
from credtorch.errors import CredError  # noqa: E402
from credtorch.queries.information import information_gain, pair_indices  # noqa: E402
from credtorch.queries.methods import make_generator  # noqa: E402


class Line(gym.Env):
    """A point on a line, continuous position, start 0: action 0 moves -0.5, 1 moves +0.5, 2 stays; the
    vector reward is ``(progress, -1 time)`` with progress 1 on a move right; terminates at ``x >= 1``.
    ``noise``: the moves are perturbed by Python's global random (stochastic from the reset state)."""

    def __init__(self, noise: bool = False, terminal: float = 1.0):
        self.observation_space = gym.spaces.Box(-10, 10, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(3)
        self.noise, self.terminal = noise, terminal

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x], np.float32), {}

    def step(self, a):
        dx = (-0.5, 0.5, 0.0)[a] + (random.random() * 0.1 if self.noise else 0.0)
        self.x += dx
        r = np.array([1.0 if a == 1 else 0.0, -1.0])
        return np.array([self.x], np.float32), r, self.x >= self.terminal, False, {}


def line(env_kw=None, **kw):
    return RolloutEnvironment("line", lambda: Line(**(env_kw or {})), ("progress", "time"), 6, **kw)


def right_if_progress(obs, w):
    """A policy for a weight on the line: right when progress weighs more than time, else stay."""
    return torch.where(w[:, 0] > w[:, 1], 1, 2).long()


def test_features_are_the_sum_of_the_vector_rewards():
    env = line()
    for ep in env.random_episodes(20, torch.Generator().manual_seed(0)):
        a = ep.actions
        phi = env.features_of(ep).numpy()
        assert phi[0] == (a == 1).sum() and phi[1] == -len(a)
        # the episode ends where the environment terminates it, or at the time limit
        x = np.cumsum(np.array([-0.5, 0.5, 0.0])[a])
        assert ep.terminated == bool((x >= 1.0).any()) and (ep.terminated or len(a) == 6)
        if ep.terminated:
            assert x[-1] >= 1.0 and (x[:-1] < 1.0).all()


def test_rr_asks_the_most_informative_pair_of_its_pool():
    """Brute force: every pair of RR's random episodes scored by Eq. 2 on the same samples."""
    env = line()
    rng = torch.Generator().manual_seed(3)
    gen = make_generator("rr", "line", env)
    belief = Belief.prior(2, torch.Generator().manual_seed(1))
    query = gen.propose(belief, env, rng)
    pool = gen._pools[id(env)][1].features[0]  # [B, D]
    pairs = pair_indices(pool.shape[0])
    psi = pool[pairs[:, 0]] - pool[pairs[:, 1]]
    samples = belief.samples[torch.linspace(0, belief.samples.shape[0] - 1,
                                            min(5000, belief.samples.shape[0])).round().long()]
    gains = information_gain(psi.to(torch.float64), samples.to(torch.float64), belief.likelihood)
    distinct = (psi.abs().sum(1) > 0)
    assert query.info_gain == pytest.approx(float(gains[distinct].max()), rel=1e-6)
    assert not torch.equal(query.a.features, query.b.features)


def test_cr_runs_the_policy_of_its_counterfactual_weights():
    env = line(policy=right_if_progress)
    gen = make_generator("cr", "line", env)
    belief = Belief.prior(2, torch.Generator().manual_seed(2))
    ro = gen.candidate_rollouts(belief, env, torch.Generator().manual_seed(5))
    w = belief.samples  # each candidate is one of the two policies' episodes
    feats = {tuple(f.tolist()) for f in ro.features[0]}
    assert feats <= {(2.0, -2.0), (0.0, -6.0)} and len(feats) == 2
    q = gen.propose(belief, env, torch.Generator().manual_seed(5))
    assert {tuple(q.a.features.tolist()), tuple(q.b.features.tolist())} == {(2.0, -2.0), (0.0, -6.0)}
    assert w.shape[1] == 2


def test_the_loop_learns_on_a_rollout_environment_and_scores_it_with_the_policy():
    env = line(policy=right_if_progress)
    true_w = torch.tensor([0.9, 0.1])
    gen = make_generator("cr", "line", env)
    belief = Belief.prior(2, torch.Generator().manual_seed(0))
    belief, log = active_preference_learning(gen, SimulatedUser(true_w, torch.Generator().manual_seed(1)), belief,
                                             env, torch.Generator().manual_seed(2), LoopConfig(3, 50),
                                             eval_maps={"line": env}, true_w=true_w)
    m = log[-1]["metrics"]["line"]
    # the truth's policy goes right (2 moves); a sample's policy that stays loses 100 * (1.6 - (-0.6)) / 1.6 %
    assert -137.5 - 1e-9 <= m["reward_difference_pct"] <= 0.0
    assert np.isnan(m["policy_accuracy"]) and np.isnan(m["jaccard"])
    assert all(rec["query"] is not None for rec in log[1:])


def test_methods_that_need_a_policy_or_a_design_space_are_refused_in_one_line():
    env = line()
    with pytest.raises(CredError, match="no policy"):
        make_generator("cr", "line", env)
    with pytest.raises(CredError, match="is run, not compiled"):
        make_generator("cred", "line", line(policy=right_if_progress))


@pytest.mark.parametrize("fn,match", [(lambda ep: [1.0, 2.0, 3.0], "shape"),
                                      (lambda ep: [float("nan"), 0.0], "non-finite"),
                                      (lambda ep: 1 / 0, "feature function failed")])
def test_a_bad_feature_function_is_one_line(fn, match):
    with pytest.raises(CredError, match=match):
        line(feature_fn=fn).check()


def test_a_stochastic_environment_is_refused():
    with pytest.raises(CredError, match="stochastic"):
        line(env_kw={"noise": True}).check()


def test_an_environment_that_never_terminates_is_refused_when_termination_is_needed():
    env = line(env_kw={"terminal": 100.0})
    env.check()  # episodes that always run to the time limit are fine for a feature function ...
    with pytest.raises(CredError, match="terminated"):
        env.check(must_terminate=True)  # ... unless termination is needed


def test_continuous_actions_are_refused():
    env = RolloutEnvironment("pendulum", lambda: gym.make("Pendulum-v1"), ("reward",), 10)
    with pytest.raises(CredError, match="not discrete"):
        env.check()


def test_any_gymnasium_environment_with_a_feature_function_runs_rr(tmp_path):
    """The classic-control example of docs/environments.md: MountainCar-v0 and a feature function of the
    episode (the furthest position reached, the moves, the pushes), registered as a domain."""

    def features(ep: Episode):
        return [float(ep.observations[:, 0].max()), -float(len(ep.actions)), -float((ep.actions != 1).sum())]

    register_gym_domain("mountain-car-features", lambda: gym.make("MountainCar-v0"),
                        ("furthest", "moves", "pushes"), features, time_limit=60, replace=True)
    try:
        from credtorch.envs import load_environment

        env = load_environment("mountain-car-features")
        assert env.time_limit == 60 and env.feature_dim == 3
        gen = make_generator("rr", "mountain-car-features", env, candidates=12)
        belief = Belief.prior(3, torch.Generator().manual_seed(0))
        q = gen.propose(belief, env, torch.Generator().manual_seed(1))
        assert q is not None and len(q.a.actions) <= 60
        with pytest.raises(CredError, match="no policy"):
            make_generator("mbp", "mountain-car-features", env)
        from credtorch.queries.methods import default_methods

        assert default_methods("mountain-car-features") == ("rr",)
    finally:
        unregister_domain("mountain-car-features")


# -- the continuous MO-Gymnasium domain and its shipped meta-policy ----------------------------------------
pytest.importorskip("mo_gymnasium")

MINECART = "mo:minecart-deterministic-v0"


def test_cred_run_asks_counterfactual_routes_of_the_meta_policy_on_minecart(tmp_path, capsys):
    import json

    from credtorch.apps.cli import main

    out = tmp_path / "run"
    code = main(["run", "--map", MINECART, "--method", "cr", "--iterations", "1", "--true-weights", "0.6,0.3,0.1",
                 "--seed", "0", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["horizon"]["moves"] == {MINECART: 1000}
    for rec in run["log"][1:]:
        q = rec["query"]
        assert q["a"]["features"] != q["b"]["features"]
        assert len(q["a"]["states"]) - 1 <= 1000
        m = rec["metrics"][MINECART]
        assert np.isfinite(m["reward_difference_pct"]) and np.isnan(m["policy_accuracy"])


@pytest.mark.parametrize("argv,match", [
    (["--method", "cr-walks"], "runs rr, mbp, mbp-ed, cr, cred, not cr-walks"),
    (["--method", "cr", "--model", "discounted"], "native"),
])
def test_what_does_not_apply_on_minecart_is_one_line(tmp_path, capsys, argv, match):
    from credtorch.apps.cli import main

    code = main(["run", "--map", MINECART, "--iterations", "1", "--true-weights", "0.6,0.3,0.1",
                 "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x" / "run.json").exists()


@pytest.mark.slow
def test_the_shipped_meta_policy_s_recorded_front_quality_is_what_it_does():
    """The exact check of the shipped checkpoint: its config.json's front quality, recomputed."""
    from credtorch.learned.mo_domains import shipped_meta_policy
    from credtorch.study.front import front_quality

    net, doc = shipped_meta_policy("minecart-deterministic-v0")
    q = front_quality("minecart-deterministic-v0", net)
    for k in ("within_1pct", "within_1pct_of_attainable", "terminated"):
        assert q[k] == doc["quality"][k]
    assert q["mean_regret_pct"] == pytest.approx(doc["quality"]["mean_regret_pct"], abs=1e-9)


@pytest.mark.slow
def test_cred_bench_meta_policy_rl_prints_both_times(capsys):
    import json

    from credtorch.apps.cli import main

    assert main(["bench", "--meta-policy-rl", "--quick", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["meta_policy_rl"]
    assert row["meta_policy_serve_20_weights_s"] > 0 and row["per_weight_rl_seconds_per_1000_steps"] > 0


def test_maps_list_names_the_rollout_domain(capsys):
    from credtorch.apps.cli import main

    assert main(["maps", "list"]) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith(MINECART)]
    assert line and "continuous state" in line[0]


def test_a_batch_of_queries_on_a_rollout_environment():
    env = line()
    gen = make_generator("rr", "line", env)
    belief = Belief.prior(2, torch.Generator().manual_seed(0))
    qs = gen.propose_many(belief, env, torch.Generator().manual_seed(1), 3)
    pairs = {tuple(sorted((tuple(q.a.features.tolist()), tuple(q.b.features.tolist())))) for q in qs}
    assert len(qs) == 3 and len(pairs) == 3 and all(q.info_gain > 0 for q in qs)
