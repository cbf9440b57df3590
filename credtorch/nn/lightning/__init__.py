"""LightningModules that own the losses, metrics and optimisers of the networks in :mod:`credtorch.nn`."""

from credtorch.nn.lightning.grid_vae_module import GridVAEModule
from credtorch.nn.lightning.meta_policy_module import MetaPolicyModule

__all__ = ["GridVAEModule", "MetaPolicyModule"]
