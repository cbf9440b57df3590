"""The exact planning core under route-cost: the Bellman update of a Problem, policy evaluation and the warm-started fixed point."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.learned.planners import LearnedPlanner
from credtorch.nn.meta_policy_data import exact_targets, random_grid
from credtorch.planning.cost_to_go import evaluate_policy, exact_cost_to_go
from credtorch.planning.problem import Problem

from tests.meta_policy_helpers import MAPS, tiny_net, unit_weights

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


@pytest.mark.parametrize("name,domain", MAPS)
def test_bellman_update_matches_one_value_iteration_backup(name, domain):
    mdp = load_mdp(name)
    w = unit_weights(mdp)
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
def test_policy_evaluation_and_the_warm_started_fixed_point_are_exact(name, domain):
    mdp = load_mdp(name)
    w = unit_weights(mdp, n=8)
    problem = Problem.of(MDPBatch.of(mdp), w)
    ex = exact_targets(mdp, w)
    # the optimal actions' exact cost is D*; a brute-force walk gives the same for the learned actions
    net = tiny_net(domain, mdp.feature_names)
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


def test_the_shifted_bellman_update_is_the_gathered_one_bit_for_bit():
    """On one grid size the update reads shifted slices; on maps of mixed sizes or street graphs it gathers.
    Both give the same bits, also after the weights are subset (loop repair's ``_weight_columns``)."""
    from credtorch.learned.planners import _weight_columns

    rng = np.random.default_rng(4)
    grids = [random_grid(rng, 9), random_grid(rng, 9)]
    for mdps in (grids, [grids[0], random_grid(rng, 6)], [load_mdp("sf_north")]):
        w = unit_weights(mdps[0], n=5)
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
