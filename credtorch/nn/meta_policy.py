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

The networks, one per file, all plain ``nn.Module``: :class:`~credtorch.nn.bellman_meta_policy.BellmanMetaPolicy`
(``arch="bellman"``, message passing with ``min`` aggregation on the MDP's directed multigraph: the street
network, and a GridWorld network too), :class:`~credtorch.nn.grid_meta_policy.GridMetaPolicy`
(``arch="unet"``, the shipped GridWorld network: a fully convolutional U-Net over grids of any
``H x W``) and :class:`~credtorch.nn.envelope_meta_policy.EnvelopeMetaPolicy` (``arch="envelope"``, grids:
the U-Net's lower envelope of route summaries). The shortest-path view they read is
:class:`~credtorch.planning.problem.Problem`; training is in :mod:`credtorch.nn.lightning.meta_policy_module`,
the planners that use them in :mod:`credtorch.learned.planners`.

Checkpoint format (a directory): ``model.pt`` (the state dict, read with ``weights_only=True``) and
``config.json`` ``{"format": FORMAT, "model": <MetaPolicyConfig fields>, ...training data and metrics}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from credtorch.checkpoints import checkpoint_dir
from credtorch.nn.bellman_meta_policy import BellmanMetaPolicy
from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy
from credtorch.nn.grid_meta_policy import GridMetaPolicy
from credtorch.planning.problem import Problem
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

