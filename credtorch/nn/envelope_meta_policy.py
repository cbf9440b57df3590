"""The envelope meta-policy (``arch="envelope"``, grids): the U-Net of :mod:`credtorch.nn.grid_meta_policy`
without ``w``, predicting once per map ``components`` route summaries per cell whose lower envelope in
``w`` is the cost-to-go (the exact shape of ``D*`` in ``w``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from credtorch.errors import CredError
from credtorch.nn.grid_meta_policy import GridMetaPolicy
from credtorch.planning.problem import Problem

if TYPE_CHECKING:
    from credtorch.nn.meta_policy_config import MetaPolicyConfig


class EnvelopeMetaPolicy(GridMetaPolicy):
    """``rho(cell; w)`` on terrain grids of any size as the lower envelope of ``J = components`` linear
    functions of ``w``, predicted once per map by the U-Net of :class:`GridMetaPolicy` without ``w``.

    Why this shape (a universal successor-feature / generalised policy improvement head, Barreto et al.
    2017; Borsa et al. 2019): on a grid each move enters a cell of terrain ``t`` and costs
    ``c_t(w) = kappa - w_t`` (``kappa`` the step cost, :mod:`credtorch.envs.mdp`; :meth:`GridMetaPolicy.terrain_costs`), so a route's cost is
    ``n . c(w)`` with ``n`` its count of entered cells per terrain, and

        D*(s; w) = min over routes r from s of  n_r . c(w),

    the lower envelope of linear functions of ``c(w)``. The network predicts ``J`` such count vectors per
    cell, ``n_j(s) = hops(s) * l_j(s) * p_j(s)`` with a length ratio ``l_j >= 1`` (a route has at least
    ``hops`` moves) and a terrain mix ``p_j`` on the simplex, and

        D(s; w) = min_j n_j(s) . c(w),     rho = D / (hops * cbar).

    The trunk sees the terrain one-hot (``D``), a goal indicator, the row and column offsets to the goal and
    ``hops`` (divided by ``H + W``) and ``log(1 + hops)``: ``D + 5`` channels, none depending on ``w``; so a
    plan for ``B`` weights runs the U-Net once per map, and each weight costs ``J (D + 1)`` operations per
    cell. Head channels: ``J`` length logits, then ``J x D`` mix logits.
    """

    #: the envelope of at most this many (weight, component, cell) terms is formed at once
    CHUNK_TERMS = 1 << 24

    @staticmethod
    def in_channels(D: int) -> int:
        return D + 5

    @staticmethod
    def out_channels(config: MetaPolicyConfig) -> int:
        return config.components * (len(config.feature_names) + 1)

    def map_inputs(self, problem: Problem, e: int) -> Tensor:
        """The ``w``-free input image of environment ``e``, ``[1, D + 5, H, W]`` float32
        (:meth:`GridMetaPolicy.map_channels`)."""
        return torch.cat(self.map_channels(problem, e)).unsqueeze(0).float()

    def routes(self, problem: Problem, e: int) -> tuple[Tensor, Tensor]:
        """The predicted route summaries of environment ``e``: length ratios ``l`` ``[J, S]`` (``>= 1``) and
        terrain mixes ``p`` ``[J, S, D]`` (rows on the simplex)."""
        m = problem.batch.mdps[e]
        H, W = m.meta["shape"]
        J, D = self.config.components, m.feature_dim
        out = self.trunk(self.map_inputs(problem, e))[0].reshape(-1, H * W)  # [J (D + 1), S]
        length = 1.0 + F.softplus(out[:J])
        mix = out[J:].view(J, D, H * W).permute(0, 2, 1).softmax(-1)
        return length, mix

    def forward(self, problem: Problem, routes: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """``rho`` of every state, ``[E, B, S]`` float32 (padding states of smaller maps: 1); with ``routes``
        also the chosen component's counts per hop ``l_j p_j`` ``[E, B, S, D]`` (0 on padding), the route
        summary that training compares with the optimal route's features over ``hops``."""
        E, B, S, _ = problem.cost.shape
        out = torch.ones(E, B, S)
        per_hop = torch.zeros(E, B, S, len(self.config.feature_names)) if routes else None
        for e, m in enumerate(problem.batch.mdps):
            if m.meta.get("domain") != "gridworld":
                raise CredError(f"{m.name}: the GridWorld meta-policy needs a grid map")
            n = m.num_states
            length, mix = self.routes(problem, e)  # [J, n], [J, n, D]
            c = self.terrain_costs(problem, e).float()
            cbar = problem.cbar[e].float().view(B, 1, 1)
            chunk = max(1, self.CHUNK_TERMS // (mix.shape[0] * n))
            rows = [self.envelope(length, mix, c[i:i + chunk], cbar[i:i + chunk], routes)
                    for i in range(0, B, chunk)]
            if routes:
                out[e, :, :n] = torch.cat([r[0] for r in rows])
                per_hop[e, :, :n] = torch.cat([r[1] for r in rows])
            else:
                out[e, :, :n] = torch.cat(rows)
        return (out, per_hop) if routes else out

    @staticmethod
    def envelope(length: Tensor, mix: Tensor, c: Tensor, cbar: Tensor,
                 routes: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """``rho = min_j l_j (p_j . c) / cbar``: the cost-to-go ``min_j n_j . c`` over ``hops * cbar``
        (class docstring). ``length`` ``[J, S]``, ``mix`` ``[J, S, D]``, ``c`` ``[B, D]`` (the cost of
        entering each terrain), ``cbar`` ``[B, 1, 1]`` -> ``[B, S]``; with ``routes`` also the minimising
        component's ``l_j p_j`` ``[B, S, D]``."""
        per_hop = torch.einsum("jsd,bd->bjs", mix, c)  # [B, J, S]
        rho, j = (length * per_hop / cbar).min(1)
        if not routes:
            return rho
        S = length.shape[1]
        chosen = (length.unsqueeze(-1) * mix)[j, torch.arange(S).view(1, S)]  # [B, S, D]
        return rho, chosen
