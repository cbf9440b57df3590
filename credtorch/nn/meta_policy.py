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

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from credtorch.checkpoints import checkpoint_dir
from credtorch.nn.bellman_meta_policy import BellmanMetaPolicy
from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy
from credtorch.nn.grid_meta_policy import GridMetaPolicy
from credtorch.nn.meta_policy_config import MetaPolicyConfig
from credtorch.planning.problem import Problem
from credtorch.safeio import load_network, save_network

FORMAT = "credtorch.meta_policy/1"
#: ``<checkpoints>/meta_policy/{gridworld,street}`` (:mod:`credtorch.checkpoints`; read at import)
DEFAULT_CHECKPOINTS: Path = checkpoint_dir("meta_policy", check=False)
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
    return save_network(net, directory, FORMAT, extra)


def load_meta_policy(directory: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """A checkpoint directory -> (network in eval mode, its parsed config.json). Files are read by
    :mod:`credtorch.safeio` (the state dict with ``weights_only=True``): anything missing, foreign or
    pickled is a one-line :class:`CredError`."""
    return load_network(directory, FORMAT, "meta-policy", MetaPolicyConfig.from_dict, build_meta_policy,
                        "train one with train/train_meta_policy.py")

