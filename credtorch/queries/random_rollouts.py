"""RR: mutual information maximised over pairs from a pool of random-rollout trajectories (Erdem et al.
2020; the paper's baseline RR). The pool is generated once per environment, from uniformly random valid
actions for up to the trajectory horizon ``T`` (:mod:`credtorch.planning.horizon`; no constraint that a trajectory reaches the goal, as in the paper), and
reused at every iteration, as "pre-generated trajectories" are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from credtorch.belief.belief import Belief
from credtorch.core.types import Query
from credtorch.envs.mdp import MDPBatch
from credtorch.planning.base import RandomPolicy, rollout
from credtorch.queries.base import InformationConfig, QueryGenerator, best_pairs_of_rollouts, candidate_budget


@dataclass(frozen=True)
class RandomRolloutsConfig:
    """``pool_size`` random trajectories per environment (all ``pool (pool - 1) / 2`` pairs are scored)."""

    pool_size: int = 100
    info: InformationConfig = field(default_factory=InformationConfig)


class RandomRollouts(QueryGenerator):
    name = "rr"

    def __init__(self, config: RandomRolloutsConfig = RandomRolloutsConfig()) -> None:
        self.config = config
        self._pools: dict[tuple[int, ...], object] = {}

    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query]:
        return best_pairs_of_rollouts(self.candidate_rollouts(belief, batch, rng), belief, self.config.info)

    def candidate_rollouts(self, belief: Belief, batch: MDPBatch, rng: torch.Generator):
        key = tuple(id(m) for m in batch.mdps)
        if key not in self._pools:  # the pre-generated pool of this environment
            self._pools[key] = (batch, rollout(RandomPolicy(batch, self.config.pool_size, rng), self.horizon))
        return self._pools[key][1]

    def budget(self) -> dict:
        return candidate_budget(self.config.pool_size)
