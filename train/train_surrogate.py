"""Train the differentiable planner surrogate of a design space on exact routes, and export it.

    python train/train_surrogate.py --space street_params      # the shipped checkpoints/surrogate/street_params
    python train/train_surrogate.py --space grid_vae_latent    # the shipped checkpoints/surrogate/grid_vae_latent
    python train/train_surrogate.py --space street_params --n-train 64 --n-val 16 --epochs 1 --gain-beliefs 1 \\
        --out-dir /tmp/sur                                     # a tiny run

Data (:func:`credtorch.nn.surrogate.route_feature_data`): design points uniform in the space's box, weights
uniform in the unit ball, the exact optimal route's features by value iteration. Training runs
:class:`credtorch.nn.lightning.surrogate_module.SurrogateModule` under a CPU ``lightning.Trainer`` with a
held-out split and early stopping on ``val/rel_mae``; the best epoch is exported.

Held-out metrics written to ``config.json``:

- ``feature_error``: per-feature mean absolute error of ``Phi_hat`` against ``Phi*``, relative to the mean
  ``|Phi*|``, on the validation environments;
- ``gain_rank``: at ``gain_beliefs`` beliefs (synthetic users uniform in the unit ball, each answering 3 and
  10 random (RR) queries on the domain's training map: :func:`credtorch.study.compare.random_answer_beliefs`,
  seeds disjoint from the study seeds), for ``gain_envs`` Sobol environments: the Spearman rank correlation
  of the surrogate's best-pair gain ``F_hat`` with the exact one ``F`` (CR's counterfactual weights, exact
  planning, 5,000 samples), and ``top16_regret``: ``1 - max F over the surrogate's top 16 / max F``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset

from credtorch.nn.lightning.callbacks import EpochHistory, fit_best_epoch
from credtorch.nn.lightning.surrogate_module import SurrogateModule
from credtorch.nn.surrogate import (DEFAULT_CHECKPOINTS, RouteFeatureSurrogate, SurrogateConfig, feature_errors,
                                    flatten_examples, route_feature_data, save_surrogate, spearman)
from credtorch.queries.methods import DESIGN_SPACES, design_space

#: The shipped checkpoints' settings, per design space.
DEFAULTS: dict[str, dict[str, Any]] = {
    "street_params": {"n_train": 96_000, "n_val": 2_000, "epochs": 24},
    "grid_vae_latent": {"n_train": 24_000, "n_val": 1_000, "epochs": 20},
    "street_graph_vae_latent": {"n_train": 48_000, "n_val": 2_000, "epochs": 20},
}


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--space", required=True, choices=tuple(DESIGN_SPACES))
    p.add_argument("--out-dir", type=Path, help="default: checkpoints/surrogate/<space>")
    p.add_argument("--grid-vae", type=Path,
                   help="grid_vae_latent only: the latent space of this grid VAE checkpoint instead of the shipped "
                        "one (needs --out-dir: the shipped surrogate belongs to the shipped VAE)")
    p.add_argument("--seed", type=int, default=0, help="seeds the environments, weights, batch order, beliefs")
    p.add_argument("--n-train", type=int, help="training environments")
    p.add_argument("--n-val", type=int, help="held-out environments")
    p.add_argument("--weights-per-env", type=int, default=16, help="unit-ball weights per environment")
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int, default=2048)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--layers", type=int, default=4)
    p.add_argument("--patience", type=int, default=6, help="early stopping: epochs without a better val/rel_mae")
    p.add_argument("--gain-beliefs", type=int, default=4, help="synthetic users for the gain-rank metric")
    p.add_argument("--gain-envs", type=int, default=256, help="Sobol environments per belief for that metric")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--progress-bar", action="store_true")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    if a.grid_vae is not None and (a.space != "grid_vae_latent" or a.out_dir is None):
        p.error("--grid-vae needs --space grid_vae_latent and its own --out-dir")
    for k, v in DEFAULTS[a.space].items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    if a.out_dir is None:
        a.out_dir = DEFAULT_CHECKPOINTS / a.space
    return a


def gain_rank_metrics(net: RouteFeatureSurrogate, space, domain: str, users: int, envs: int,
                      seed: int) -> dict[str, Any]:
    """The ``gain_rank`` metrics of the module docstring (per belief and their means)."""
    from botorch.utils.sampling import draw_sobol_samples

    from credtorch.belief.belief import sample_unit_ball
    from credtorch.study.compare import random_answer_beliefs, training_map
    from credtorch.queries.counterfactual import Counterfactual
    from credtorch.core.metrics import evenly_spaced
    from credtorch.queries.design import SurrogateDesign, gain_of, ranked_by_gain

    if users < 1:
        return {}
    _, train = training_map(domain)
    g = torch.Generator().manual_seed(seed)
    true_w = sample_unit_ball(users, train.feature_dim, g)
    cr = Counterfactual()
    sd = SurrogateDesign(cr, space, net)
    unit = torch.stack([torch.zeros(space.dim), torch.ones(space.dim)]).to(torch.float64)
    rows = []
    for u in range(users):
        beliefs = random_answer_beliefs(train, true_w[u], seed, u, (3, 10))
        for k, belief in beliefs.items():
            W = cr.counterfactual_weights(belief, g).to(torch.float64)
            U = draw_sobol_samples(unit, n=envs, q=1, seed=seed + 10 * u + k).squeeze(1)
            exact = torch.tensor([gain_of(q) for q in cr.queries_for_weights(belief, sd.environments(U), W)],
                                 dtype=torch.float64)
            with torch.no_grad():
                pred = sd.surrogate_gain(U, W, evenly_spaced(belief.samples, 256).to(torch.float64),
                                         belief.likelihood)
            top = ranked_by_gain(pred)[:16]
            best = float(exact.max())
            rows.append({"user": u, "answers": k, "spearman": spearman(pred, exact),
                         "exact_best": best, "exact_median": float(exact.median()),
                         "top16_regret": (1.0 - float(exact[top].max()) / best) if best > 0 else 0.0})
    finite = [r["spearman"] for r in rows if r["spearman"] == r["spearman"]]
    return {"beliefs": rows, "spearman_mean": float(np.mean(finite)) if finite else None,
            "top16_regret_mean": float(np.mean([r["top16_regret"] for r in rows])),
            "envs_per_belief": envs}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train and export; returns ``{"out_dir", "history", "metrics"}``."""
    a = parse(argv)
    torch.set_num_threads(a.threads)
    L.seed_everything(a.seed, workers=True, verbose=False)
    s_train, s_val, s_loader, s_gain = (int(s) for s in np.random.SeedSequence(a.seed).generate_state(4))
    say = (lambda *x, **k: None) if a.quiet else print
    domain = DESIGN_SPACES[a.space]
    space = design_space(domain, name=a.space, grid_vae=a.grid_vae)

    t0 = time.perf_counter()
    train = route_feature_data(space, a.n_train, a.weights_per_env, torch.Generator().manual_seed(s_train))
    val = route_feature_data(space, a.n_val, a.weights_per_env, torch.Generator().manual_seed(s_val))
    data_time = time.perf_counter() - t0
    say(f"{a.n_train} training and {a.n_val} held-out environments x {a.weights_per_env} weights, exact routes "
        f"in {data_time:.0f} s")

    from credtorch.study.compare import training_map

    names = training_map(domain)[1].feature_names
    config = SurrogateConfig(space.dim, len(names), hidden=a.hidden, layers=a.layers, feature_names=tuple(names))
    module = SurrogateModule(config, lr=a.lr)
    module.net.set_target_stats(train["phi"])
    tr, va = TensorDataset(*flatten_examples(train)), TensorDataset(*flatten_examples(val))
    loader = DataLoader(tr, batch_size=a.batch_size, shuffle=True,
                        generator=torch.Generator().manual_seed(s_loader))
    val_loader = DataLoader(va, batch_size=8192)
    history = EpochHistory(("train/loss", "val/rel_mae"), a.quiet, monitor="val/rel_mae")

    train_time = fit_best_epoch(module, loader, val_loader, history, epochs=a.epochs, patience=a.patience,
                                progress_bar=a.progress_bar and not a.quiet)
    net = module.net.eval()

    t2 = time.perf_counter()
    ranks = gain_rank_metrics(net, space, domain, a.gain_beliefs, a.gain_envs, s_gain % (2 ** 31))
    metrics = {"feature_error": feature_errors(net, val), "gain_rank": ranks, "epochs": len(history.epochs),
               "best_epoch": history.best_epoch, "train_time_s": round(train_time, 1),
               "gain_rank_time_s": round(time.perf_counter() - t2, 1),
               "parameters": sum(p.numel() for p in net.parameters())}
    training = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()
                if k not in ("out_dir", "quiet", "progress_bar", "threads")}
    extra = {"training": training,
             "data": {"domain": domain, "train_envs": a.n_train, "held_out_envs": a.n_val,
                      "weights_per_env": a.weights_per_env, "model": "route-cost",
                      "source": "design points uniform in the box, weights uniform in the unit ball, "
                                "value iteration's optimal routes", "seconds": round(data_time, 1)},
             "metrics": metrics,
             "versions": {"torch": torch.__version__, "lightning": L.__version__}}
    save_surrogate(net, space, a.out_dir, extra=extra)
    say(json.dumps({"out_dir": str(a.out_dir), "feature_error": metrics["feature_error"]["relative_mae"],
                    "spearman_mean": ranks.get("spearman_mean"),
                    "top16_regret_mean": ranks.get("top16_regret_mean")}, indent=1))
    return {"out_dir": Path(a.out_dir), "history": history.epochs, "metrics": metrics}


if __name__ == "__main__":
    main()
