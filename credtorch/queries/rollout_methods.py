"""RR, MBP and CR on a :class:`~credtorch.envs.gym_rollout.RolloutEnvironment`: the same methods, with
episodes of the real environment in the place of exact rollouts in a compiled MDP.

Each is the tabular method's subclass with its configuration, its scoring (every pair of its candidate
trajectories by the information gain, Eq. 2, or the chosen acquisition:
:func:`~credtorch.queries.base.best_pairs_of_rollouts`) and its budget; only the candidates differ:

- RR: ``pool_size`` episodes of uniformly random actions, drawn once per environment (a pre-generated
  pool, as the tabular RR);
- MBP: ``num_rollouts`` epsilon-greedy episodes of the environment's policy for the belief's mean weight;
- CR: the paper's Algorithm 1 (``N`` weights from the belief, the ``M`` most diverse by cosine distance),
  each weight's episode run by the environment's policy (the weight-conditioned meta-policy, where the
  paper trains one RL policy per weight).

The trajectory horizon is the environment's own time limit, the same for every method.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

from credtorch.belief.belief import Belief
from credtorch.core.types import Query
from credtorch.envs.gym_rollout import EpisodeRollouts, RolloutEnvironment
from credtorch.queries.base import best_pairs_of_rollouts
from credtorch.queries.counterfactual import Counterfactual, most_diverse
from credtorch.queries.mean_belief_policy import MeanBeliefPolicy
from credtorch.queries.random_rollouts import RandomRollouts


class _OnRollouts:
    """What the three share: one rollout environment in the place of a batch of compiled maps; the base
    class's ``propose`` and ``propose_many`` then work as they are."""

    @staticmethod
    def as_batch(env: RolloutEnvironment) -> SimpleNamespace:
        return SimpleNamespace(mdps=[env], num_envs=1)

    def propose_batch(self, belief: Belief, batch, rng: torch.Generator) -> list[Query | None]:
        return [best_pairs_of_rollouts(self.episodes(belief, env, rng), belief, self.config.info)[0]
                for env in batch.mdps]

    def candidate_rollouts(self, belief: Belief, batch, rng: torch.Generator) -> EpisodeRollouts:
        """The candidates in ``batch`` (:meth:`as_batch`) or in one environment given as it is."""
        envs = getattr(batch, "mdps", [batch])
        if len(envs) != 1:
            raise ValueError("rollout environments are asked one at a time")
        return self.episodes(belief, envs[0], rng)


class RolloutRandom(_OnRollouts, RandomRollouts):
    """RR on a rollout environment (module docstring)."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        if id(env) not in self._pools:
            self._pools[id(env)] = (env, EpisodeRollouts(env, env.random_episodes(self.config.pool_size, rng)))
        return self._pools[id(env)][1]


class RolloutMeanBelief(_OnRollouts, MeanBeliefPolicy):
    """MBP on a rollout environment (module docstring)."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        w = belief.mean().view(1, -1).expand(self.config.num_rollouts, -1)
        return EpisodeRollouts(env, env.policy_episodes(w, self.config.epsilon, rng))


class RolloutCounterfactual(_OnRollouts, Counterfactual):
    """CR on a rollout environment (module docstring); diversity by the paper's cosine rule."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        idx = torch.randint(0, belief.samples.shape[0], (self.config.num_samples,), generator=rng)
        w = belief.samples[idx]
        w = w[most_diverse(w, self.config.num_diverse)]
        return EpisodeRollouts(env, env.policy_episodes(w))


#: The methods a rollout environment runs, by name; those needing a policy for a weight.
ROLLOUT_FACTORIES = {"rr": RolloutRandom, "mbp": RolloutMeanBelief, "cr": RolloutCounterfactual}
NEEDS_POLICY = ("mbp", "cr")
