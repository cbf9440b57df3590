"""The grid VAE of environment design: terrain generator, network, Lightning module, train script, checkpoint."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from credtorch.envs import TERRAINS, GridWorld
from credtorch.envs.terrain_generator import generate_dataset, generate_terrain
from credtorch.errors import CredError
from credtorch.nn import DEFAULT_CHECKPOINT, GridVAE, GridVAEConfig, load_grid_vae, save_grid_vae
from credtorch.nn.lightning import GridVAEModule

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


def _train_script():
    spec = importlib.util.spec_from_file_location("train_grid_vae", REPO / "train" / "train_grid_vae.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


# -- terrain generator -----------------------------------------------------------------------------------
def test_generator_is_deterministic_and_valid():
    a, b = generate_dataset(64, seed=3), generate_dataset(64, seed=3)
    assert a.shape == (64, 15, 15) and a.dtype == np.int64
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, generate_dataset(64, seed=4))
    assert a.min() >= 0 and a.max() < len(TERRAINS)
    # one explicit generator, no global state: the same generator state gives the same map
    np.random.seed(0)
    m1 = generate_terrain(np.random.default_rng(11))
    np.random.seed(1)
    np.testing.assert_array_equal(m1, generate_terrain(np.random.default_rng(11)))
    # every map is a valid GridWorld with brick on it; nearly every map has all four terrains
    for t in a[:8]:
        GridWorld("generated", t, (0, 0), (14, 14))
    present = np.stack([(a == k).any(axis=(1, 2)) for k in range(len(TERRAINS))], axis=1)  # [N, 4]
    assert present[:, TERRAINS.index("brick")].all()
    assert present.all(axis=1).mean() >= 0.95
    # roads have gravel verges: every 4-neighbour of a brick cell is brick or gravel
    brick = a == TERRAINS.index("brick")
    padded = np.pad(a, ((0, 0), (1, 1), (1, 1)), constant_values=TERRAINS.index("gravel"))
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        neighbour = padded[:, 1 + dr:16 + dr, 1 + dc:16 + dc]
        assert np.isin(neighbour[brick], [TERRAINS.index("brick"), TERRAINS.index("gravel")]).all()
    assert generate_terrain(np.random.default_rng(0), shape=(9, 12)).shape == (9, 12)


# -- network ---------------------------------------------------------------------------------------------
def test_grid_vae_shapes_and_config_round_trip():
    cfg = GridVAEConfig(height=9, width=12, channels=(8, 8, 8), hidden=16, decoder_channels=8,
                        decoder_layers=2)
    vae = GridVAE(cfg).eval()
    terrain = torch.randint(0, 4, (3, 9, 12))
    logits, mu, logvar = vae(terrain)
    assert logits.shape == (3, 4, 9, 12) and mu.shape == logvar.shape == (3, 5)
    assert torch.equal(vae(vae.one_hot(terrain))[0], logits)  # long and one-hot inputs agree
    assert torch.equal(logits, vae.decode(mu))  # eval mode decodes z = mu
    out = vae.decode_terrain(torch.zeros(2, 5))
    assert out.shape == (2, 9, 12) and out.dtype == torch.long
    assert GridVAEConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_load_grid_vae_errors(tmp_path):
    with pytest.raises(CredError, match="config.json"):
        load_grid_vae(tmp_path / "nowhere")
    vae = GridVAE(GridVAEConfig(channels=(4, 4, 4), hidden=8, decoder_channels=4, decoder_layers=1))
    save_grid_vae(vae, tmp_path / "ok")
    (tmp_path / "ok" / "model.pt").write_bytes(b"not a torch file")
    with pytest.raises(CredError, match="model.pt"):
        load_grid_vae(tmp_path / "ok")
    save_grid_vae(vae, tmp_path / "mismatch")
    cfg = json.loads((tmp_path / "mismatch" / "config.json").read_text())
    cfg["model"]["hidden"] = 9
    (tmp_path / "mismatch" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CredError, match="do not fit"):
        load_grid_vae(tmp_path / "mismatch")
    (tmp_path / "mismatch" / "config.json").write_text("{")
    with pytest.raises(CredError, match="not valid JSON"):
        load_grid_vae(tmp_path / "mismatch")


# -- Lightning module ------------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:You defined a `validation_step` but have no `val_dataloader`")
def test_lightning_module_checkpoint_round_trip(tmp_path):
    L.seed_everything(0, verbose=False)
    maps = torch.from_numpy(generate_dataset(64, seed=5))
    module = GridVAEModule(GridVAEConfig(channels=(8, 16, 16), hidden=32, decoder_channels=8), beta=0.5, lr=1e-3,
                           kl_warmup_steps=4)
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=6, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, DataLoader(TensorDataset(maps), batch_size=16, shuffle=True,
                                   generator=torch.Generator().manual_seed(0)))
    assert trainer.global_step == 6
    path = tmp_path / "vae.ckpt"
    trainer.save_checkpoint(path)
    reloaded = GridVAEModule.load_from_checkpoint(path, weights_only=True)
    assert reloaded.hparams.beta == 0.5 and reloaded.vae.config == module.vae.config
    z = torch.randn(4, 5, generator=torch.Generator().manual_seed(1))
    module.eval(), reloaded.eval()
    with torch.no_grad():
        assert torch.equal(module.vae.decode(z), reloaded.vae.decode(z))
        assert torch.equal(module.vae(maps[:4])[0], reloaded.vae(maps[:4])[0])


# -- train script end to end -----------------------------------------------------------------------------
def test_train_script_tiny_budget_and_export_round_trip(tmp_path):
    script = _train_script()
    out = tmp_path / "vae"
    result = script.main(["--out-dir", str(out), "--n-train", "512", "--n-val", "256", "--epochs", "14",
                          "--batch-size", "16", "--lr", "3e-3", "--channels", "16", "32", "32",
                          "--hidden", "64", "--decoder-channels", "16", "--quiet"])
    initial, final = result["initial"], result["final"]
    # What holds for any correct kernel: training first sits on a plateau (predicting each terrain's
    # frequency, loss ~292) and leaves it after a number of epochs that depends on the last bits of the
    # CPU's float32 kernels (epoch 5 with AVX2/AVX-512, epoch 7 with ATEN_CPU_CAPABILITY=default). 8 epochs
    # ended on either side of the escape (0.80 or 0.92 of the initial loss); 14 end well past it on every
    # kernel (0.64-0.66, accuracy 0.66 against 0.34 for always guessing the commonest terrain).
    assert final["loss"] < 0.85 * initial["loss"]
    losses = [row["train/loss"] for row in result["history"]]
    assert len(losses) == 14 and losses[-1] < losses[0]
    assert final["acc"] > final["majority_class_acc"] + 0.1

    meta = json.loads((out / "config.json").read_text())
    assert meta["training"]["n_train"] == 512
    assert meta["metrics"]["held_out"]["acc"] == pytest.approx(final["acc"])
    vae = load_grid_vae(out)
    assert not vae.training
    # same decode as a second load, and as the weights saved by the script
    z = torch.randn(8, 5, generator=torch.Generator().manual_seed(2))
    again = load_grid_vae(out)
    assert torch.equal(vae.decode(z), again.decode(z))
    state = torch.load(out / "model.pt", weights_only=True)
    assert all(torch.equal(state[k], v) for k, v in vae.state_dict().items())


# -- shipped checkpoint ----------------------------------------------------------------------------------
@pytest.mark.skipif(not (DEFAULT_CHECKPOINT / "model.pt").is_file(), reason="no shipped checkpoint")
def test_shipped_checkpoint_loads_and_decodes():
    vae = load_grid_vae()
    assert vae.config.latent_dim == 5 and (vae.config.height, vae.config.width) == (15, 15)
    terrain = vae.decode_terrain(torch.zeros(1, vae.config.latent_dim))
    assert terrain.shape == (1, 15, 15)
    assert terrain.min() >= 0 and terrain.max() < len(TERRAINS)
    GridWorld("decoded", terrain[0].numpy(), (0, 0), (14, 14))
    meta = json.loads((DEFAULT_CHECKPOINT / "config.json").read_text())
    assert meta["metrics"]["held_out"]["acc"] > 0.8
    assert (DEFAULT_CHECKPOINT / "model.pt").stat().st_size < 2_000_000
    # decoding is a deterministic function of z, and maps of the training distribution reconstruct well
    z = torch.randn(16, vae.config.latent_dim, generator=torch.Generator().manual_seed(0))
    assert torch.equal(vae.decode_terrain(z), vae.decode_terrain(z))
    maps = torch.from_numpy(generate_dataset(128, seed=12345))
    with torch.no_grad():
        acc = (vae(maps)[0].argmax(1) == maps).double().mean()
    assert acc > 0.75
