"""Training of the :class:`~credtorch.nn.grid_vae.GridVAE`: loss, metrics and optimiser.

The loss is the negative evidence lower bound of a beta-VAE, per map, averaged over the batch::

    loss = sum_cells CE(logits, terrain) + beta_t * KL(N(mu, diag(exp(logvar))) || N(0, I))

``beta`` weighs the KL term: ``beta = 1`` is the plain VAE bound, whose aggregate posterior matches the
prior ``N(0, I)`` that environment design samples and searches; ``beta < 1`` buys sharper reconstructions
for a latent space that fills the prior less evenly. ``beta_t`` ramps linearly from 0 to ``beta`` over the
first ``kl_warmup_steps`` optimiser steps (0: no ramp), which keeps the latent from collapsing early.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import Tensor

from credtorch.nn.grid_vae import GridVAE, GridVAEConfig


class GridVAEModule(L.LightningModule):
    """Owns a :class:`GridVAE` (built from its config) and trains it with Adam on the loss above.

    Batches are ``[B, H, W]`` long terrain maps (or a one-element tuple/list of one, as a
    ``TensorDataset`` yields). Logged: ``{train,val}/loss``, ``/recon`` (cross-entropy summed over
    cells), ``/kl``, ``/acc`` (fraction of cells whose argmax terrain is right; ``val`` decodes ``z = mu``).
    ``save_hyperparameters`` stores the config as a plain dict, so a Lightning checkpoint rebuilds the
    model with ``GridVAEModule.load_from_checkpoint(path)``.

    Args:
        config: the network's sizes (a :class:`GridVAEConfig` or its ``to_dict()``).
        beta: weight of the KL term.
        lr: Adam learning rate.
        kl_warmup_steps: steps over which the KL weight ramps from 0 to ``beta``.
        cosine: anneal the learning rate to 0 along a cosine over the trainer's planned steps.
    """

    def __init__(self, config: GridVAEConfig | dict[str, Any] = GridVAEConfig(), beta: float = 1.0,
                 lr: float = 2e-3, kl_warmup_steps: int = 0, cosine: bool = True) -> None:
        super().__init__()
        if isinstance(config, dict):
            config = GridVAEConfig.from_dict(config)
        if beta < 0 or lr <= 0 or kl_warmup_steps < 0:
            raise ValueError(f"need beta >= 0, lr > 0, kl_warmup_steps >= 0; got {beta}, {lr}, "
                             f"{kl_warmup_steps}")
        self.save_hyperparameters({"config": config.to_dict(), "beta": float(beta), "lr": float(lr),
                                   "kl_warmup_steps": int(kl_warmup_steps), "cosine": bool(cosine)})
        self.vae = GridVAE(config)

    # -- loss and metrics ------------------------------------------------------------------------------
    def kl_weight(self) -> float:
        """``beta_t`` at the current global step."""
        beta, warm = self.hparams.beta, self.hparams.kl_warmup_steps
        return beta if warm == 0 else beta * min(1.0, self.global_step / warm)

    def losses(self, terrain: Tensor, kl_weight: float | None = None) -> dict[str, Tensor]:
        """Loss terms and accuracy on a batch of maps ``[B, H, W]`` (sampled ``z`` in training mode)."""
        logits, mu, logvar = self.vae(terrain)  # [B, T, H, W], [B, L], [B, L]
        B = terrain.shape[0]
        recon = torch.nn.functional.cross_entropy(logits, terrain, reduction="sum") / B
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(dim=1).mean()
        w = self.kl_weight() if kl_weight is None else kl_weight
        acc = (logits.argmax(dim=1) == terrain).float().mean()
        return {"loss": recon + w * kl, "recon": recon, "kl": kl, "acc": acc}

    @torch.no_grad()
    def evaluate(self, terrain: Tensor, batch_size: int = 1024) -> dict[str, float]:
        """Held-out metrics with ``z = mu`` and the full KL weight ``beta``, averaged over ``terrain`` ``[N, H, W]``."""
        was_training = self.vae.training
        self.vae.eval()
        totals: dict[str, float] = {}
        for i in range(0, terrain.shape[0], batch_size):
            part = terrain[i:i + batch_size]
            for k, v in self.losses(part, kl_weight=self.hparams.beta).items():
                totals[k] = totals.get(k, 0.0) + float(v) * part.shape[0]
        self.vae.train(was_training)
        return {k: v / terrain.shape[0] for k, v in totals.items()}

    # -- Lightning hooks -------------------------------------------------------------------------------
    @staticmethod
    def _terrain(batch: Tensor | tuple | list) -> Tensor:
        return batch[0] if isinstance(batch, (tuple, list)) else batch

    def training_step(self, batch: Tensor | tuple | list, batch_idx: int) -> Tensor:
        out = self.losses(self._terrain(batch))
        self.log_dict({f"train/{k}": v for k, v in out.items() if k != "loss"}, on_step=False,
                      on_epoch=True)
        self.log("train/loss", out["loss"], on_step=False, on_epoch=True, prog_bar=True)
        return out["loss"]

    def validation_step(self, batch: Tensor | tuple | list, batch_idx: int) -> None:
        out = self.losses(self._terrain(batch), kl_weight=self.hparams.beta)
        self.log_dict({f"val/{k}": v for k, v in out.items() if k != "acc"}, on_step=False,
                      on_epoch=True)
        self.log("val/acc", out["acc"], on_step=False, on_epoch=True, prog_bar=True)

    def configure_optimizers(self) -> Any:
        opt = torch.optim.Adam(self.vae.parameters(), lr=self.hparams.lr)
        if not self.hparams.cosine:
            return opt
        total = max(1, int(self.trainer.estimated_stepping_batches))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
