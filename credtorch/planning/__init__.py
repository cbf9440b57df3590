"""Planning: one planner interface (:class:`Planner`), exact value iteration, deterministic rollouts."""

from credtorch.planning.base import (EpsilonGreedy, Planner, Policy, RandomPolicy, Rollouts, rollout,
                                     transition_rewards)
from credtorch.planning.value_iteration import ValueIteration, ValueIterationPolicy, finite_horizon_values

__all__ = ["EpsilonGreedy", "RandomPolicy", "Planner", "Policy", "Rollouts", "rollout", "transition_rewards", "ValueIteration",
           "ValueIterationPolicy", "finite_horizon_values"]
