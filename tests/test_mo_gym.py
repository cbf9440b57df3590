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
    with pytest.raises(CredError, match="cannot be compiled to a tabular MDP: it is stochastic"):
        load_environment("mo:resource-gathering-v0")
    from credtorch.envs.registry import get_domain

    four_room = get_domain("mo:four-room-v0")  # made without compiling; its users are not positive only
    assert four_room.model == "native" and not four_room.positive_weights
    assert four_room.default_test_maps == ("mo:four-room-v0",)
    with pytest.raises(CredError, match="no such MO-Gymnasium environment"):
        load_environment("mo:nothing-v9")


def test_the_cli_refuses_in_one_line(capsys):
    from credtorch.apps.cli import main

    assert main(["experiment", "--domain", "mo:mo-mountaincarcontinuous-v0", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be compiled" in err
    assert main(["experiment", "--domain", "mo:fruit-tree-v0", "--methods", "cred", "--out", "unused"]) == 2
    assert "offers no design space" in capsys.readouterr().err


def test_a_stochastic_environment_is_refused_in_one_line(capsys, tmp_path):
    from credtorch.apps.cli import main

    out = tmp_path / "run"
    assert main(["run", "--map", "mo:resource-gathering-v0", "--method", "rr", "--true-weights", "0.1,0.2,0.3",
                 "--iterations", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is stochastic" in err and "Traceback" not in err
    assert not out.exists()


# -- four-room: the agent's cell and the collected shapes -----------------------------------------------
FOUR_ROOM_WEIGHTS = torch.tensor([[0.5, 0.3, 0.2],  # on the simplex: everything, then the goal
                                  [0.6, -0.5, 0.3],  # avoid triangles
                                  [0.1, 0.2, -0.9]], dtype=torch.float64)  # avoid circles; w . 1 < 0: no goal


def _four_room_vectors(T: int) -> np.ndarray:
    """Every vector return four-room's episodes of at most ``T`` moves can have, by a breadth-first search
    over (cell, collected shapes) written from the maze's rules (not the environment's ``step``): a move off
    the grid or into a wall stays put; entering an uncollected shape of type k yields e_k and collects it;
    entering the goal yields (1, 1, 1) and ends the episode. A state reached in d <= T moves gives the
    counts of its collected shapes (the remaining moves can walk back and forth over visited cells); a
    state beside the goal reached in d < T moves gives them plus (1, 1, 1)."""
    from collections import deque

    from mo_gymnasium.envs.four_room.four_room import MAZE

    H, W = MAZE.shape
    shapes = {(r, c): i for i, (r, c) in enumerate((r, c) for r in range(H) for c in range(W) if MAZE[r, c] in "123")}
    kind = {i: int(MAZE[r, c]) - 1 for (r, c), i in shapes.items()}
    goal = tuple(int(x) for x in np.argwhere(MAZE == "G")[0])
    start = (tuple(int(x) for x in np.argwhere(MAZE == "_")[0]), 0)
    dist = {start: 0}
    queue = deque([start])
    vectors = set()
    while queue:
        (r, c), mask = state = queue.popleft()
        d = dist[state]
        counts = [0, 0, 0]
        for i in range(len(shapes)):
            counts[kind[i]] += mask >> i & 1
        vectors.add(tuple(counts))
        for dr, dc in ((0, -1), (-1, 0), (0, 1), (1, 0)):
            cell = (r + dr, c + dc)
            if not (0 <= cell[0] < H and 0 <= cell[1] < W) or MAZE[cell] == "X" or d + 1 > T:
                continue
            if cell == goal:
                vectors.add(tuple(x + 1 for x in counts))
                continue
            nxt = (cell, mask | (1 << shapes[cell]) if cell in shapes else mask)
            if nxt not in dist:
                dist[nxt] = d + 1
                queue.append(nxt)
    return np.array(sorted(vectors), dtype=np.float64)


def _check_four_room(mdp, weights: torch.Tensor):
    """Exact planning on the compiled MDP against the independent search: the best return equals the best
    w . v over the reachable vector returns, the planned route's Phi is one of them, and for weights inside
    the positive orthant it is not dominated by any other (AssertionError otherwise). Returns the rollouts."""
    vectors = torch.from_numpy(_four_room_vectors(mdp.horizon))
    pol = ValueIteration(torch.float64).plan(mdp, weights)
    ro = rollout(pol)
    phi = ro.features[0]  # [B, 3]
    best = (weights @ vectors.T).max(1).values
    torch.testing.assert_close(pol.optimal_return()[0], best, atol=1e-9, rtol=0)
    torch.testing.assert_close((weights * phi).sum(1), best, atol=1e-9, rtol=0)
    assert bool(((phi[:, None, :] - vectors[None]).abs().sum(-1) < 1e-9).any(1).all()), "Phi is not reachable"
    for b in range(len(weights)):
        if bool((weights[b] > 0).all()):
            assert not bool(((vectors >= phi[b]).all(1) & (vectors > phi[b]).any(1)).any()), "Phi is dominated"
    return ro


@pytest.fixture(scope="module")
def four_room():
    return compile_env("four-room-v0")


@pytest.mark.slow  # 593,921 states (the cell times 2^12 collected-shape sets): about a minute to compile and plan
def test_four_room_compiles_exactly(four_room):
    """The compiled four-room: its size, its time limit, random episodes replayed in the real environment,
    and exact planning against the independent search; the planned actions, replayed in the real
    environment (TimeLimit included), give the same vector return and the same ending."""
    import mo_gymnasium

    mdp = four_room
    assert mdp.num_states == 593_921 and mdp.horizon == 200 and mdp.model.name == "native"
    assert mdp.feature_names == ("square", "triangle", "circle") and mdp.state_labels[mdp.start] == (12, 0) + (0,) * 12
    env = mo_gymnasium.make("four-room-v0")
    rng = np.random.default_rng(0)
    for episode in range(20):  # random episodes: the same states, rewards and ending
        obs, _ = env.reset(seed=episode)
        s = mdp.start
        for t in range(200):
            a = int(rng.integers(4))
            obs, r, terminated, truncated, _ = env.step(a)
            np.testing.assert_array_equal(mdp.features[s, a].numpy(), np.asarray(r, dtype=np.float64))
            s = int(mdp.next_state[s, a])
            assert terminated == (s == mdp.goal) and truncated == (not terminated and t + 1 == 200)
            if terminated or truncated:
                break
            assert mdp.state_labels[s] == tuple(int(x) for x in obs)
    ro = _check_four_room(mdp, FOUR_ROOM_WEIGHTS)
    assert ro.features[0].tolist() == [[5, 5, 5], [5, 1, 5], [4, 4, 0]]  # all; one triangle on the way; no goal
    for b in range(len(FOUR_ROOM_WEIGHTS)):  # the planned actions in the real environment
        traj = ro.trajectory(0, b)
        env.reset(seed=0)
        total, ended = np.zeros(3), None
        for a in traj.actions:
            _, r, terminated, truncated, _ = env.step(a)
            total += r
            if terminated or truncated:
                ended = "terminated" if terminated else "truncated"
                break
        np.testing.assert_array_equal(total, traj.features.numpy())
        assert ended == ("terminated" if traj.states[-1] == mdp.goal else "truncated")
    env.close()


def test_four_room_without_the_collected_shapes_fails_the_check(monkeypatch):
    """An adapter that keeps only the agent's cell (every shape is collectable again) compiles, and the
    check catches it."""
    from credtorch.envs import mo_gym

    cell_only = mo_gym.Adapter(lambda u: tuple(u.state[0]), lambda u, key: setattr(u, "state", (key, (0,) * 12)),
                               mo_gym.ADAPTERS["four-room-v0"].action_labels,
                               mo_gym.ADAPTERS["four-room-v0"].feature_names)
    monkeypatch.setitem(mo_gym.ADAPTERS, "four-room-v0", cell_only)
    mdp = compile_env("four-room-v0")
    assert mdp.num_states < 200
    with pytest.raises(AssertionError):
        _check_four_room(mdp, FOUR_ROOM_WEIGHTS)


# -- deep-sea-treasure's design space: the treasures' values ----------------------------------------------
def test_the_treasure_design_space_scales_the_treasures_only(compiled):
    from credtorch.envs.mo_design import SCALE_RANGE, treasure_space
    from credtorch.envs.registry import registered_design_space as design_space
    from credtorch.queries.methods import default_methods

    space = design_space("mo:deep-sea-treasure-v0")
    assert space is treasure_space("deep-sea-treasure-v0") and space.name == "dst_treasure_scale"
    assert space.dim == 10 and space.bounds.tolist() == [[SCALE_RANGE[0]] * 10, [SCALE_RANGE[1]] * 10]
    assert default_methods("mo:deep-sea-treasure-v0") == ("rr", "mbp", "mbp-ed", "cr", "cred")
    base = compiled["deep-sea-treasure-v0"]
    theta = torch.tensor([[1.0] * 10, [0.5 + 0.1 * k for k in range(10)]], dtype=torch.float64)
    same, designed = space.environments(theta)
    assert torch.equal(same.features, base.features) and torch.equal(same.next_state, base.next_state)
    assert torch.equal(designed.next_state, base.next_state) and designed.horizon == 100
    assert torch.equal(designed.features[..., 1], base.features[..., 1])  # time: the environment's own
    found = base.features[..., 0] > 0  # the moves onto a treasure
    k = [int(np.abs(space.values - v).argmin()) for v in base.features[..., 0][found].tolist()]  # which treasure
    expected = torch.tensor([float(np.float32(space.values[i] * float(theta[1, i]))) for i in k],
                            dtype=torch.float64)  # the environment's float32 reward of the scaled value
    torch.testing.assert_close(designed.features[..., 0][found], expected, atol=0, rtol=0)
    assert bool((designed.features[..., 0][~found] == 0).all())
    assert designed.name.startswith("mo:deep-sea-treasure-v0 treasures ")
    assert designed.meta["domain"] == "mo:deep-sea-treasure-v0"


def test_mbp_ed_runs_on_deep_sea_treasure(tmp_path, capsys):
    import json

    from credtorch.apps.cli import main

    out = tmp_path / "run"
    assert main(["run", "--map", "mo:deep-sea-treasure-v0", "--method", "mbp-ed", "--true-weights", "0.6,0.3",
                 "--iterations", "2", "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["design"]["space"] == "dst_treasure_scale" and len(run["log"]) == 3
    assert all(r["env"]["name"].startswith("mo:deep-sea-treasure-v0 treasures ") for r in run["log"][1:])
