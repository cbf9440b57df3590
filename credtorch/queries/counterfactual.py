"""CR: counterfactual reasoning (the paper's Algorithm 1).

1. Sample ``N`` weights ``w_1..w_N`` from the belief (uniformly among its samples).
2. Keep the ``M`` most diverse by cosine distance, chosen sequentially: start from ``w_1``, then add the
   weight whose largest cosine similarity to the chosen ones is smallest (farthest-point selection).
3. Plan exactly for each kept weight ("what if ``w_k`` were the true reward?") and roll out its policy
   for at most the trajectory horizon ``T`` (:mod:`credtorch.planning.horizon`).
4. Score every pair of the ``M`` trajectories by information gain (Eq. 2) and return the best pair.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from credtorch.belief.belief import Belief
from credtorch.envs.mdp import MDPBatch
from credtorch.planning import Planner, ValueIteration, rollout
from credtorch.queries.base import InformationConfig, QueryGenerator, best_pairs_of_rollouts, candidate_budget
from credtorch.types import Query


@dataclass(frozen=True)
class CounterfactualConfig:
    """``num_samples`` (N) drawn, ``num_diverse`` (M) kept: M (M - 1) / 2 = 190 pairs with M = 20."""

    num_samples: int = 100
    num_diverse: int = 20
    info: InformationConfig = field(default_factory=InformationConfig)


def most_diverse(w: torch.Tensor, m: int) -> torch.Tensor:
    """Indices of ``m`` rows of ``w`` ``[N, D]`` chosen by sequential max-min cosine distance. ``[m]``."""
    n = w.shape[0]
    if m >= n:
        return torch.arange(n)
    u = w / w.norm(dim=1, keepdim=True).clamp_min(1e-12)
    sim = u @ u.T  # [N, N] cosine similarities
    chosen = [0]
    closest = sim[0].clone()  # largest similarity of each candidate to the chosen set
    closest[0] = float("inf")
    for _ in range(m - 1):
        k = int(torch.argmin(closest))
        chosen.append(k)
        closest = torch.maximum(closest, sim[k])
        closest[k] = float("inf")
    return torch.tensor(chosen)


class Counterfactual(QueryGenerator):
    name = "cr"

    def __init__(self, config: CounterfactualConfig = CounterfactualConfig(),
                 planner: Planner | None = None) -> None:
        self.config = config
        self.planner = planner or ValueIteration()

    def counterfactual_weights(self, belief: Belief, rng: torch.Generator) -> torch.Tensor:
        """Steps 1-2: ``[M, D]``."""
        idx = torch.randint(0, belief.samples.shape[0], (self.config.num_samples,), generator=rng)
        w = belief.samples[idx]
        return w[most_diverse(w, self.config.num_diverse)]

    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query]:
        # the same counterfactuals in every environment
        return self.queries_for_weights(belief, batch, self.counterfactual_weights(belief, rng))

    def queries_for_weights(self, belief: Belief, batch: MDPBatch, w: torch.Tensor) -> list[Query]:
        """Steps 3-4 with given counterfactual weights ``w`` ``[M, D]``: the best pair in each environment."""
        ro = rollout(self.planner.plan(batch, w), self.horizon)
        return best_pairs_of_rollouts(ro, belief, self.config.info)

    def budget(self) -> dict:
        return candidate_budget(self.config.num_diverse)
