"""Train the weight-conditioned meta-policy of a continuous-state MO-Gymnasium environment and export it
with its measured quality.

    python train/train_mo_policy.py                         # the shipped checkpoints/mo_policy/minecart-deterministic-v0
    python train/train_mo_policy.py --rounds 0 --steps 500 --out-dir /tmp/mop    # a tiny run
    python train/train_mo_policy.py --algorithm envelope --steps 100000 --out-dir /tmp/env   # Envelope Q-learning
    python train/train_mo_policy.py --env mo-mountaincar-v0   # the shipped checkpoints/mo_policy/mo-mountaincar-v0

``--algorithm distill`` (the default; minecart): plan distillation. The simulator is searched
(:mod:`credtorch.planning.minecart_search`) for the best plans of every weight from every stored state; the
states are those the search policy visits for 400 random weights, one move off them, and ``--rounds`` of
DAgger states that the network itself visits (:mod:`credtorch.nn.plan_labels`); the network is fitted to the exact labels by
:class:`credtorch.nn.lightning.plan_distillation.PlanDistillation` (``--steps`` updates per round, the last
round's network kept). ``--algorithm search`` (the default of every other environment; mountain car):
per-weight searches of ``--weights`` training weights in the copied simulator, their plans' states labelled
and distilled the same way (:mod:`credtorch.learned.rollout_policy`); where the environment publishes no
Pareto front, a per-weight search of the 100 quality weights is written first as ``reference.json``, the
front the quality is measured against. ``--algorithm envelope``: Envelope Q-learning from scratch
(:class:`credtorch.nn.lightning.envelope_module.EnvelopeQLearning`), which needs no simulator copies.

Then the quality on the 100 random quality weights (:func:`credtorch.study.front.front_quality`) is measured
and written to ``config.json`` and ``quality.json`` beside the state dict; config.json's ``training``
records the simulator steps, the labelled states and the seconds of every stage.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import asdict, replace
from pathlib import Path

import lightning as L
import numpy as np
import torch

from credtorch.nn.mo_q_network import MOQConfig, save_mo_q

#: The shipped checkpoints' settings, per environment id.
DEFAULTS = {"minecart-deterministic-v0": {"algorithm": "distill", "steps": 8000, "rounds": 3, "width": 256,
                                          "hidden": 3},
            "mo-mountaincar-v0": {"algorithm": "search", "steps": 15000, "rounds": 2, "width": 256, "hidden": 3,
                                  "weights": 120}}
#: DAgger for ``--algorithm search``: the grid of the searches from where the network left the labels (coarser
#: than the training plans': they only need to bring the policy back).
DAGGER_RESOLUTION = 150
#: DAgger: weights run per round (half greedy, half with this share of random moves), the moves of each
#: episode kept (the good plans take at most 30; an episode lost by then teaches most by its first moves off
#: the plan) and the most new states labelled per round (the first ones visited).
DAGGER_WEIGHTS, DAGGER_EPSILON, DAGGER_MOVES, DAGGER_NEW = 200, 0.15, 60, 1500
#: Weights whose search-policy episodes give the first states (a seed of their own: never the quality weights).
TREE_WEIGHTS = 400


def make(env_id: str):
    from credtorch.envs.mo_rollout import make_mo_env

    return make_mo_env(env_id)


#: Simulator steps taken by the labelling processes (added up by :func:`_label`).
WORKER_STEPS = [0]


def _label(sim, states: list, workers: int, arrivals: int, continuations) -> list:
    """Rows of :class:`credtorch.nn.plan_labels.PlanLabels` for ``states`` (each with the remainders of the
    plans found so far among its candidates), on ``workers`` processes (the rows come back in order, so the
    result does not depend on them); the new plans are registered in ``continuations``."""
    extras = [continuations.at(s) for s in states]
    if workers <= 1 or len(states) < 2 * workers:
        from credtorch.nn.plan_labels import label_states

        out = label_states(sim, states, arrivals, extras)
    else:
        import multiprocessing as mp

        chunks = [(states[i::workers], extras[i::workers], arrivals) for i in range(workers)]
        with mp.get_context("spawn").Pool(workers) as pool:
            parts = pool.starmap(_label_chunk, chunks)
        out = [None] * len(states)
        for i, (part, steps) in enumerate(parts):
            out[i::workers] = part
            WORKER_STEPS[0] += steps
    for s, (_, plans) in zip(states, out):
        continuations.register(sim, s, plans)
    return [row for row, _ in out]


def _label_chunk(states: list, extras: list, arrivals: int) -> list:
    from credtorch.nn.plan_labels import label_states
    from credtorch.planning.minecart_search import MinecartSimulator

    torch.set_num_threads(1)
    sim = MinecartSimulator()
    rows = label_states(sim, states, arrivals, extras)
    return rows, sim.steps


def _fit(module, steps: int, clip: float | None) -> float:
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, deterministic=True,
                        gradient_clip_val=clip)
    t0 = time.perf_counter()
    trainer.fit(module)
    return time.perf_counter() - t0


def _standardised(net_cfg: MOQConfig, obs: torch.Tensor, floor: float) -> MOQConfig:
    """``net_cfg`` standardising the observation by the first labelled states' mean and spread ``obs``
    ``[S, O]`` (the spread at least ``floor``; kept in the network's config)."""
    return replace(net_cfg, obs_shift=tuple(float(x) for x in obs.mean(0)),
                   obs_scale=tuple(float(x) for x in obs.std(0).clamp_min(floor)))


def distill(env_id: str, net_cfg: MOQConfig, steps: int, rounds: int, seed: int, workers: int,
            arrivals: int = 3, verbose: bool = True):
    """Plan distillation (module docstring): ``(network, training record)``."""
    from credtorch.nn.lightning.plan_distillation import DistillConfig, PlanDistillation
    from credtorch.nn.plan_labels import (Continuations, PlanLabels, expert_tree, off_states, state_key,
                                          visited_states)
    from credtorch.planning.minecart_search import MinecartSimulator, SearchStats, candidate_plans

    sim = MinecartSimulator(make(env_id))
    stats = SearchStats()
    t0 = time.perf_counter()
    plans = candidate_plans(sim, stats=stats)
    continuations = Continuations()
    continuations.seed(sim, plans)
    rng = np.random.default_rng(seed)
    W = rng.dirichlet(np.ones(net_cfg.reward_dim), TREE_WEIGHTS)
    tree, rows, _, _ = expert_tree(sim, W, continuations, arrivals)
    known = {state_key(s) for s in tree}
    off = off_states(sim, tree, known)
    rows += _label(sim, off, workers, arrivals, continuations)
    data = PlanLabels.build(rows, [state_key(s) for s in tree + off])
    data.core = len(tree)
    if verbose:
        print(f"{len(plans)} plans from the reset state; {len(tree)} states on the search policy's episodes, "
              f"{len(off)} one move off; labelled in {time.perf_counter() - t0:.0f} s", flush=True)
    cfg = DistillConfig(steps=steps, seed=seed)
    net_cfg = _standardised(net_cfg, data.obs, 1e-3)
    fit_seconds, record = 0.0, []
    for rnd in range(rounds + 1):
        module = PlanDistillation(data, net_cfg, cfg, verbose=verbose)
        fit_seconds += _fit(module, steps, cfg.max_grad_norm)
        net = module.net.eval()
        if rnd == rounds:
            break
        rng = np.random.default_rng(seed + 1 + rnd)
        W = rng.dirichlet(np.ones(net_cfg.reward_dim), DAGGER_WEIGHTS)
        half = DAGGER_WEIGHTS // 2
        visited = (visited_states(sim, net, W[:half], 0.0, rng, DAGGER_MOVES)
                   + visited_states(sim, net, W[half:], DAGGER_EPSILON, rng, DAGGER_MOVES))
        known, new = set(data.keys), []
        for s in visited:
            k = state_key(s)
            if k not in known and not s[5] and len(new) < DAGGER_NEW:
                known.add(k)
                new.append(s)
        rows = _label(sim, new, workers, arrivals, continuations) if new else []
        record.append({"round": rnd + 1, "visited": len(visited), "new_states": len(new)})
        if verbose:
            print(f"DAgger round {rnd + 1}: {len(visited)} states visited, {len(new)} new, labelled", flush=True)
        if rows and any(r[1] for r in rows):
            data = data.merged(PlanLabels.build(rows, [state_key(s) for s in new]))
    training = {"algorithm": "plan distillation + DAgger", **asdict(cfg), "rounds": rounds,
                "tree_weights": TREE_WEIGHTS, "dagger_weights": DAGGER_WEIGHTS, "dagger_epsilon": DAGGER_EPSILON,
                "dagger_moves": DAGGER_MOVES, "dagger_new": DAGGER_NEW, "arrivals": arrivals,
                "plans": len(plans), "states": len(data), "core_states": data.core, "dagger": record,
                "simulator_steps": int(sim.steps + WORKER_STEPS[0]),
                "search_seconds": round(stats.seconds, 1), "fit_seconds": round(fit_seconds, 1),
                "seconds": round(time.perf_counter() - t0, 1), "workers": workers}
    return net, training


def search_distill(env_id: str, net_cfg: MOQConfig, steps: int, rounds: int, seed: int, workers: int,
                   n_weights: int, time_limit: int, out: Path, verbose: bool = True):
    """``--algorithm search`` (module docstring): ``(network, training record)``. The training plans are
    kept in ``out/plans.json`` (reused when there: the search is most of the cost)."""
    from credtorch.learned.rollout_policy import (RESOLUTION, confirmed, load_plans, off_table_states,
                                                  save_plans, search_from, search_weights, simulator_for,
                                                  train_weights)
    from credtorch.nn.lightning.plan_distillation import DistillConfig, PlanDistillation
    from credtorch.nn.rollout_labels import plan_labels

    t0 = time.perf_counter()
    W = train_weights(net_cfg.reward_dim, n_weights, seed + 7919)  # never the quality weights' seed
    cache = out / "plans.json"
    cached = cache.exists()
    if cached:
        plans, starts, record = load_plans(cache)
        plans, starts = plans[:len(W)], starts[:len(W)]
    else:
        plans, record = search_weights(env_id, W, time_limit, RESOLUTION, workers)
        plans, starts = confirmed(env_id, plans, time_limit), [None] * len(W)
        out.mkdir(parents=True, exist_ok=True)
        save_plans(cache, plans, record)
    sim = simulator_for(env_id)
    data = plan_labels(sim, plans, starts)
    if verbose:
        print(f"{len(plans)} plans searched ({len({p.phi for p in plans})} distinct features) in "
              f"{record['wall_seconds']} s; {len(data)} labelled states ({data.core} where the label depends on "
              "the weight)", flush=True)
    net_cfg = _standardised(net_cfg, data.obs, 1e-6)
    cfg = DistillConfig(steps=steps, seed=seed, return_scale=float(time_limit))
    fit_seconds, dagger, steps_total = 0.0, [], record["simulator_steps"]
    for rnd in range(rounds + 1):
        module = PlanDistillation(data, net_cfg, cfg, verbose=verbose)
        fit_seconds += _fit(module, steps, cfg.max_grad_norm)
        net = module.net.eval()
        if rnd == rounds:
            break
        rng = np.random.default_rng(seed + 1 + rnd)
        Wd = np.concatenate([W, rng.dirichlet(np.ones(net_cfg.reward_dim), DAGGER_WEIGHTS // 2)])
        items = off_table_states(sim, net, Wd, set(data.keys), time_limit)
        new, rec = search_from(env_id, items, time_limit, DAGGER_RESOLUTION, workers)
        plans, starts = plans + new, starts + [it[2] for it in items]
        steps_total += rec["simulator_steps"]
        data = plan_labels(sim, plans, starts)
        dagger.append({"round": rnd + 1, "weights": len(Wd), "left_the_labels": len(items), **rec,
                       "states": len(data)})
        if verbose:
            print(f"DAgger round {rnd + 1}: {len(items)} of {len(Wd)} greedy episodes left the labelled states; "
                  f"searched from there in {rec['search_seconds']} s; {len(data)} states", flush=True)
    training = {"algorithm": "search + plan distillation + DAgger", **asdict(cfg), "rounds": rounds,
                "training_weights": len(W), "resolution": RESOLUTION, "dagger_resolution": DAGGER_RESOLUTION,
                "plans": len(plans), "distinct_plans": len({p.phi for p in plans}), "states": len(data),
                "branch_states": data.core, "search": record, "plans_from_cache": cached, "dagger": dagger, "simulator_steps": int(steps_total),
                "fit_seconds": round(fit_seconds, 1), "seconds": round(time.perf_counter() - t0, 1),
                "workers": workers}
    return net, training


def envelope(env_id: str, net_cfg: MOQConfig, steps: int, seed: int):
    """Envelope Q-learning (module docstring): ``(network, training record)``."""
    from credtorch.nn.lightning.envelope_module import EnvelopeConfig, EnvelopeQLearning

    cfg = EnvelopeConfig(steps=steps, seed=seed)
    module = EnvelopeQLearning(lambda: make(env_id), net_cfg, cfg, verbose=True)
    seconds = _fit(module, steps, None)
    return module.net, {"algorithm": "envelope", **asdict(cfg), "seconds": round(seconds, 1),
                        "episodes": len(module.episode_returns), "transitions": steps * cfg.num_envs,
                        "updates": module.updates}


def record_quality(env_id: str, net, out: Path, front=None) -> dict:
    """Measure and write the quality of what the checkpoint in ``out`` serves: the network, or, where ``out``
    holds a plan library (``plans.json``), the library with the network off its plans; the network alone is
    recorded beside it as ``network_alone``."""
    from credtorch.learned.rollout_policy import library_plans
    from credtorch.study.front import front_quality, write_quality

    library = library_plans(out)
    quality = front_quality(env_id, net, front=front, library=library)
    if library:
        alone = front_quality(env_id, net, front=front)
        quality["served_by"] = f"plan library ({len(library)} plans from the reset state) + network"
        quality["network_alone"] = {k: v for k, v in alone.items() if k != "rows"}
    write_quality(out, quality)
    print(f"within 1 % of the front: {quality['within_1pct']} of {quality['weights']} weights "
          f"({quality.get('within_1pct_of_attainable', '-')} of the attainable best); median regret "
          f"{quality['median_regret_pct']:.2f} %; {quality['terminated']} episodes terminate", flush=True)
    if library:
        n = quality["network_alone"]
        print(f"the network alone: {n['within_1pct']} within 1 %, median regret {n['median_regret_pct']:.2f} %, "
              f"{n['terminated']} terminate", flush=True)
    return quality


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="minecart-deterministic-v0", choices=tuple(DEFAULTS))
    p.add_argument("--algorithm", choices=("distill", "search", "envelope"))
    p.add_argument("--weights", type=int, help="training weights searched (search)")
    p.add_argument("--steps", type=int, help="updates (per DAgger round for distill)")
    p.add_argument("--rounds", type=int, help="DAgger rounds (distill)")
    p.add_argument("--width", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--workers", type=int, default=2, help="processes that label states (distill)")
    p.add_argument("--out-dir", type=Path, help="default: checkpoints/mo_policy/<env>")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    d = DEFAULTS[a.env]
    algorithm = a.algorithm or d["algorithm"]
    steps = a.steps or d["steps"]
    out = a.out_dir or Path(__file__).resolve().parents[1] / "checkpoints" / "mo_policy" / a.env
    probe = make(a.env)
    net_cfg = MOQConfig(int(probe.observation_space.shape[0]), int(probe.action_space.n),
                        int(probe.unwrapped.reward_space.shape[0]), a.width or d["width"], d["hidden"], a.env)
    t0 = time.perf_counter()
    limit = int(probe.spec.max_episode_steps)
    front = None
    if algorithm == "search" or not hasattr(probe.unwrapped, "pareto_front"):
        from credtorch.envs.mo_rollout import REFERENCE_FILE, recorded_front
        from credtorch.study.front import write_reference

        if not (out / REFERENCE_FILE).exists():
            ref = write_reference(a.env, out, limit, workers=a.workers)
            print(f"reference: {len(ref['phi'])} quality weights searched in {ref['search']['wall_seconds']} s "
                  f"({ref['search']['seconds_per_weight']} s a weight)", flush=True)
        front = recorded_front(a.env, out)
    if algorithm == "distill":
        net, training = distill(a.env, net_cfg, steps, d["rounds"] if a.rounds is None else a.rounds, a.seed,
                                a.workers)
    elif algorithm == "search":
        net, training = search_distill(a.env, net_cfg, steps, d["rounds"] if a.rounds is None else a.rounds, a.seed,
                                       a.workers, a.weights or d["weights"], limit, out)
    else:
        net, training = envelope(a.env, net_cfg, steps, a.seed)
    training["torch_threads"] = a.threads
    save_mo_q(net, out, training=training)
    print(f"trained in {time.perf_counter() - t0:.0f} s; saved {out}", flush=True)
    record_quality(a.env, net, out, front)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
