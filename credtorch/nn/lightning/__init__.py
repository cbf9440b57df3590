"""LightningModules that own the losses, metrics and optimisers of the networks in :mod:`credtorch.nn`."""

from credtorch.nn.lightning.grid_vae_module import GridVAEModule

__all__ = ["GridVAEModule"]
