"""Weight-conditioned meta-policies: one network per domain that plans for any reward weights ``w``.

The paper trains one policy per sampled weight vector and names that cost as its limitation (Sec. VI); a
*meta-policy* conditioned on ``w`` replaces those per-sample solves with one forward pass. What the network
predicts, and why (the planning model is ``route-cost`` of :mod:`credtorch.envs.mdp`):

Under ``route-cost`` every move costs ``c(s, a) - w . f(s, a) > 0`` and the optimal route is a shortest path,
so the optimal value is ``V*(s) = B - D*(s; w)`` with the *cost-to-go* ``D*(s; w)`` (``D*(goal) = 0``). The
network predicts ``D``, not action values or successor features, because

* ``D*(s; w)`` is continuous (piecewise linear, concave) in ``w``, while the successor features
  ``psi(s, w)`` (the optimal route's features) jump wherever the optimal route switches: ``D`` is the easier
  regression target, and a route's features are exact sums along it anyway, so nothing needs ``psi``;
* action values follow exactly from ``D`` with the known one-step cost:
  ``Q(s, a; w) = B - (c(s, a) - w . f(s, a)) - D(next(s, a); w)``, so the greedy policy
  ``argmin_a [cost(s, a) + D(next)]`` uses the exact immediate cost and only the learned cost-to-go of the
  successors (a value per (cell, action) on a grid, a value per outgoing edge on a street graph).

Normalisation (what makes one network fit maps of any size): the network outputs a positive ratio ``rho``
and ``D(s) = rho(s) * hops(s) * cbar``, where ``hops(s)`` is the fewest moves from ``s`` to the goal (a
breadth-first search, independent of ``w``) and ``cbar`` the mean move cost under ``w`` over the map's
valid moves. ``rho`` is the optimal route's mean cost per hop relative to the map's mean: about 1 on every
map size.

``BellmanMetaPolicy`` (``arch="bellman"``) is a message-passing network on the directed multigraph of the
MDP (one edge per action, parallel edges kept) whose messages run from an edge's head to its tail with
``min`` aggregation, the shape of a Bellman-Ford update, repeated with shared weights about as many times
as the map has hops to the goal. It is the street network (run with PyTorch Geometric on the multigraph)
and a GridWorld network too (``arch="bellman"``: run densely on the ``[S, A]`` action table, the same
step to rounding, since a grid has at most four moves per cell). ``GridMetaPolicy`` (``arch="unet"``) is
the first GridWorld network, fully convolutional (a small U-Net with a global-context bottleneck: any
``H x W``). ``EnvelopeMetaPolicy`` (``arch="envelope"``, grids) keeps that U-Net but gives it no ``w``:
it predicts, once per map, ``components`` route summaries per cell and takes their lower envelope for every
``w`` (its docstring), the exact shape of ``D*`` in ``w``. All are plain ``nn.Module``; training is in :mod:`credtorch.nn.lightning.meta_policy_module`,
the planners that use them in :mod:`credtorch.planning.learned`.

Checkpoint format (a directory): ``model.pt`` (the state dict, read with ``weights_only=True``) and
``config.json`` ``{"format": FORMAT, "model": <MetaPolicyConfig fields>, ...training data and metrics}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.errors import CredError
from credtorch.planning.shortest_path import distances_to
from credtorch.safeio import JsonConfig

FORMAT = "credtorch.meta_policy/1"
#: ``<checkpoints>/meta_policy/{gridworld,street}`` (:mod:`credtorch.checkpoints`; read at import)
DEFAULT_CHECKPOINTS: Path = checkpoint_dir("meta_policy", check=False)
DOMAINS = ("gridworld", "street")


ARCHS = ("unet", "bellman", "envelope")


@dataclass(frozen=True)
class MetaPolicyConfig(JsonConfig):
    """Sizes of a meta-policy. ``domain``: ``gridworld`` or ``street``; ``arch``: ``unet`` (grids only: a
    U-Net with ``levels`` poolings) or ``bellman`` (message-passing steps with shared weights:
    ``iterations``, or, with ``hop_margin >= 0``, ``max(iterations, H + hop_margin)`` where ``H`` is the
    most hops to the goal in the map, so that the goal's information reaches every state of a map of any
    size) or ``envelope`` (grids only: the U-Net predicting ``components`` route summaries per cell, whose
    lower envelope in ``w`` is the cost-to-go; ``components`` is read by it alone); ``coarse`` (``unet``
    only): ``> 0`` adds the input channel ``log rho_c`` of :func:`coarse_ratio` with blocks of this side (0,
    as in checkpoints written before the field existed: none); ``residual`` (``unet`` with ``coarse`` only):
    the network's output is a correction of the coarse ratio, ``rho = rho_c * exp(4 tanh(out / 4))``, and it reads no
    input that grows with the map (:class:`GridMetaPolicy`); ``""`` (as in
    checkpoints written before the field existed) is ``unet`` on grids and ``bellman`` on streets. ``hidden``: channel / node-state width; ``feature_names``: the features ``w``
    weighs, in order."""

    domain: str
    feature_names: tuple[str, ...]
    hidden: int = 32
    levels: int = 3
    iterations: int = 16
    hop_margin: int = -1
    arch: str = ""
    components: int = 16
    coarse: int = 0
    residual: bool = False

    def __post_init__(self) -> None:
        if self.domain not in DOMAINS:
            raise ValueError(f"domain must be one of {DOMAINS}, got {self.domain!r}")
        object.__setattr__(self, "feature_names", tuple(self.feature_names))
        if not self.arch:
            object.__setattr__(self, "arch", "unet" if self.domain == "gridworld" else "bellman")
        if self.arch not in ARCHS or (self.domain == "street" and self.arch != "bellman"):
            raise ValueError(f"arch must be one of {ARCHS} ('bellman' on street graphs), got {self.arch!r}")
        if self.hidden < 1 or self.levels < 0 or self.iterations < 1 or self.components < 1:
            raise ValueError("hidden >= 1, levels >= 0, iterations >= 1 and components >= 1")
        if self.coarse < 0 or (self.coarse and self.arch != "unet"):
            raise ValueError("coarse must be >= 0, and is an input of the 'unet' network only")
        if self.residual and not self.coarse:
            raise ValueError("residual corrects the coarse ratio: it needs coarse > 0 (and the 'unet' network)")


# -- the quantities both networks use ------------------------------------------------------------------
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


#: the 4-neighbour moves between blocks of :func:`coarse_cost_to_go`, as (row, column) steps
_BLOCK_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def coarse_cost_to_go(problem: "Problem", e: int, block: int) -> tuple[Tensor, Tensor]:
    """The cost-to-go of a coarsened copy of grid map ``e`` under each of its ``B`` weights:
    ``(D_c, m)``, both ``[B, Hc, Wc]`` float64 with ``Hc = ceil(H / block)``, ``Wc = ceil(W / block)``.

    Each cell's entry cost under ``w`` is ``kappa - w_t`` (``t`` its terrain; every move onto it costs
    that, :meth:`EnvelopeMetaPolicy.terrain_costs`); a block of ``block x block`` cells (partial at the
    bottom and right edges) has the mean entry cost ``m_b`` of its cells; moving to a 4-neighbour block costs
    ``block * (m_b + m_b') / 2`` (about ``block`` cells, half in each). ``D_c`` is that coarse graph's exact
    cost-to-go to the goal's block, float64, by Dijkstra's algorithm
    (:func:`~credtorch.planning.shortest_path.distances_to`: the same bits as Bellman-Ford run until nothing
    changes, which it replaced; 100 weights on a 256 x 256 map with blocks of 4: 0.33 s -> 0.21 s)."""
    m = problem.batch.mdps[e]
    H, W = m.meta["shape"]
    f = int(block)
    terrain = torch.as_tensor(m.meta["terrain"]).long()  # [H, W]
    entry = EnvelopeMetaPolicy.terrain_costs(problem, e)[:, terrain]  # [B, H, W]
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
        from credtorch.planning.base import as_weights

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
            from credtorch.planning.value_iteration import action_offsets

            offsets = action_offsets(self.batch)
            if offsets is not None:  # per-action costs, and a padded table and a scratch row kept for every
                # update (allocating and first touching them each time took a third of an update's time)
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


# -- GridWorld: a fully convolutional network ----------------------------------------------------------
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

    #: At most this many cells (weights x cells per map) go through the network at once (at least one image).
    #: Smaller chunks are faster on big maps, as their activations stay in cache (one thread, AMD EPYC, 100
    #: weights: 256 x 256 11.7 s at 2^20 cells, 6.0 s at 2^17; 128 x 128 2.0 s -> 1.5 s); training batches
    #: (at most 8 weights of a 64 x 64 map) fit in one chunk either way.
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
        values up to float32 rounding, about 1.5x faster on CPU (one thread, AMD EPYC: 100 weights on 128 x 128,
        5.8 s -> 3.1 s). The planners use it; training keeps the default layout."""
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


class EnvelopeMetaPolicy(GridMetaPolicy):
    """``rho(cell; w)`` on terrain grids of any size as the lower envelope of ``J = components`` linear
    functions of ``w``, predicted once per map by the U-Net of :class:`GridMetaPolicy` without ``w``.

    Why this shape (a universal successor-feature / generalised policy improvement head, Barreto et al.
    2017; Borsa et al. 2019): on a grid each move enters a cell of terrain ``t`` and costs
    ``c_t(w) = kappa - w_t`` (``kappa`` the step cost, :mod:`credtorch.envs.mdp`), so a route's cost is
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
    def terrain_costs(problem: Problem, e: int) -> Tensor:
        """``c(w) = kappa - w``, the cost of entering a cell of each terrain under each weight of map ``e``:
        ``[B, D]`` float64 (every valid grid move has ``||f|| = 1``, so its move cost is the step cost)."""
        m = problem.batch.mdps[e]
        return float(m.move_cost[m.valid].max()) - problem.weights[e]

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


# -- street networks: message passing with PyTorch Geometric -------------------------------------------
def _bellman_conv(hidden: int, edge_dim: int) -> nn.Module:
    """A PyG ``MessagePassing`` layer with ``min`` aggregation whose message along an edge is
    ``MLP([h_j, e])``, ``j`` the edge's source in ``edge_index`` (here: the edge's head)."""
    from torch_geometric.nn import MessagePassing

    class BellmanConv(MessagePassing):
        def __init__(self) -> None:
            super().__init__(aggr="min", flow="source_to_target")
            self.mlp = nn.Sequential(nn.Linear(hidden + edge_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden))

        def forward(self, h: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
            return self.propagate(edge_index, h=h, edge_attr=edge_attr)

        def message(self, h_j: Tensor, edge_attr: Tensor) -> Tensor:
            return self.mlp(torch.cat([h_j, edge_attr], -1))

    return BellmanConv()


class _BellmanStep(nn.Module):
    """One message-passing step: edge ``u -> v`` sends ``m = MLP([h_v, e_uv])`` to its tail ``u``; ``u``
    takes the ``min`` over its out-edges and updates ``h_u += MLP([h_u, min m])``."""

    def __init__(self, hidden: int, edge_dim: int) -> None:
        super().__init__()
        self.conv = _bellman_conv(hidden, edge_dim)
        self.upd = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, hidden))

    def forward(self, h: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
        agg = self.conv(h, edge_index, edge_attr)
        return h + self.upd(torch.cat([h, agg], -1))

    def edge_term(self, edge_attr: Tensor) -> Tensor:
        """The edge's part of the message MLP's first layer, ``W_e e + b``, which no step changes:
        ``[..., edge_dim]`` -> ``[..., hidden]``."""
        lin = self.conv.mlp[0]
        return edge_attr @ lin.weight[:, lin.weight.shape[1] - edge_attr.shape[-1]:].T + lin.bias

    def dense(self, h: Tensor, next_state: Tensor, invalid: Tensor, edge_term: Tensor) -> Tensor:
        """The same step on a dense action table (:meth:`forward` to rounding: the first layer
        ``W [h_j, e] + b`` is split into ``W_h h_j + (W_e e + b)``). ``h`` ``[N, S, C]``; ``next_state``
        ``[N, S * A]`` long; ``invalid`` ``[N, S, A, 1]`` bool; ``edge_term`` ``[N, S, A, C]``
        (:meth:`edge_term`). A state without valid actions aggregates 0, as PyG's ``min`` over no message."""
        N, S, C = h.shape
        A = edge_term.shape[2]
        hj = h @ self.conv.mlp[0].weight[:, :C].T  # W_h h, then gathered at each move's head
        g = hj.gather(1, next_state.unsqueeze(-1).expand(N, S * A, C)).view(N, S, A, C)
        m = self.conv.mlp[2](self.conv.mlp[1](g + edge_term)).masked_fill(invalid, float("inf")).amin(2)
        m = m.masked_fill(invalid.all(2), 0.0)
        return h + self.upd(torch.cat([h, m], -1))


class BellmanMetaPolicy(nn.Module):
    """``rho(state; w)`` on the directed multigraph of any ``route-cost`` MDP (street graphs, grids) of
    any size.

    Node inputs (3): goal indicator, ``hops / max hops``, ``log(1 + hops)``. Edge inputs (``2 D + 2``): the
    move's cost under ``w`` and its move cost ``c`` divided by ``cbar``, its features ``f`` (street: already
    on the training network's scale, :mod:`credtorch.envs.street`; grid: the entered cell's terrain
    one-hot), and ``w``. :meth:`steps` shared :class:`_BellmanStep` s (``extra`` more when asked: training
    draws them, so that the state becomes a fixed point of the step and more steps than needed change
    little), then a linear head and softplus. Street maps run on the disjoint union of the ``E * B``
    graphs with PyG (batching by offsets); grids run the same step densely (:meth:`_BellmanStep.dense`, map
    by map, weights in chunks of at most ``CHUNK_EDGES`` moves, which bounds the memory of planning), with
    activation checkpointing of each step while training, so that the backward pass keeps only ``h``
    (``n x S x C``) per step instead of every activation of the step. On one thread the two paths take
    the same time for a training batch of four 24 x 24 maps (3.3 s).
    """

    #: Dense path: at most this many (weight, state, action) moves go through one step at once.
    CHUNK_EDGES = 1 << 21

    def __init__(self, config: MetaPolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        D, h = len(c.feature_names), c.hidden
        self.node_in = nn.Linear(3, h)
        self.step = _BellmanStep(h, 2 * D + 2)
        self.head = nn.Linear(h, 1)

    def runs_dense(self) -> bool:
        """Whether :meth:`forward` runs the dense path (grids) or PyG (street graphs)."""
        return self.config.domain == "gridworld"

    @staticmethod
    def _node_inputs(problem: Problem) -> Tensor:
        """Node inputs ``[E, S, 3]`` float64 (class docstring)."""
        E, S = problem.hops.shape
        hops = problem.hops.double()  # [E, S]
        hmax = hops.amax(1, keepdim=True).clamp_min(1)
        goal = torch.zeros(E, S, dtype=torch.float64)
        goal[torch.arange(E), problem.batch.goal] = 1.0
        return torch.stack([goal, hops.clamp_min(0) / hmax, torch.log1p(hops.clamp_min(0))], -1)

    @staticmethod
    def _edge_inputs(cost: Tensor, move_cost: Tensor, features: Tensor, weights: Tensor, cbar: Tensor) -> Tensor:
        """Edge inputs ``[..., 2 D + 2]`` float32 of moves given by their cost under ``w``, move cost and
        ``cbar`` (each ``[...]``), features and ``w`` (each ``[..., D]``): the class docstring's list, the one
        definition both paths use."""
        return torch.cat([(cost / cbar).unsqueeze(-1), (move_cost / cbar).unsqueeze(-1), features, weights],
                         -1).float()

    def graph(self, problem: Problem) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The disjoint union of the ``E * B`` graphs: node inputs ``[E * B * S, 3]``, ``edge_index``
        ``[2, M]`` (row 0 the edge's head, row 1 its tail: messages flow head -> tail), edge inputs
        ``[M, 2 D + 2]``, and the flat index of every valid (e, b, s, a) ``[M]``."""
        batch = problem.batch
        E, B, S, A = problem.cost.shape
        node = self._node_inputs(problem).unsqueeze(1).expand(E, B, S, 3).reshape(-1, 3)
        valid = batch.valid.unsqueeze(1).expand(E, B, S, A)
        e_i, b_i, s_i, a_i = valid.nonzero(as_tuple=True)
        base = (e_i * B + b_i) * S
        tail = base + s_i
        head = base + batch.next_state[e_i, s_i, a_i]
        attr = self._edge_inputs(problem.cost[e_i, b_i, s_i, a_i], batch.move_cost[e_i, s_i, a_i],
                                 batch.features[e_i, s_i, a_i], problem.weights[e_i, b_i], problem.cbar[e_i, b_i])
        flat = ((e_i * B + b_i) * S + s_i) * A + a_i
        return node.float(), torch.stack([head, tail]), attr, flat

    def steps(self, problem: Problem) -> Tensor:
        """Message-passing steps of each map of ``problem`` (:class:`MetaPolicyConfig`): ``[E]`` long,
        ``max(iterations, H_e + hop_margin)`` with ``H_e`` the most hops to the goal in map ``e``, or
        ``iterations`` for every map when ``hop_margin < 0``."""
        c = self.config
        E = problem.cost.shape[0]
        if c.hop_margin < 0:
            return torch.full((E,), c.iterations, dtype=torch.long)
        return (problem.hops.amax(1) + c.hop_margin).clamp_min(c.iterations)

    def forward(self, problem: Problem, extra: int = 0, per_map: bool = True) -> Tensor:
        """``rho`` of every state, ``[E, B, S]`` float32, after :meth:`steps` ``+ extra`` steps.

        ``per_map``: each map's graphs stop at their own step count (a map's values do not depend on the
        other maps of the batch: the graphs are disjoint and a stopped graph is left as it is); ``False``:
        every graph runs the batch's largest count, as training does (the shipped checkpoints were
        trained so, and the surplus steps are what ``extra`` teaches the network to bear)."""
        E, B, S, A = problem.cost.shape
        T = self.steps(problem) + extra  # [E]
        total = int(T.max())
        if not per_map:
            T = torch.full_like(T, total)
        if self.runs_dense():
            return self._forward_dense(problem, T)
        x, edge_index, attr, _ = self.graph(problem)
        h = self.node_in(x)
        node_T = T.repeat_interleave(B * S).unsqueeze(1)  # [E * B * S, 1], node order (e, b, s)
        for t in range(total):
            nxt = self.step(h, edge_index, attr)
            h = nxt if bool((node_T > t).all()) else torch.where(node_T > t, nxt, h)
        return (F.softplus(self.head(h)).squeeze(-1) + 1e-3).view(E, B, S)

    def _forward_dense(self, problem: Problem, T: Tensor) -> Tensor:
        """:meth:`forward` on the dense action tables, map by map and in chunks of weights (``T`` ``[E]``:
        each map's step count)."""
        from torch.utils.checkpoint import checkpoint

        E, B, S, A = problem.cost.shape
        batch = problem.batch
        node = self._node_inputs(problem)
        D = batch.features.shape[-1]
        out = []
        remat = torch.is_grad_enabled() and self.training
        chunk = max(1, self.CHUNK_EDGES // (S * A))
        for e in range(E):
            nxt_e = batch.next_state[e].reshape(1, S * A)
            valid_e = batch.valid[e]  # [S, A]
            inv_e = (~valid_e).view(1, S, A, 1)
            rows = []
            for i in range(0, B, chunk):
                n = min(chunk, B - i)
                h = self.node_in(node[e].float()).unsqueeze(0).expand(n, S, -1)
                cost = torch.where(valid_e, problem.cost[e, i:i + n], 0.0)  # [n, S, A]; invalid moves: 0
                attr = self._edge_inputs(cost, batch.move_cost[e].expand(n, S, A),
                                         batch.features[e].expand(n, S, A, D),
                                         problem.weights[e, i:i + n, None, None, :].expand(n, S, A, D),
                                         problem.cbar[e, i:i + n, None, None].expand(n, S, A))
                et = self.step.edge_term(attr * valid_e.view(1, S, A, 1))  # [n, S, A, C]
                nxt, inv = nxt_e.expand(n, -1), inv_e.expand(n, -1, -1, -1)
                for _ in range(int(T[e])):
                    h = (checkpoint(self.step.dense, h, nxt, inv, et, use_reentrant=False) if remat
                         else self.step.dense(h, nxt, inv, et))
                rows.append(F.softplus(self.head(h)).squeeze(-1) + 1e-3)
            out.append(torch.cat(rows))
        return torch.stack(out)


#: The street network's name before grids could use it too.
StreetMetaPolicy = BellmanMetaPolicy


def build_meta_policy(config: MetaPolicyConfig) -> nn.Module:
    """The network of ``config.domain``."""
    return {"unet": GridMetaPolicy, "envelope": EnvelopeMetaPolicy, "bellman": BellmanMetaPolicy}[config.arch](config)


def cost_to_go(net: nn.Module, problem: Problem) -> Tensor:
    """The network's cost-to-go ``D = rho * hops * cbar`` (module docstring), float64 ``[E, B, S]``; 0 at
    the goal, ``inf`` where the goal cannot be reached."""
    rho = net(problem).double()
    D = torch.where(problem.hops.unsqueeze(1) >= 0, rho * problem.scale, float("inf"))
    D[torch.arange(problem.cost.shape[0]), :, problem.batch.goal] = 0.0
    return D


# -- checkpoints ---------------------------------------------------------------------------------------
def save_meta_policy(net: nn.Module, directory: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model.pt`` (state dict) and ``config.json`` (``FORMAT``, the config, and ``extra``)."""
    from credtorch.safeio import save_network

    return save_network(net, directory, FORMAT, extra)


def load_meta_policy(directory: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """A checkpoint directory -> (network in eval mode, its parsed config.json). Files are read by
    :mod:`credtorch.safeio` (the state dict with ``weights_only=True``): anything missing, foreign or
    pickled is a one-line :class:`CredError`."""
    from credtorch.safeio import load_network

    return load_network(directory, FORMAT, "meta-policy", MetaPolicyConfig.from_dict, build_meta_policy,
                        "train one with train/train_meta_policy.py")

