"""Exact planning by Dijkstra's algorithm (:mod:`credtorch.planning.shortest_path`) and its use in loop repair."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.learned.planners import LearnedPlanner, route_is_simple
from credtorch.nn.meta_policy import MetaPolicyConfig
from credtorch.nn.meta_policy_data import random_grid
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns
from credtorch.planning.problem import Problem
from credtorch.planning.shortest_path import ShortestPathPlanner, dijkstra_cost_to_go

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def _weights(mdp, n=12, seed=0):
    return sample_unit_ball(n, mdp.feature_dim, torch.Generator().manual_seed(seed))


def _bellman_fixed_point(problem: Problem) -> torch.Tensor:
    """``D*`` by brute force: ``D <- T D`` from ``D = 0`` until nothing changes (it converges in at most
    ``S + max D* / c_min`` updates with positive move costs), independent of Dijkstra."""
    D = torch.zeros_like(problem.scale)
    for _ in range(100_000):
        new = problem.bellman(D)
        if torch.equal(new, D):
            return new
        D = new
    raise AssertionError("no fixed point")


# san_francisco and sf_north have parallel moves (10 and 4) and moves that stay (3 and 1)
@pytest.mark.parametrize("name", ["crossroads_pass", "street_3x3", "sf_north", "san_francisco"])
def test_dijkstra_is_the_bellman_fixed_point_and_value_iterations_values(name):
    mdp = load_mdp(name)
    w = _weights(mdp)
    problem = Problem.of(MDPBatch.of(mdp), w)
    D = dijkstra_cost_to_go(problem)
    B = float(mdp.goal_bonus)
    assert torch.allclose(D, _bellman_fixed_point(problem), rtol=0, atol=1e-12 * B)
    V = ValueIteration(torch.float64).plan(mdp, w).state_values()  # B - D* but 0 at the goal
    V[0, :, mdp.goal] = B
    assert torch.allclose(D, B - V, rtol=0, atol=1e-12 * B)
    assert bool((D[0, :, mdp.goal] == 0).all())


def test_dijkstra_batches_maps_of_different_sizes_and_marks_what_cannot_reach_the_goal():
    grids = [load_mdp("crossroads_pass"), random_grid(np.random.default_rng(2), 7)]
    w = _weights(grids[0], n=5)
    problem = Problem.of(MDPBatch.of(grids), w)
    D = dijkstra_cost_to_go(problem)
    small = grids[1].num_states
    assert bool(torch.isinf(D[1, :, small:]).all()) and bool(torch.isfinite(D[1, :, :small]).all())
    alone = dijkstra_cost_to_go(Problem.of(MDPBatch.of(grids[1]), w))
    assert torch.equal(D[1, :, :small], alone[0])
    # only some (map, weight) pairs solved: theirs the same, the others left inf
    only = torch.tensor([[True, False, False, True, False], [False, False, True, False, False]])
    part = dijkstra_cost_to_go(problem, only)
    assert torch.equal(part[only], D[only]) and bool(torch.isinf(part[~only]).all())
    # a one-way street graph where some states cannot reach the goal: inf there, as hops says
    street = load_mdp("sf_north")
    problem = Problem.of(MDPBatch.of(street), _weights(street, n=3))
    D = dijkstra_cost_to_go(problem)
    assert torch.equal(torch.isinf(D[0]), (problem.hops[0] < 0).expand(3, -1))


@pytest.mark.parametrize("name", ["arid_highlands", "san_francisco"])
def test_the_shortest_path_planner_takes_value_iterations_action_in_every_state(name):
    mdp = load_mdp(name)
    w = _weights(mdp, n=16)
    vi = ValueIteration(torch.float64).plan(mdp, w)
    sp = ShortestPathPlanner().plan(mdp, w)
    S, B = mdp.num_states, w.shape[0]
    for s in range(S):
        if s == mdp.goal:
            continue
        states = torch.full((1, B), s)
        steps = torch.full((1,), 10 ** 6)
        assert torch.equal(sp.act(states, steps), vi.act(states, steps)), s
    ro, best = rollout(sp), rollout(vi)
    assert torch.allclose(route_returns(ro, w[None]), route_returns(best, w[None]), atol=1e-9 * mdp.goal_bonus)


def test_loop_repair_solves_a_route_exactly_after_its_cap_of_updates():
    """On a grid whose routes need more than ``REPAIR_EXACT_AFTER`` updates (a cost-to-go with deep pits),
    the repair stops each circling route's updates at that cap and solves it by Dijkstra: every route
    arrives and is optimal."""
    from credtorch.study.bench_scaling import grid_maps

    mdp = grid_maps((40,))[0]  # start and goal in opposite corners
    w = _weights(mdp, n=6)

    class Pits(torch.nn.Module):  # rho far below 1 in a band across the map: routes circle at its far edge
        config = MetaPolicyConfig("gridworld", tuple(mdp.feature_names))

        def forward(self, problem):
            rho = torch.ones_like(problem.scale)
            rho.view(-1, 40, 40)[:, 10:30, :] = 0.05
            return rho

    net = Pits()
    planner = LearnedPlanner(net)
    assert int(Problem.of(MDPBatch.of(mdp), w).hops.max()) > planner.REPAIR_EXACT_AFTER
    ro = rollout(planner.plan(mdp, w))
    st = planner.stats
    assert st.solved > 0 and st.exact_solves == 1
    assert max(st.extra_updates) == planner.REPAIR_EXACT_AFTER
    assert bool(route_is_simple(ro).all())
    solved = torch.tensor([u == planner.REPAIR_EXACT_AFTER for u in st.extra_updates])
    best = route_returns(rollout(ValueIteration(torch.float64).plan(mdp, w)), w[None])[0]
    got = route_returns(ro, w[None])[0]
    repaired = ~route_is_simple(rollout(LearnedPlanner(net, repair=False).plan(mdp, w)))[0]
    assert int(repaired.sum()) == st.repaired
    assert bool((got[repaired][solved] >= best[repaired][solved] - 1e-9 * mdp.goal_bonus).all())


@pytest.mark.parametrize("method", ["mbp", "cr"])
def test_a_run_planned_by_dijkstra_asks_what_the_exact_planner_asks(method):
    """``--planner dijkstra`` stands in for ``--planner exact``: with float32's tie band (as the exact
    planner's float32 value iteration) the same questions and answers, iteration by iteration."""
    from credtorch.study.experiment import RunSpec, execute_run
    from credtorch.queries.methods import network_fingerprints

    spec = RunSpec(method, "arid_highlands", (0.5, -0.3, 0.2, -0.6), 4, 0, ())
    exact, _ = execute_run(spec)
    fast, _ = execute_run(__import__("dataclasses").replace(spec, planner="dijkstra"))
    assert fast["networks"] == {} == network_fingerprints(method, "gridworld", "dijkstra")
    assert sum(rec["query"] is not None for rec in exact["log"]) == 4
    for a, b in zip(exact["log"], fast["log"], strict=True):
        for key in ("query", "answer", "env", "belief_mean", "metrics"):
            assert a[key] == b[key], (a["iteration"], key)
