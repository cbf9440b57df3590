"""The weight-conditioned meta-policy against per-weight RL on a continuous-state environment.

Where no exact planner exists, the paper's counterfactual reasoning would train one RL policy per sampled
weight. The meta-policy (:mod:`credtorch.nn.mo_q_network`, one Q-network for every weight) replaces
those trainings with one forward pass per move. Two measurements, side by side:

- :func:`per_weight_comparison`: for a few simplex weights, one policy trained for that weight alone (the
  same Envelope Q-learning with ``fixed_weight``: double DQN on the scalarised value, the same network,
  ``steps`` training steps), its seconds and its undiscounted scalarised return against the reference
  front's best, beside the meta-policy's return for the same weight; and the seconds the meta-policy takes
  to serve 20 counterfactual weights (their 20 episodes, as CR runs them), against 20 per-weight trainings
  (the measured mean seconds of one, times 20);
- :func:`bench_rows` (``cred bench --meta-policy-rl``): the same two times measured live and short: the
  meta-policy's 20 episodes, and per-weight training's seconds per 1,000 steps.

Regret of a return ``R`` for weight ``w``: ``100 (best - R) / (best - worst)`` with ``best = max_v w . v`` and
``worst = min_v w . v`` over the front (``pareto_front(gamma=1)``).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import lightning as L
import numpy as np
import torch

from credtorch.envs.mo_rollout import ROLLOUT_ENVS, make_mo_env
from credtorch.learned.mo_domains import rollout_environment, shipped_meta_policy
from credtorch.nn.lightning.envelope_module import EnvelopeConfig, EnvelopeQLearning, simplex_weights
from credtorch.nn.mo_q_network import MOQConfig, load_mo_q, save_mo_q, serve_weights
from credtorch.study.front import random_simplex


def _regret(w: np.ndarray, R: float, front: np.ndarray) -> tuple[float, float]:
    """``(best, 100 (best - R) / (best - worst))`` over the front (the regret of :mod:`credtorch.study.front`
    for a return ``R``)."""
    v = front @ w
    return float(v.max()), 100.0 * (float(v.max()) - R) / max(float(v.max() - v.min()), 1e-9)


def serve_seconds(env, n: int = 20, seed: int = 0, reps: int = 1) -> float:
    """Seconds for the environment's policy to run the episodes of ``n`` simplex weights (best of ``reps``)."""
    W = torch.from_numpy(simplex_weights(np.random.default_rng(seed), n, env.feature_dim)).double()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        env.policy_episodes(W)
        best = min(best, time.perf_counter() - t0)
    return best


def train_for_weight(env_id: str, w: np.ndarray, steps: int, seed: int = 0, width: int = 128, hidden: int = 3,
                     verbose: bool = False):
    """One policy for the weight ``w`` alone (module docstring): ``(network, seconds)``."""
    probe = make_mo_env(env_id)
    cfg = MOQConfig(int(probe.observation_space.shape[0]), int(probe.action_space.n),
                    int(probe.unwrapped.reward_space.shape[0]), width, hidden, env_id)
    ec = replace(EnvelopeConfig(steps=steps, seed=seed), fixed_weight=tuple(float(x) for x in w),
                 final_homotopy=0.0)
    module = EnvelopeQLearning(lambda: make_mo_env(env_id), cfg, ec, verbose=verbose)
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    t0 = time.perf_counter()
    trainer.fit(module)
    return module.net.eval(), time.perf_counter() - t0


def per_weight_policies(env_id: str, weights: int, steps: int, seed: int, folder) -> list[tuple]:
    """Train (or, where ``folder/weight_K`` holds one, load) the per-weight policies: ``[(w [D], network,
    seconds)]``. The weights: ``weights`` Dirichlet(1) draws of seed ``seed + 1000``."""
    probe_d = _feature_dim(env_id)
    W = simplex_weights(np.random.default_rng(seed + 1000), weights, probe_d).astype(np.float64)
    out = []
    for k, w in enumerate(W):
        sub = Path(folder) / f"weight_{k}"
        if (sub / "config.json").exists():
            net, doc = load_mo_q(sub)
            if doc.get("training", {}).get("steps") == steps and np.allclose(doc["training"]["w"], w):
                out.append((w, net, float(doc["training"]["seconds"])))
                continue
        net, seconds = train_for_weight(env_id, w, steps, seed + k, verbose=True)
        save_mo_q(net, sub, training={"steps": steps, "w": w.tolist(), "seconds": round(seconds, 1),
                                      "seed": seed + k})
        out.append((w, net, seconds))
    return out


def _feature_dim(env_id: str) -> int:

    return len(ROLLOUT_ENVS[env_id])


def per_weight_comparison(env_id: str = "minecart-deterministic-v0", weights: int = 3, steps: int = 20_000,
                          seed: int = 0, folder=None) -> dict:
    """The comparison of the module docstring, as a JSON-able dict; the per-weight policies are kept in (and
    read back from) ``folder`` (:func:`per_weight_policies`; default: a temporary folder)."""
    torch.set_num_threads(1)
    folder = folder or tempfile.mkdtemp(prefix="per_weight_")
    trained = per_weight_policies(env_id, weights, steps, seed, folder)
    meta_net, doc = shipped_meta_policy(env_id)
    meta = rollout_environment(env_id, net=meta_net)
    front = meta.reference_front
    rows = []
    for w, net, seconds in trained:
        single = rollout_environment(env_id, net=net)
        phi_single = single.features_of(single.policy_episodes(torch.from_numpy(w)[None])[0]).numpy()
        phi_meta = meta.features_of(meta.policy_episodes(torch.from_numpy(w)[None])[0]).numpy()
        best, reg_single = _regret(w, float(phi_single @ w), front)
        _, reg_meta = _regret(w, float(phi_meta @ w), front)
        rows.append({"w": [round(float(x), 4) for x in w], "best": best, "seconds": round(seconds, 1),
                     "per_weight_return": float(phi_single @ w), "per_weight_regret_pct": reg_single,
                     "meta_return": float(phi_meta @ w), "meta_regret_pct": reg_meta})
    serve = serve_seconds(meta, 20, seed, reps=3)
    mean_train = float(np.mean([r["seconds"] for r in rows]))
    return {"env_id": env_id, "steps_per_weight": steps, "threads": 1, "rows": rows,
            "meta_policy": {"training_seconds": doc.get("training", {}).get("seconds"),
                            "training_steps": doc.get("training", {}).get("steps"),
                            "serve_20_weights_seconds": round(serve, 3)},
            "per_weight_rl": {"mean_training_seconds": round(mean_train, 1),
                              "serve_20_weights_seconds": round(20 * mean_train, 1)},
            "speedup_20_weights": round(20 * mean_train / max(serve, 1e-9), 1)}


def fine_tune_for_weight(net, env_id: str, w: np.ndarray, steps: int, seed: int = 0, return_scale: float = 1.0,
                         epsilon: float = 0.1):
    """The paper's proposal for its limitation (its conclusion: "a single policy that can be quickly fine-tuned
    for different reward weights"): the meta-policy ``net`` trained on for the one weight ``w`` by the
    per-weight RL of :func:`train_for_weight` (double DQN on the scalarised value, undiscounted as the
    distilled network's values are, rewards divided by ``return_scale`` as in its training, epsilon from
    ``epsilon`` down to 0.05): ``(network, seconds)``. ``steps`` update steps after 500 that fill the replay
    buffer."""
    total = steps + 500
    ec = replace(EnvelopeConfig(steps=total, seed=seed, gamma=1.0, learning_starts=500), final_homotopy=0.0,
                 fixed_weight=tuple(float(x) for x in w), initial_epsilon=epsilon, final_epsilon=0.05,
                 reward_scale=1.0 / return_scale)
    module = EnvelopeQLearning(lambda: make_mo_env(env_id), net.config, ec, init_net=net)
    trainer = L.Trainer(max_steps=total, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    t0 = time.perf_counter()
    trainer.fit(module)
    return module.net.eval(), time.perf_counter() - t0


def fine_tuning_comparison(env_id: str = "mo-mountaincar-v0", weights: int = 8, steps: Sequence[int] = (1000, 4000),
                           seed: int = 0) -> dict:
    """Whether a short per-weight fine-tuning brings the network alone to the front where it misses it.
    The weights: the first ``weights`` quality weights (:func:`credtorch.study.front.random_simplex`) whose
    greedy episode under the shipped network alone is more than 1 % of the front's range from the front's
    best. For each, the network alone fine-tuned for it (:func:`fine_tune_for_weight`, each of ``steps``)
    and, as the cost of the same quality from nothing, per-weight RL from scratch for the largest of
    ``steps`` (:func:`train_for_weight`, its settings as in :func:`per_weight_comparison`); every greedy
    episode run in MO-Gymnasium, regret in % of the front's range for the served weight."""
    torch.set_num_threads(1)
    net, doc = shipped_meta_policy(env_id)
    scale = float(doc.get("training", {}).get("return_scale", 1.0))
    alone = rollout_environment(env_id, net=net)
    front = alone.reference_front
    W = random_simplex(100, alone.feature_dim)
    served = serve_weights(torch.from_numpy(W)).double().numpy()

    def regret(env, w):
        phi = env.features_of(env.policy_episodes(torch.from_numpy(w)[None])[0]).numpy()
        return _regret(w, float(phi @ w), front)[1]

    alone_regret = {}
    for k in range(len(W)):  # the first ``weights`` the network alone misses
        if len(alone_regret) == weights:
            break
        r = regret(alone, served[k])
        if r > 1.0:
            alone_regret[k] = r
    missed = list(alone_regret)
    rows = []
    for k in missed:
        w = served[k]
        row = {"weight_index": k, "w": [round(float(x), 4) for x in W[k]], "network_alone_regret_pct": alone_regret[k]}
        for n in steps:
            tuned, sec = fine_tune_for_weight(net, env_id, w, n, seed + k, scale)
            row[f"fine_tuned_{n}"] = {"regret_pct": regret(rollout_environment(env_id, net=tuned), w),
                                      "seconds": round(sec, 1)}
        single, sec = train_for_weight(env_id, w, max(steps) + 500, seed + k)
        row[f"scratch_{max(steps)}"] = {"regret_pct": regret(rollout_environment(env_id, net=single), w),
                                        "seconds": round(sec, 1)}
        rows.append(row)
        print(f"weight {k}: {row}", flush=True)
    return {"env_id": env_id, "steps": list(steps), "threads": 1, "tolerance_pct": 1.0, "rows": rows,
            "missed_of_first": missed[-1] + 1 if missed else 0}


def fine_tuning_table(result: dict) -> str:
    """The fine-tuning comparison as a markdown table, with how many of its weights each way reaches 1 %."""
    steps = result["steps"]
    head = ("| quality weight | network alone | " + " | ".join(f"fine-tuned {n} steps" for n in steps)
            + f" | per-weight RL from scratch, {max(steps)} steps |")
    lines = [head, "|---" * (3 + len(steps)) + "|"]
    for r in result["rows"]:
        cells = [f"{r[f'fine_tuned_{n}']['regret_pct']:.2f} % ({r[f'fine_tuned_{n}']['seconds']:.0f} s)" for n in steps]
        sc = r[f"scratch_{max(steps)}"]
        lines.append(f"| {r['weight_index']} ({', '.join(f'{x:.2f}' for x in r['w'])}) | "
                     f"{r['network_alone_regret_pct']:.2f} % | " + " | ".join(cells)
                     + f" | {sc['regret_pct']:.2f} % ({sc['seconds']:.0f} s) |")
    ok = lambda key: sum(r[key]["regret_pct"] <= result["tolerance_pct"] for r in result["rows"])  # noqa: E731
    lines += ["", "Within 1 % of the front's range: " + ", ".join(
        [f"fine-tuned {n} steps {ok(f'fine_tuned_{n}')} of {len(result['rows'])}" for n in steps]
        + [f"from scratch {ok(f'scratch_{max(steps)}')} of {len(result['rows'])}"]) + "."]
    return "\n".join(lines) + "\n"


def comparison_table(result: dict) -> str:
    """The comparison as a markdown table."""
    lines = ["| weight (ore 1, ore 2, fuel) | front's best | per-weight RL: return (regret) | seconds | "
             "meta-policy: return (regret) |", "|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {', '.join(f'{x:.2f}' for x in r['w'])} | {r['best']:.3f} | "
                     f"{r['per_weight_return']:.3f} ({r['per_weight_regret_pct']:.1f} %) | {r['seconds']:.0f} | "
                     f"{r['meta_return']:.3f} ({r['meta_regret_pct']:.1f} %) |")
    m, p = result["meta_policy"], result["per_weight_rl"]
    lines += ["", f"Serving 20 counterfactual weights: meta-policy {m['serve_20_weights_seconds']:.2f} s (its one "
              f"training: {m['training_seconds']} s); per-weight RL {p['serve_20_weights_seconds']:.0f} s (20 x "
              f"{p['mean_training_seconds']:.0f} s, {result['steps_per_weight']} steps each); "
              f"{result['speedup_20_weights']:.0f}x."]
    return "\n".join(lines) + "\n"


def bench_rows(quick: bool = False, env_id: str = "minecart-deterministic-v0") -> dict:
    """``cred bench --meta-policy-rl``: the meta-policy's seconds to serve 20 weights and per-weight RL's
    seconds per 1,000 training steps (500 with ``quick``), measured now."""
    torch.set_num_threads(1)
    env = rollout_environment(env_id)
    serve = serve_seconds(env, 20, reps=1 if quick else 3)
    steps = 500 if quick else 1000
    _, seconds = train_for_weight(env_id, np.full(env.feature_dim, 1.0 / env.feature_dim), steps + 500)
    # the first 500 steps fill the replay buffer (no updates): time the whole and scale to the update steps
    return {"env_id": env_id, "meta_policy_serve_20_weights_s": round(serve, 4),
            "per_weight_rl_seconds_per_1000_steps": round(1000 * seconds / (steps + 500), 2),
            "steps_timed": steps + 500}
