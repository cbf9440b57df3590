"""Does a better grid VAE make a better design space? Reconstruction and design quality of two checkpoints.

    python train/train_grid_vae.py --latent-dim 8 --beta 0.5 --epochs 30 --out-dir /tmp/vae_l8b05
    python -m evaluate.design --part grid_vae --candidate /tmp/vae_l8b05 --out results/design/grid_vae

For the shipped grid VAE (``checkpoints/grid_vae``, CRED's and MBP+ED's GridWorld design space) and a
candidate, on the same held-out generated maps (the training script's held-out split of seed 0, which
neither saw in training when both were trained with ``--seed 0``):

* **reconstruction**: per-cell accuracy of ``argmax decode(mu(x))``, and each terrain's recall (share of
  its cells reconstructed as it) and precision;
* **design**: :func:`credtorch.study.grid_screen.screen` with the ``vae`` space decoded by each checkpoint: CR's
  counterfactual weights planned exactly in ``--maps`` uniform points of the latent box, at the beliefs
  of the first ``--users`` users of the tuning seed 7 after 3 and 10 random answers; the best pair's
  information gain over the maps, beside RR's query on the training map.

A design space limits design if a better one raises the best gain reachable in it; reconstruction alone
does not say that. Every trajectory (RR's walks, CR's routes) is capped at the trajectory horizon
``--horizon`` (default ``2e``, 56 moves on the 15 x 15 maps; ``results/grid_vae_candidate/`` ran RR's walks
to ``S-1``, 224 moves), recorded in the output. Writes ``<out>/report.json`` and ``report.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from credtorch.study.grid_screen import screen

ROOT = Path(__file__).resolve().parents[2]


def held_out_maps(n: int = 2000, seed: int = 0) -> torch.Tensor:
    """The held-out maps of ``train/train_grid_vae.py --seed seed --n-val n``. ``[n, H, W]`` long."""
    from credtorch.envs.terrain_generator import generate_dataset

    val_seed = int(np.random.SeedSequence(seed).generate_state(3)[1])
    return torch.from_numpy(generate_dataset(n, seed=val_seed))


def reconstruction(vae, maps: torch.Tensor) -> dict:
    """Accuracy and per-terrain recall / precision of ``argmax decode(mu(x))`` on ``maps`` ``[n, H, W]``."""
    from credtorch.envs.gridworld import TERRAINS

    with torch.no_grad():
        mu, _ = vae.encode(vae.one_hot(maps))
        rec = vae.decode_terrain(mu)  # [n, H, W]
    out = {"accuracy": float((rec == maps).double().mean()), "recall": {}, "precision": {}}
    for k, name in enumerate(TERRAINS):
        true, pred = maps == k, rec == k
        out["recall"][name] = float((true & pred).sum() / true.sum().clamp(min=1))
        out["precision"][name] = float((true & pred).sum() / pred.sum().clamp(min=1))
    return out


def markdown(res: dict) -> str:
    from credtorch.envs.gridworld import TERRAINS

    names = list(res["checkpoints"])
    lines = ["Grid VAE: reconstruction on the training script's 2,000 held-out maps (seed 0) and the best exact CR "
             f"gain over {res['maps']} points of each latent box (users 0-{res['users'] - 1} of seed {res['seed']}; "
             f"trajectory horizon {res.get('horizon', {}).get('rule', 'S-1')}, "
             + ", ".join(f"{v} moves on {m}" for m, v in res.get("horizon", {}).get("moves", {}).items())
             + f"; beliefs made with {res.get('belief_horizon', 'S-1')} walks)",
             "", "| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key in ("latent_dim", "beta"):
        lines.append(f"| {key} | " + " | ".join(str(res["checkpoints"][n][key]) for n in names) + " |")
    lines.append("| cell accuracy | " + " | ".join(f"{res['checkpoints'][n]['reconstruction']['accuracy']:.3f}"
                                                  for n in names) + " |")
    for t in TERRAINS:
        lines.append(f"| {t} recall / precision | " + " | ".join(
            f"{res['checkpoints'][n]['reconstruction']['recall'][t]:.3f} / "
            f"{res['checkpoints'][n]['reconstruction']['precision'][t]:.3f}" for n in names) + " |")
    for k in map(str, res["answers"]):
        for u in range(res["users"]):
            lines.append(f"| best gain after {k}, user {u} (RR {res['rr'][k][u]:.3f}) | " + " | ".join(
                f"{res['checkpoints'][n]['best'][k][u]:.3f} (|psi| {res['checkpoints'][n]['best_size'][k][u]:.0f})"
                for n in names) + " |")
        lines.append(f"| best gain after {k}, mean (RR {np.mean(res['rr'][k]):.3f}) | " + " | ".join(
            f"{np.mean(res['checkpoints'][n]['best'][k]):.3f}" for n in names) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    from credtorch.errors import CredError
    from credtorch.nn.grid_vae import DEFAULT_CHECKPOINT, load_grid_vae, read_grid_vae_config
    from credtorch.planning.horizon import DEFAULT_HORIZON

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--candidate", type=Path, required=True, help="a grid VAE checkpoint folder")
    p.add_argument("--users", type=int, default=3)
    p.add_argument("--maps", type=int, default=1024)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--horizon", default=DEFAULT_HORIZON,
                   help="trajectory horizon of every trajectory (credtorch.planning.horizon; default 2e)")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        vaes = {"shipped": (DEFAULT_CHECKPOINT, load_grid_vae(DEFAULT_CHECKPOINT)),
                "candidate": (a.candidate, load_grid_vae(a.candidate))}
    except CredError as e:
        print(f"grid_vae_candidate: {e}", file=sys.stderr)
        raise SystemExit(2)
    maps = held_out_maps()
    res = {"users": a.users, "maps": a.maps, "seed": a.seed, "answers": [3, 10], "checkpoints": {}}
    for name, (path, vae) in vaes.items():
        training = read_grid_vae_config(path).get("training", {})
        sc = screen(a.users, a.maps, a.seed, spaces=("vae",), vae_dir=path, horizon=a.horizon)
        res["rr"], res["horizon"], res["belief_horizon"] = sc["rr"], sc["horizon"], sc["belief_horizon"]
        res["checkpoints"][name] = {
            "path": str(path), "latent_dim": vae.config.latent_dim, "beta": training.get("beta"),
            "reconstruction": reconstruction(vae, maps),
            "best": {k: v["vae"] for k, v in sc["best"].items()},
            "best_size": {k: v["vae"] for k, v in sc["best_size"].items()}}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "report.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "report.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
