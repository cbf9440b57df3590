"""Planning: one planner interface (:class:`Planner`), exact value iteration, deterministic rollouts."""

from credtorch.planning.base import Planner, Policy, Rollouts, rollout, transition_rewards
from credtorch.planning.value_iteration import ValueIteration, ValueIterationPolicy, finite_horizon_values

__all__ = ["Planner", "Policy", "Rollouts", "rollout", "transition_rewards", "ValueIteration",
           "ValueIterationPolicy", "finite_horizon_values"]
