"""The learned planner: meta-policy networks, policy evaluation, the checked planner, checkpoints, training."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.errors import CredError
from credtorch.learned.planners import (CHECKED_PLANNER_VERSION, LEARNED_PLANNER_VERSION, CheckedPlanner,
                                        LearnedPlanner, route_is_simple)
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import (DEFAULT_CHECKPOINTS, MetaPolicyConfig, build_meta_policy, load_meta_policy,
                                      save_meta_policy)
from credtorch.nn.meta_policy_data import exact_targets, random_grid, random_street
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns
from credtorch.planning.cost_to_go import evaluate_policy, exact_cost_to_go
from credtorch.planning.problem import Problem



def _script(path: str):
    """A script of the repository (``train/...`` or ``evaluate/...``) loaded as a module."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(Path(path).stem, Path(__file__).resolve().parents[1] / path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod

def _net(domain: str, names, seed: int = 0, **kw):
    torch.manual_seed(seed)  # only the init of an untrained test network
    return build_meta_policy(MetaPolicyConfig(domain, tuple(names), hidden=8, iterations=3, **kw))


MAPS = [("arid_highlands", "gridworld"), ("street_3x3", "street"), ("sf_north", "street")]


def _weights(mdp, n=12, seed=0):
    return sample_unit_ball(n, mdp.feature_dim, torch.Generator().manual_seed(seed))


def _vi_actions(mdp, w, dtype=torch.float64):
    """Value iteration's greedy action in every state, ``[1, B, S]``."""
    vi = ValueIteration(dtype).plan(mdp, w)
    B = w.shape[0]
    return vi, torch.stack([vi.act(torch.full((1, B), s), torch.full((1,), 10 ** 6))
                            for s in range(mdp.num_states)], -1)


@pytest.mark.parametrize("name,domain", MAPS)
def test_bellman_update_matches_one_value_iteration_backup(name, domain):
    mdp = load_mdp(name)
    w = _weights(mdp)
    ex = exact_targets(mdp, w)
    problem = Problem.of(MDPBatch.of(mdp), w)
    D = ex.cost_to_go.unsqueeze(0)
    assert torch.allclose(problem.bellman(D), D, atol=1e-9 * mdp.goal_bonus)  # D* is the fixed point
    # a perturbed D: T D computed by brute force over actions
    Dp = D + torch.rand(D.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    Dp[..., mdp.goal] = 0.0
    brute = torch.empty_like(Dp)
    for s in range(mdp.num_states):
        opts = [problem.cost[0, :, s, a] + Dp[0, :, int(mdp.next_state[s, a])]
                for a in range(mdp.num_actions) if mdp.valid[s, a]]
        brute[0, :, s] = torch.stack(opts).amin(0)
    brute[..., mdp.goal] = 0.0
    assert torch.allclose(problem.bellman(Dp), brute)


@pytest.mark.parametrize("name,domain", MAPS)
def test_enough_lookahead_makes_any_network_exact(name, domain):
    mdp = load_mdp(name)
    w = _weights(mdp)
    net = _net(domain, mdp.feature_names)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    learned = rollout(LearnedPlanner(net, lookahead=mdp.num_states).plan(mdp, w))
    assert torch.allclose(route_returns(learned, w[None]), route_returns(exact, w[None]), rtol=0, atol=1e-9 * mdp.goal_bonus)
    assert bool(route_is_simple(learned).all())


@pytest.mark.parametrize("name,domain", MAPS)
def test_policy_evaluation_and_the_warm_started_fixed_point_are_exact(name, domain):
    mdp = load_mdp(name)
    w = _weights(mdp, n=8)
    problem = Problem.of(MDPBatch.of(mdp), w)
    ex = exact_targets(mdp, w)
    # the optimal actions' exact cost is D*; a brute-force walk gives the same for the learned actions
    net = _net(domain, mdp.feature_names)
    pol = LearnedPlanner(net).plan(mdp, w)
    acts = pol.q_values().argmax(-1)  # [1, B, S]
    D_pi = evaluate_policy(problem, acts)
    for b in range(2):
        for s0 in range(0, mdp.num_states, max(1, mdp.num_states // 7)):
            seen, s, total = set(), s0, 0.0
            while s != mdp.goal and s not in seen:
                seen.add(s)
                a = int(acts[0, b, s])
                total += float(problem.cost[0, b, s, a])
                s = int(mdp.next_state[s, a])
            expect = total if s == mdp.goal else float("inf")
            assert D_pi[0, b, s0].item() == pytest.approx(expect, rel=1e-12)
    assert bool((D_pi[0] >= ex.cost_to_go - 1e-9).all())  # a policy's cost is >= the optimum
    D, updates = exact_cost_to_go(problem, D_pi)
    assert torch.allclose(D[0], ex.cost_to_go, rtol=1e-12, atol=1e-9)
    # from the optimal policy's own cost one update confirms the fixed point
    opt = ex.optimal.to(torch.int8).argmax(-1).unsqueeze(0)
    _, one = exact_cost_to_go(problem, evaluate_policy(problem, opt))
    assert one <= 2 and updates >= one  # 2: the first update may move a rounding bit


@pytest.mark.parametrize("name,domain", MAPS)
def test_checked_planner_is_optimal_from_every_state(name, domain):
    mdp = load_mdp(name)
    w = _weights(mdp, n=16)
    planner = CheckedPlanner(LearnedPlanner(_net(domain, mdp.feature_names), lookahead=1))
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
    w = _weights(mdp, n=16)
    vi, vi_actions = _vi_actions(mdp, w)
    base = LearnedPlanner(_net(domain, mdp.feature_names, seed=3))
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
    w = 0.01 * _weights(mdp, n=100, seed=2)
    acts = {dt: _vi_actions(mdp, w, dt)[1] for dt in (torch.float32, torch.float64)}
    cli = make_planner("checked", "gridworld").plan(mdp, w).actions
    strict = CheckedPlanner(load_planner(domain="gridworld")).plan(mdp, w).actions  # float64's band
    assert int((cli != acts[torch.float32]).sum()) <= 5  # float32 rounding at the band's edge only
    assert int((strict != acts[torch.float64]).sum()) == 0
    assert int((strict != acts[torch.float32]).sum()) >= 50


def test_checked_planner_keeps_an_optimal_learned_route_and_batches_maps_of_different_sizes():
    grids = [load_mdp("arid_highlands"), random_grid(np.random.default_rng(1), 9)]
    w = _weights(grids[0], n=6)
    exact_net = LearnedPlanner(_net("gridworld", grids[0].feature_names), lookahead=500)  # exact D
    planner = CheckedPlanner(exact_net)
    ro = rollout(planner.plan(grids, w))
    assert planner.stats.fallback == 0 and planner.stats.updates == [1]
    for e, m in enumerate(grids):
        ex = rollout(ValueIteration(torch.float64).plan(m, w))
        assert torch.allclose(route_returns(ro, w.expand(2, -1, -1))[e], route_returns(ex, w[None])[0],
                              atol=1e-9 * m.goal_bonus)
    # a poor network in the same batch: still exact per map, and it falls back somewhere
    poor = CheckedPlanner(LearnedPlanner(_net("gridworld", grids[0].feature_names, seed=3)))
    ro = rollout(poor.plan(grids, w))
    for e, m in enumerate(grids):
        ex = rollout(ValueIteration(torch.float64).plan(m, w))
        assert torch.allclose(route_returns(ro, w.expand(2, -1, -1))[e], route_returns(ex, w[None])[0],
                              atol=1e-9 * m.goal_bonus)
    assert poor.stats.fallback > 0


def test_loop_repair_makes_every_route_from_the_start_arrive_and_leaves_the_others_alone():
    grids = [load_mdp("arid_highlands"), random_grid(np.random.default_rng(1), 9)]
    w = _weights(grids[0], n=16)
    net = _net("gridworld", grids[0].feature_names, seed=3)  # untrained: some of its routes circle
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
    ws = _weights(mdp, n=8)
    street = _net("street", mdp.feature_names)
    assert not bool(route_is_simple(rollout(LearnedPlanner(street, repair=False).plan(mdp, ws))).any())
    assert bool(route_is_simple(rollout(LearnedPlanner(street).plan(mdp, ws))).all())


def test_loop_repair_with_a_low_cap_mixes_repaired_and_solved_routes_in_a_batch_of_sizes():
    rng = np.random.default_rng(1)
    grids = [load_mdp("arid_highlands"), random_grid(rng, 9), random_grid(rng, 5)]
    w = _weights(grids[0], n=16)
    net = _net("gridworld", grids[0].feature_names, seed=3)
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
    net = _net("street", mdp.feature_names)
    save_meta_policy(net, tmp_path / "off", extra={"planner": {"lookahead": 0, "repair": False}})
    save_meta_policy(net, tmp_path / "on", extra={"planner": {"lookahead": 0}})
    assert load_planner(tmp_path / "off").repair is False and load_planner(tmp_path / "on").repair is True


def test_loop_repair_past_its_cap_solves_the_cycling_routes_exactly():
    mdp = load_mdp("sf_north")
    w = _weights(mdp, n=8)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    planner = LearnedPlanner(_net("street", mdp.feature_names))
    planner.max_extra_updates = 0
    ro = rollout(planner.plan(mdp, w))
    assert planner.stats.solved == planner.stats.repaired == 8
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)
    # the default cap (REPAIR_EXACT_AFTER, or the most hops to the goal where fewer) reached by an untrained
    # network whose holes are deep
    deep = LearnedPlanner(_net("street", mdp.feature_names, seed=1))
    ro = rollout(deep.plan(mdp, w))
    cap = min(int(Problem.of(MDPBatch.of(mdp), w).hops.max()), LearnedPlanner.REPAIR_EXACT_AFTER)
    assert deep.stats.solved == 8 and deep.stats.extra_updates == [cap] * 8 and deep.stats.exact_solves == 1
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)
    # the checked planner warms its solve with the network's own policy, not a repaired one
    checked = CheckedPlanner(LearnedPlanner(_net("street", mdp.feature_names)))
    checked.plan(mdp, w)
    assert checked.stats.invalid == 8 and checked.learned.stats.routes == 0


def test_learned_planner_refuses_other_models_and_features():
    mdp = load_mdp("arid_highlands")
    net = _net("gridworld", mdp.feature_names)
    with pytest.raises(CredError, match="route-cost"):
        LearnedPlanner(net).plan(mdp.with_model("undiscounted"), _weights(mdp))
    street = _net("street", ("a", "b", "c"))
    with pytest.raises(CredError, match="features"):
        LearnedPlanner(street).plan(load_mdp("sf_north"), _weights(load_mdp("sf_north")))


def test_grid_network_takes_any_map_size():
    rng = np.random.default_rng(0)
    net = _net("gridworld", load_mdp("arid_highlands").feature_names)
    for size in (5, 9, 33):
        mdp = random_grid(rng, size)
        pol = LearnedPlanner(net).plan(mdp, _weights(mdp, n=3))
        assert pol.D.shape == (1, 3, size * size) and bool(torch.isfinite(pol.D).all())


def test_checkpoint_round_trip_and_refused_pickle(tmp_path):
    mdp = load_mdp("sf_north")
    net = _net("street", mdp.feature_names)
    keys = set(net.state_dict())
    LearnedPlanner(net).plan(mdp, _weights(mdp, n=2))  # a forward pass must not add parameters
    assert set(net.state_dict()) == keys
    save_meta_policy(net, tmp_path / "ck", extra={"planner": {"lookahead": 2}})
    planner = load_planner(tmp_path / "ck")
    assert planner.lookahead == 2
    w = _weights(mdp, n=4)
    assert torch.equal(planner.plan(mdp, w).D, LearnedPlanner(net, lookahead=2).plan(mdp, w).D)

    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"x": Evil()}, tmp_path / "ck" / "model.pt")
    with pytest.raises(CredError, match="refused"):
        load_meta_policy(tmp_path / "ck")
    assert not marker.exists()
    (tmp_path / "ck" / "config.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(CredError, match="not a meta-policy checkpoint"):
        load_meta_policy(tmp_path / "ck")


def test_training_script_tiny_budget_exports_a_loadable_checkpoint(tmp_path):

    mod = _script("train/train_meta_policy.py")
    out = mod.main(["--domain", "gridworld", "--n-train", "6", "--n-val", "2", "--epochs", "2",
                    "--hidden", "4", "--out-dir", str(tmp_path / "g"), "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["data"]["maps"] == 6 and "val/agreement" in meta["metrics"]["held_out"]
    assert len(out["history"]) == 2
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = _weights(mdp, n=4)
    ro = rollout(planner.plan(mdp, w))
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]))


def test_street_steps_cover_the_longest_route_when_asked():
    """With ``hop_margin >= 0`` the street network runs max(iterations, most hops + margin) steps, so the
    goal's message reaches every state; without it, a fixed number (the checkpoints before it)."""
    mdp = load_mdp("sf_north")
    problem = Problem.of(MDPBatch.of(mdp), _weights(mdp, n=2))
    H = int(problem.hops.max())
    assert H > 3
    assert _net("street", mdp.feature_names).steps(problem).tolist() == [3]
    assert _net("street", mdp.feature_names, hop_margin=2).steps(problem).tolist() == [H + 2]
    net = _net("street", mdp.feature_names, hop_margin=0)
    calls = []
    net.step.register_forward_hook(lambda *a: calls.append(1))
    net(problem, extra=5)
    assert len(calls) == H + 5
    assert MetaPolicyConfig.from_dict({"domain": "street", "feature_names": ["a"], "hidden": 4,
                                       "levels": 0, "iterations": 20}).hop_margin == -1


def test_a_maps_learned_values_do_not_depend_on_the_other_maps_of_its_batch():
    """Each map stops at its own step count: sf_north's values alone and batched with the larger helsinki
    map agree (to float32 matmul rounding); with the batch's largest count for all (training) they differ."""
    small, big = load_mdp("sf_north"), load_mdp("helsinki")
    w = _weights(small, n=2)
    net = build_meta_policy(MetaPolicyConfig.from_dict(load_planner(domain="street").net.config.to_dict()))
    net.load_state_dict(load_planner(domain="street").net.state_dict())
    net.eval()
    with torch.no_grad():
        alone = net(Problem.of(MDPBatch.of(small), w))[0]
        both = Problem.of(MDPBatch.of([small, big]), torch.stack([w, w]))
        assert int(net.steps(both)[0]) < int(net.steps(both)[1])
        batched = net(both)[0, :, : small.num_states]
        shared = net(both, per_map=False)[0, :, : small.num_states]
    assert torch.allclose(alone, batched, rtol=1e-4, atol=1e-5)
    assert not torch.allclose(alone, shared, rtol=1e-4, atol=1e-5)


def test_street_training_with_extra_steps_is_seeded_and_exports_its_step_rule(tmp_path):
    """The street path of the training script: extra steps drawn from the run's seed (same seed, same
    network), ``hop_margin`` exported in config.json and used by the loaded planner."""

    mod = _script("train/train_meta_policy.py")
    args = ["--domain", "street", "--n-train", "8", "--n-val", "2", "--epochs", "1", "--hidden", "4",
            "--iterations", "2", "--hop-margin", "1", "--extra-iterations", "3", "--quiet", "--threads", "1"]
    for d in ("a", "b"):
        mod.main(args + ["--out-dir", str(tmp_path / d)])
    mod.main(args[:-5] + ["--extra-iterations", "0", "--quiet", "--threads", "1", "--out-dir", str(tmp_path / "c")])
    meta = json.loads((tmp_path / "a" / "config.json").read_text())
    assert meta["model"]["hop_margin"] == 1 and meta["training"]["extra_iterations"] == 3
    sa, sb, sc = (torch.load(tmp_path / d / "model.pt", weights_only=True) for d in "abc")
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa), "the extra steps change what is learned"
    with pytest.raises(SystemExit) as e:  # street options are refused for the grid network
        mod.main(["--domain", "gridworld", "--extra-iterations", "2", "--out-dir", str(tmp_path / "g")])
    assert e.value.code == 2
    planner = load_planner(tmp_path / "a", checked=True)
    assert planner.learned.net.config.hop_margin == 1
    mdp = load_mdp("sf_north")
    w = _weights(mdp, n=3)
    ro = rollout(planner.plan(mdp, w))
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)


def test_street_training_data_keeps_away_from_the_helsinki_test_map():
    from credtorch.envs import load_environment
    from credtorch.nn.meta_policy_data import HOLDOUT_M, _test_center, _xy, extract_graph

    G = extract_graph("helsinki")
    center = _test_center(G)
    test_nodes = set(load_environment("helsinki").graph.nodes)
    rng = np.random.default_rng(3)
    for _ in range(4):
        mdp = random_street(rng)
        if mdp.num_states > 9 and set(mdp.state_labels) <= set(G.nodes):
            assert not (set(mdp.state_labels) & test_nodes)
            assert min(np.linalg.norm(_xy(G, n) - center) for n in mdp.state_labels) >= HOLDOUT_M


@pytest.mark.parametrize("domain,floor", [("gridworld", 0.90), ("street", 0.92)])
def test_shipped_network_agrees_with_exact_planning_on_held_out_maps(domain, floor):
    """The shipped network alone (lookahead 0) against exact value iteration on six maps from the held-out
    generator (grids of sides 16-32): 0.939 (grids; 0.952 for the second-stage network trained behind
    the lookahead) and 0.988 (streets, the network that covers every hop; 0.970 for the first one) when
    written, against 0.807 and 0.627 for an untrained network; results/meta_policy/ has 200 maps."""
    from credtorch.study.bench_scaling import action_agreement

    assert (DEFAULT_CHECKPOINTS / domain / "config.json").is_file(), "the meta-policy checkpoints ship"
    planner = LearnedPlanner(load_planner(domain=domain).net, lookahead=0, repair=False)
    rng = np.random.default_rng(987_654)
    agree = []
    for i in range(6):
        mdp = random_grid(rng, int(rng.choice((16, 24, 32)))) if domain == "gridworld" else random_street(rng)
        w = _weights(mdp, n=5, seed=i)
        agree.append(action_agreement(planner.plan(mdp, w), ValueIteration(torch.float64).plan(mdp, w)))
    assert float(np.mean(agree)) >= floor, agree


@pytest.mark.parametrize("domain", ["gridworld", "street"])
def test_shipped_checkpoint_loads_and_checked_planner_is_optimal_on_the_test_maps(domain):
    assert (DEFAULT_CHECKPOINTS / domain / "config.json").is_file(), "the meta-policy checkpoints ship"
    from credtorch.queries.methods import DEFAULT_TEST_MAPS

    planner = load_planner(domain=domain, checked=True)
    for name in DEFAULT_TEST_MAPS[domain]:
        mdp = load_mdp(name)
        w = _weights(mdp, n=20, seed=5)
        ro = rollout(planner.plan(mdp, w))
        exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
        assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)


@pytest.mark.parametrize("name,weights", [("arid_highlands", "-0.5,-0.2,-0.6,-0.3"), ("sf_north", "-0.2,-0.5,-0.8"),
                                          ("arid_highlands", "0.001,-0.001,0.002,0")])  # near zero: many ties
def test_cred_plan_planner_option_prints_the_same_json(name, weights, capsys):
    from credtorch.apps.cli import main

    domain = "gridworld" if name == "arid_highlands" else "street"
    assert (DEFAULT_CHECKPOINTS / domain / "config.json").is_file()
    assert main(["plan", "--map", name, "--weights", weights, "--json"]) == 0
    exact = json.loads(capsys.readouterr().out)
    for planner in ("learned", "checked", "dijkstra"):
        assert main(["plan", "--map", name, "--weights", weights, "--json", "--planner", planner]) == 0
        out = json.loads(capsys.readouterr().out)
        check = out.pop("planner_check")
        assert set(out) == set(exact)
        assert check["planner"] == planner and check["gap"] >= -1e-9
        if planner in ("checked", "dijkstra"):
            assert abs(out["return"] - exact["return"]) <= 1e-9 * exact["goal_bonus"] and abs(check["gap"]) < 1e-6
            assert out["states"] == exact["states"]  # among tied routes, the exact planner's
        else:
            assert isinstance(check["repaired"], bool) and out["reached_goal"]


def test_cred_plan_refuses_a_learned_planner_under_another_model(capsys):
    from credtorch.apps.cli import main

    for planner in ("learned", "dijkstra"):
        assert main(["plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3", "--planner", planner,
                     "--model", "undiscounted"]) == 2
        err = capsys.readouterr().err
        assert "route-cost" in err and len(err.strip().splitlines()) == 1


def test_stored_runs_from_before_the_planner_option_still_resume(tmp_path):
    from dataclasses import asdict

    from credtorch.study.experiment import RunSpec, load_finished_run, run_file

    run = RunSpec("rr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 2, 0, ("crossroads_pass",))
    old = {k: v for k, v in asdict(run).items() if k not in ("planner", "equal_band")}
    old["true_weights"], old["test_maps"] = list(old["true_weights"]), list(old["test_maps"])
    run_file(tmp_path, run).write_text(json.dumps({"spec": old, "log": []}))
    assert load_finished_run(tmp_path, run) is not None
    import dataclasses

    assert load_finished_run(tmp_path, dataclasses.replace(run, planner="checked")) is None


def test_a_stored_run_made_with_other_networks_is_stale(tmp_path):
    """Resume checks the networks a run was made with: a checked run stored under another meta-policy (or
    a CRED run under another surrogate), or one stored before fingerprints were recorded, runs again; the
    same networks resume, and a run of a method without networks resumes without any."""
    from credtorch.study.experiment import RunSpec, load_finished_run, run_file
    from credtorch.queries.methods import network_fingerprints

    run = RunSpec("cr", "street_3x3", (0.1, 0.2, 0.3), 2, 0, ("sf_north",), planner="checked")
    spec = json.loads(json.dumps(__import__("dataclasses").asdict(run)))
    now = network_fingerprints("cr", "street", "checked")
    assert set(now) == {"meta_policy", "checked_planner"} and len(now["meta_policy"]) == 2 * 64 + 1  # model + config
    assert now["checked_planner"] == CHECKED_PLANNER_VERSION
    assert network_fingerprints("cr", "street") == {} and network_fingerprints("rr", "street", "checked") == {}
    assert set(network_fingerprints("cred", "gridworld")) == {"surrogate", "grid_vae"}
    # a learned run also records the learned planner's version (loop repair changed its routes)
    learned = network_fingerprints("cr", "street", "learned")
    assert learned == {"meta_policy": now["meta_policy"], "learned_planner": LEARNED_PLANNER_VERSION}
    path = run_file(tmp_path, run)
    for networks, resumes in ((now, True), ({"meta_policy": "0" * 64}, False), ({}, False), (None, False)):
        stored = {"spec": spec, "domain": "street", "log": []}
        if networks is not None:
            stored["networks"] = networks
        path.write_text(json.dumps(stored))
        assert (load_finished_run(tmp_path, run) is not None) == resumes, networks
    exact = __import__("dataclasses").replace(run, planner="exact")
    stored = {"spec": json.loads(json.dumps(__import__("dataclasses").asdict(exact))), "domain": "street", "log": []}
    run_file(tmp_path, exact).write_text(json.dumps(stored))
    assert load_finished_run(tmp_path, exact) is not None


def test_scaling_benchmark_rows_slopes_and_figure(tmp_path):
    from credtorch.study.bench_scaling import run_scaling, scaling_figure

    planners = {"gridworld": LearnedPlanner(_net("gridworld", ("brick", "gravel", "sand", "grass"))),
                "street": LearnedPlanner(_net("street", ("length", "travel_time", "ascent")))}
    r = run_scaling(num_weights=3, repeats=1, sides=(8, 12), radii=(100.0, 160.0), planners=planners)
    assert [row["size"] for row in r["gridworld"]] == [8, 12]
    assert len(r["street"]) == 2 and r["street"][0]["nodes"] < r["street"][1]["nodes"]
    for row in r["gridworld"] + r["street"]:
        assert {"exact_s", "dijkstra_s", "learned_s", "checked_s", "agreement", "fallback_rate"} <= set(row)
        assert 0.0 <= row["agreement"] <= 1.0
    assert set(r["slopes"]["gridworld"]) == {"exact_s", "dijkstra_s", "learned_s", "checked_s"}
    assert set(r["crossover_vs_dijkstra"]) == {"gridworld", "street"}
    # the crossover: the smallest size where learned is faster than the baseline with agreement >= 0.98
    from credtorch.study.bench_scaling import summarize_scaling

    rows = [{"size": n, "exact_s": 1.0, "dijkstra_s": 0.1, "learned_s": t, "agreement": a}
            for n, t, a in ((8, 2.0, 0.99), (16, 0.5, 0.97), (32, 0.5, 0.99), (64, 0.05, 0.99))]
    s = summarize_scaling({"gridworld": rows, "street": []})
    assert s["crossover"]["gridworld"] == 32 and s["crossover_vs_dijkstra"]["gridworld"] == 64
    scaling_figure(r, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 1000
    # one domain measured again, the other's rows kept from before: slopes and crossover of the merged rows
    from credtorch.study.bench_scaling import merge_scaling

    grid_only = run_scaling(num_weights=3, repeats=1, sides=(8, 10, 12), radii=(), planners=planners)
    assert grid_only["street"] == [] and grid_only["slopes"]["street"] == {}
    merged = merge_scaling(grid_only, {**r, "measured": {"street": "before"}}, keep=["street"])
    assert merged["street"] == r["street"] and [row["size"] for row in merged["gridworld"]] == [8, 10, 12]
    assert merged["slopes"]["street"] == r["slopes"]["street"] and merged["measured"] == {"street": "before"}
    assert merged["slopes"]["gridworld"] == grid_only["slopes"]["gridworld"]
    with pytest.raises(CredError):
        merge_scaling(grid_only, {**r, "num_weights": 100}, keep=["street"])
    with pytest.raises(CredError):
        merge_scaling(grid_only, grid_only, keep=["street"])


def test_cred_bench_scaling_refuses_bad_weights(capsys):
    from credtorch.apps.cli import main

    assert main(["bench", "--scaling", "--weights", "0"]) == 2
    assert "--weights" in capsys.readouterr().err
    assert main(["bench", "--scaling", "--domains", "street", "--merge", "/nonexistent/scaling.json"]) == 2
    err = capsys.readouterr().err
    assert "--merge" in err and len(err.strip().splitlines()) == 1


def _both_paths(net, problem, **kw):
    """The Bellman network's values on its dense path and on PyG's, with the gradients of their sums."""
    out = {}
    for dense in (True, False):
        net.runs_dense = (lambda d=dense: d)
        net.zero_grad()
        r = net(problem, **kw)
        r.sum().backward()
        out[dense] = (r.detach(), {k: p.grad.clone() for k, p in net.named_parameters()})
    del net.runs_dense
    return out[True], out[False]


@pytest.mark.parametrize("domain", ["gridworld", "street"])
def test_the_dense_bellman_step_is_the_pyg_step(domain, monkeypatch):
    """The dense path (grids: the ``[S, A]`` action table, the first layer split into ``W_h h + (W_e e + b)``,
    checkpointed while training) gives PyG's values and gradients, on a batch of maps of different sizes
    whose step counts differ (each map its own) and with the batch's largest count."""
    rng = np.random.default_rng(3)
    mdps = ([random_grid(rng, 5), random_grid(rng, 7)] if domain == "gridworld"
            else [load_mdp("street_3x3"), load_mdp("sf_north")])
    w = torch.stack([_weights(mdps[0], n=3, seed=s) for s in (0, 1)])
    problem = Problem.of(MDPBatch.of(mdps), w)
    net = _net(domain, mdps[0].feature_names, hop_margin=1, **({"arch": "bellman"} if domain == "gridworld" else {}))
    net.train()
    assert int(net.steps(problem)[0]) != int(net.steps(problem)[1])
    S, A = problem.cost.shape[2:]
    for chunk_edges, kw in ((1 << 21, {}), (1 << 21, {"per_map": False, "extra": 2}), (2 * S * A, {})):
        monkeypatch.setattr(type(net), "CHUNK_EDGES", chunk_edges)  # the last: 2 weights per chunk (3 weights)
        (vd, gd), (vp, gp) = _both_paths(net, problem, **kw)
        assert torch.allclose(vd, vp, rtol=1e-4, atol=1e-6), kw
        for k in gp:
            assert torch.allclose(gd[k], gp[k], rtol=1e-3, atol=1e-5), (k, kw, chunk_edges)
    assert net.runs_dense() == (domain == "gridworld")


def test_the_grid_architecture_is_named_in_the_config():
    """``arch``: checkpoints written before it load as the U-Net (grids) or the Bellman network (streets);
    the U-Net is refused on street graphs."""
    from credtorch.nn.bellman_meta_policy import BellmanMetaPolicy
    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    old = {"domain": "gridworld", "feature_names": ["a", "b"], "hidden": 4, "levels": 1, "iterations": 1}
    assert MetaPolicyConfig.from_dict(old).arch == "unet"
    assert isinstance(build_meta_policy(MetaPolicyConfig.from_dict(old)), GridMetaPolicy)
    assert isinstance(build_meta_policy(MetaPolicyConfig.from_dict({**old, "arch": "bellman"})), BellmanMetaPolicy)
    assert MetaPolicyConfig.from_dict({**old, "domain": "street"}).arch == "bellman"
    with pytest.raises(ValueError, match="arch"):
        MetaPolicyConfig("street", ("a",), arch="unet")
    with pytest.raises(ValueError, match="arch"):
        MetaPolicyConfig("gridworld", ("a",), arch="vin")


def test_grid_bellman_training_tiny_budget_exports_its_architecture(tmp_path):

    mod = _script("train/train_meta_policy.py")
    mod.main(["--domain", "gridworld", "--arch", "bellman", "--n-train", "4", "--n-val", "2", "--epochs", "1",
              "--hidden", "4", "--iterations", "2", "--hop-margin", "1", "--extra-iterations", "2",
              "--grid-sides", "5", "6", "--out-dir", str(tmp_path / "g"), "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["model"]["arch"] == "bellman" and meta["data"]["grid_sides"] == [5, 6]
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = _weights(mdp, n=3)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(rollout(planner.plan(mdp, w)), w[None]), route_returns(exact, w[None]))
    for bad in (["--arch", "unet", "--hop-margin", "2"], ["--grid-sides", "4"]):
        with pytest.raises(SystemExit) as e:
            mod.main(["--domain", "gridworld", *bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        mod.main(["--domain", "street", "--arch", "unet", "--out-dir", str(tmp_path / "x")])
    assert e.value.code == 2


def test_scaling_benchmark_stops_the_learned_planner_past_its_time_cap():
    """``max_learned_s``: after the first learned call slower than the cap, a domain's larger maps get exact
    times only (``learned_skipped``), and the slopes use the rows that were measured."""
    from credtorch.study.bench_scaling import run_scaling

    planners = {"gridworld": LearnedPlanner(_net("gridworld", ("brick", "gravel", "sand", "grass")))}
    r = run_scaling(num_weights=2, repeats=1, sides=(8, 10, 12), radii=(), planners=planners, max_learned_s=0.0)
    rows = r["gridworld"]
    assert "learned_s" in rows[0] and "learned_skipped" not in rows[0]
    assert all(row.get("learned_skipped") and "learned_s" not in row and "exact_s" in row for row in rows[1:])
    assert r["slopes"]["gridworld"]["learned_s"] is None and r["slopes"]["gridworld"]["exact_s"] is not None
    full = run_scaling(num_weights=2, repeats=1, sides=(8, 10), radii=(), planners=planners, max_learned_s=None)
    assert all("learned_s" in row for row in full["gridworld"])


def _optimal_counts(mdp, w):
    """Per weight and state, the terrain counts of value iteration's route to the goal: ``[B, S, D]``."""
    _, act = _vi_actions(mdp, w)
    B, S = w.shape[0], mdp.num_states
    out = torch.zeros(B, S, mdp.feature_dim, dtype=torch.float64)
    for b in range(B):
        for s0 in range(S):
            s = s0
            while s != mdp.goal:
                a = int(act[0, b, s])
                out[b, s0] += mdp.features[s, a]
                s = int(mdp.next_state[s, a])
    return out


def test_the_envelope_of_the_optimal_routes_counts_is_the_exact_cost_to_go():
    """``D*(s; w) = min over routes of n . (kappa - w)``: with one component per weight, set to that
    weight's optimal route (its terrain counts as length ratio and mix), the envelope gives ``D*`` for every
    weight and state (each component is a real route, so none is below ``D*``; its own is ``D*``)."""
    from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy
    from credtorch.planning.problem import hops_to_goal

    mdp = random_grid(np.random.default_rng(3), 6)
    w = _weights(mdp, n=7, seed=2)
    counts = _optimal_counts(mdp, w)  # [B, S, D]
    hops = hops_to_goal(mdp).double()
    n = counts.sum(-1)  # route lengths
    keep = hops > 0
    length = torch.ones(w.shape[0], mdp.num_states, dtype=torch.float64)
    length[:, keep] = n[:, keep] / hops[keep]
    mix = torch.where(n.unsqueeze(-1) > 0, counts / n.clamp_min(1).unsqueeze(-1), 0.25)
    problem = Problem.of(MDPBatch.of(mdp), w)
    c = EnvelopeMetaPolicy.terrain_costs(problem, 0)  # [B, D]
    terrain = torch.as_tensor(mdp.meta["terrain"]).reshape(-1)
    entered = terrain[mdp.next_state]  # [S, A]
    assert torch.allclose(problem.cost[0][:, mdp.valid], c[:, entered[mdp.valid]])  # the MDP's own move costs
    rho = EnvelopeMetaPolicy.envelope(length, mix, c, problem.cbar[0].view(-1, 1, 1))
    D = rho * hops * problem.cbar[0].view(-1, 1)
    D_star = exact_targets(mdp, w).cost_to_go
    assert torch.allclose(D[:, keep], D_star[:, keep], rtol=1e-9, atol=1e-9)
    assert bool((length[:, keep] >= 1 - 1e-12).all())  # a route has at least hops moves


def test_the_envelope_network_runs_its_u_net_once_per_map_for_any_weights():
    """The trunk sees no ``w``: one call per map whatever ``B``, and a weight's values do not depend on the
    other weights planned with it; any map size."""
    from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy

    net = _net("gridworld", ("brick", "gravel", "sand", "grass"), arch="envelope", components=3)
    assert isinstance(net, EnvelopeMetaPolicy)
    calls = []
    net.head.register_forward_hook(lambda *a: calls.append(1))
    rng = np.random.default_rng(1)
    mdps = [random_grid(rng, 7), random_grid(rng, 12)]
    w = _weights(mdps[0], n=5)
    with torch.no_grad():
        rho = net(Problem.of(MDPBatch.of(mdps), w))
        assert len(calls) == 2 and rho.shape == (2, 5, 144) and bool((rho > 0).all())
        one = net(Problem.of(MDPBatch.of(mdps[1]), w[2:3]))
    assert torch.allclose(one[0, 0], rho[1, 2], rtol=1e-5)
    pol = LearnedPlanner(net).plan(mdps[1], w)
    assert bool(torch.isfinite(pol.D).all())


def test_envelope_training_tiny_budget_exports_its_architecture(tmp_path):

    mod = _script("train/train_meta_policy.py")
    mod.main(["--domain", "gridworld", "--arch", "envelope", "--components", "3", "--route-weight", "0.5",
              "--n-train", "4", "--n-val", "2",
              "--epochs", "1", "--hidden", "4", "--grid-sides", "5", "6", "--out-dir", str(tmp_path / "g"),
              "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["model"]["arch"] == "envelope" and meta["model"]["components"] == 3
    assert meta["data"]["weights_per_map"] == 16 and meta["training"]["route_weight"] == 0.5
    assert "val/route" in meta["metrics"]["held_out"]
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = _weights(mdp, n=3)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(rollout(planner.plan(mdp, w)), w[None]), route_returns(exact, w[None]))
    for bad in (["--domain", "gridworld", "--components", "4"], ["--domain", "gridworld", "--route-weight", "1"],
                ["--domain", "street", "--arch", "envelope"]):
        with pytest.raises(SystemExit) as e:
            mod.main([*bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_the_shifted_bellman_update_is_the_gathered_one_bit_for_bit():
    """On one grid size the update reads shifted slices; on maps of mixed sizes or street graphs it gathers.
    Both give the same bits, also after the weights are subset (loop repair's ``_weight_columns``)."""
    from credtorch.learned.planners import _weight_columns

    rng = np.random.default_rng(4)
    grids = [random_grid(rng, 9), random_grid(rng, 9)]
    for mdps in (grids, [grids[0], random_grid(rng, 6)], [load_mdp("sf_north")]):
        w = _weights(mdps[0], n=5)
        problem = Problem.of(MDPBatch.of(mdps), w)
        D = torch.rand(problem.cost.shape[:3], generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 50
        for _ in range(3):
            fast, slow = problem.bellman(D), problem.bellman_gather(D)
            assert torch.equal(fast, slow)
            # into a given table, the input itself included (the loops of updates write in place)
            into, same = torch.full_like(D, -7.0), D.clone()
            assert problem.bellman(D, out=into) is into and torch.equal(into, fast)
            assert problem.bellman(same, out=same) is same and torch.equal(same, fast)
            same = D.clone()
            assert problem.bellman_gather(same, out=same) is same and torch.equal(same, fast)
            D = fast
        assert (problem._shifted[0] is not None) == (mdps is grids)
        cols = torch.tensor([True, False, True, True, False])
        sub = _weight_columns(problem, cols)
        assert torch.equal(sub.bellman(D[:, cols]), sub.bellman_gather(D[:, cols]))


def test_the_route_walk_finds_the_circling_routes_pointer_doubling_finds():
    """``_cycling`` walks each route from the start to the goal or its first revisit; following every
    state's greedy pointer for ``2^k >= 2 S`` moves (pointer doubling) must give the same answer."""
    from credtorch.learned.planners import _cycling, _greedy_table
    from credtorch.planning.cost_to_go import along, successors

    rng = np.random.default_rng(5)
    for mdps in ([random_grid(rng, 7), random_grid(rng, 11)], [load_mdp("sf_north")]):
        w = _weights(mdps[0], n=16)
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


def test_route_features_are_the_optimal_routes_counts_and_cost_d_star():
    """The training target of the envelope's route term: pointer doubling's sums equal a walk along value
    iteration's route from every state, and their cost under ``w`` is ``D*``."""
    from credtorch.nn.meta_policy_data import collate

    mdp = random_grid(np.random.default_rng(6), 7)
    w = _weights(mdp, n=6, seed=3)
    ex = exact_targets(mdp, w)
    walk = _optimal_counts(mdp, w)
    assert torch.allclose(ex.route_features.double(), walk)
    kappa = float(mdp.move_cost[mdp.valid].max())
    assert torch.allclose(torch.einsum("ksd,kd->ks", walk, kappa - w), ex.cost_to_go, rtol=1e-9, atol=1e-9)
    small = exact_targets(random_grid(np.random.default_rng(7), 5), w)
    *_, psi = collate([ex, small])
    assert psi.shape == (2, 6, 49, 4) and bool((psi[1, :, 25:] == 0).all())


def test_the_training_lookahead_is_the_planners_and_reaches_the_network_at_the_path_ends():
    """``lookahead_cost_to_go`` is ``L`` of the planner's Bellman updates (float64: the same numbers), on
    maps of mixed sizes (padding); its gradient reaches only the values the ``L``-move minimising paths end
    at; and with enough steps any cost-to-go gives the optimal actions (agreement 1, loss near 0)."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms, lookahead_cost_to_go
    from credtorch.nn.meta_policy_data import collate

    rng = np.random.default_rng(8)
    mdps = [random_grid(rng, 7), random_grid(rng, 5)]
    w = _weights(mdps[0], n=3, seed=2)
    problem = Problem.of(MDPBatch.of(mdps), w)
    E, K, S, A = problem.cost.shape
    valid = problem.batch.valid.unsqueeze(1).expand(E, K, S, A)
    D0 = torch.rand(E, K, S, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 20
    D0 = torch.where(problem.hops.unsqueeze(1) > 0, D0, 0.0)
    ref = D0.clone()
    for L in range(4):
        got = lookahead_cost_to_go(problem, D0, valid, L)
        assert torch.allclose(got[0], ref[0], rtol=1e-12, atol=1e-12)
        assert torch.allclose(got[1, :, :25], ref[1, :, :25], rtol=1e-12, atol=1e-12)
        ref = problem.bellman(ref)
    # one step: d D_1(s) / d D_0 is 1 at the argmin successor of s and 0 elsewhere
    D = D0.clone().requires_grad_(True)
    s = 10
    lookahead_cost_to_go(problem, D, valid, 1)[0, 0, s].backward()
    q = problem.cost[0, 0, s] + D0[0, 0][problem.batch.next_state[0, s]]
    best = int(problem.batch.next_state[0, s, int(q.argmin())])
    expect = torch.zeros(S, dtype=torch.float64)
    if s != int(problem.batch.goal[0]):
        expect[best] = 1.0
    assert torch.equal(D.grad[0, 0], expect) and float(D.grad[1].abs().sum()) == 0.0

    class Flat(torch.nn.Module):  # rho = 1: the hop heuristic, far from optimal on terrain
        def forward(self, problem, extra=0, per_map=True):  # the Bellman network's signature
            return torch.ones(problem.cost.shape[:3]) + 0 * self.p

        def __init__(self):
            super().__init__()
            self.p = torch.nn.Parameter(torch.zeros(()))

    batch = collate([exact_targets(m, w) for m in mdps])
    far = distillation_terms(Flat(), batch, 0.05, lookahead=2 * S)
    near = distillation_terms(Flat(), batch, 0.05, lookahead=0)
    assert float(far["agreement"]) == 1.0 and float(far["agreement0"]) == float(near["agreement"]) < 1.0
    assert float(far["action"].detach()) < 0.05 < float(near["action"].detach())


def test_a_second_training_stage_starts_from_the_checkpoint_and_records_the_first(tmp_path):

    mod = _script("train/train_meta_policy.py")
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "5", "6",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--out-dir", str(tmp_path / "one")])
    first, _ = load_meta_policy(tmp_path / "one")
    out = mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--train-lookahead", "3",
                    "--seed", "1", "--out-dir", str(tmp_path / "two")])
    second, meta = load_meta_policy(tmp_path / "two")
    assert out["history"] == []  # no epoch: the exported network is the first stage's
    assert all(torch.equal(a, b) for a, b in zip(first.state_dict().values(), second.state_dict().values()))
    assert meta["training"]["train_lookahead"] == 3 and meta["training"]["init"]["path"] == str(tmp_path / "one")
    assert meta["training"]["init"]["training"]["seed"] == 0
    assert "val/agreement0" in meta["metrics"]["init_held_out"]
    # the starting network on the new stage's split: with the first stage's seed and loss, that is the first
    # stage's own validation at its exported epoch
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--out-dir", str(tmp_path / "four")])
    _, one = load_meta_policy(tmp_path / "one")
    _, four = load_meta_policy(tmp_path / "four")
    for k, v in one["metrics"]["held_out"].items():
        assert four["metrics"]["init_held_out"][k] == pytest.approx(v, rel=1e-5), k
    mod.main([*common, "--epochs", "1", "--init", str(tmp_path / "one"), "--train-lookahead", "2",
              "--out-dir", str(tmp_path / "three")])
    third, meta = load_meta_policy(tmp_path / "three")
    assert "val/agreement0" in meta["metrics"]["held_out"]
    assert not all(torch.equal(a, b) for a, b in zip(first.state_dict().values(), third.state_dict().values()))
    for bad in (["--train-lookahead", "-1"], ["--init", str(tmp_path / "nothing")],
                ["--arch", "envelope", "--init", str(tmp_path / "one")]):
        with pytest.raises(SystemExit) as e:
            mod.main(["--domain", "gridworld", *bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_the_planners_run_the_grid_unet_channels_last_with_the_same_values():
    """``GridMetaPolicy.for_inference`` (the planners' layout) changes the memory layout, not the network:
    its ``rho`` equals the default layout's up to float32 rounding, on maps of two sizes in one batch."""
    import copy

    from credtorch.learned.planners import LearnedPlanner

    torch.manual_seed(0)
    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=8, levels=2))
    rng = np.random.default_rng(2)
    mdps = [random_grid(rng, 13), random_grid(rng, 7)]
    problem = Problem.of(MDPBatch.of(mdps), _weights(mdps[0], n=6))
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


def test_the_quality_report_pools_routes_and_resamples_maps_only_where_they_are_a_sample():
    """``evaluate/meta_policy.summarize``: the agreement is the mean over (map, weight) units, and its
    interval resamples the maps too only for a generated group (fixed maps: the weights alone vary)."""

    ev = _script("evaluate/meta_policy.py")

    def row(agreements):
        return {"agreement": float(np.mean(agreements)), "agreements": agreements, "gap_sum": 0.0, "wphi_sum": 1.0,
                "gaps_pct": [0.0] * len(agreements), "optimal": 1.0, "invalid": 0.0, "routes": len(agreements),
                "by_hops": [[1, 2], [0, 0], [3, 4], [0, 0], [0, 0]]}

    # every map's weights agree among themselves, the maps differ: only resampling maps gives an interval
    rows = [row([0.9] * 4), row([1.0] * 4), row([0.95] * 4)]
    fixed, sampled = ev.summarize(rows), ev.summarize(rows, sampled_maps=True)
    assert fixed["agreement"] == pytest.approx(0.95) and fixed["routes"] == 12
    assert fixed["agreement_ci"] == pytest.approx([0.95, 0.95])
    assert sampled["agreement_ci"][0] < 0.94 and sampled["agreement_ci"][1] > 0.96
    assert ev.SAMPLED_GROUPS == ("held_out", "larger")
    # the bands pool their (optimal, counted) pairs over the maps
    assert fixed["agreement_by_hops"] == {"1-16": 0.5, "17-32": None, "33-64": 0.75, "65-128": None, ">128": None}


def test_the_quality_reports_agreement_by_distance_counts_each_state_in_its_band():
    """``score``'s ``by_hops``: for every band of :data:`HOP_BANDS`, the optimal (weight, state) pairs and all
    pairs of the states in it, counted here state by state; the bands add up to the agreement."""

    from credtorch.study.bench_scaling import optimal_actions

    ev = _script("evaluate/meta_policy.py")
    mdp = random_grid(np.random.default_rng(9), 40)  # its farthest state: 73 moves
    w = _weights(mdp, n=3)
    planner = LearnedPlanner(_net("gridworld", mdp.feature_names, seed=2), lookahead=3, repair=False)
    got = ev.score(planner, mdp, w)["by_hops"]
    ok, hops = optimal_actions(planner.plan(mdp, w), ValueIteration(torch.float64).plan(mdp, w))
    want = [[0, 0] for _ in ev.HOP_BANDS]
    for s in range(mdp.num_states):
        h = int(hops[s])
        if h <= 0:
            continue
        j = max(i for i, lo in enumerate(ev.HOP_BANDS) if h > lo)
        want[j][0] += int(ok[:, s].sum())
        want[j][1] += 3
    assert got == want and want[3][1] > 0 and want[4][1] == 0
    assert sum(g for g, _ in got) / sum(n for _, n in got) == pytest.approx(ev.score(planner, mdp, w)["agreement"])


def test_keeping_freed_memory_is_applied_once_and_can_be_turned_off(monkeypatch):
    """``credtorch.study.allocator.keep_freed_memory``: glibc's ``mallopt`` accepts the settings (this suite runs
    on glibc Linux; the conftest applied them already), the answer is cached, and
    ``CREDTORCH_MALLOC=default`` leaves the allocator alone."""
    import platform

    from credtorch.study import allocator

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's mallopt")
    assert allocator.keep_freed_memory() is True
    monkeypatch.setattr(allocator, "_done", None)
    monkeypatch.setenv("CREDTORCH_MALLOC", "default")
    assert allocator.keep_freed_memory() is False and allocator._done is False
    monkeypatch.delenv("CREDTORCH_MALLOC")
    assert allocator.keep_freed_memory() is False  # cached: one decision per process
    monkeypatch.setattr(allocator, "_done", None)
    assert allocator.keep_freed_memory() is True


def _grid_mdp(terrain, goal, start=(0, 0)):
    from credtorch.envs.gridworld import GridWorld

    return GridWorld(name="g", terrain=np.asarray(terrain), start=start, goal=goal).to_mdp()


def test_the_coarse_cost_to_go_is_dijkstra_on_the_block_graph():
    """:func:`coarse_cost_to_go` against networkx's Dijkstra on the block graph its docstring defines, on
    a map whose blocks are partial at two edges and whose goal is inside."""
    import networkx as nx

    from credtorch.nn.grid_meta_policy import coarse_cost_to_go

    rng = np.random.default_rng(3)
    H, W, f = 11, 8, 3
    terrain = rng.integers(0, 4, (H, W))
    mdp = _grid_mdp(terrain, goal=(7, 4))
    w = _weights(mdp, n=5, seed=2)
    prob = Problem.of(MDPBatch.of(mdp), w)
    Dc, mb = coarse_cost_to_go(prob, 0, f)
    Hc, Wc = 4, 3
    assert Dc.shape == mb.shape == (5, Hc, Wc)
    kappa = float(mdp.move_cost[mdp.valid].max())
    for b in range(5):
        entry = kappa - w[b].double().numpy()[terrain]
        means = {(i, j): entry[i * f:(i + 1) * f, j * f:(j + 1) * f].mean() for i in range(Hc) for j in range(Wc)}
        G = nx.DiGraph()
        for (i, j), m in means.items():
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                if (i + di, j + dj) in means:
                    G.add_edge((i, j), (i + di, j + dj), weight=f * (m + means[i + di, j + dj]) / 2)
        dist = nx.single_source_dijkstra_path_length(G.reverse(), (7 // f, 4 // f))
        for (i, j), m in means.items():
            assert mb[b, i, j].item() == pytest.approx(m, rel=1e-12)
            assert Dc[b, i, j].item() == pytest.approx(dist[i, j], rel=1e-12)


def test_the_coarse_ratio_is_one_on_a_map_of_one_terrain_and_follows_the_terrain_elsewhere():
    from credtorch.nn.grid_meta_policy import coarse_ratio

    mdp = _grid_mdp(np.full((20, 13), 2), goal=(15, 3))
    w = _weights(mdp, n=4)
    rho = coarse_ratio(Problem.of(MDPBatch.of(mdp), w), 0, 4)
    assert rho.shape == (4, 20, 13)
    assert torch.allclose(rho, torch.ones_like(rho), rtol=1e-12)
    # two terrains: the cheap half's ratio lies below the costly half's, for a weight that prefers the cheap one
    terrain = np.zeros((16, 16), dtype=int)
    terrain[:, 8:] = 3
    mdp = _grid_mdp(terrain, goal=(8, 8))
    w = torch.tensor([[0.9, 0.0, 0.0, -0.4]])
    rho = coarse_ratio(Problem.of(MDPBatch.of(mdp), w), 0, 4)[0]
    assert rho[:, :4].mean() < 1 < rho[:, 12:].mean()


def test_a_coarse_channel_widened_from_a_network_gives_its_outputs_and_round_trips(tmp_path):
    """``train_meta_policy --coarse`` from a network without the channel starts from that network's own
    outputs (zero first-layer weights for the new channel); the config keeps the block, a checkpoint loads
    it back, and the planners run the widened network on maps of any size."""
    from dataclasses import replace

    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    mod = _script("train/train_meta_policy.py")
    net = _net("gridworld", ("brick", "gravel", "sand", "grass"))
    wide = build_meta_policy(replace(net.config, coarse=4))
    wide.load_state_dict(mod.widened_for_coarse(net.state_dict()))
    assert wide.enc[0][0].in_channels == GridMetaPolicy.in_channels(4) + 1
    for side in (9, 37):
        mdp = random_grid(np.random.default_rng(side), side)
        prob = Problem.of(MDPBatch.of(mdp), _weights(mdp, n=3))
        with torch.no_grad():
            assert torch.equal(net.eval()(prob), wide.eval()(prob))
        # the new channel is read: other first-layer weights for it give other outputs
        other = build_meta_policy(wide.config)
        other.load_state_dict(wide.state_dict())
        with torch.no_grad():
            other.enc[0][0].weight[:, -1] = 1.0
            assert not torch.equal(other(prob), wide(prob))
    save_meta_policy(wide, tmp_path / "c")
    back, _ = load_meta_policy(tmp_path / "c")
    assert back.config.coarse == 4
    assert LearnedPlanner(back, lookahead=2).plan(mdp, _weights(mdp, n=2)).actions().shape == (1, 2, 37 * 37)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), arch="envelope", coarse=4)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), coarse=-1)
    # the training script: a tiny stage widened from a checkpoint, and the refusals
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "6", "9",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--out-dir", str(tmp_path / "one")])
    first, _ = load_meta_policy(tmp_path / "one")
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--coarse", "3",
              "--out-dir", str(tmp_path / "two")])
    second, meta = load_meta_policy(tmp_path / "two")
    assert second.config.coarse == 3 and meta["training"]["coarse"] == 3
    w1, w2 = first.state_dict()["enc.0.0.weight"], second.state_dict()["enc.0.0.weight"]
    assert torch.equal(w2[:, :-1], w1) and not bool(w2[:, -1].any())
    assert "val/loss" in meta["metrics"]["init_held_out"]
    for bad in (["--coarse", "0"], ["--arch", "envelope", "--coarse", "2"],
                ["--init", str(tmp_path / "two"), "--coarse", "2"]):
        with pytest.raises(SystemExit) as e:
            mod.main([*common, *bad, "--epochs", "0", "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_the_quality_report_scores_a_coarse_network_against_the_coarse_value_iteration_alone(tmp_path):
    """``evaluate/meta_policy.py --checkpoint`` on a network with the coarse channel: the group ``larger``
    (generated grids beyond the training sides) and the baseline of the coarse value iteration alone, whose
    ``rho`` is :func:`coarse_ratio`'s."""
    from dataclasses import replace

    from credtorch.nn.grid_meta_policy import coarse_ratio

    ev = _script("evaluate/meta_policy.py")
    net = build_meta_policy(replace(_net("gridworld", ("brick", "gravel", "sand", "grass")).config, coarse=4))
    save_meta_policy(net, tmp_path / "c", {"planner": {"lookahead": 2}})
    mdp = random_grid(np.random.default_rng(5), 13)
    prob = Problem.of(MDPBatch.of(mdp), _weights(mdp, n=3))
    assert torch.equal(ev.CoarseHeuristic(net.config, 4)(prob)[0], coarse_ratio(prob, 0, 4).flatten(1))
    maps = ev.maps_of("gridworld", 2, larger=5)
    assert [m.meta["shape"][0] for m in maps["larger"]] == [80, 96, 112, 128, 80]
    assert [m.name for m in ev.maps_of("gridworld", 2)["held_out"]] == [m.name for m in maps["held_out"]]
    res = ev.main(["--checkpoint", str(tmp_path / "c"), "--held-out", "1", "--weights", "1", "--test-weights", "1",
                   "--larger", "1", "--lookaheads", "0", "--threads", "1", "--out", str(tmp_path / "ev")])
    groups = res["gridworld"]["groups"]
    assert set(groups) == {"test", "held_out", "other_sizes", "larger"}
    assert all("coarse_by_lookahead" in g and "heuristic_by_lookahead" in g for g in groups.values())
    assert groups["larger"]["checked"]["all_optimal"]
    assert "the coarse value iteration the network reads" in (tmp_path / "ev" / "report.md").read_text()


def test_a_residual_network_starts_at_the_coarse_ratio_and_corrects_it():
    """``residual``: an untrained network is the coarse value iteration itself (``rho = rho_c``, to float32's
    rounding of ``log rho_c``), and its output moves ``rho`` by the factor ``exp(4 tanh(out / 4))``."""
    from credtorch.nn.grid_meta_policy import GridMetaPolicy, coarse_ratio

    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=4,
                                             coarse=4, residual=True)).eval()
    assert net.enc[0][0].in_channels == GridMetaPolicy.in_channels(4)  # 2 D + 5 goal and cost channels + log rho_c
    for side in (9, 40):
        mdp = random_grid(np.random.default_rng(side), side)
        prob = Problem.of(MDPBatch.of(mdp), _weights(mdp, n=3))
        rho_c = coarse_ratio(prob, 0, 4).flatten(1)
        with torch.no_grad():
            rho = net(prob)[0]
        assert torch.allclose(rho.double(), rho_c, rtol=1e-6)
        with torch.no_grad():
            net.head.bias.fill_(1.0)
            moved = net(prob)[0]
            net.head.bias.zero_()
        assert torch.allclose(moved.double(), rho_c * np.exp(4 * np.tanh(0.25)), rtol=1e-5)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), residual=True)


def test_the_residual_network_reads_no_input_that_grows_with_the_map():
    """The goal channels of a cell depend on its offset to the goal, not on the map's size: the same cell of
    a 12 x 12 map and of a 60 x 60 map (the same goal offset) gets the same channels; every channel is within
    [-1, 1]. The absolute ones (:meth:`GridMetaPolicy.map_channels`) differ between the two."""
    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    def channels(side, absolute=False):
        mdp = _grid_mdp(np.zeros((side, side), dtype=int), goal=(3, 4))
        prob = Problem.of(MDPBatch.of(mdp), _weights(mdp, n=1))
        return (GridMetaPolicy.map_channels if absolute else GridMetaPolicy.residual_channels)(prob, 0)[1]

    small, large = channels(12), channels(60)
    assert small.shape == (4, 12, 12) and large.shape == (4, 60, 60)
    assert torch.equal(small, large[:, :12, :12])
    assert float(large.abs().max()) <= 1.0 and torch.equal(large[3, 59, 59], torch.tensor(1.0, dtype=torch.float64))
    assert not torch.equal(channels(12, True), channels(60, True)[:, :12, :12])


def test_train_meta_policy_trains_a_residual_network_from_scratch_and_refuses_bad_options(tmp_path):

    mod = _script("train/train_meta_policy.py")
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "6", "9",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--coarse", "3", "--residual", "--out-dir", str(tmp_path / "r")])
    net, meta = load_meta_policy(tmp_path / "r")
    assert net.config.residual and net.config.coarse == 3 and meta["training"]["residual"]
    mdp = random_grid(np.random.default_rng(2), 21)
    assert LearnedPlanner(net, lookahead=2).plan(mdp, _weights(mdp, n=2)).actions().shape == (1, 2, 21 * 21)
    # a later stage reads residual from its --init checkpoint
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "r"), "--out-dir", str(tmp_path / "r2")])
    assert load_meta_policy(tmp_path / "r2")[0].config.residual
    for bad in (["--residual"], ["--residual", "--coarse", "3", "--init", str(tmp_path / "r")]):
        with pytest.raises(SystemExit) as e:
            mod.main([*common, *bad, "--epochs", "0", "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_checked_planner_solves_by_dijkstra_where_the_warm_start_does_not_settle(monkeypatch):
    """Where ``EXACT_AFTER`` updates from the learned policy's cost do not settle, the plan call's ``D*`` is
    Dijkstra's: the same actions as float64 value iteration in every state that reaches the goal, and the
    same as the warm start run to the end; the stats count it."""
    mdp = random_grid(np.random.default_rng(4), 40)
    w = _weights(mdp, n=6)
    _, vi_actions = _vi_actions(mdp, w)
    planner = CheckedPlanner(LearnedPlanner(_net("gridworld", mdp.feature_names, seed=1)))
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


def test_the_far_weight_weighs_each_states_loss_by_its_hops():
    """``far_weight = p``: the value term is the mean of each state's squared log error times
    ``hops^p / mean(hops^p)`` over the counted states (here recomputed state by state from ``p = 0``'s
    per-state errors); the agreements do not change."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms
    from credtorch.nn.meta_policy_data import collate

    class Const(torch.nn.Module):  # rho = 1.3 everywhere: every state's log error is known
        def forward(self, problem, extra=0, per_map=True):
            return torch.full(problem.cost.shape[:3], 1.3)

    rng = np.random.default_rng(5)
    mdps = [random_grid(rng, 9), random_grid(rng, 6)]
    w = _weights(mdps[0], n=2, seed=4)
    batch = collate([exact_targets(m, w) for m in mdps])
    _, _, D_star, _, _ = batch
    problem = Problem.of(batch[0], batch[1])
    hops = problem.hops.unsqueeze(1).expand_as(D_star)
    states = (hops > 0) & torch.isfinite(D_star)
    err = (np.log(1.3) - (D_star / problem.scale).clamp_min(1e-6).log()).pow(2)[states]
    h = hops[states].double()
    plain = distillation_terms(Const(), batch, 0.05)
    for p in (1.0, 2.0):
        got = distillation_terms(Const(), batch, 0.05, far_weight=p)
        want = float((err * h ** p).sum() / (h ** p).sum())
        assert float(got["value"]) == pytest.approx(want, rel=1e-5)
        assert float(got["agreement"]) == float(plain["agreement"])
    assert float(plain["value"]) == pytest.approx(float(err.mean()), rel=1e-5)
    assert float(distillation_terms(Const(), batch, 0.05, far_weight=2.0)["value"]) != pytest.approx(float(err.mean()), rel=1e-3)


def test_the_cost_to_go_error_by_distance_is_zero_for_the_exact_ratio_and_the_factor_for_a_scaled_one():
    """``evaluate/cost_to_go_error.errors_by_band``: a "network" that returns ``rho* = D* / (hops cbar)``
    has no error in any band; one that returns ``1.1 rho*`` has relative error 0.1 in every band and an
    absolute one of 0.1 ``D* / cbar``, which grows with the distance."""

    from credtorch.planning.shortest_path import dijkstra_cost_to_go

    mod = _script("evaluate/cost_to_go_error.py")

    class Exact(torch.nn.Module):
        def __init__(self, factor):
            super().__init__()
            self.factor = factor

        def forward(self, problem, extra=0, per_map=True):
            return (self.factor * dijkstra_cost_to_go(problem) / problem.scale).float()

    mdp = random_grid(np.random.default_rng(9), 40)  # states up to 73 moves from the goal
    w = [_weights(mdp, n=3)]
    zero = mod.errors_by_band(Exact(1.0), [mdp], w)
    assert all(b["relative"] is None or b["relative"] < 1e-6 for b in zero.values())
    assert zero[">128"]["pairs"] == 0 and zero["65-128"]["pairs"] > 0
    scaled = mod.errors_by_band(Exact(1.1), [mdp], w)
    for name in ("1-16", "17-32", "33-64", "65-128"):
        assert scaled[name]["relative"] == pytest.approx(0.1, rel=1e-5)
    assert scaled["1-16"]["move_costs"] < scaled["33-64"]["move_costs"] < scaled["65-128"]["move_costs"]


def test_far_weighted_training_keeps_finite_gradients_on_maps_with_padding():
    """A batch of two map sizes (padding states, whose targets are nan): the far-weighted loss and its
    gradients stay finite (they were nan when the weights multiplied before the states were picked)."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms
    from credtorch.nn.meta_policy_data import collate

    rng = np.random.default_rng(6)
    mdps = [random_grid(rng, 9), random_grid(rng, 6)]
    w = _weights(mdps[0], n=2, seed=1)
    batch = collate([exact_targets(m, w) for m in mdps])
    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=4))
    t = distillation_terms(net, batch, 0.05, lookahead=2, far_weight=1.0)
    (t["value"] + t["action"]).backward()
    assert torch.isfinite(t["value"]) and torch.isfinite(t["action"])
    assert all(bool(torch.isfinite(p.grad).all()) for p in net.parameters() if p.grad is not None)
