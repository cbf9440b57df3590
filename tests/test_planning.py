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

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def brute_force_best(mdp, w):
    """The best return over every action sequence of at most ``horizon`` moves (the goal ends it), under
    the MDP's planning model: ``sum_t gamma^t (w . f_t - c_t) + gamma^(n-1) B [goal]``."""
    nxt, val, feats = mdp.next_state.tolist(), mdp.valid.tolist(), mdp.features.numpy()
    cost, gamma = mdp.move_cost.numpy(), mdp.model.discount
    best = 0.0  # stopping at once
    frontier = [(mdp.start, 0.0)]
    for t in range(mdp.horizon):
        new = []
        for s, ret in frontier:
            for a in range(mdp.num_actions):
                if not val[s][a]:
                    continue
                s2, ret2 = nxt[s][a], ret + gamma ** t * (float(w @ feats[s, a]) - cost[s, a])
                if s2 == mdp.goal:
                    best = max(best, ret2 + gamma ** t * mdp.goal_bonus)
                else:
                    new.append((s2, ret2))
                    best = max(best, ret2)  # routes that stop here without reaching the goal
        frontier = new
    return best


def rollout_return(mdp, ro, w, b):
    from credtorch.planning.base import route_returns

    n = int(ro.length[0, b])
    return float(route_returns(ro, w[b])[0, b]) + mdp.model.discount ** (n - 1) * mdp.goal_bonus * bool(
        ro.reached_goal[0, b])


MODEL_NAMES = ["route-cost", "discounted", "undiscounted"]


def assert_matches_brute_force(mdp, w, dtype=torch.float64, tol=1e-9):
    """Value iteration's optimal return and its greedy rollout's return equal brute force for each weight,
    and the rollout reaches the goal."""
    policy = ValueIteration(dtype).plan(mdp, w)
    ro = rollout(policy)
    for b in range(len(w)):
        best = brute_force_best(mdp, w[b].numpy())
        assert float(policy.optimal_return()[0, b]) == pytest.approx(best, abs=tol)
        assert rollout_return(mdp, ro, w, b) == pytest.approx(best, abs=tol)
        assert bool(ro.reached_goal[0, b])


@pytest.mark.parametrize("model", MODEL_NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_value_iteration_matches_brute_force_on_tiny_grid(tiny_grid, dtype, model):
    mdp = tiny_grid.to_mdp().with_model(model).with_endpoints(horizon=6)
    tol = 1e-4 * max(1.0, mdp.goal_bonus / 10) if dtype == torch.float32 else 1e-9
    assert_matches_brute_force(mdp, ball_weights(12, 4, seed=0), dtype, tol)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_value_iteration_matches_brute_force_on_street_grid(model):
    env = StreetGrid.sample(np.random.default_rng(3))
    mdp = env.to_mdp().with_model(model).with_endpoints(horizon=6)
    assert_matches_brute_force(mdp, ball_weights(10, 3, seed=1))


def test_value_iteration_to_convergence_matches_brute_force_without_a_horizon(tiny_grid):
    """route-cost: no horizon; brute force over every route of up to S - 1 = 8 moves (all simple routes)."""
    mdp = tiny_grid.to_mdp()
    assert mdp.model.name == "route-cost" and mdp.horizon == 8 and mdp.model_summary()["horizon"] is None
    assert_matches_brute_force(mdp, ball_weights(6, 4, seed=7))


def _weights_everywhere(d: int, n: int, seed: int) -> torch.Tensor:
    """The origin, ``n`` weights on the unit sphere, ``n`` strictly inside the ball, and the axes (+-)."""
    g = torch.Generator().manual_seed(seed)
    sphere = torch.randn(n, d, generator=g, dtype=torch.float64)
    sphere = sphere / sphere.norm(dim=1, keepdim=True)
    inner = sphere * torch.rand(n, 1, generator=g, dtype=torch.float64)
    eye = torch.eye(d, dtype=torch.float64)
    return torch.cat([torch.zeros(1, d, dtype=torch.float64), sphere, inner, eye, -eye])


def _assert_simple_goal_routes(mdp, w):
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert bool(ro.reached_goal.all()), mdp.name
    for b in range(w.shape[0]):
        route = ro.states[0, b, : int(ro.length[0, b]) + 1].tolist()
        assert len(set(route)) == len(route), (mdp.name, w[b].tolist())


@pytest.mark.parametrize("name", ["arid_highlands", "crossroads_pass", "coastal_village", "forest_desert",
                                  "street_3x3", "helsinki", "karhula", "san_francisco", "sf_north", "sf_south"])
def test_optimal_routes_reach_the_goal_and_never_revisit_a_state(name):
    mdp = load_mdp(name)
    _assert_simple_goal_routes(mdp, _weights_everywhere(mdp.feature_dim, 100, seed=11))
    # the discounted model too (its goal reward is sized for that)
    _assert_simple_goal_routes(mdp.with_model("discounted"), _weights_everywhere(mdp.feature_dim, 30, seed=12))


def test_random_maps_routes_never_revisit_a_state():
    from credtorch.envs.terrain_generator import generate_dataset

    maps = generate_dataset(6, seed=3)
    for i, terrain in enumerate(maps):
        H, W = terrain.shape
        env = GridWorld(f"random_{i}", terrain, (0, 0), (H - 1, W - 1))
        _assert_simple_goal_routes(env.to_mdp(), _weights_everywhere(4, 60, seed=i))
    for i in range(6):
        mdp = StreetGrid.sample(np.random.default_rng(100 + i)).to_mdp()
        _assert_simple_goal_routes(mdp, _weights_everywhere(3, 60, seed=i))


def test_undiscounted_model_loops_under_positive_weights():
    """The reason for the default: the old model walks back and forth until its horizon runs out."""
    mdp = load_mdp("arid_highlands").with_model("undiscounted")
    ro = rollout(ValueIteration(torch.float64).plan(mdp, torch.zeros(1, 4, dtype=torch.float64)))
    assert int(ro.length[0, 0]) == mdp.horizon == 56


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
def test_route_cost_matches_dijkstra_on_grid(name):
    """route-cost: a move onto terrain k costs kappa - w_k > 0 for every ||w|| <= 1: Dijkstra's problem."""
    from credtorch.envs import load_environment

    env = load_environment(name)
    mdp = env.to_mdp()
    kappa = mdp.model.step_cost
    w = ball_weights(40, 4, seed=2)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    for b in range(len(w)):
        cost, hops = grid_dijkstra(env, kappa - w[b].double().numpy())
        assert bool(ro.reached_goal[0, b])
        got = kappa * int(ro.length[0, b]) - float(ro.features[0, b] @ w[b])
        assert got == pytest.approx(cost, abs=1e-9)


@pytest.mark.parametrize("name", ["arid_highlands", "coastal_village"])
def test_negative_weights_match_dijkstra_on_grid_undiscounted(name):
    from credtorch.envs import load_environment

    env = load_environment(name)
    mdp = env.to_mdp().with_model("undiscounted")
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


def test_route_cost_matches_dijkstra_on_street_map():
    """Edge features recomputed from the raw graph (metres, seconds, capped ascent, divided by the map's
    feature scale) and the route-cost move cost; Dijkstra over the parallel edges' best."""
    from credtorch.envs import load_environment
    from credtorch.envs.street import MAX_GRADE

    env = load_environment("san_francisco")
    mdp = env.to_mdp()
    G = env.graph
    raw = {}
    for u, v, k, d in G.edges(keys=True, data=True):
        rise = G.nodes[v]["elevation"] - G.nodes[u]["elevation"]
        raw[(u, v, k)] = np.array([d["length"], d["travel_time"], min(max(0.0, rise), MAX_GRADE * d["length"])])
    allf = np.stack(list(raw.values()))
    # every feature's edge mean becomes 3, 3.5, 3 (ascent counted in 1/12 m on the training network)
    scale = np.where(allf.mean(0) > 0, allf.mean(0) / np.array([3.0, 3.5, 3.0]), 1.0)
    assert np.allclose(scale, mdp.meta["feature_scale"])
    norms = np.linalg.norm(allf / scale, axis=1)
    f_min = 1e-3 * np.median(norms)
    kappa = mdp.model.step_cost
    w = ball_weights(8, 3, seed=4)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    for b in range(len(w)):
        wb = w[b].numpy()

        def cost(u, v, d):  # among parallel edges the best one
            out = []
            for k in d:
                f = raw[(u, v, k)] / scale
                out.append(kappa * max(np.linalg.norm(f), f_min) - wb @ f)
            return min(out)

        length, path = nx.single_source_dijkstra(G, env.start, env.goal, weight=cost)
        assert bool(ro.reached_goal[0, b])
        from credtorch.planning.base import route_returns
        assert float(-route_returns(ro, w[b])[0, b]) == pytest.approx(length, rel=1e-9)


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
    """Equal-feature routes tie under every weight vector; weights 1e-6 apart must take the same one
    (without the tie tolerance, float rounding chose between them and Jaccard fell to about 0.96)."""
    from credtorch.core.metrics import policy_metrics
    from credtorch.core.users import ground_truth_weights

    g = torch.Generator().manual_seed(0)
    mdp = load_mdp("crossroads_pass")
    for w in ground_truth_weights(4, num_users=10, seed=0):
        # 1e-6: far above float64 rounding (1e-13) and the tie tolerance (1e-9 of the goal reward), far
        # below the gaps between really different routes of these weights
        samples = w + 1e-6 * torch.randn(20, 4, generator=g, dtype=torch.float64)
        m = policy_metrics(mdp, w, samples, 20)
        assert m.jaccard == 1.0 and m.policy_accuracy == 1.0, w


@pytest.mark.parametrize("name, w", [("arid_highlands", [-0.5, -0.2, -0.6, -0.3]),
                                     ("street_3x3", [-0.3, -0.3, -0.3])])
def test_routes_print_as_one_short_line(name, w):
    """print(route) gives its class, moves, ends and Φ on one line, not the map's tensors."""
    from credtorch.core.types import Trajectory

    mdp = load_mdp(name)
    w = torch.tensor(w, dtype=torch.float64)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w.view(1, -1)))
    route = ro.trajectory(0, 0)
    start, end = mdp.state_labels[route.states[0]], mdp.state_labels[route.states[-1]]
    text = repr(route)
    assert text == str(route)
    assert "\n" not in text and len(text) < 200, text
    assert text.startswith("Trajectory(") and f"{len(route.actions)} moves" in text
    fmt = (lambda x: f"({', '.join(map(str, x))})") if isinstance(start, tuple) else str
    assert f"{fmt(start)} -> {fmt(end)} on {mdp.name}" in text and "reaches the goal" in text
    assert "Φ=[" + ", ".join(f"{float(x):.4g}" for x in route.features) + "]" in text
    bare = Trajectory((0, 1, 2), (3, 3), torch.tensor([1 / 3, 2.0]), False)
    assert repr(bare) == "Trajectory(2 moves, 0 -> 2, does not reach the goal, Φ=[0.3333, 2])"
    for r in (ro, rollout(ValueIteration(torch.float64).plan(mdp, torch.stack([w, 0.5 * w])))):
        text = repr(r)
        assert "\n" not in text and len(text) < 200 and text.startswith("Rollouts("), text
        assert "moves" in text and "tensor" not in text


@pytest.mark.parametrize("name", ["arid_highlands", "sf_north"])
def test_maps_and_queries_print_without_tensors(name):
    """print(mdp) is one line (sizes, features, ends, model); print(query) one line per route."""
    from credtorch.belief import Belief
    from credtorch.queries.random_rollouts import RandomRollouts

    mdp = load_mdp(name)
    text = repr(mdp)
    assert "\n" not in text and "tensor" not in text and len(text) < 250, text
    assert f"{mdp.num_states} states" in text and ", ".join(mdp.feature_names) in text and "route-cost" in text
    g = torch.Generator().manual_seed(0)
    q = RandomRollouts().propose(Belief.prior(mdp.feature_dim, g), mdp, g)
    lines = repr(q).splitlines()
    assert len(lines) == 3 and "tensor" not in repr(q)
    assert lines[1] == f"  A: {q.a!r}" and lines[2] == f"  B: {q.b!r}"
