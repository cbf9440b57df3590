"""The learned and checked planners (credtorch.learned): lookahead, loop repair, the checked planner's exactness and ties."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.errors import CredError
from credtorch.learned.planners import CheckedPlanner, LearnedPlanner, route_is_simple
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import MetaPolicyConfig, build_meta_policy, save_meta_policy
from credtorch.nn.meta_policy_data import random_grid
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns
from credtorch.planning.problem import Problem

from tests.meta_policy_helpers import MAPS, exact_actions, tiny_net, unit_weights

pytestmark = pytest.mark.numerics  # routes and ties could turn on the CPU's kernels


@pytest.mark.parametrize("name,domain", MAPS)
def test_enough_lookahead_makes_any_network_exact(name, domain):
    mdp = load_mdp(name)
    w = unit_weights(mdp)
    net = tiny_net(domain, mdp.feature_names)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    learned = rollout(LearnedPlanner(net, lookahead=mdp.num_states).plan(mdp, w))
    assert torch.allclose(route_returns(learned, w[None]), route_returns(exact, w[None]), rtol=0, atol=1e-9 * mdp.goal_bonus)
    assert bool(route_is_simple(learned).all())


@pytest.mark.parametrize("name,domain", MAPS)
def test_checked_planner_is_optimal_from_every_state(name, domain):
    mdp = load_mdp(name)
    w = unit_weights(mdp, n=16)
    planner = CheckedPlanner(LearnedPlanner(tiny_net(domain, mdp.feature_names), lookahead=1))
    policy = planner.plan(mdp, w)
    ro = rollout(policy)
    exact = ValueIteration(torch.float64).plan(mdp, w)
    assert torch.allclose(route_returns(ro, w[None]), route_returns(rollout(exact), w[None]),
                          atol=1e-9 * mdp.goal_bonus)
    assert bool(route_is_simple(ro).all())
    # every state's action is optimal under exact value iteration (MBP's epsilon-greedy leaves the route)
    states = torch.arange(mdp.num_states).repeat(16, 1).T  # [S, B]: one state per row
    q = exact.q_values()[0]  # [B, S, A]
    tol = 1e-9 * mdp.goal_bonus
    for s in range(mdp.num_states):
        if s == mdp.goal:
            continue
        a = policy.act(states[s].view(1, -1), torch.ones(1, dtype=torch.long))[0]  # [B]
        got = q[torch.arange(16), s, a]
        assert bool((got >= q[:, s].amax(-1) - tol).all())
    st = planner.stats
    assert st.routes == 16 and 0 <= st.invalid <= st.fallback <= 16 and st.updates[0] >= 1


@pytest.mark.parametrize("name,domain", MAPS)
def test_checked_planner_takes_value_iterations_action_in_every_state(name, domain):
    """``ties="exact"`` (the default): among optimal actions value iteration's (the lowest index), so the
    checked planner's table is float64 value iteration's in every state, whatever the network; with
    ``ties="learned"`` it keeps the learned action wherever that one is optimal."""
    mdp = load_mdp(name)
    w = unit_weights(mdp, n=16)
    vi, vi_actions = exact_actions(mdp, w)
    base = LearnedPlanner(tiny_net(domain, mdp.feature_names, seed=3))
    exact_ties = CheckedPlanner(base).plan(mdp, w)
    reach = torch.isfinite(exact_ties.D)  # states that cannot reach the goal have no optimal action
    reach[..., mdp.goal] = False
    assert torch.equal(exact_ties.actions[reach], vi_actions[reach])
    learned = CheckedPlanner(base, ties="learned").plan(mdp, w)
    q = vi.q_values()  # [1, B, S, A]
    tol = 1e-9 * mdp.goal_bonus
    opt_learned = q.gather(3, learned.learned.unsqueeze(-1)).squeeze(-1) >= q.amax(-1) - tol
    assert torch.equal(learned.actions[reach & opt_learned], learned.learned[reach & opt_learned])
    with pytest.raises(ValueError, match="ties"):
        CheckedPlanner(base, ties="random")


def test_checked_planner_of_the_cli_ties_as_float32_value_iteration():
    """``make_planner("checked", ...)`` stands in for ``--planner exact`` (float32 value iteration): near-zero
    weights (MBP's first belief mean) make many routes differ by less than float32's tie band and more than
    float64's, and there it must choose as float32 value iteration does, not as float64's."""
    from credtorch.learned.registry import make_planner

    mdp = load_mdp("arid_highlands")
    w = 0.01 * unit_weights(mdp, n=100, seed=2)
    acts = {dt: exact_actions(mdp, w, dt)[1] for dt in (torch.float32, torch.float64)}
    cli = make_planner("checked", "gridworld").plan(mdp, w).actions
    strict = CheckedPlanner(load_planner(domain="gridworld")).plan(mdp, w).actions  # float64's band
    assert int((cli != acts[torch.float32]).sum()) <= 5  # float32 rounding at the band's edge only
    assert int((strict != acts[torch.float64]).sum()) == 0
    assert int((strict != acts[torch.float32]).sum()) >= 50


def test_checked_planner_keeps_an_optimal_learned_route_and_batches_maps_of_different_sizes():
    grids = [load_mdp("arid_highlands"), random_grid(np.random.default_rng(1), 9)]
    w = unit_weights(grids[0], n=6)
    exact_net = LearnedPlanner(tiny_net("gridworld", grids[0].feature_names), lookahead=500)  # exact D
    planner = CheckedPlanner(exact_net)
    ro = rollout(planner.plan(grids, w))
    assert planner.stats.fallback == 0 and planner.stats.updates == [1]
    for e, m in enumerate(grids):
        ex = rollout(ValueIteration(torch.float64).plan(m, w))
        assert torch.allclose(route_returns(ro, w.expand(2, -1, -1))[e], route_returns(ex, w[None])[0],
                              atol=1e-9 * m.goal_bonus)
    # a poor network in the same batch: still exact per map, and it falls back somewhere
    poor = CheckedPlanner(LearnedPlanner(tiny_net("gridworld", grids[0].feature_names, seed=3)))
    ro = rollout(poor.plan(grids, w))
    for e, m in enumerate(grids):
        ex = rollout(ValueIteration(torch.float64).plan(m, w))
        assert torch.allclose(route_returns(ro, w.expand(2, -1, -1))[e], route_returns(ex, w[None])[0],
                              atol=1e-9 * m.goal_bonus)
    assert poor.stats.fallback > 0


def test_loop_repair_makes_every_route_from_the_start_arrive_and_leaves_the_others_alone():
    grids = [load_mdp("arid_highlands"), random_grid(np.random.default_rng(1), 9)]
    w = unit_weights(grids[0], n=16)
    net = tiny_net("gridworld", grids[0].feature_names, seed=3)  # untrained: some of its routes circle
    raw_pol = LearnedPlanner(net, lookahead=2, repair=False).plan(grids, w)
    raw = route_is_simple(rollout(raw_pol))  # [2, 16]
    assert int((~raw).sum()) >= 3
    planner = LearnedPlanner(net, lookahead=2)
    pol = planner.plan(grids, w)
    ro = rollout(pol)
    assert bool(route_is_simple(ro).all())
    # routes that arrived are untouched: the same cost-to-go, the same route
    assert torch.equal(pol.D[raw], raw_pol.D[raw])
    assert torch.equal(ro.states[raw], rollout(raw_pol).states[raw])
    st = planner.stats
    assert st.routes == 32 and st.repaired == int((~raw).sum()) and st.solved == 0
    assert len(st.extra_updates) == st.repaired and min(st.extra_updates) >= 1
    # each repaired cost-to-go is the raw one after its count of extra exact updates: T^k D (row-major
    # order of the repaired (map, weight) pairs within the weights worked on = the order of extra_updates)
    cols = (~raw).any(0)
    pairs = (~raw[:, cols]).nonzero().tolist()
    most_hops = raw_pol.problem.hops.amax(1)  # [E]: each map's own cap
    assert any(e == 1 for e, _ in pairs)
    for (e, j), k in zip(pairs, st.extra_updates):
        assert 1 <= k <= int(most_hops[e])
        b = int(cols.nonzero()[j])
        D = raw_pol.D
        for _ in range(k):
            D = raw_pol.problem.bellman(D)
        assert torch.equal(pol.D[e, b], D[e, b]), (e, b, k)
    # every route of a 174-state street map circles under an untrained network; all arrive after repair
    mdp = load_mdp("sf_north")
    ws = unit_weights(mdp, n=8)
    street = tiny_net("street", mdp.feature_names)
    assert not bool(route_is_simple(rollout(LearnedPlanner(street, repair=False).plan(mdp, ws))).any())
    assert bool(route_is_simple(rollout(LearnedPlanner(street).plan(mdp, ws))).all())


def test_loop_repair_with_a_low_cap_mixes_repaired_and_solved_routes_in_a_batch_of_sizes():
    rng = np.random.default_rng(1)
    grids = [load_mdp("arid_highlands"), random_grid(rng, 9), random_grid(rng, 5)]
    w = unit_weights(grids[0], n=16)
    net = tiny_net("gridworld", grids[0].feature_names, seed=3)
    raw_pol = LearnedPlanner(net, lookahead=2, repair=False).plan(grids, w)
    raw = route_is_simple(rollout(raw_pol))
    planner = LearnedPlanner(net, lookahead=2)
    planner.max_extra_updates = 3
    pol = planner.plan(grids, w)
    ro = rollout(pol)
    st = planner.stats
    assert 0 < st.solved < st.repaired == int((~raw).sum()) and max(st.extra_updates) == 3
    assert bool(route_is_simple(ro).all()) and torch.equal(pol.D[raw], raw_pol.D[raw])
    # recomputed: blocks of 1 then 2 updates; a route that arrives after 1 keeps T D, after 3 T^3 D, and the
    # rest was solved exactly
    from credtorch.learned.planners import _cycling

    bell = raw_pol.problem.bellman
    D1 = bell(raw_pol.D)
    D3 = bell(bell(D1))
    f1 = ~raw & ~_cycling(raw_pol.problem, D1)
    f3 = ~raw & ~f1 & ~_cycling(raw_pol.problem, D3)
    solved = ~raw & ~f1 & ~f3
    assert int(f1.sum()) > 0 and int(f3.sum()) > 0 and int(solved.sum()) == st.solved
    assert torch.equal(pol.D[f1], D1[f1]) and torch.equal(pol.D[f3], D3[f3])
    got = route_returns(ro, w.expand(3, -1, -1))  # [3, B]
    for e, m in enumerate(grids):  # a route solved exactly is optimal
        best = route_returns(rollout(ValueIteration(torch.float64).plan(m, w)), w[None])[0]
        assert bool((got[e] >= best - 1e-9 * m.goal_bonus)[solved[e]].all())
    # the greedy table loop repair checks is what the policy does at every state, ties included (D*)
    exact_D = LearnedPlanner(net, lookahead=500, repair=False).plan(grids[0], w)
    E, B, S = exact_D.D.shape
    table = exact_D.actions()
    for s0 in range(S):
        states = torch.full((1, B), s0)
        assert torch.equal(exact_D.act(states, torch.ones(1, dtype=torch.long)), table[:, :, s0])


def test_load_planner_reads_the_repair_setting(tmp_path):
    mdp = load_mdp("sf_north")
    net = tiny_net("street", mdp.feature_names)
    save_meta_policy(net, tmp_path / "off", extra={"planner": {"lookahead": 0, "repair": False}})
    save_meta_policy(net, tmp_path / "on", extra={"planner": {"lookahead": 0}})
    assert load_planner(tmp_path / "off").repair is False and load_planner(tmp_path / "on").repair is True


def test_loop_repair_past_its_cap_solves_the_cycling_routes_exactly():
    mdp = load_mdp("sf_north")
    w = unit_weights(mdp, n=8)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    planner = LearnedPlanner(tiny_net("street", mdp.feature_names))
    planner.max_extra_updates = 0
    ro = rollout(planner.plan(mdp, w))
    assert planner.stats.solved == planner.stats.repaired == 8
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)
    # the default cap (REPAIR_EXACT_AFTER, or the most hops to the goal where fewer) reached by an untrained
    # network whose holes are deep
    deep = LearnedPlanner(tiny_net("street", mdp.feature_names, seed=1))
    ro = rollout(deep.plan(mdp, w))
    cap = min(int(Problem.of(MDPBatch.of(mdp), w).hops.max()), LearnedPlanner.REPAIR_EXACT_AFTER)
    assert deep.stats.solved == 8 and deep.stats.extra_updates == [cap] * 8 and deep.stats.exact_solves == 1
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)
    # the checked planner warms its solve with the network's own policy, not a repaired one
    checked = CheckedPlanner(LearnedPlanner(tiny_net("street", mdp.feature_names)))
    checked.plan(mdp, w)
    assert checked.stats.invalid == 8 and checked.learned.stats.routes == 0


def test_learned_planner_refuses_other_models_and_features():
    mdp = load_mdp("arid_highlands")
    net = tiny_net("gridworld", mdp.feature_names)
    with pytest.raises(CredError, match="route-cost"):
        LearnedPlanner(net).plan(mdp.with_model("undiscounted"), unit_weights(mdp))
    street = tiny_net("street", ("a", "b", "c"))
    with pytest.raises(CredError, match="features"):
        LearnedPlanner(street).plan(load_mdp("sf_north"), unit_weights(load_mdp("sf_north")))


def test_the_route_walk_finds_the_circling_routes_pointer_doubling_finds():
    """``_cycling`` walks each route from the start to the goal or its first revisit; following every
    state's greedy pointer for ``2^k >= 2 S`` moves (pointer doubling) must give the same answer."""
    from credtorch.learned.planners import _cycling, _greedy_table
    from credtorch.planning.cost_to_go import along, successors

    rng = np.random.default_rng(5)
    for mdps in ([random_grid(rng, 7), random_grid(rng, 11)], [load_mdp("sf_north")]):
        w = unit_weights(mdps[0], n=16)
        problem = Problem.of(MDPBatch.of(mdps), w)
        E = len(mdps)
        for scale in (0.0, 5.0, 50.0):  # from D = 0 (every route circles) to noise around D*
            D = ValueIteration(torch.float64).plan(MDPBatch.of(mdps), w).state_values()
            D = problem.batch.goal_bonus.view(E, 1, 1) - D
            D = D + scale * torch.rand(D.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64) \
                if scale else torch.zeros_like(D)
            D[torch.arange(E), :, problem.batch.goal] = 0.0
            ptr, _ = along(successors(problem, _greedy_table(problem, D)), None, None)
            doubled = ptr[torch.arange(E), :, problem.batch.start] != problem.batch.goal.view(E, 1)
            walked = _cycling(problem, D)
            assert torch.equal(walked, doubled), (scale, walked.float().mean())


def test_the_planners_run_the_grid_unet_channels_last_with_the_same_values():
    """``GridMetaPolicy.for_inference`` (the planners' layout) changes the memory layout, not the network:
    its ``rho`` equals the default layout's up to float32 rounding, on maps of two sizes in one batch."""
    import copy

    from credtorch.learned.planners import LearnedPlanner

    torch.manual_seed(0)
    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=8, levels=2))
    rng = np.random.default_rng(2)
    mdps = [random_grid(rng, 13), random_grid(rng, 7)]
    problem = Problem.of(MDPBatch.of(mdps), unit_weights(mdps[0], n=6))
    with torch.no_grad():
        plain = net.eval()(problem)
        fast_net = copy.deepcopy(net).for_inference()
        fast = fast_net(problem)
    assert fast_net.channels_last and not net.channels_last
    assert fast_net.enc[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    assert torch.allclose(fast, plain, rtol=1e-5, atol=1e-6)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), fast_net.state_dict().values()))
    planner = LearnedPlanner(net, lookahead=2)
    assert planner.net is net and net.channels_last and not net.training


def test_checked_planner_solves_by_dijkstra_where_the_warm_start_does_not_settle(monkeypatch):
    """Where ``EXACT_AFTER`` updates from the learned policy's cost do not settle, the plan call's ``D*`` is
    Dijkstra's: the same actions as float64 value iteration in every state that reaches the goal, and the
    same as the warm start run to the end; the stats count it."""
    mdp = random_grid(np.random.default_rng(4), 40)
    w = unit_weights(mdp, n=6)
    _, vi_actions = exact_actions(mdp, w)
    planner = CheckedPlanner(LearnedPlanner(tiny_net("gridworld", mdp.feature_names, seed=1)))
    got = planner.plan(mdp, w)
    assert planner.stats.dijkstra == 1 and planner.stats.updates == [CheckedPlanner.EXACT_AFTER]
    assert planner.stats.as_dict()["dijkstra"] == 1
    reach = torch.isfinite(got.D)
    reach[..., mdp.goal] = False
    assert torch.equal(got.actions[reach], vi_actions[reach])
    monkeypatch.setattr(CheckedPlanner, "EXACT_AFTER", 10 ** 6)
    warm = CheckedPlanner(planner.learned)
    slow = warm.plan(mdp, w)
    assert warm.stats.dijkstra == 0 and warm.stats.updates[0] > 32
    assert torch.allclose(slow.D, got.D, rtol=1e-12) and torch.equal(slow.actions, got.actions)
