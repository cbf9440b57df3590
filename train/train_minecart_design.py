"""Train the layout-conditioned meta-policy of minecart's design space and export it with its quality.

    python train/train_minecart_design.py                    # checkpoints/mo_policy/minecart-deterministic-v0-yields
    python train/train_minecart_design.py --layouts 2 --weights 3 --steps 100 --rounds 1 --dagger-weights 8 \
        --dagger-new 30 --quality-layouts 1 --out-dir /tmp/mcd          # a tiny run

The network (:class:`credtorch.nn.mo_q_network.WeightConditionedQ` with a Deep Sets layout encoder of the
five mines) is distilled from the search's exact labels under any mine yields
(:class:`credtorch.nn.plan_labels.LayoutPlanLabels`, :class:`credtorch.nn.lightning.plan_distillation.
LayoutPlanDistillation`):

1. states: the search policy's episodes (each state's plan table with the remainders of the reset state's
   plans through it, :func:`credtorch.nn.plan_labels.plan_remainders`) in ``--layouts`` layouts (the default one and random ones from the
   design box) for ``--weights`` weights each (the three corners and Dirichlet(1) draws), and every state one
   move off them (:func:`credtorch.nn.plan_labels.layout_expert`, :func:`~credtorch.nn.plan_labels.
   layout_off_states`); each distinct motion's plan table is searched once, on ``--workers`` processes;
2. ``--steps`` updates, each batch labelled under the layouts its states were visited in or under fresh
   uniform layouts;
3. ``--rounds`` of DAgger: the network runs in fresh random layouts for random weights (half greedy, half with
   15 % random moves); the states it visits are labelled and added, and the network is trained again.

Quality (:func:`credtorch.study.front.layout_quality`): 20 random layouts (seed 2027, never
trained on) x 20 random weights each, every greedy episode of the network alone run in MO-Gymnasium against
the layout's exact front, and the same episodes as a checked layout serves them (the exact plan where the
network misses); and on the default layout the 100 quality weights against MO-Gymnasium's own front. Both
go to ``config.json`` and ``quality.json`` (``--quality-only`` measures a checkpoint again).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import lightning as L
import numpy as np
import torch

#: Settings of the shipped checkpoint.
LAYOUTS, WEIGHTS, STEPS, ROUNDS = 32, 40, 15000, 2
#: DAgger: fresh layouts and weights per round, moves kept per episode, most new states per round.
DAGGER_LAYOUTS, DAGGER_WEIGHTS, DAGGER_EPSILON, DAGGER_MOVES, DAGGER_NEW = 32, 256, 0.15, 60, 3000

_SIM = None


def _tables(states: list) -> list:
    """Worker: the plan tables of ``states`` (one simulator per process)."""
    global _SIM
    from credtorch.nn.plan_labels import plan_table
    from credtorch.planning.minecart_search import MinecartSimulator

    if _SIM is None:
        _SIM = MinecartSimulator()
    return [plan_table(_SIM, s) for s in states]


class TableFiller:
    """``fill(states)``: the missing plan tables of ``states`` (by motion), on a pool of ``workers``."""

    def __init__(self, tables: dict, workers: int, extras: dict) -> None:
        from credtorch.planning.minecart_search import MinecartSimulator

        self.tables, self.workers, self.extras = tables, workers, extras
        self.pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
        self.sim = MinecartSimulator()
        self.searched = 0

    def __call__(self, states: list) -> None:
        from credtorch.planning.minecart_search import motion_key

        todo, keys = [], set()
        for s in states:
            k = motion_key(s)
            if k not in self.tables and k not in keys:
                keys.add(k)
                todo.append(s)
        if not todo:
            return
        if self.pool is None or len(todo) < 2 * self.workers:
            out = _tables(todo)
        else:
            chunks = [todo[i::self.workers] for i in range(self.workers)]
            parts = self.pool.map(_tables, chunks)
            out = [None] * len(todo)
            for i, part in enumerate(parts):
                out[i::self.workers] = part
        from credtorch.nn.plan_labels import with_remainders

        for s, t in zip(todo, out):
            k = motion_key(s)
            self.tables[k] = with_remainders(t, self.extras.get(k, []))
        self.searched += len(todo)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()


def _fit(module, steps: int) -> float:
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    trainer = L.Trainer(max_steps=steps, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, gradient_clip_val=module.cfg.max_grad_norm,
                        accelerator="cpu", devices=1)
    t0 = time.perf_counter()
    trainer.fit(module)
    return time.perf_counter() - t0


def train(layouts: int, weights: int, steps: int, rounds: int, seed: int, workers: int, width: int = 256,
          dagger_weights: int = DAGGER_WEIGHTS, dagger_new: int = DAGGER_NEW, verbose: bool = True):
    """The network and its training record (module docstring)."""
    from credtorch.envs.minecart_design import ENV_ID, MINES, ORES, YIELD_RANGE, default_yields, make_designed
    from credtorch.nn.lightning.plan_distillation import DistillConfig, LayoutPlanDistillation
    from credtorch.nn.mo_q_network import MOQConfig
    from credtorch.learned.minecart_design import ARRIVALS
    from credtorch.nn.plan_labels import (LayoutPlanLabels, layout_expert, layout_off_states, layout_rows,
                                          layout_visited, plan_remainders, state_key)
    from credtorch.planning.minecart_search import MinecartSimulator, plans_from

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed + 104729)
    Y = [default_yields()] + [rng.uniform(*YIELD_RANGE, size=(MINES, ORES)) for _ in range(layouts - 1)]
    sims = [MinecartSimulator(make_designed(y)) for y in Y]
    corners = 0.98 * np.eye(3) + 0.02 / 3
    W = np.concatenate([corners, rng.dirichlet(np.ones(3), max(0, weights - 3))])[:weights]
    base = MinecartSimulator()
    extras = plan_remainders(base, plans_from(base, base.reset(), arrivals=ARRIVALS, every_load=True))
    tables: dict = {}
    fill = TableFiller(tables, workers, extras)
    visited, _, done = layout_expert(sims, Y, W, tables, fill)
    known = {(state_key(s), l) for l, s in visited}
    off = layout_off_states(sims, visited, known)
    fill([s for _, s in off])
    items = visited + off
    rows = layout_rows(sims, items, tables)
    data = LayoutPlanLabels.build(rows, [(state_key(s), l) for l, s in items], [Y[l] for l, _ in items])
    data.core = sum(1 for r in rows[:len(visited)] if r[2][0])
    label_seconds = time.perf_counter() - t0
    if verbose:
        print(f"{len(visited)} states on the search policy's episodes ({int(done.sum())} of {done.size} home), "
              f"{len(off)} one move off; {len(tables)} plan tables searched in {label_seconds:.0f} s", flush=True)
    mine_xy = tuple(tuple(float(v) for v in m.pos) for m in sims[0].u.mines)
    obs = data.obs
    cfg_net = MOQConfig(7, 6, 3, width, 3, ENV_ID,
                        tuple(float(v) for v in obs.mean(0)), tuple(float(v) for v in obs.std(0).clamp_min(1e-3)),
                        layout_items=MINES, layout_item_dim=ORES, item_features=mine_xy,
                        layout_scale=float(YIELD_RANGE[1]), layout_width=64)
    cfg = DistillConfig(steps=steps, seed=seed)
    fit_seconds, record, layout_id = 0.0, [], len(Y)
    for rnd in range(rounds + 1):
        module = LayoutPlanDistillation(data, cfg_net, cfg, *YIELD_RANGE, verbose=verbose)
        fit_seconds += _fit(module, steps)
        net = module.net.eval()
        if rnd == rounds:
            break
        r2 = np.random.default_rng(seed + 1 + rnd)
        Yd = [r2.uniform(*YIELD_RANGE, size=(MINES, ORES)) for _ in range(DAGGER_LAYOUTS)]
        simd = [MinecartSimulator(make_designed(y)) for y in Yd]
        Wd = r2.dirichlet(np.ones(3), dagger_weights)
        half = dagger_weights // 2
        seen = (layout_visited(simd, Yd, net, Wd[:half], 0.0, r2, DAGGER_MOVES)
                + layout_visited(simd, Yd, net, Wd[half:], DAGGER_EPSILON, r2, DAGGER_MOVES))
        known, new = set(data.keys), []
        for l, s in seen:
            k = (state_key(s), layout_id + l)
            if k not in known and not s[5] and len(new) < dagger_new:
                known.add(k)
                new.append((l, s))
        fill([s for _, s in new])
        rows = layout_rows(simd, new, tables)
        if any(r[2][0] for r in rows):
            data = data.merged(LayoutPlanLabels.build(rows, [(state_key(s), layout_id + l) for l, s in new],
                                                      [Yd[l] for l, _ in new]))
        layout_id += len(Yd)
        record.append({"round": rnd + 1, "visited": len(seen), "new_states": len(new)})
        if verbose:
            print(f"DAgger round {rnd + 1}: {len(seen)} states visited, {len(new)} new; {len(tables)} tables",
                  flush=True)
    fill.close()
    training = {"algorithm": "layout plan distillation + DAgger", **asdict(cfg), "rounds": rounds,
                "layouts": layouts, "weights": weights, "dagger_layouts": DAGGER_LAYOUTS,
                "dagger_weights": dagger_weights, "dagger_epsilon": DAGGER_EPSILON, "dagger_moves": DAGGER_MOVES,
                "dagger_new": dagger_new, "states": len(data), "core_states": data.core, "plan_tables": len(tables),
                "dagger": record, "label_seconds": round(label_seconds, 1), "fit_seconds": round(fit_seconds, 1),
                "seconds": round(time.perf_counter() - t0, 1), "workers": workers}
    return net, training


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--layouts", type=int, default=LAYOUTS, help="layouts of the search policy's episodes")
    p.add_argument("--weights", type=int, default=WEIGHTS, help="weights per layout")
    p.add_argument("--steps", type=int, default=STEPS, help="updates per round")
    p.add_argument("--rounds", type=int, default=ROUNDS, help="DAgger rounds")
    p.add_argument("--dagger-weights", type=int, default=DAGGER_WEIGHTS, help="episodes run per DAgger round")
    p.add_argument("--dagger-new", type=int, default=DAGGER_NEW, help="most new states labelled per DAgger round")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--workers", type=int, default=2, help="processes that search plan tables")
    p.add_argument("--quality-layouts", type=int, default=20)
    p.add_argument("--out-dir", type=Path, help="default: checkpoints/mo_policy/minecart-deterministic-v0-yields")
    p.add_argument("--quality-only", action="store_true", help="measure the checkpoint in --out-dir again, no training")
    a = p.parse_args(argv)
    if min(a.layouts, a.weights, a.steps, a.dagger_weights, a.dagger_new, a.quality_layouts) < 1 or a.rounds < 0:
        p.error("--layouts, --weights, --steps, --dagger-weights, --dagger-new and --quality-layouts must be at "
                "least 1, --rounds at least 0")
    torch.set_num_threads(a.threads)
    from credtorch.envs.minecart_design import default_yields
    from credtorch.learned.minecart_design import CHECKPOINT, designed_environment
    from credtorch.nn.mo_q_network import save_mo_q
    from credtorch.study.front import layout_quality, random_simplex, summarise, write_quality
    from credtorch.envs.mo_rollout import rollout_map

    out = a.out_dir or Path(__file__).resolve().parents[1] / "checkpoints" / "mo_policy" / CHECKPOINT
    if a.quality_only:
        from credtorch.nn.mo_q_network import load_mo_q

        net, doc = load_mo_q(out)
        training = doc["training"]
    else:
        net, training = train(a.layouts, a.weights, a.steps, a.rounds, a.seed, a.workers, a.width,
                              a.dagger_weights, a.dagger_new)
        training["torch_threads"] = a.threads
    quality = layout_quality(net, layouts=a.quality_layouts)
    env = designed_environment(default_yields(), net, checked=False)  # the network alone
    W = random_simplex(100, 3)
    eps = env.policy_episodes(torch.from_numpy(W))
    phi = np.stack([env.features_of(e).numpy() for e in eps])
    mo_front = rollout_map("minecart-deterministic-v0").reference_front
    quality["default_layout"] = summarise(W, phi, [e.terminated for e in eps], mo_front, (-1.0, -1.0, -200.0),
                                          attainable=env.reference_front)
    save_mo_q(net, out, training=training, quality=quality)
    write_quality(out, quality)
    print(f"trained in {training['seconds']:.0f} s; designed layouts, the network alone: {quality['within_1pct']} of "
          f"{quality['episodes']} episodes within 1 % of the exact front (median regret "
          f"{quality['median_regret_pct']:.2f} %, {quality['terminated']} home, {quality['layouts_fully_served']} "
          f"of {quality['layouts']} layouts fully served); checked: {quality['checked']['within_1pct']} within 1 % "
          f"({quality['checked']['replaced']} replaced by the exact plan); default layout: "
          f"{quality['default_layout']['within_1pct']} of 100 within 1 % of MO-Gymnasium's front; saved {out}",
          flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
