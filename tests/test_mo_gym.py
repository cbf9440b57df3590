"""MO-Gymnasium domains: the compilation is the environment, and exact planning finds its front."""

import numpy as np
import pytest
import torch

pytest.importorskip("mo_gymnasium")

from credtorch.envs import load_environment  # noqa: E402
from credtorch.envs.mo_gym import SINK_LABEL, compile_env, convex_coverage_set, pareto_front  # noqa: E402
from credtorch.errors import CredError  # noqa: E402
from credtorch.planning import ValueIteration, rollout  # noqa: E402

ENVS = ["deep-sea-treasure-v0", "deep-sea-treasure-concave-v0", "deep-sea-treasure-mirrored-v0", "fruit-tree-v0"]


@pytest.fixture(scope="module")
def compiled():
    return {e: compile_env(e) for e in ENVS}


@pytest.mark.parametrize("env_id", ENVS)
def test_the_compilation_replays_the_environment(compiled, env_id):
    """Random action sequences in the real environment (TimeLimit included) and in the compiled MDP: the same
    states, vector rewards, termination and truncation at every step."""
    import mo_gymnasium

    mdp = compiled[env_id]
    env = mo_gymnasium.make(env_id)
    rng = np.random.default_rng(0)
    limit = env.spec.max_episode_steps
    for episode in range(30):
        obs, _ = env.reset(seed=episode)
        s = mdp.start
        assert mdp.state_labels[s] == tuple(int(x) for x in obs)
        for t in range(1000):
            a = int(rng.integers(mdp.num_actions))
            obs, r, terminated, truncated, _ = env.step(a)
            assert bool(mdp.valid[s, a])
            np.testing.assert_array_equal(mdp.features[s, a].numpy(), np.asarray(r, dtype=np.float64))
            s = int(mdp.next_state[s, a])
            assert terminated == (s == mdp.goal)
            assert truncated == (not terminated and limit is not None and t + 1 == limit)
            assert t + 1 <= mdp.horizon
            if terminated or truncated:
                break
            assert mdp.state_labels[s] == tuple(int(x) for x in obs)
    assert mdp.state_labels[mdp.goal] == SINK_LABEL and not bool(mdp.valid[mdp.goal].any())


@pytest.mark.parametrize("env_id", ENVS)
def test_native_planning_has_no_move_cost_nor_goal_reward(compiled, env_id):
    mdp = compiled[env_id]
    assert mdp.model.name == "native" and mdp.goal_bonus == 0.0 and not bool(mdp.move_cost.any())
    assert mdp.horizon == {"fruit-tree-v0": 6}.get(env_id, 100)  # the time limit, or the tree's depth
    assert mdp.with_model("native").horizon == mdp.horizon  # the time limit survives a copy


def _simplex(D: int, n: int = 200) -> torch.Tensor:
    if D == 2:
        t = torch.linspace(0.0, 1.0, n + 2, dtype=torch.float64)[1:-1]
        return torch.stack([t, 1 - t], 1)
    return torch.from_numpy(np.random.default_rng(0).dirichlet(np.ones(D), size=n))


@pytest.mark.parametrize("env_id", ["deep-sea-treasure-v0", "deep-sea-treasure-concave-v0", "fruit-tree-v0"])
def test_optimal_returns_lie_on_the_convex_coverage_set(compiled, env_id):
    """For 200 weights on the simplex: the exact optimum's return w . Phi equals max over the environment's
    published front of w . v, and where that maximiser is unique (by 1e-6), Phi is that point."""
    mdp = compiled[env_id]
    front = pareto_front(env_id, gamma=1.0)  # [K, D]
    ccs = convex_coverage_set(front)
    w = _simplex(mdp.feature_dim)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    phi = ro.features[0]  # [200, D]
    assert bool(ro.reached_goal.all())
    values = w @ torch.from_numpy(ccs).T  # [200, K']
    best = values.max(1).values
    torch.testing.assert_close((w * phi).sum(1), best, atol=1e-5, rtol=0)
    top2 = values.topk(min(2, values.shape[1]), dim=1).values
    unique = (top2[:, 0] - top2[:, -1] > 1e-6) if values.shape[1] > 1 else torch.ones(len(w), dtype=torch.bool)
    argbest = torch.from_numpy(ccs)[values.argmax(1)]
    torch.testing.assert_close(phi[unique], argbest[unique], atol=1e-5, rtol=0)
    assert int(unique.sum()) >= 190
    if env_id == "deep-sea-treasure-v0":
        # the convex map: 9 treasures maximise w . v on an interval of weights; (20.3, -14) lies on the segment
        # from (19.6, -13) to (22.4, -17) (slope 0.7 per move), a maximiser only where it ties with both
        assert len(ccs) == 9 and not (np.abs(ccs - [20.3, -14]).sum(1) < 1e-9).any()
        assert len(np.unique(phi.numpy().round(4), axis=0)) == 9  # 200 weights find all 9


def test_a_weight_whose_optimum_never_terminates_walks_to_the_time_limit(compiled):
    """deep-sea-treasure with a negative time weight: every move earns -w_time > 0, so the best route uses
    all T = 100 moves (and may take a treasure on the last)."""
    mdp = compiled["deep-sea-treasure-v0"]
    ro = rollout(ValueIteration(torch.float64).plan(mdp, torch.tensor([[0.3, -0.5]], dtype=torch.float64)))
    assert int(ro.length[0, 0]) == 100 and float(ro.features[0, 0, 1]) == -100.0


def test_domains_resolve_and_refuse_in_one_line():
    from credtorch.study.experiment import ExperimentSpec, plan_runs

    spec = ExperimentSpec("mo:deep-sea-treasure-v0", users=10, iterations=1, methods=("rr", "mbp", "cr")).resolved()
    assert spec.model == "native" and spec.train_map == "mo:deep-sea-treasure-v0"
    assert spec.test_maps == ("mo:deep-sea-treasure-concave-v0", "mo:deep-sea-treasure-mirrored-v0")
    users, _ = plan_runs(spec)
    assert users.shape == (10, 2) and bool((users >= 0).all()) and bool((users.norm(dim=1) <= 1).all())
    assert load_environment("mo:fruit-tree-v0").to_mdp().meta["domain"] == "mo:fruit-tree-v0"
    with pytest.raises(CredError, match="does not apply"):
        ExperimentSpec("mo:fruit-tree-v0", methods=("rr",), model="discounted").resolved()
    with pytest.raises(CredError, match="cannot be compiled to a tabular MDP"):
        load_environment("mo:resource-gathering-v0")
    with pytest.raises(CredError, match="no such MO-Gymnasium environment"):
        load_environment("mo:nothing-v9")


def test_the_cli_refuses_in_one_line(capsys):
    from credtorch.apps.cli import main

    assert main(["experiment", "--domain", "mo:mo-mountaincar-v0", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be compiled" in err
    assert main(["experiment", "--domain", "mo:deep-sea-treasure-v0", "--methods", "cred", "--out", "unused"]) == 2
    assert "offers no design space" in capsys.readouterr().err
