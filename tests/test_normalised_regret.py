"""The normalised regret (credtorch.core.metrics): the objective convention against the planner's own
values, its bounds and ends, and its invariance to the scale of a user's return."""

from __future__ import annotations

import pytest
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.core.metrics import normalised_regret, policy_metrics, reference_rollouts
from credtorch.envs import load_mdp
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import objective_returns

pytestmark = pytest.mark.numerics

MODELS = ["route-cost", "discounted", "undiscounted"]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("map_name", ["crossroads_pass", "street_3x3"])
def test_the_objective_of_the_optimal_route_is_the_optimal_value(model, map_name):
    mdp = load_mdp(map_name).with_model(model)
    W = sample_unit_ball(8, mdp.feature_dim, torch.Generator().manual_seed(3)).double()
    policy = ValueIteration(torch.float64).plan(mdp, W)
    V = policy.q_values()[0][:, mdp.start].max(-1).values
    O = objective_returns(rollout(policy), W.view(1, 8, -1))[0]
    assert torch.allclose(O, V, atol=1e-9 * mdp.tie_scale, rtol=0)


def test_the_formula_by_hand():
    t = torch.tensor
    assert normalised_regret(t(10.0), t([7.5, 10.0, 0.0]), t(0.0)).tolist() == [-25.0, 0.0, -100.0]
    # invariant to a shift and a positive scale of the user's objective
    a = normalised_regret(t(3.0), t([1.0, 2.5]), t(-1.0))
    b = normalised_regret(t(3.0 * 7 + 5), t([1.0 * 7 + 5, 2.5 * 7 + 5]), t(-1.0 * 7 + 5))
    assert torch.allclose(a, b)
    assert normalised_regret(t(2.0), t([2.0]), t(2.0)).tolist() == [0.0]  # no spread: no regret


@pytest.mark.parametrize("model", MODELS)
def test_it_lies_in_its_bounds_is_zero_for_the_truth_and_minus_100_for_the_worst_route(model):
    mdp = load_mdp("crossroads_pass").with_model(model)
    g = torch.Generator().manual_seed(11)
    for w in sample_unit_ball(5, 4, g).double():
        samples = torch.cat([w.view(1, -1), sample_unit_ball(30, 4, g).double()])
        r = policy_metrics(mdp, w, samples, len(samples)).per_sample["normalised_regret_pct"]
        assert r.min() >= -100.0 and r.max() <= 0.0
        assert r[0] == 0.0  # the truth's own route
        # the reference route that is worst for this user, learned: -100
        ref = reference_rollouts(mdp)
        from credtorch.core.metrics import REFERENCE_SEED, REFERENCE_WEIGHTS

        W = sample_unit_ball(REFERENCE_WEIGHTS, 4, torch.Generator().manual_seed(REFERENCE_SEED)).double()
        worst = int(objective_returns(ref, w)[0].argmin())
        r2 = policy_metrics(mdp, w, W[worst].view(1, -1), 1).per_sample["normalised_regret_pct"]
        assert r2.item() == pytest.approx(-100.0, abs=1e-9)


def test_a_user_whose_return_is_near_zero_does_not_set_the_mean():
    """A user whose true w . Phi is about 0: the paper's relative difference explodes, the normalised regret
    stays within [-100, 0]."""
    mdp = load_mdp("crossroads_pass").with_model("undiscounted")
    g = torch.Generator().manual_seed(5)
    samples = sample_unit_ball(40, 4, g).double()
    found = False
    for w in sample_unit_ball(400, 4, g).double():
        m = policy_metrics(mdp, w, samples, 40)
        if abs(m.paper_reward_difference_pct) > 1000:
            found = True
            assert -100.0 <= m.normalised_regret_pct <= 0.0
            break
    assert found, "no user with a near-zero true return among 400"


@pytest.mark.parametrize("map_name,routes,detours", [("crossroads_pass", 7, 0), ("mill_creek", 9, 6)])
def test_route_counts_match_the_test_map_table(map_name, routes, detours):
    """results/test_maps/routes.md (evaluate/test_maps/routes.py, its own route enumeration), seed 0."""
    from credtorch.core.metrics import route_diversity
    from credtorch.core.users import ground_truth_weights

    mdp = load_mdp(map_name)
    div = route_diversity(mdp, ground_truth_weights(4, num_users=10, seed=0))
    assert (div.distinct, div.detours) == (routes, detours)
