"""Minecart's meta-policy side by side with every other way to a weight's policy, on the same 100 weights.

``cred bench --mo-front`` (and ``python -m evaluate.mo --part front``, which writes ``front_table.json`` and ``.md``)
measures on the 100 quality weights (:func:`credtorch.study.front.random_simplex`), every row's greedy
episodes run in MO-Gymnasium, the measures of :mod:`credtorch.study.front` (within 1 % of the front's range,
median regret, expected utility, hypervolume, episodes home), and what each row cost:

- *meta-policy*: the shipped network (its one training's simulator steps and seconds, from config.json);
- *search*: the plans of :mod:`credtorch.planning.minecart_search` from the reset state, the best for each
  weight (steps and seconds of the search, done once for every weight);
- *random episodes*: as many uniformly random episodes as fit in the search's simulator steps, the best of
  them for each weight;
- morl-baselines' *Envelope* and *GPI-LS*, from ``python -m evaluate.mo --part reference_baselines``'s JSON (trained in
  their own environment for a wall-clock budget; their steps and seconds as recorded);
- the *reference front* itself (MO-Gymnasium's ``pareto_front(gamma=1)``: regret 0 by definition; its
  point ``(0, 0, -0.26)`` is not attainable).

:func:`serving_costs` then times what CR and MBP ask of a policy for 20 counterfactual weights: their 20
greedy episodes from the reset state, and 20 episodes with MBP's random moves (``epsilon = 0.25``), by the
meta-policy (forward passes) and by search (the reset state's plans, and a new search from every state a
random move leads to).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.mo_rollout import REFERENCE_FILE
from credtorch.learned.mo_domains import rollout_environment, shipped_meta_policy
from credtorch.planning.minecart_search import (MinecartSimulator, SearchStats, best_plan, candidate_plans, plan_matrix,
                                                plans_from)
from credtorch.study.front import MINECART_REF_POINT, random_simplex, reference_point, summarise

ENV_ID = "minecart-deterministic-v0"


def _row(name: str, W, phi, terminated, front, ref, attainable, steps, seconds, note: str = "") -> dict:
    return {"method": name, **summarise(W, np.asarray(phi, dtype=np.float64), terminated, front, ref, 0.01,
                                        attainable),
            "steps": None if steps is None else int(steps), "seconds": None if seconds is None else float(seconds),
            "note": note}


def front_table(baselines: str | Path | None = None, seed: int = 0) -> dict:
    """The rows of the module docstring as a JSON-able dict."""
    net, doc = shipped_meta_policy(ENV_ID)
    env = rollout_environment(ENV_ID, net=net)
    front = env.reference_front
    W = random_simplex(100, 3)
    stats = SearchStats()
    plans = candidate_plans(MinecartSimulator(), stats=stats)
    P = plan_matrix(plans)
    rows = []
    t0 = time.perf_counter()
    eps = env.policy_episodes(torch.from_numpy(W))
    serve = time.perf_counter() - t0
    tr = doc.get("training", {})
    rows.append(_row("meta-policy (plan distillation)", W, [env.features_of(e).numpy() for e in eps],
                     [e.terminated for e in eps], front, MINECART_REF_POINT, P, tr.get("simulator_steps"),
                     tr.get("seconds"), f"serving the 100 weights: {serve:.2f} s"))
    best = P[np.argmax(W @ P.T, axis=1)]
    rows.append(_row("search (the reset state's plans)", W, best, [True] * len(W), front, MINECART_REF_POINT, P,
                     stats.steps, round(stats.seconds, 2), f"{len(plans)} plans"))
    # random episodes on the search's simulator-step budget
    gen = torch.Generator().manual_seed(seed)
    t0, phis, terms, used = time.perf_counter(), [], [], 0
    while used < stats.steps:
        (ep,) = env.random_episodes(1, gen)
        used += len(ep.actions)
        phis.append(env.features_of(ep).numpy())
        terms.append(ep.terminated)
    R = np.stack(phis)
    pick = np.argmax(W @ R.T, axis=1)
    rows.append(_row("random episodes (best of the budget)", W, R[pick], np.asarray(terms)[pick], front,
                     MINECART_REF_POINT, P, used, round(time.perf_counter() - t0, 2),
                     f"{len(phis)} episodes, {int(np.sum(terms))} home"))
    if baselines is not None and Path(baselines).exists():
        bl = json.loads(Path(baselines).read_text())
        for name, agent in bl.get("agents", {}).items():
            rows.append(_row(f"morl-baselines {name}", W, agent["phi"], agent["terminated"], front,
                             MINECART_REF_POINT, P, agent["steps"], agent["train_seconds"],
                             f"{bl.get('library', 'morl-baselines')}, {bl.get('budget_seconds')} s budget"))
    ref_best = front[np.argmax(W @ front.T, axis=1)]
    rows.append(_row("reference front (MO-Gymnasium)", W, ref_best, [True] * len(W), front, MINECART_REF_POINT, P,
                     None, None, "not a policy: its (0, 0, -0.26) is not attainable"))
    return {"env_id": ENV_ID, "weights": 100, "weights_seed": "credtorch.study.front.QUALITY_SEED",
            "hypervolume_reference_point": list(MINECART_REF_POINT), "rows": rows}


def front_table_markdown(result: dict) -> str:
    """The table as markdown."""
    lines = ["| method | within 1 % of the front | within 1 % of the best attainable | median regret % | "
             "expected utility | hypervolume | episodes home | simulator steps | seconds |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        steps = "-" if r["steps"] is None else f"{r['steps']:,}"
        secs = "-" if r["seconds"] is None else f"{r['seconds']:,.1f}"
        lines.append(f"| {r['method']} | {r['within_1pct']} | {r.get('within_1pct_of_attainable', '-')} | "
                     f"{r['median_regret_pct']:.2f} | {r['expected_utility']:.4f} | {r['hypervolume']:.1f} | "
                     f"{r['terminated']} | {steps} | {secs} |")
    return "\n".join(lines) + "\n"


def _search_episode(sim, plans, w, epsilon: float, rng: np.random.Generator, time_limit: int = 1000):
    """One episode of search for weight ``w``: the best reset-state plan, followed; after every random move
    (probability ``epsilon``) a new search from where it leads (:func:`credtorch.planning.minecart_search.
    plans_from`). ``(Phi, terminated, searches)``."""
    s = sim.reset()
    queue = list(best_plan(plans, w).actions)
    total, searches = np.zeros(3), 0
    for _ in range(time_limit):
        if rng.random() < epsilon:
            a = int(rng.integers(0, 6))
            sim.restore(s)
            r, term = sim.step(a)
            total += r
            if term:
                return total, True, searches
            s = sim.snapshot()
            found = plans_from(sim, s, arrivals=3)
            searches += 1
            if not found:
                return total, False, searches
            scores = [float(np.dot(ph, w)) for _, ph, _, _ in found]
            queue = list(found[int(np.argmax(scores))][0])
            continue
        if not queue:
            return total, False, searches
        sim.restore(s)
        r, term = sim.step(queue.pop(0))
        total += r
        if term:
            return total, True, searches
        s = sim.snapshot()
    return total, False, searches


def serving_costs(n: int = 20, epsilon: float = 0.25, seed: int = 0) -> dict:
    """Seconds to serve ``n`` counterfactual weights (module docstring), greedy and with random moves, by the
    shipped meta-policy and by search; with the share of each row's episodes home and its mean return."""
    W = random_simplex(n, 3, seed=seed + 77)
    env = rollout_environment(ENV_ID)
    out = {"weights": n, "epsilon": epsilon}
    t0 = time.perf_counter()
    eps = env.policy_episodes(torch.from_numpy(W))
    out["meta_greedy_s"] = round(time.perf_counter() - t0, 3)
    out["meta_greedy_return"] = float(np.mean([env.features_of(e).numpy() @ w for e, w in zip(eps, W)]))
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    eps = env.policy_episodes(torch.from_numpy(W), epsilon, gen)
    out["meta_epsilon_s"] = round(time.perf_counter() - t0, 3)
    out["meta_epsilon_home"] = int(sum(e.terminated for e in eps))
    sim = MinecartSimulator()
    stats = SearchStats()
    t0 = time.perf_counter()
    plans = candidate_plans(sim, stats=stats)
    out["search_greedy_s"] = round(time.perf_counter() - t0, 3)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    res = [_search_episode(sim, plans, w, epsilon, rng) for w in W]
    out["search_epsilon_s"] = round(time.perf_counter() - t0 + out["search_greedy_s"], 3)
    out["search_epsilon_home"] = int(sum(r[1] for r in res))
    out["search_epsilon_searches"] = int(sum(r[2] for r in res))
    out["speedup_greedy"] = round(out["search_greedy_s"] / max(out["meta_greedy_s"], 1e-9), 1)
    out["speedup_epsilon"] = round(out["search_epsilon_s"] / max(out["meta_epsilon_s"], 1e-9), 1)
    return out


def reference_table(env_id: str, random_episodes: int = 2000, seed: int = 0, n_serve: int = 20,
                    epsilon: float = 0.25) -> dict:
    """The side-by-side of an environment with no published front (mountain car), on the 100 quality
    weights against its recorded reference (:func:`credtorch.envs.mo_rollout.recorded_front`: a per-weight
    search of each of them): the shipped meta-policy; the per-weight search itself (regret 0 by construction;
    its steps and seconds as recorded); the best of ``random_episodes`` random episodes for each weight; and
    the seconds to serve ``n_serve`` counterfactual weights by the meta-policy (greedy, and with MBP's random
    moves) beside the per-weight search's measured seconds a weight times ``n_serve``."""
    net, doc = shipped_meta_policy(env_id)
    env = rollout_environment(env_id)  # what the domain serves: the plan library where it has one, + network
    alone = rollout_environment(env_id, net=net, library=[])
    ref = json.loads((checkpoint_dir("mo_policy", env_id) / REFERENCE_FILE).read_text())
    front = env.reference_front
    W = np.asarray(ref["weights"], dtype=np.float64)
    point = reference_point(env_id, front)
    rows = []
    t0 = time.perf_counter()
    eps = env.policy_episodes(torch.from_numpy(W))
    serve = time.perf_counter() - t0
    tr = doc.get("training", {})
    # the training's wall clock, with the search of its plans where they came from an earlier run's cache
    train_s = tr.get("seconds", 0.0) + (tr.get("search", {}).get("wall_seconds", 0.0) if tr.get("plans_from_cache") else 0.0)
    rows.append(_row("served: plan library + network", W, [env.features_of(e).numpy() for e in eps],
                     [e.terminated for e in eps], front, point, None, tr.get("simulator_steps"), round(train_s, 1),
                     f"serving the 100 weights: {serve:.2f} s"))
    eps_alone = alone.policy_episodes(torch.from_numpy(W))
    rows.append(_row("the network alone (search + plan distillation + DAgger)", W,
                     [alone.features_of(e).numpy() for e in eps_alone], [e.terminated for e in eps_alone], front,
                     point, None, tr.get("simulator_steps"), round(train_s, 1), "the same training"))
    s = ref["search"]
    rows.append(_row(f"per-weight search (resolution {s['resolution']})", W, ref["phi"], ref["terminated"], front,
                     point, None, s["simulator_steps"], s["search_seconds"],
                     f"{s['seconds_per_weight']} s a weight; the reference itself"))
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    rand = env.random_episodes(random_episodes, gen)
    R = np.stack([env.features_of(e).numpy() for e in rand])
    pick = np.argmax(W @ R.T, axis=1)
    rows.append(_row("random episodes (best of the budget)", W, R[pick], np.asarray([e.terminated for e in rand])[pick],
                     front, point, None, int(sum(len(e.actions) for e in rand)), round(time.perf_counter() - t0, 2),
                     f"{random_episodes} episodes, {sum(e.terminated for e in rand)} reach the goal"))
    Ws = random_simplex(n_serve, W.shape[1], seed=seed + 77)
    t0 = time.perf_counter()
    env.policy_episodes(torch.from_numpy(Ws))
    greedy = time.perf_counter() - t0
    t0 = time.perf_counter()
    env.policy_episodes(torch.from_numpy(Ws), epsilon, torch.Generator().manual_seed(seed))
    noisy = time.perf_counter() - t0
    by_search = n_serve * s["seconds_per_weight"]
    serving = {"weights": n_serve, "epsilon": epsilon, "meta_greedy_s": round(greedy, 3),
               "meta_epsilon_s": round(noisy, 3), "search_greedy_s": round(by_search, 1),
               "speedup_greedy": round(by_search / max(greedy, 1e-9), 1),
               "training_s": round(train_s, 1),
               "note": "search: the recorded seconds a weight times the weights; with random moves it must search "
                       "again after every one"}
    return {"env_id": env_id, "weights": len(W), "weights_seed": ref["seed"], "hypervolume_reference_point":
            list(point), "reference": {k: ref["search"][k] for k in ("resolution", "horizon")},
            "finer_check": {k: ref["finer_check"][k] for k in ("resolution", "gain_of_w_phi")},
            "rows": rows, "serving": serving}
