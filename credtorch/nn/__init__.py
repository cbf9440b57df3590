"""Plain ``nn.Module`` networks (one per file); their LightningModules live in :mod:`credtorch.nn.lightning`."""

from credtorch.nn.grid_vae import (DEFAULT_CHECKPOINT, GridVAE, GridVAEConfig, load_grid_vae,
                                   read_grid_vae_config, save_grid_vae)

__all__ = ["GridVAE", "GridVAEConfig", "DEFAULT_CHECKPOINT", "load_grid_vae", "read_grid_vae_config",
           "save_grid_vae"]
