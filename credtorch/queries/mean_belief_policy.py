"""MBP: the mean-belief policy (Christiano et al. 2017; the paper's baseline MBP). The optimal policy of
the belief mean ``E[w]``, taking a uniformly random valid action with probability ``epsilon`` (0.25 in
the paper), is rolled out ``num_rollouts`` times for at most the trajectory horizon ``T``; the most informative pair of its rollouts is asked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from credtorch.belief.belief import Belief
from credtorch.core.types import Query
from credtorch.envs.mdp import MDPBatch
from credtorch.planning import Planner, ValueIteration
from credtorch.planning.base import EpsilonGreedy, rollout
from credtorch.queries.base import InformationConfig, QueryGenerator, best_pairs_of_rollouts, candidate_budget


@dataclass(frozen=True)
class MeanBeliefPolicyConfig:
    epsilon: float = 0.25
    num_rollouts: int = 20
    info: InformationConfig = field(default_factory=InformationConfig)


class MeanBeliefPolicy(QueryGenerator):
    name = "mbp"

    def __init__(self, config: MeanBeliefPolicyConfig = MeanBeliefPolicyConfig(),
                 planner: Planner | None = None) -> None:
        self.config = config
        self.planner = planner or ValueIteration()

    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query]:
        return best_pairs_of_rollouts(self.candidate_rollouts(belief, batch, rng), belief, self.config.info)

    def candidate_rollouts(self, belief: Belief, batch: MDPBatch, rng: torch.Generator):
        w = belief.mean().view(1, 1, -1).expand(batch.num_envs, self.config.num_rollouts, -1)  # [E, K, D]
        policy = EpsilonGreedy(self.planner.plan(batch, w), self.config.epsilon, rng)
        return rollout(policy, self.horizon)

    def budget(self) -> dict:
        return candidate_budget(self.config.num_rollouts)
