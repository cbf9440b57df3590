"""Exact value iteration against brute force on tiny maps and against Dijkstra for negative weights."""

import itertools

import networkx as nx
import numpy as np
import pytest
import torch

from credtorch.envs import GridWorld, StreetGrid, load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.planning import ValueIteration, rollout
from tests.conftest import ball_weights


def brute_force_best(mdp, w):
    """The best return over every action sequence of at most ``horizon`` moves (the goal ends it)."""
    nxt, val, feats = mdp.next_state.tolist(), mdp.valid.tolist(), mdp.features.numpy()
    best = -np.inf
    frontier = [(mdp.start, np.zeros(mdp.feature_dim))]
    for _ in range(mdp.horizon):
        new = []
        for s, phi in frontier:
            for a in range(mdp.num_actions):
                if not val[s][a]:
                    continue
                s2, phi2 = nxt[s][a], phi + feats[s, a]
                if s2 == mdp.goal:
                    best = max(best, float(w @ phi2) + mdp.goal_bonus)
                else:
                    new.append((s2, phi2))
        # trajectories that stop here without reaching the goal have return w . phi
        frontier = new
        for _s, phi in frontier:
            best = max(best, float(w @ phi))
    return best


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_value_iteration_matches_brute_force_on_tiny_grid(tiny_grid, dtype):
    mdp = tiny_grid.to_mdp().with_endpoints(horizon=6)
    w = ball_weights(12, 4, seed=0)
    policy = ValueIteration(dtype).plan(mdp, w)
    ro = rollout(policy)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    for b in range(len(w)):
        best = brute_force_best(mdp, w[b].numpy())
        assert float(policy.optimal_return()[0, b]) == pytest.approx(best, abs=tol)
        # the deterministic greedy rollout achieves the optimal return and reaches the goal
        got = float(ro.features[0, b] @ w[b]) + mdp.goal_bonus * bool(ro.reached_goal[0, b])
        assert got == pytest.approx(best, abs=tol)
        assert bool(ro.reached_goal[0, b])


def test_value_iteration_matches_brute_force_on_street_grid():
    env = StreetGrid.sample(np.random.default_rng(3))
    mdp = env.to_mdp().with_endpoints(horizon=6)
    w = ball_weights(10, 3, seed=1)
    policy = ValueIteration(torch.float64).plan(mdp, w)
    ro = rollout(policy)
    for b in range(len(w)):
        best = brute_force_best(mdp, w[b].numpy())
        assert float(policy.optimal_return()[0, b]) == pytest.approx(best, abs=1e-9)
        assert float(ro.features[0, b] @ w[b]) + mdp.goal_bonus == pytest.approx(best, abs=1e-9)


def grid_dijkstra(env: GridWorld, cost: np.ndarray) -> tuple[float, int]:
    H, W = env.shape
    G = nx.DiGraph()
    for r, c in itertools.product(range(H), range(W)):
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            r2, c2 = r + dr, c + dc
            if 0 <= r2 < H and 0 <= c2 < W:
                G.add_edge((r, c), (r2, c2), weight=cost[env.terrain[r2, c2]])
    length, path = nx.single_source_dijkstra(G, env.start, env.goal)
    return length, len(path) - 1


@pytest.mark.parametrize("name", ["arid_highlands", "coastal_village"])
def test_negative_weights_match_dijkstra_on_grid(name):
    from credtorch.envs import load_environment

    env = load_environment(name)
    mdp = env.to_mdp()
    w = ball_weights(40, 4, seed=2, sign=-1.0)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    checked = 0
    for b in range(len(w)):
        cost, hops = grid_dijkstra(env, -w[b].numpy())
        if hops > mdp.horizon:
            continue
        checked += 1
        assert bool(ro.reached_goal[0, b])
        assert float(-(ro.features[0, b] @ w[b])) == pytest.approx(cost, abs=1e-9)
    assert checked >= 30


def test_negative_weights_match_dijkstra_on_street_map():
    from credtorch.envs import load_environment

    env = load_environment("san_francisco")
    mdp = env.to_mdp()
    w = ball_weights(8, 3, seed=4, sign=-1.0)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    G = env.graph
    for b in range(len(w)):
        wb = w[b].numpy()

        def cost(u, v, d):  # among parallel edges the best one
            return min(-(wb @ np.array([e["length"], e["travel_time"],
                                        max(0.0, G.nodes[v]["elevation"] - G.nodes[u]["elevation"])]))
                       for e in d.values())

        length, path = nx.single_source_dijkstra(G, env.start, env.goal, weight=cost)
        assert len(path) - 1 <= mdp.horizon
        assert bool(ro.reached_goal[0, b])
        assert float(-(ro.features[0, b] @ w[b])) == pytest.approx(length, rel=1e-9)


def test_batched_over_environments_equals_one_at_a_time():
    mdps = [load_mdp("arid_highlands"), load_mdp("forest_desert"), load_mdp("street_3x3")]
    grids = MDPBatch.of(mdps[:2])
    w = ball_weights(16, 4, seed=5)
    together = rollout(ValueIteration().plan(grids, w))
    for e, m in enumerate(mdps[:2]):
        alone = rollout(ValueIteration().plan(m, w))
        assert torch.equal(together.states[e], alone.states[0])
    # environments of different sizes are padded
    small = GridWorld("s", np.zeros((4, 5), dtype=int), (0, 0), (3, 4)).to_mdp()
    mixed = MDPBatch.of([mdps[0], small])
    ro = rollout(ValueIteration().plan(mixed, w))
    alone = rollout(ValueIteration().plan(small, w))
    n = alone.states.shape[2]
    assert torch.equal(ro.states[1, :, :n], alone.states[0])
    assert bool(ro.reached_goal.all())


def test_shifted_and_gathered_value_iteration_agree(monkeypatch):
    import credtorch.planning.value_iteration as vi_mod

    mdp = load_mdp("crossroads_pass")
    w = ball_weights(20, 4, seed=6)
    fast = ValueIteration(torch.float64).plan(mdp, w)
    monkeypatch.setattr(vi_mod, "action_offsets", lambda batch: None)
    slow = ValueIteration(torch.float64).plan(mdp, w)
    assert torch.allclose(fast.values, slow.values)


def test_every_unit_ball_weight_reaches_the_goal():
    for name in ["arid_highlands", "street_3x3", "san_francisco"]:
        mdp = load_mdp(name)
        w = ball_weights(64, mdp.feature_dim, seed=7)
        w = w / w.norm(dim=1, keepdim=True)  # the hardest case: on the sphere
        ro = rollout(ValueIteration().plan(mdp, w))
        assert bool(ro.reached_goal.all()), name


def test_greedy_actions_breaks_near_ties_toward_the_lowest_index():
    from credtorch.planning.value_iteration import greedy_actions

    q = torch.tensor([[1.0, 1.0 + 1e-9, 0.5], [float("-inf"), 0.2, 0.2 + 1e-3], [float("-inf")] * 3],
                     dtype=torch.float64)
    assert greedy_actions(q, 1e-6).tolist() == [0, 2, 0]
    assert greedy_actions(q, 0.0).tolist() == [1, 2, 0]
    assert greedy_actions(q, 1e-2).tolist() == [0, 1, 0]


def test_routes_do_not_depend_on_rounding_noise():
    """Equal-feature routes tie under every weight vector; weights 1e-4 apart must take the same one
    (without the tie tolerance, float rounding chose between them and Jaccard fell to about 0.96)."""
    from credtorch.metrics import policy_metrics
    from credtorch.users import ground_truth_weights

    g = torch.Generator().manual_seed(0)
    mdp = load_mdp("crossroads_pass")
    for w in ground_truth_weights(4, num_users=10, seed=0):
        samples = w + 1e-4 * torch.randn(20, 4, generator=g, dtype=torch.float64)
        m = policy_metrics(mdp, w, samples, 20)
        assert m.jaccard == 1.0 and m.policy_accuracy == 1.0, w
