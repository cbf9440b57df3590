"""The shortest-path view of ``route-cost`` MDPs under reward weights, the object every exact and learned
route-cost planner works on.

Under ``route-cost`` (:mod:`credtorch.envs.mdp`) every move costs ``c(s, a) - w . f(s, a) > 0`` and the
optimal route is a shortest path, so the optimal value is ``V*(s) = B - D*(s; w)`` with the *cost-to-go*
``D*(s; w)`` (``D*(goal) = 0``). :class:`Problem` holds those move costs for a batch of maps and weights,
the fewest moves to the goal (``hops``, independent of ``w``), the mean move cost ``cbar`` and the scale
``hops * cbar`` that the meta-policies (:mod:`credtorch.nn.meta_policy`) predict their cost-to-go
relative to, and the exact Bellman update of a cost-to-go.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.errors import CredError
from credtorch.planning.base import as_weights
from credtorch.planning.value_iteration import action_offsets


def hops_to_goal(mdp: TabularMDP) -> Tensor:
    """Fewest moves from each state to the goal, ``-1`` where the goal cannot be reached. Shape ``[S]``
    long. Grids (every cell passable) use the Manhattan distance; other maps a breadth-first search,
    cached in ``mdp.meta["_hops"]``."""
    cached = mdp.meta.get("_hops")
    if cached is not None:
        return cached
    if mdp.meta.get("domain") == "gridworld":
        H, W = mdp.meta["shape"]
        s = torch.arange(H * W)
        g = mdp.goal
        h = (s // W - g // W).abs() + (s % W - g % W).abs()
    else:
        h = mdp.hops_to_goal()
    mdp.meta["_hops"] = h
    return h


@dataclass(frozen=True, eq=False)
class Problem:
    """The shortest-path view of a batch of ``route-cost`` MDPs under weights (module docstring).

    Shapes: ``weights`` ``[E, B, D]``; ``cost`` ``[E, B, S, A]`` float64 (``c - w . f``, ``+inf`` for
    invalid actions); ``hops`` ``[E, S]`` long (``-1``: goal unreachable, padding); ``cbar`` ``[E, B]``
    (mean cost of the valid moves); ``scale`` ``[E, B, S]`` = ``hops * cbar`` (0 at the goal, ``inf`` where
    the goal is unreachable).
    """

    batch: MDPBatch
    weights: Tensor
    cost: Tensor
    hops: Tensor
    cbar: Tensor
    scale: Tensor
    #: :meth:`bellman`'s shifted-slice data, built on first use (``dataclasses.replace`` starts it afresh)
    _shifted: tuple | None = field(default=None, init=False, repr=False)

    @classmethod
    def of(cls, batch: MDPBatch, weights: Tensor) -> "Problem":
        if batch.model.finite_horizon or batch.model.discount != 1.0:
            raise CredError(f"the learned and shortest-path planners plan under the route-cost model only, not "
                            f"{batch.model.name!r}")
        w = as_weights(weights, batch)  # [E, B, D]
        E, S, A, D = batch.features.shape
        wf = torch.einsum("esad,ebd->ebsa", batch.features, w)
        cost = (batch.move_cost.unsqueeze(1) - wf).masked_fill(~batch.valid.unsqueeze(1), float("inf"))
        hops = torch.full((E, S), -1, dtype=torch.long)
        for e, m in enumerate(batch.mdps):
            hops[e, : m.num_states] = hops_to_goal(m)
        valid = batch.valid.unsqueeze(1)
        cbar = torch.where(valid, cost, 0.0).sum((2, 3)) / valid.sum((2, 3)).clamp_min(1)
        h = hops.to(torch.float64).unsqueeze(1)
        scale = torch.where(h >= 0, h * cbar[..., None], float("inf"))
        return cls(batch, w, cost, hops, cbar, scale)

    def bellman(self, D: Tensor, out: Tensor | None = None) -> Tensor:
        """One exact Bellman update of a cost-to-go: ``(T D)(s) = min_a cost(s, a) + D(next(s, a))``,
        ``(T D)(goal) = 0``. ``D`` ``[E, B, S]`` -> ``[E, B, S]``, written into ``out`` when given (which may
        be ``D`` itself: ``D`` is read in full before ``out`` is written), else into a new tensor. Loops of
        updates pass ``out`` so as not to allocate and first-touch a table per update.

        Where every action moves by a fixed offset in every map (one grid size:
        :func:`~credtorch.planning.value_iteration.action_offsets`), ``D(next(s, a))`` is a shifted slice of
        a zero-padded ``D`` and the costs are kept per action (``[A, E, B, S]``), as value iteration does;
        invalid moves cost ``inf``, so what they read from the padding never matters. The same additions
        and minima as the gather (:meth:`bellman_gather`), so the same bits, 2-3x faster on big grids."""
        if self._shifted is None:
            offsets = action_offsets(self.batch)
            if offsets is not None:  # per-action costs, and a padded table and a scratch row kept for every
                # update (allocating and first touching them on each update costs about a third of its time)
                E, B, S, _ = self.cost.shape
                P = max(abs(o) for o in offsets)
                pad = self.cost.new_zeros(E, B, S + 2 * P)
                object.__setattr__(self, "_shifted", (offsets, self.cost.permute(3, 0, 1, 2).contiguous(), pad,
                                                      self.cost.new_empty(E, B, S)))
            else:
                object.__setattr__(self, "_shifted", (None,))
        if self._shifted[0] is None:
            return self.bellman_gather(D, out)
        offsets, cost_a, padded, tmp = self._shifted
        E, B, S = D.shape
        P = max(abs(o) for o in offsets)
        padded[..., P:P + S] = D
        out = torch.add(cost_a[0], padded[..., P + offsets[0]:P + offsets[0] + S], out=out)
        for a in range(1, len(offsets)):
            torch.add(cost_a[a], padded[..., P + offsets[a]:P + offsets[a] + S], out=tmp)
            torch.minimum(out, tmp, out=out)
        out[torch.arange(E), :, self.batch.goal] = 0.0
        return out

    def bellman_gather(self, D: Tensor, out: Tensor | None = None) -> Tensor:
        """:meth:`bellman` on any maps, by gathering ``D`` at every move's head."""
        E, B, S, A = self.cost.shape
        nxt = self.batch.next_state.reshape(E, 1, S * A).expand(E, B, S * A)
        out = torch.amin(self.cost + D.gather(2, nxt).view(E, B, S, A), -1, out=out)
        out[torch.arange(E), :, self.batch.goal] = 0.0
        return out
