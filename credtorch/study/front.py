"""How close a policy for a weight comes to a multi-objective environment's front: one definition of each
measure, for the shipped meta-policies, the training scripts and the side-by-side benchmark.

For ``n`` weights ``w`` drawn uniformly on the probability simplex (:func:`random_simplex`; a seeded
Dirichlet(1, ..., 1), not a lattice) the policy's greedy episode for ``w`` is run in the environment itself
and its features ``Phi`` (the undiscounted sums of the vector reward) give the scalarised return ``w . Phi``.
Against a reference front ``V`` ``[K, D]`` (MO-Gymnasium's ``pareto_front(gamma=1)``, or the best
attainable plans where that front holds unattainable points):

- ``best = max_v w . v`` and ``worst = min_v w . v``, the front's range for that weight (``|best|`` can be
  near 0, so a tolerance relative to it is ill-posed);
- regret ``(best - w . Phi) / (best - worst)``, signed (negative where the episode beats the front), and
  *within 1 %* where it is at most ``tolerance = 0.01``;
- expected utility, the mean of ``w . Phi`` over the weights (Zintgraf et al. 2015's EU);
- hypervolume (:func:`hypervolume`) of the episodes' ``Phi`` above a reference point (for minecart
  ``(-1, -1, -200)``, morl-baselines' own), the dominated volume of the set the policy reaches;
- the share of episodes that *terminate* (for minecart: the cart is back at the base) within the time limit.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from credtorch.core.metrics import front_regrets as regrets  # noqa: F401  (the measure, re-exported)
from credtorch.envs.mo_rollout import REFERENCE_FILE
from credtorch.errors import CredError
from credtorch.learned.minecart_design import LAYOUT_SEED, designed_environment, random_layouts, regrets_in
from credtorch.learned.mo_domains import rollout_environment
from credtorch.learned.rollout_policy import confirmed, search_weights, simulator_for
from credtorch.planning.minecart_search import plan_matrix, reference_plans
from credtorch.safeio import write_atomic

#: The seed of the 100 quality weights (every recorded quality uses the same weights).
QUALITY_SEED = 2026
#: morl-baselines' hypervolume reference point for minecart.
MINECART_REF_POINT = (-1.0, -1.0, -200.0)


def random_simplex(n: int, d: int, seed: int = QUALITY_SEED) -> np.ndarray:
    """``n`` weights uniform on the probability simplex of ``R^d`` (Dirichlet(1), numpy ``default_rng(seed)``).
    ``[n, d]`` float64."""
    return np.random.default_rng(seed).dirichlet(np.ones(d), size=n)


def hypervolume(points, ref) -> float:
    """The volume of the region that some point of ``points`` ``[n, d]`` weakly dominates and that dominates
    ``ref`` ``[d]`` (every objective maximised; points not above ``ref`` in every objective add nothing).
    Exact, by slicing along the last objective (HSO, While et al. 2006)."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, len(ref))
    r = np.asarray(ref, dtype=np.float64)
    P = P[np.all(P > r, axis=1)]
    return _hso(P, r)


def _hso(P: np.ndarray, r: np.ndarray) -> float:
    if len(P) == 0:
        return 0.0
    if P.shape[1] == 1:
        return float(P[:, 0].max() - r[0])
    z = np.unique(P[:, -1])[::-1]  # descending levels of the last objective
    total = 0.0
    for i, level in enumerate(z):
        below = z[i + 1] if i + 1 < len(z) else r[-1]
        total += (level - below) * _hso(P[P[:, -1] >= level][:, :-1], r[:-1])
    return total


def summarise(W: np.ndarray, phi: np.ndarray, terminated, front: np.ndarray, ref_point, tolerance: float = 0.01,
              attainable: np.ndarray | None = None) -> dict:
    """The measures of the module docstring for episodes with features ``phi`` ``[n, D]`` for weights ``W``:
    against ``front``, and (``attainable`` ``[K', D]``, the best plans known) against those too."""
    reg = regrets(W, phi, front)
    out = {"weights": int(len(W)), "tolerance": tolerance,
           "within_1pct": int(np.sum(reg <= tolerance)), "median_regret_pct": float(100 * np.median(reg)),
           "mean_regret_pct": float(100 * np.mean(reg)), "max_regret_pct": float(100 * np.max(reg)),
           "expected_utility": float(np.mean(np.einsum("nd,nd->n", W, phi))),
           "hypervolume": hypervolume(phi, ref_point), "terminated": int(np.sum(terminated))}
    if attainable is not None:
        # the range stays the front's, so both regrets are on one scale
        v = W @ np.asarray(front, dtype=np.float64).T
        rng = np.maximum(v.max(1) - v.min(1), 1e-12)
        att = (W @ np.asarray(attainable, dtype=np.float64).T).max(1)
        reg2 = (att - np.einsum("nd,nd->n", W, phi)) / rng
        out["within_1pct_of_attainable"] = int(np.sum(reg2 <= tolerance))
        out["median_regret_attainable_pct"] = float(100 * np.median(reg2))
    return out


def front_quality(env_id: str, net, weights: int = 100, tolerance: float = 0.01, seed: int = QUALITY_SEED,
                  front: np.ndarray | None = None, library=None) -> dict:
    """The meta-policy ``net``'s quality on ``weights`` random simplex weights (module docstring), its greedy
    episodes run in the MO-Gymnasium environment ``env_id`` (:func:`credtorch.learned.mo_domains.
    rollout_environment`) against ``front`` ``[K, D]`` (default: the environment's reference front, MO-Gymnasium's
    ``pareto_front(gamma=1)`` or the recorded per-weight search, :func:`credtorch.envs.mo_rollout.recorded_front`)
    and, for minecart, against the best plans of :mod:`credtorch.planning.minecart_search`; with the
    per-weight rows and the seconds the episodes took. ``library``: a plan library served with the network
    (:class:`credtorch.learned.rollout_policy.PlanLibraryPolicy`); ``None``: the network alone."""
    env = rollout_environment(env_id, net=net, library=library or [])
    if front is not None:
        env = replace(env, reference_front=np.asarray(front, dtype=np.float64))
    if env.reference_front is None:
        raise CredError(f"{env_id}: no reference front (MO-Gymnasium publishes none and no reference.json is "
                        f"recorded: python train/train_mo_policy.py --env {env_id} writes one)")
    W = random_simplex(weights, env.feature_dim, seed)
    t0 = time.perf_counter()
    eps = env.policy_episodes(torch.from_numpy(W))
    seconds = time.perf_counter() - t0
    phi = np.stack([env.features_of(ep).numpy() for ep in eps])
    attainable = attainable_front(env_id)
    out = {"env_id": env_id, "seed": seed,
           **summarise(W, phi, [e.terminated for e in eps], env.reference_front,
                       reference_point(env_id, env.reference_front),
                       tolerance, attainable),
           "seconds": round(seconds, 3)}
    reg = regrets(W, phi, env.reference_front)
    out["rows"] = [{"w": [round(float(x), 4) for x in w], "phi": [round(float(x), 6) for x in p],
                    "regret_pct": round(100 * float(g), 4), "moves": int(len(e.actions)),
                    "terminated": bool(e.terminated)} for w, p, g, e in zip(W, phi, reg, eps)]
    return out


def reference_point(env_id: str, front: np.ndarray) -> tuple:
    """The hypervolume reference point of ``env_id`` (minecart: morl-baselines'; otherwise the minimum of
    its ``front`` ``[K, D]`` less 1 in every objective)."""
    if env_id.startswith("minecart"):
        return MINECART_REF_POINT
    return tuple(np.asarray(front, dtype=np.float64).min(0) - 1.0)


def attainable_front(env_id: str) -> np.ndarray | None:
    """The features ``[P, D]`` of the best plans known for ``env_id`` (minecart-deterministic-v0: the search's
    plans from the reset state, :func:`credtorch.planning.minecart_search.reference_plans`), or ``None``."""
    if env_id != "minecart-deterministic-v0":
        return None
    return plan_matrix(reference_plans())


def write_quality(folder, quality: dict) -> None:
    """Add ``quality`` (without its per-weight rows) to the checkpoint's config.json and write the whole of
    it to ``quality.json`` beside it."""
    folder = Path(folder)
    doc = json.loads((folder / "config.json").read_text())
    doc["quality"] = {k: v for k, v in quality.items() if k != "rows"}
    write_atomic(folder / "config.json", json.dumps(doc, indent=2) + "\n")
    write_atomic(folder / "quality.json", json.dumps(quality, indent=1) + "\n")


def write_reference(env_id: str, folder: Path, time_limit: int, weights: int = 100, seed: int | None = None,
                    resolution: int = 300, workers: int = 1, check_resolution: int = 600, check_weights: int = 5) -> dict:
    """Search every quality weight (:func:`credtorch.study.front.random_simplex`) and write ``reference.json``
    into ``folder``: the weights, each one's plan features and whether it terminated (the reference front is
    their set), the search's record (the per-weight search baseline), and a finer search
    (``check_resolution``) of the first ``check_weights`` weights with the gain it finds."""
    d = simulator_for(env_id).reward_dim
    W = random_simplex(weights, d, QUALITY_SEED if seed is None else seed)
    plans, record = search_weights(env_id, W, time_limit, resolution, workers)
    plans = confirmed(env_id, plans, time_limit)
    finer, frecord = search_weights(env_id, W[:check_weights], time_limit, check_resolution, workers)
    gain = [float(np.dot(w, f.phi) - np.dot(w, p.phi)) for w, f, p in zip(W, finer, plans)]
    doc = {"env_id": env_id, "seed": QUALITY_SEED if seed is None else seed, "weights": W.round(12).tolist(),
           "phi": [list(p.phi) for p in plans], "terminated": [p.terminated for p in plans],
           "moves": [len(p.actions) for p in plans], "search": record,
           "finer_check": {**frecord, "gain_of_w_phi": gain, "finer_phi": [list(f.phi) for f in finer]}}
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / REFERENCE_FILE, json.dumps(doc, indent=1) + "\n")
    return doc


def layout_quality(net, layouts: int = 20, weights: int = 20, tolerance: float = 0.01, seed: int | None = None) -> dict:
    """The quality of minecart's layout-conditioned meta-policy ``net`` (:mod:`credtorch.learned.minecart_design`)
    on ``layouts`` random layouts of its design space, ``weights`` random simplex weights each (layouts from
    ``seed``, default :data:`~credtorch.learned.minecart_design.LAYOUT_SEED`; layout ``k``'s weights from
    ``seed + 1 + k``), each greedy episode of the network alone run in the designed MO-Gymnasium environment
    against that layout's exact front: within 1 %, median and largest regret, episodes home, and per layout
    its count within 1 %; ``checked``: the same episodes as a checked layout serves them
    (:class:`~credtorch.learned.minecart_design.CheckedLayout`), and how many the check replaced."""
    seed = LAYOUT_SEED if seed is None else seed
    t0 = time.perf_counter()
    all_reg, home, per, checked, replaced = [], 0, [], [], 0
    for k, y in enumerate(random_layouts(layouts, seed)):
        W = random_simplex(weights, 3, seed + 1 + k)
        reg, _, eps = regrets_in(designed_environment(y, net, checked=False), W)
        all_reg.append(reg)
        home += sum(e.terminated for e in eps)
        per.append(int(np.sum(reg <= tolerance)))
        served = designed_environment(y, net)
        checked.append(regrets_in(served, W)[0])
        replaced += served.replaced
    reg, creg = np.concatenate(all_reg), np.concatenate(checked)
    return {"layouts": layouts, "weights_per_layout": weights, "seed": seed, "tolerance": tolerance,
            "episodes": int(reg.size), "within_1pct": int(np.sum(reg <= tolerance)),
            "median_regret_pct": float(100 * np.median(reg)), "max_regret_pct": float(100 * np.max(reg)),
            "terminated": int(home), "within_1pct_per_layout": per,
            "layouts_fully_served": int(sum(p == weights for p in per)),
            "checked": {"within_1pct": int(np.sum(creg <= tolerance)), "max_regret_pct": float(100 * np.max(creg)),
                        "replaced": int(replaced)},
            "seconds": round(time.perf_counter() - t0, 1)}
