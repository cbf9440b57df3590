"""The sizes of a weight-conditioned meta-policy (:mod:`credtorch.nn.meta_policy`): its ``config.json``'s
``model``, read by every network variant."""

from __future__ import annotations

from dataclasses import dataclass

from credtorch.safeio import JsonConfig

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
