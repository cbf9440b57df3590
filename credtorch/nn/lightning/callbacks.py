"""The one training-history callback of the ``train/`` scripts, their one early-stopped fit, and their one
validation pass outside a fit."""

from __future__ import annotations

import time
from typing import Any, Sequence

import lightning as L
from lightning.pytorch.callbacks import EarlyStopping


class EpochHistory(L.Callback):
    """Keeps the epoch means of the logged metrics (``epochs``: one dict per epoch, with ``"epoch"``) and
    prints one line per epoch with the metrics ``show`` (unless ``quiet``).

    With ``monitor``, it also keeps a copy of ``getattr(module, attr)``'s state dict at the epoch with the
    lowest ``monitor`` value (``best_state``, ``best_epoch``, ``best_row``), which the scripts export, since
    early stopping ends ``patience`` epochs past the best. ``on_train_epoch_end`` runs after the epoch's
    validation, so both ``train/`` and ``val/`` epoch means are there.
    """

    def __init__(self, show: Sequence[str] = ("train/loss", "val/loss"), quiet: bool = False,
                 monitor: str | None = None, attr: str = "net") -> None:
        self.show, self.quiet, self.monitor, self.attr = tuple(show), quiet, monitor, attr
        self.epochs: list[dict[str, float]] = []
        self.best_score = float("inf")
        self.best_state: dict[str, Any] | None = None
        self.best_epoch = -1
        self.best_row: dict[str, float] | None = None

    def on_train_epoch_end(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        row = {k: float(v) for k, v in trainer.callback_metrics.items()}
        row["epoch"] = trainer.current_epoch
        self.epochs.append(row)
        if self.monitor is not None and row.get(self.monitor, float("inf")) < self.best_score:
            self.best_score, self.best_epoch, self.best_row = row[self.monitor], row["epoch"], row
            net = getattr(module, self.attr)
            self.best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if not self.quiet:
            cells = "  ".join(f"{k} {row.get(k, float('nan')):.4f}" for k in self.show)
            print(f"epoch {trainer.current_epoch:3d}  {cells}", flush=True)


def fit_best_epoch(module: L.LightningModule, loader, val_loader, history: EpochHistory, *, epochs: int,
                   patience: int, progress_bar: bool, gradient_clip_val: float | None = None) -> float:
    """Fit ``module`` under a deterministic CPU ``lightning.Trainer`` for at most ``epochs``, stopping early
    after ``patience`` epochs without a lower ``history.monitor``, then load the best epoch's state (which
    ``history`` kept) into ``getattr(module, history.attr)``: early stopping ends past the best.
    ``gradient_clip_val``: clip the gradients' global norm to it (Lightning's). Returns the fit's seconds."""
    trainer = L.Trainer(accelerator="cpu", devices=1, max_epochs=epochs, logger=False,
                        enable_checkpointing=False, enable_progress_bar=progress_bar,
                        enable_model_summary=False, num_sanity_val_steps=0, deterministic=True,
                        gradient_clip_val=gradient_clip_val,
                        callbacks=[history, EarlyStopping(history.monitor, patience=patience)])
    t = time.perf_counter()
    trainer.fit(module, loader, val_loader)
    seconds = time.perf_counter() - t
    if history.best_state is not None:
        getattr(module, history.attr).load_state_dict(history.best_state)
    return seconds


def validate(module: L.LightningModule, val_loader) -> dict[str, float]:
    """The epoch means of the ``val/`` metrics ``module`` logs on ``val_loader``, without training (a
    deterministic CPU ``lightning.Trainer``; no callbacks, no progress bar): e.g. a first stage's network on
    a second stage's validation split."""
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, deterministic=True)
    (row,) = trainer.validate(module, val_loader, verbose=False)
    return {k: float(v) for k, v in sorted(row.items()) if k.startswith("val/")}
