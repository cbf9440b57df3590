"""Train the grid VAE of environment design on generated terrain maps and export the checkpoint.

    python train/train_grid_vae.py                               # the shipped checkpoints/grid_vae
    python train/train_grid_vae.py --n-train 512 --epochs 2 --out-dir /tmp/vae

Maps come from :func:`credtorch.envs.terrain_generator.generate_dataset` (none of the bundled test maps is
used). Training runs :class:`credtorch.nn.lightning.GridVAEModule` under a CPU ``lightning.Trainer``; the
export is ``model.pt`` (the :class:`GridVAE` state_dict) and ``config.json`` (model config, these
arguments, held-out metrics), which :func:`credtorch.nn.grid_vae.load_grid_vae` reads.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset

from credtorch.envs.terrain_generator import generate_dataset
from credtorch.nn.grid_vae import DEFAULT_CHECKPOINT, GridVAEConfig, save_grid_vae
from credtorch.nn.lightning import GridVAEModule
from credtorch.nn.lightning.callbacks import EpochHistory

_DEFAULT_CONFIG = GridVAEConfig()


@dataclass
class Args:
    out_dir: Path = field(default=DEFAULT_CHECKPOINT, metadata={"help": "where model.pt and config.json go"})
    seed: int = field(default=0, metadata={"help": "seeds the map generators, the weights and the batch order"})
    n_train: int = field(default=20_000, metadata={"help": "number of generated training maps"})
    n_val: int = field(default=2_000, metadata={"help": "number of generated held-out maps (metrics)"})
    epochs: int = field(default=20, metadata={"help": "passes over the training maps"})
    batch_size: int = field(default=64, metadata={"help": "maps per optimiser step"})
    lr: float = field(default=2e-3, metadata={"help": "Adam learning rate (cosine-annealed to 0)"})
    beta: float = field(default=1.0, metadata={"help": "weight of the KL term (1: the plain VAE bound)"})
    kl_warmup_steps: int = field(default=0, metadata={"help": "steps over which the KL weight ramps up from 0"})
    latent_dim: int = field(default=_DEFAULT_CONFIG.latent_dim, metadata={"help": "dimension of z"})
    channels: tuple[int, int, int] = field(default=_DEFAULT_CONFIG.channels,
                                           metadata={"help": "encoder conv widths at full, 1/2, 1/4 resolution"})
    hidden: int = field(default=_DEFAULT_CONFIG.hidden, metadata={"help": "width of the encoder's dense layer"})
    decoder_channels: int = field(default=_DEFAULT_CONFIG.decoder_channels,
                                  metadata={"help": "width of the decoder's convolutions"})
    decoder_layers: int = field(default=_DEFAULT_CONFIG.decoder_layers,
                                metadata={"help": "number of 3x3 convolutions in the decoder"})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (1 is fastest for this small net)"})
    progress_bar: bool = field(default=False, metadata={"help": "show Lightning's progress bar"})
    quiet: bool = field(default=False, metadata={"help": "print nothing"})

    @classmethod
    def parse(cls, argv: list[str] | None = None) -> "Args":
        p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        for f in fields(cls):
            flag = "--" + f.name.replace("_", "-")
            if f.type in ("bool", bool):
                p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                               help=f.metadata["help"])
            elif f.name == "channels":
                p.add_argument(flag, type=int, nargs=3, default=f.default, help=f.metadata["help"])
            else:
                kind = {"Path": Path, "int": int, "float": float}[str(f.type)]
                p.add_argument(flag, type=kind, default=f.default, help=f.metadata["help"])
        ns = vars(p.parse_args(argv))
        ns["channels"] = tuple(ns["channels"])
        return cls(**ns)


def main(argv: list[str] | None = None, args: Args | None = None) -> dict[str, Any]:
    """Train and export; returns ``{"out_dir", "initial", "final", "history", "train_time_s"}``."""
    a = args if args is not None else Args.parse(argv)
    torch.set_num_threads(a.threads)

    # -- seeding: one block; every random component below takes a generator derived from a.seed ------
    L.seed_everything(a.seed, workers=True, verbose=False)
    train_seed, val_seed, loader_seed = (int(s) for s in np.random.SeedSequence(a.seed).generate_state(3))
    loader_gen = torch.Generator().manual_seed(loader_seed)

    train_maps = torch.from_numpy(generate_dataset(a.n_train, seed=train_seed))  # [N, H, W]
    val_maps = torch.from_numpy(generate_dataset(a.n_val, seed=val_seed))  # [N_val, H, W]
    config = GridVAEConfig(height=train_maps.shape[1], width=train_maps.shape[2], latent_dim=a.latent_dim,
                           channels=a.channels, hidden=a.hidden, decoder_channels=a.decoder_channels,
                           decoder_layers=a.decoder_layers)
    module = GridVAEModule(config, beta=a.beta, lr=a.lr, kl_warmup_steps=a.kl_warmup_steps)
    initial = module.evaluate(val_maps)

    train_loader = DataLoader(TensorDataset(train_maps), batch_size=a.batch_size, shuffle=True,
                              generator=loader_gen, drop_last=True)
    val_loader = DataLoader(TensorDataset(val_maps), batch_size=1024)
    history = EpochHistory(("train/loss", "val/loss", "val/kl", "val/acc"), a.quiet)
    trainer = L.Trainer(accelerator="cpu", devices=1, max_epochs=a.epochs, logger=False,
                        enable_checkpointing=False, enable_progress_bar=a.progress_bar,
                        enable_model_summary=False, num_sanity_val_steps=0, callbacks=[history])
    start = time.perf_counter()
    trainer.fit(module, train_loader, val_loader)
    train_time = time.perf_counter() - start

    final = module.evaluate(val_maps)
    counts = torch.bincount(train_maps.flatten(), minlength=config.num_terrains).double()
    final["majority_class_acc"] = float((val_maps == counts.argmax()).double().mean())
    vae = module.vae.eval()
    n_params = sum(p.numel() for p in vae.parameters())
    training = {k: (str(v) if isinstance(v, Path) else (list(v) if isinstance(v, tuple) else v))
                for k, v in asdict(a).items() if k not in ("out_dir", "quiet", "progress_bar")}
    save_grid_vae(vae, a.out_dir, extra={
        "training": training,
        "metrics": {"held_out": final, "held_out_maps": a.n_val, "train_time_s": round(train_time, 1),
                    "parameters": n_params,
                    "note": "held_out: z = mu; acc = per-cell argmax reconstruction accuracy; "
                            "recon = cross-entropy summed over cells, nats per map; kl in nats per map"},
        "versions": {"torch": torch.__version__, "lightning": L.__version__},
    })
    if not a.quiet:
        print(json.dumps({"out_dir": str(a.out_dir), "train_time_s": round(train_time, 1),
                          "parameters": n_params, "held_out": final}, indent=1))
    return {"out_dir": Path(a.out_dir), "initial": initial, "final": final, "history": history.epochs,
            "train_time_s": train_time}


if __name__ == "__main__":
    main()
