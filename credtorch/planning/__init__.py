"""Exact planning: one planner interface (:class:`Planner`), exact value iteration, deterministic rollouts; the
shortest-path view of route-cost MDPs (:mod:`~credtorch.planning.problem`), policy evaluation
(:mod:`~credtorch.planning.cost_to_go`) and Dijkstra (:mod:`~credtorch.planning.shortest_path`). Nothing here
imports the networks (:mod:`credtorch.nn`) or the learned planners (:mod:`credtorch.learned`)."""

from credtorch.planning.base import (EpsilonGreedy, Planner, Policy, RandomPolicy, Rollouts, rollout,
                                     transition_rewards)
from credtorch.planning.value_iteration import ValueIteration, ValueIterationPolicy, finite_horizon_values

__all__ = ["EpsilonGreedy", "RandomPolicy", "Planner", "Policy", "Rollouts", "rollout", "transition_rewards", "ValueIteration",
           "ValueIterationPolicy", "finite_horizon_values"]
