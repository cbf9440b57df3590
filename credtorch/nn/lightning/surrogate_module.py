"""Training of the :class:`~credtorch.nn.surrogate.RouteFeatureSurrogate`: loss, metrics and optimiser.

The loss is the Huber (smooth L1, ``beta = 1``) distance between the network's output and the exact route
features in standard units, ``(Phi* - mean) / std`` per feature, averaged over rows and features: the
targets jump where the optimal route switches, and the Huber loss keeps the rare large jumps from
dominating the fit. Logged: ``{train,val}/loss`` and ``val/rel_mae`` (mean absolute error per feature,
relative to the mean ``|Phi*|``, averaged over features; the early-stopping metric).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import Tensor

from credtorch.nn.surrogate import RouteFeatureSurrogate, SurrogateConfig


class SurrogateModule(L.LightningModule):
    """Owns a :class:`RouteFeatureSurrogate` and trains it with AdamW (cosine-annealed learning rate).

    Batches are ``(u [B, d], w [B, D], phi [B, D])`` float32 (a ``TensorDataset`` of
    :func:`credtorch.nn.surrogate.flatten_examples`). Set the network's target statistics from the
    training targets (:meth:`RouteFeatureSurrogate.set_target_stats`) before fitting.
    """

    def __init__(self, config: SurrogateConfig | dict[str, Any], lr: float = 2e-3, weight_decay: float = 1e-5,
                 cosine: bool = True) -> None:
        super().__init__()
        if isinstance(config, dict):
            config = SurrogateConfig.from_dict(config)
        if lr <= 0 or weight_decay < 0:
            raise ValueError(f"need lr > 0 and weight_decay >= 0, got {lr}, {weight_decay}")
        self.save_hyperparameters({"config": config.to_dict(), "lr": float(lr),
                                   "weight_decay": float(weight_decay), "cosine": bool(cosine)})
        self.net = RouteFeatureSurrogate(config)

    def loss(self, u: Tensor, w: Tensor, phi: Tensor) -> Tensor:
        target = (phi - self.net.target_mean) / self.net.target_std
        return torch.nn.functional.smooth_l1_loss(self.net.normalised(u, w), target)

    def training_step(self, batch, batch_idx: int) -> Tensor:
        loss = self.loss(*batch)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True)
        return loss

    def validation_step(self, batch, batch_idx: int) -> None:
        u, w, phi = batch
        self.log("val/loss", self.loss(u, w, phi), on_step=False, on_epoch=True)
        rel = (self.net(u, w) - phi).abs().mean(0) / phi.abs().mean(0).clamp_min(1e-9)
        self.log("val/rel_mae", rel.mean(), on_step=False, on_epoch=True, prog_bar=True)

    def configure_optimizers(self) -> Any:
        opt = torch.optim.AdamW(self.net.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        if not self.hparams.cosine:
            return opt
        total = max(1, int(self.trainer.estimated_stepping_batches))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
