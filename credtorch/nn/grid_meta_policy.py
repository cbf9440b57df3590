"""The GridWorld meta-policy (``arch="unet"``): a fully convolutional network, a small U-Net with a
global-context bottleneck, over terrain grids of any ``H x W``; and the coarse value iteration it may read
as one more input channel (``MetaPolicyConfig.coarse``). What it predicts: :mod:`credtorch.nn.meta_policy`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from credtorch.envs.mdp import TabularMDP
from credtorch.errors import CredError
from credtorch.planning.problem import Problem
from credtorch.planning.shortest_path import distances_to

if TYPE_CHECKING:
    from credtorch.nn.meta_policy_config import MetaPolicyConfig


#: the 4-neighbour moves between blocks of :func:`coarse_cost_to_go`, as (row, column) steps
_BLOCK_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def coarse_cost_to_go(problem: "Problem", e: int, block: int) -> tuple[Tensor, Tensor]:
    """The cost-to-go of a coarsened copy of grid map ``e`` under each of its ``B`` weights:
    ``(D_c, m)``, both ``[B, Hc, Wc]`` float64 with ``Hc = ceil(H / block)``, ``Wc = ceil(W / block)``.

    Each cell's entry cost under ``w`` is ``kappa - w_t`` (``t`` its terrain; every move onto it costs
    that, :meth:`GridMetaPolicy.terrain_costs`); a block of ``block x block`` cells (partial at the
    bottom and right edges) has the mean entry cost ``m_b`` of its cells; moving to a 4-neighbour block costs
    ``block * (m_b + m_b') / 2`` (about ``block`` cells, half in each). ``D_c`` is that coarse graph's exact
    cost-to-go to the goal's block, float64, by Dijkstra's algorithm
    (:func:`~credtorch.planning.shortest_path.distances_to`: the same bits as Bellman-Ford run until nothing
    changes)."""
    m = problem.batch.mdps[e]
    H, W = m.meta["shape"]
    f = int(block)
    terrain = torch.as_tensor(m.meta["terrain"]).long()  # [H, W]
    entry = GridMetaPolicy.terrain_costs(problem, e)[:, terrain]  # [B, H, W]
    B = entry.shape[0]
    Hc, Wc = -(-H // f), -(-W // f)
    pad = (0, Wc * f - W, 0, Hc * f - H)
    total = F.avg_pool2d(F.pad(entry.unsqueeze(1), pad), f, divisor_override=1)
    count = F.avg_pool2d(F.pad(torch.ones(1, 1, H, W, dtype=torch.float64), pad), f, divisor_override=1)
    mb = (total / count).squeeze(1)  # [B, Hc, Wc]
    gr, gc = m.goal // W // f, m.goal % W // f
    # the block graph's moves to the 4 neighbours, [V] each (block r, c is node r * Wc + c)
    r, c = torch.meshgrid(torch.arange(Hc), torch.arange(Wc), indexing="ij")
    src, dst = [], []
    for dr, dc in _BLOCK_MOVES:
        inside = (r + dr >= 0) & (r + dr < Hc) & (c + dc >= 0) & (c + dc < Wc)
        src.append((r * Wc + c)[inside])
        dst.append(((r + dr) * Wc + c + dc)[inside])
    src, dst = torch.cat(src), torch.cat(dst)
    flat = mb.reshape(B, Hc * Wc)
    step = f * (flat[:, src] + flat[:, dst]) / 2  # [B, V]
    Dc = distances_to(Hc * Wc, src, dst, step, int(gr * Wc + gc))
    return Dc.view(B, Hc, Wc), mb


def coarse_ratio(problem: "Problem", e: int, block: int) -> Tensor:
    """``rho_c``: :func:`coarse_cost_to_go` of grid map ``e`` as a ratio to ``hops * cbar``, for each of its
    ``B`` weights, upsampled to the cells. Shape ``[B, H, W]`` float64.

    Why: the U-Net sees a few dozen cells around each cell, so on maps larger than its training maps it
    cannot know what lies between a cell and a far goal; value iteration on a map ``block`` times coarser
    costs about ``block^3`` times less than the exact one and carries that global part (a two-level,
    multigrid-style estimate; nothing here is learned). ``rho_c(b) = D_c(b) / (block * hops_c(b) * cbar)``
    with ``hops_c`` the blocks' Manhattan distance to the goal's block, and ``m_b / cbar`` in the goal's
    block, bilinearly upsampled (block centres, ``align_corners=False``): 1 everywhere on a map of one
    terrain."""
    m = problem.batch.mdps[e]
    H, W = m.meta["shape"]
    Dc, mb = coarse_cost_to_go(problem, e, block)
    B, Hc, Wc = Dc.shape
    gr, gc = m.goal // W // block, m.goal % W // block
    hc = ((torch.arange(Hc).view(Hc, 1) - gr).abs() + (torch.arange(Wc).view(1, Wc) - gc).abs()).double()
    cbar = problem.cbar[e].view(B, 1, 1)
    rho = torch.where(hc > 0, Dc / (block * hc.clamp_min(1) * cbar), mb / cbar)
    return F.interpolate(rho.unsqueeze(1), size=(H, W), mode="bilinear", align_corners=False).squeeze(1)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GELU(), nn.Conv2d(cout, cout, 3, padding=1),
                         nn.GELU())


class GridMetaPolicy(nn.Module):
    """``rho(cell; w)`` on terrain grids of any size: a U-Net over per-cell inputs.

    Inputs per cell, ``C = 2 D + 6`` channels: the terrain one-hot (``D``), the cost of entering the cell
    under ``w`` divided by ``cbar``, ``w`` itself (``D``, broadcast), a goal indicator, the row and column
    offsets to the goal and ``hops`` (each divided by ``H + W``), and ``log(1 + hops)``; with
    ``config.coarse`` one more, last: ``log rho_c`` (:func:`coarse_ratio`, the coarse map's cost-to-go). ``levels`` times
    2 x 2 max-pooling down, then the bottleneck joins the global mean of its features (so every cell sees
    the whole map), then bilinear upsampling with skip connections back to full size; a 1 x 1 convolution
    and softplus give ``rho > 0``.

    ``config.residual`` (a correction of the coarse value iteration): ``rho = rho_c * exp(4 tanh(out / 4))``
    (a factor within ``e^-4 .. e^4``; the head starts at 0, so an untrained network is ``rho_c`` itself), and
    the goal channels are ones that do not grow with the map: the goal indicator, the row and column offsets
    to the goal divided by ``max(hops, 1)`` (the direction to the goal) and ``min(hops, 16) / 16`` (how near
    it is), ``C = 2 D + 6`` with ``log rho_c``. Why: the channels divided by ``H + W`` and ``log(1 + hops)``
    take values on a 128 x 128 map that no training map (sides 8-64) had, while the coarse ratio carries
    what lies between a cell and a far goal on any map, so what is left to learn is a local correction.
    """

    #: ``residual``: hops beyond this count as far (the channel ``min(hops, NEAR) / NEAR``)
    NEAR = 16

    #: At most this many cells (weights x cells per map) go through the network at once (at least one image):
    #: smaller chunks are faster on big maps, as their activations stay in cache (docs/speed.md).
    CHUNK_CELLS = 1 << 17

    def __init__(self, config: MetaPolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        D, h, L = len(c.feature_names), c.hidden, c.levels
        width = [h * min(2 ** l, 2) for l in range(L + 1)]
        # residual: 4 goal channels instead of 5 (residual_channels); coarse: one more, log rho_c
        cin = self.in_channels(D) - (1 if c.residual else 0) + (1 if c.coarse else 0)
        self.enc = nn.ModuleList([_block(cin if l == 0 else width[l - 1], width[l])
                                  for l in range(L + 1)])
        self.mix = nn.Sequential(nn.Conv2d(2 * width[L], width[L], 1), nn.GELU())
        self.dec = nn.ModuleList([_block(width[l + 1] + width[l], width[l]) for l in range(L)])
        self.head = nn.Conv2d(width[0], self.out_channels(c), 1)
        if c.residual:  # start at the coarse value iteration: rho = rho_c
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    @staticmethod
    def in_channels(D: int) -> int:
        """Input channels per cell for ``D`` features (class docstring)."""
        return 2 * D + 6

    @staticmethod
    def out_channels(config: MetaPolicyConfig) -> int:
        return 1

    def forward_images(self, x: Tensor) -> Tensor:
        """``x`` ``[N, C, H, W]`` -> ``rho`` ``[N, H, W]`` (with ``residual``, ``x``'s last channel is ``log rho_c``)."""
        out = self.trunk(x).squeeze(1)
        if self.config.residual:
            return (x[:, -1] + 4.0 * torch.tanh(out / 4.0)).exp()
        return F.softplus(out) + 1e-3

    #: whether the network runs in the channels-last memory layout (:meth:`for_inference`)
    channels_last: bool = False

    def for_inference(self) -> "GridMetaPolicy":
        """This network in eval mode and the channels-last layout (parameters and inputs), in place: the same
        values up to float32 rounding, about 1.5x faster on CPU (docs/speed.md). The planners use it; training
        keeps the default layout."""
        self.to(memory_format=torch.channels_last)
        self.channels_last = True
        return self.eval()

    def trunk(self, x: Tensor) -> Tensor:
        """The U-Net: ``x`` ``[N, C, H, W]`` -> the head's raw output ``[N, out_channels, H, W]``."""
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        skips = []
        for l, enc in enumerate(self.enc):
            if l > 0:
                x = F.max_pool2d(x, 2, ceil_mode=True)
            x = enc(x)
            skips.append(x)
        g = x.mean((2, 3), keepdim=True).expand_as(x)
        x = self.mix(torch.cat([x, g], 1))
        for l in reversed(range(len(self.dec))):
            skip = skips[l]
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = self.dec[l](torch.cat([x, skip], 1))
        return self.head(x)

    def inputs(self, problem: Problem, e: int, rows: slice = slice(None), parts: tuple | None = None) -> Tensor:
        """The input images of environment ``e`` for its weights ``rows`` (default all ``B``). Shape
        ``[b, C, H, W]`` float32. ``parts``: :meth:`map_parts` of ``e`` when the caller has them (a caller
        that builds the images a chunk of weights at a time computes them once; else computed here)."""
        m = problem.batch.mdps[e]
        H, W = m.meta["shape"]
        S = H * W
        D = m.feature_dim
        onehot, per_cell, coarse = self.map_parts(problem, e) if parts is None else parts
        cost = problem.cost[e, rows, :S]  # [b, S, A]
        b = cost.shape[0]
        nxt = problem.batch.next_state[e, :S]  # [S, A]
        valid = problem.batch.valid[e, :S]
        entry = torch.zeros(b, S, dtype=torch.float64)  # cost of entering each cell
        idx = nxt[valid]  # [V]
        entry.scatter_reduce_(1, idx.view(1, -1).expand(b, -1), cost[:, valid], reduce="amax",
                              include_self=False)
        cbar = problem.cbar[e, rows].view(b, 1)
        w = problem.weights[e, rows].view(b, D, 1, 1).expand(b, D, H, W)
        parts = [onehot.unsqueeze(0).expand(b, -1, -1, -1), (entry / cbar).view(b, 1, H, W), w,
                 per_cell.unsqueeze(0).expand(b, -1, -1, -1)]
        if coarse is not None:
            parts.append(coarse[rows].unsqueeze(1))
        return torch.cat(parts, 1).float()

    def map_parts(self, problem: Problem, e: int) -> tuple[Tensor, Tensor, Tensor | None]:
        """What :meth:`inputs` needs of environment ``e`` for all its weights at once: :meth:`map_channels`
        and, with ``config.coarse``, ``log rho_c`` (:func:`coarse_ratio` with its blocks) ``[B, H, W]``
        float64 (else ``None``)."""
        onehot, per_cell = (self.residual_channels if self.config.residual else self.map_channels)(problem, e)
        coarse = coarse_ratio(problem, e, self.config.coarse).log() if self.config.coarse else None
        return onehot, per_cell, coarse

    @staticmethod
    def map_channels(problem: Problem, e: int) -> tuple[Tensor, Tensor]:
        """The input channels of environment ``e`` that do not depend on ``w``: the terrain one-hot
        ``[D, H, W]`` and ``[5, H, W]`` of goal indicator, row and column offsets to the goal and ``hops``
        (each divided by ``H + W``), and ``log(1 + hops)``; float64."""
        m = problem.batch.mdps[e]
        H, W = m.meta["shape"]
        S = H * W
        onehot = GridMetaPolicy.terrain_onehot(m)
        s = torch.arange(S)
        g = m.goal
        hops = problem.hops[e, :S].double()
        per_cell = torch.stack([(s == g).double(), (s // W - g // W).double() / (H + W),
                                (s % W - g % W).double() / (H + W), hops / (H + W), torch.log1p(hops)])
        return onehot, per_cell.view(5, H, W)

    @staticmethod
    def terrain_costs(problem: Problem, e: int) -> Tensor:
        """``c(w) = kappa - w``, the cost of entering a cell of each terrain under each weight of map ``e``:
        ``[B, D]`` float64 (every valid grid move has ``||f|| = 1``, so its move cost is the step cost)."""
        m = problem.batch.mdps[e]
        return float(m.move_cost[m.valid].max()) - problem.weights[e]

    @staticmethod
    def terrain_onehot(m: TabularMDP) -> Tensor:
        """The terrain one-hot of grid map ``m``, ``[D, H, W]`` float64."""
        terrain = torch.as_tensor(m.meta["terrain"]).long()  # [H, W]
        return F.one_hot(terrain, m.feature_dim).permute(2, 0, 1).double()

    @classmethod
    def residual_channels(cls, problem: Problem, e: int) -> tuple[Tensor, Tensor]:
        """:meth:`map_channels` of the ``residual`` network: the terrain one-hot ``[D, H, W]`` and ``[4, H, W]``
        of goal indicator, row and column offsets to the goal divided by ``max(hops, 1)`` and
        ``min(hops, NEAR) / NEAR``; float64. None of them grows with the map."""
        m = problem.batch.mdps[e]
        H, W = m.meta["shape"]
        onehot = cls.terrain_onehot(m)
        s = torch.arange(H * W)
        g = m.goal
        hops = problem.hops[e, : H * W].double()
        per = hops.clamp_min(1)
        per_cell = torch.stack([(s == g).double(), (s // W - g // W).double() / per, (s % W - g % W).double() / per,
                                hops.clamp_max(cls.NEAR) / cls.NEAR])
        return onehot, per_cell.view(4, H, W)

    def forward(self, problem: Problem) -> Tensor:
        """``rho`` of every state, ``[E, B, S]`` float32 (padding states of smaller maps: 1)."""
        E, B, S, _ = problem.cost.shape
        out = torch.ones(E, B, S)
        for e, m in enumerate(problem.batch.mdps):
            if m.meta.get("domain") != "gridworld":
                raise CredError(f"{m.name}: the GridWorld meta-policy needs a grid map")
            H, W = m.meta["shape"]
            parts = self.map_parts(problem, e)
            # a chunk of weights at a time, inputs included: bounds the memory on big maps, and small chunks
            # are faster (their activations stay in cache: CHUNK_CELLS)
            chunk = max(1, self.CHUNK_CELLS // (H * W))
            out[e, :, : H * W] = torch.cat([self.forward_images(self.inputs(problem, e, slice(i, i + chunk), parts))
                                            for i in range(0, B, chunk)]).reshape(B, H * W)
        return out
