"""CR: counterfactual reasoning (the paper's Algorithm 1).

1. Sample ``N`` weights ``w_1..w_N`` from the belief (uniformly among its samples).
2. Keep the ``M`` most diverse by cosine distance, chosen sequentially: start from ``w_1``, then add the
   weight whose largest cosine similarity to the chosen ones is smallest (farthest-point selection).
   An option (``diversity="routes"``, :func:`route_diverse`) measures diversity on the weights' optimal
   routes instead.
3. Plan exactly for each kept weight ("what if ``w_k`` were the true reward?") and roll out its policy
   for at most the trajectory horizon ``T`` (:mod:`credtorch.planning.horizon`).
4. Score every pair of the ``M`` trajectories by information gain (Eq. 2) and return the best pair.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from credtorch.belief.belief import Belief
from credtorch.core.types import Query
from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.planning import Planner, ValueIteration, rollout
from credtorch.planning.base import RandomPolicy, Rollouts
from credtorch.queries.base import InformationConfig, QueryGenerator, best_pairs_of_rollouts, candidate_budget


#: How CR picks its ``M`` weights among the ``N`` drawn: ``cosine`` (the paper's, Algorithm 1) or ``routes``
#: (:func:`route_diverse`).
DIVERSITY_RULES = ("cosine", "routes")


@dataclass(frozen=True)
class CounterfactualConfig:
    """``num_samples`` (N) drawn, ``num_diverse`` (M) kept: M (M - 1) / 2 = 190 pairs with M = 20;
    ``diversity``: a rule of :data:`DIVERSITY_RULES`."""

    num_samples: int = 100
    num_diverse: int = 20
    info: InformationConfig = field(default_factory=InformationConfig)
    diversity: str = "cosine"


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


def route_diverse(w: torch.Tensor, phi: torch.Tensor, m: int) -> torch.Tensor:
    """Indices of ``m`` rows of ``w`` ``[N, D]`` chosen by their optimal routes' features ``phi`` ``[N, D']``:
    first one weight per distinct route (the first drawn of each; features equal to 1e-9), in farthest-point
    order of the routes' features (Euclidean, starting from the first weight's route) and at most ``m`` of
    them; then, while fewer than ``m``, the remaining weights by the paper's cosine rule
    (:func:`most_diverse` continued from the chosen set). ``[min(m, N)]``.

    Under the route-cost model a weight's overall size moves its route too (a move costs ``kappa - w_k``),
    so two weights of one direction can take different routes and two of different directions the same
    one; this rule counts diversity where the query is made of it, in the routes."""
    n = w.shape[0]
    key = torch.round(phi.to(torch.float64) * 1e9)
    first: dict[tuple, int] = {}
    for i in range(n):
        first.setdefault(tuple(key[i].tolist()), i)
    reps = sorted(first.values())
    x = phi.to(torch.float64)[reps]
    chosen = [0]
    dist = (x - x[0]).norm(dim=1)
    dist[0] = -1.0
    while len(chosen) < min(m, len(reps)):
        k = int(torch.argmax(dist))
        chosen.append(k)
        dist = torch.minimum(dist, (x - x[k]).norm(dim=1))
        dist[chosen] = -1.0
    picked = [reps[k] for k in chosen]
    if len(picked) < min(m, n):
        u = w / w.norm(dim=1, keepdim=True).clamp_min(1e-12)
        sim = u @ u.T
        closest = sim[picked].amax(dim=0)
        closest[picked] = float("inf")
        while len(picked) < min(m, n):
            k = int(torch.argmin(closest))
            picked.append(k)
            closest = torch.maximum(closest, sim[k])
            closest[k] = float("inf")
    return torch.tensor(picked)


class Counterfactual(QueryGenerator):
    name = "cr"

    def __init__(self, config: CounterfactualConfig = CounterfactualConfig(),
                 planner: Planner | None = None) -> None:
        self.config = config
        self.planner = planner or ValueIteration()

    def counterfactual_weights(self, belief: Belief, rng: torch.Generator,
                               mdp: "TabularMDP | None" = None) -> torch.Tensor:
        """Steps 1-2: ``[M, D]``. Under ``diversity="routes"`` the ``N`` weights are planned in ``mdp`` (the
        map the query is asked for) and picked by :func:`route_diverse`; without ``mdp``, or under
        ``cosine``, by :func:`most_diverse` (the paper's)."""
        idx = torch.randint(0, belief.samples.shape[0], (self.config.num_samples,), generator=rng)
        w = belief.samples[idx]
        if self.config.diversity == "routes" and mdp is not None:
            phi = rollout(self.planner.plan(MDPBatch.of(mdp), w), self.horizon).features[0]  # [N, D]
            return w[route_diverse(w, phi, self.config.num_diverse)]
        if self.config.diversity not in DIVERSITY_RULES:
            raise ValueError(f"unknown diversity rule {self.config.diversity!r}")
        return w[most_diverse(w, self.config.num_diverse)]

    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query]:
        # the same counterfactuals in every environment, their diversity measured in the first
        return self.queries_for_weights(belief, batch, self.counterfactual_weights(belief, rng, batch.mdps[0]))

    def candidate_rollouts(self, belief: Belief, batch: MDPBatch, rng: torch.Generator):
        """Steps 1-3: the counterfactual routes of every environment of ``batch``, features ``[E, M, D]``."""
        return self.rollouts_for_weights(batch, self.counterfactual_weights(belief, rng, batch.mdps[0]))

    def rollouts_for_weights(self, batch: MDPBatch, w: torch.Tensor):
        """Step 3 with given counterfactual weights ``w`` ``[M, D]``: their routes, features ``[E, M, D]``."""
        return rollout(self.planner.plan(batch, w), self.horizon)

    def queries_for_weights(self, belief: Belief, batch: MDPBatch, w: torch.Tensor) -> list[Query]:
        """Steps 3-4 with given counterfactual weights ``w`` ``[M, D]``: the best pair in each environment."""
        return best_pairs_of_rollouts(self.rollouts_for_weights(batch, w), belief, self.config.info)

    def budget(self) -> dict:
        return candidate_budget(self.config.num_diverse)


class CounterfactualWithWalks(Counterfactual):
    """CR whose candidates are its ``M`` counterfactual routes *and* ``walks`` random walks (RR's pool,
    :class:`~credtorch.planning.base.RandomPolicy`) in the same environment, all capped at the trajectory
    horizon: every pair of the ``M + walks`` trajectories is scored (routes with routes, walks with walks,
    and mixed pairs) and the best asked. Inside :class:`~credtorch.queries.design.SurrogateDesign` the
    walks are drawn in each exactly checked designed environment. The walks' seed is drawn from the query's
    generator together with the counterfactual weights, so a query is reproducible."""

    name = "cr-walks"

    def __init__(self, config: CounterfactualConfig = CounterfactualConfig(), planner: Planner | None = None,
                 walks: int = 100) -> None:
        super().__init__(config, planner)
        self.walks = int(walks)
        self._walk_seed = 0

    def counterfactual_weights(self, belief: Belief, rng: torch.Generator,
                               mdp: "TabularMDP | None" = None) -> torch.Tensor:
        w = super().counterfactual_weights(belief, rng, mdp)
        self._walk_seed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=rng))
        return w

    def rollouts_for_weights(self, batch: MDPBatch, w: torch.Tensor):

        routes = rollout(self.planner.plan(batch, w), self.horizon)
        walks = rollout(RandomPolicy(batch, self.walks, torch.Generator().manual_seed(self._walk_seed)), self.horizon)
        both = Rollouts(batch, torch.cat([routes.states, walks.states], 1), torch.cat([routes.actions, walks.actions], 1),
                        torch.cat([routes.features, walks.features], 1), torch.cat([routes.length, walks.length], 1),
                        torch.cat([routes.reached_goal, walks.reached_goal], 1))
        return both

    def budget(self) -> dict:
        return candidate_budget(self.config.num_diverse + self.walks)
