"""Quality checks of the shipped meta-policy checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.envs import load_mdp
from credtorch.learned.planners import LearnedPlanner
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS
from credtorch.nn.meta_policy_data import random_grid, random_street
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns

from tests.meta_policy_helpers import unit_weights

pytestmark = pytest.mark.slow  # quality checks of the shipped networks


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
        w = unit_weights(mdp, n=5, seed=i)
        agree.append(action_agreement(planner.plan(mdp, w), ValueIteration(torch.float64).plan(mdp, w)))
    assert float(np.mean(agree)) >= floor, agree


@pytest.mark.parametrize("domain", ["gridworld", "street"])
def test_shipped_checkpoint_loads_and_checked_planner_is_optimal_on_the_test_maps(domain):
    assert (DEFAULT_CHECKPOINTS / domain / "config.json").is_file(), "the meta-policy checkpoints ship"
    from credtorch.queries.methods import DEFAULT_TEST_MAPS

    planner = load_planner(domain=domain, checked=True)
    for name in DEFAULT_TEST_MAPS[domain]:
        mdp = load_mdp(name)
        w = unit_weights(mdp, n=20, seed=5)
        ro = rollout(planner.plan(mdp, w))
        exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
        assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)
