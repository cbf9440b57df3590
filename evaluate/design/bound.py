"""An exact upper bound on the information gain of any pair of GridWorld routes of a given length.

    python -m evaluate.design --part bound           # results/design/bound/grid_bound.{json,md}
    python -m evaluate.design --part bound --users 2 --lengths 28 32 --out /tmp/gb

Why: with RR's walks run to ``S-1`` (224 moves) RR's GridWorld query was far more informative than CRED's
(``results/compare_queries/``, ``results/query_anatomy/``), and the part ``screen`` found no 15 x 15
terrain space whose counterfactual queries came close. This script asks the question for *every* map at once.

A GridWorld move's features are the one-hot terrain of the cell it enters (:mod:`credtorch.envs.gridworld`),
so a route of ``n`` moves has ``Phi = a``, a vector of ``D = 4`` non-negative integers with ``sum(a) = n``,
and a query of two routes of ``n_A`` and ``n_B`` moves has ``psi = a - b``. Under the paper's likelihood
(Eq. 1) the information gain (Eq. 2) depends on the query only through ``psi`` and the belief
(:mod:`credtorch.queries.information`), and ``gain(psi) = gain(-psi)``. So

    G(L) = max { gain(a - b) : a, b in Z_{>=0}^D, n_0 <= sum(a), sum(b) <= L }

bounds from above the gain of **every** query whose two routes have at most ``L`` moves, in **any** map with
the training map's start and goal, whatever its terrain and whichever method made the query (``n_0``, the
Manhattan distance from start to goal, is the fewest moves any route has: 28 on the 15 x 15 maps). Any
designed map, with any design space or any VAE, and any counterfactual weights, stays below ``G(L)`` when
its routes are at most ``L`` moves long.

The set is enumerated exactly (one ``psi`` of each ``+-`` pair, ``psi != 0``; a ``psi`` is in the set of
``L`` when ``m(psi) <= L``, ``m(psi) = n_B + max(s, 0)`` with ``s = sum(psi)`` and ``n_B = max(n_0, neg,
n_0 - s, pos - s)``, ``pos`` / ``neg`` the sums of the positive / negative parts). Every candidate is scored
with 1,000 evenly spaced belief samples in float32; for each ``L`` the ``--recheck`` best are recomputed in
float64 with the methods' 5,000 samples (``InformationConfig``), and ``G(L)`` is the best of those.

The beliefs are ``cred compare-queries``'s (each user's belief after 3 and 10 answered random queries on the
training map, seed ``--seed``; the random queries are walks of :data:`credtorch.study.compare.BELIEF_HORIZON`), so
RR's query (recomputed here under ``--horizon``, default ``2e``: walks of at most ``T`` = 56 moves on the
15 x 15 maps, so ``G(T)`` bounds RR's query too) and CRED's (read from ``--compare``, by default the
same-belief comparison ``results/sensitivity/compare_gridworld_2e.json``, for the units ``[seed, user]``
it holds, when its horizon and belief horizon are this run's; the stored RR gains of those units are checked
against the recomputed ones) sit beside the bound, paired by user: Wilcoxon signed-rank of each against RR,
Holm over the comparisons at each answer count. The output records the horizon and the file read.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from credtorch.core.metrics import evenly_spaced
from credtorch.core.users import ground_truth_weights
from credtorch.planning.horizon import DEFAULT_HORIZON, parse_horizon
from credtorch.study.compare import (BELIEF_HORIZON, ask, compare_seeds, paired_tests, query_seed, random_answer_beliefs,
                                     training_map)
from credtorch.queries.base import InformationConfig
from credtorch.queries.information import information_gain

ROOT = Path(__file__).resolve().parents[2]
SCREEN_SAMPLES = 1000
#: The same-belief comparison whose CRED gains sit beside the bound (``python -m evaluate.sensitivity``).
COMPARE_FILE = ROOT / "results" / "sensitivity" / "compare_gridworld_2e.json"


def candidates(n0: int, L: int, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ``psi = a - b`` of the module docstring with ``m(psi) <= L``, one of each ``+-`` pair, and its
    ``m``: ``([P, dim] float32, [P] long)``. Built one value of the first entry at a time (memory
    ``O(L^(dim - 1))``)."""
    r = np.arange(-L, L + 1)
    rest = np.stack(np.meshgrid(*([r] * (dim - 1)), indexing="ij"), -1).reshape(-1, dim - 1)
    psis, ms = [], []
    for x in range(0, L + 1):
        g = np.concatenate([np.full((len(rest), 1), x), rest], 1)
        nz = g != 0
        first = np.where(nz.any(1), g[np.arange(len(g)), nz.argmax(1)], 0)
        g = g[first > 0]  # psi != 0, first non-zero entry positive: one of each +- pair
        pos, neg, s = np.clip(g, 0, None).sum(1), np.clip(-g, 0, None).sum(1), g.sum(1)
        nb = np.maximum.reduce([np.full_like(s, n0), neg, n0 - s, pos - s])
        m = nb + np.maximum(s, 0)
        keep = m <= L
        psis.append(g[keep])
        ms.append(m[keep])
    return torch.as_tensor(np.concatenate(psis), dtype=torch.float32), torch.as_tensor(np.concatenate(ms))


def bounds(belief, psi: torch.Tensor, m: torch.Tensor, lengths, recheck: int, chunk: int = 1 << 10) -> dict:
    """``{L: (G(L), its best psi, the float32 screen's best gain)}`` at ``belief`` (module docstring)."""
    screen = evenly_spaced(belief.samples, SCREEN_SAMPLES).float()
    g = torch.cat([information_gain(psi[i:i + chunk], screen, belief.likelihood) for i in range(0, len(psi), chunk)])
    full = evenly_spaced(belief.samples, InformationConfig().num_samples).to(torch.float64)
    out = {}
    for L in lengths:
        idx = (m <= L).nonzero().squeeze(1)
        top = idx[g[idx].topk(min(recheck, len(idx))).indices]
        exact = information_gain(psi[top].to(torch.float64), full, belief.likelihood)
        k = int(exact.argmax())
        out[L] = (float(exact[k]), [int(x) for x in psi[top[k]]], float(g[idx].max()))
    return out


def stored_gains(path: Path, seed: int, users: int, horizon: str, answers) -> dict | None:
    """``{k: {method: [gain of user 0, ...]}}`` of users ``0..users-1`` of ``seed`` from a ``cred
    compare-queries`` result (one seed, or several pooled: ``config["units"]``), or ``None`` with a line on
    stderr when the file is absent, has another horizon or belief horizon, or lacks a user or count."""
    if not path.is_file():
        print(f"grid_bound: {path} not found; no CRED row", file=sys.stderr)
        return None
    stored = json.loads(path.read_text())
    c = stored["config"]
    rule = (c.get("horizon") or {}).get("rule")
    if rule != horizon or c.get("belief_horizon") != BELIEF_HORIZON:
        print(f"grid_bound: {path} has horizon {rule} / belief horizon {c.get('belief_horizon')}, not "
              f"{horizon} / {BELIEF_HORIZON}; no CRED row", file=sys.stderr)
        return None
    units = c.get("units") or [[c["seed"], u] for u in range(int(c["users"]))]
    index = {(int(s), int(u)): i for i, (s, u) in enumerate(units)}
    if any((seed, u) not in index for u in range(users)) or any(str(k) not in stored["users"] for k in answers):
        print(f"grid_bound: {path} lacks users 0-{users - 1} of seed {seed}; no CRED row", file=sys.stderr)
        return None
    pos = [index[(seed, u)] for u in range(users)]
    return {str(k): {m: [v[i] for i in pos] for m, v in stored["users"][str(k)].items()} for k in answers}


def run(users: int, seed: int, lengths, recheck: int, answers=(3, 10), horizon: str = DEFAULT_HORIZON,
        compare_file: Path = COMPARE_FILE) -> dict:
    rule = parse_horizon(horizon).rule
    env, train = training_map("gridworld")
    n0 = int(train.hops_to_goal()[train.start])
    lengths = sorted(set(int(L) for L in lengths))
    if lengths[0] < n0:
        print(f"grid_bound: every route has at least {n0} moves; --lengths must be >= {n0}", file=sys.stderr)
        raise SystemExit(2)
    psi, m = candidates(n0, lengths[-1], train.feature_dim)
    print(f"{len(psi)} candidate psi (one of each +- pair) for L <= {lengths[-1]}", flush=True)
    weights = ground_truth_weights(train.feature_dim, 10, seed=seed)[:users]
    keys = [f"bound_{L}" for L in lengths]
    res = {"seed": seed, "users": users, "fewest_moves": n0, "lengths": lengths, "candidates": len(psi),
           "horizon": {"rule": rule, "moves": {train.name: parse_horizon(rule).moves(train)}},
           "belief_horizon": BELIEF_HORIZON,
           "screen_samples": SCREEN_SAMPLES, "recheck": recheck, "answers": list(answers),
           "gains": {str(k): {n: [] for n in ["rr", *keys]} for k in answers},
           "rr_psi_norm": {str(k): [] for k in answers},
           "best_psi": {str(k): {n: [] for n in keys} for k in answers},
           "screen_max": {str(k): {n: [] for n in keys} for k in answers}}
    t0 = time.perf_counter()
    for u in range(users):
        beliefs = random_answer_beliefs(train, weights[u], seed, u, answers)
        base = compare_seeds(seed, u)[2]
        for k in answers:
            q, _ = ask("rr", "gridworld", env, train, beliefs[k], query_seed(base, k), rule)  # compare-queries' call
            cell = res["gains"][str(k)]
            cell["rr"].append(float(q.info_gain))
            res["rr_psi_norm"][str(k)].append(float(q.psi.norm()))
            for L, (G, best, scr) in bounds(beliefs[k], psi, m, lengths, recheck).items():
                cell[f"bound_{L}"].append(G)
                res["best_psi"][str(k)][f"bound_{L}"].append(best)
                res["screen_max"][str(k)][f"bound_{L}"].append(scr)
            print(f"user {u} after {k}: RR {cell['rr'][-1]:.3f}  " + "  ".join(
                f"G({L}) {cell[f'bound_{L}'][-1]:.3f}" for L in lengths) + f"  ({time.perf_counter() - t0:.0f} s)",
                flush=True)
    stored = stored_gains(Path(compare_file), seed, users, rule, answers)
    if stored is not None and all("cred" in stored[str(k)] for k in answers):
        res["compare_file"] = str(Path(compare_file).resolve().relative_to(ROOT)) \
            if Path(compare_file).resolve().is_relative_to(ROOT) else str(compare_file)
        for k in answers:
            res["gains"][str(k)]["cred"] = stored[str(k)]["cred"]
            if "rr" in stored[str(k)]:  # the same beliefs and query seeds: the same RR query
                res.setdefault("rr_stored_max_abs_diff", {})[str(k)] = float(np.max(np.abs(
                    np.array(stored[str(k)]["rr"]) - np.array(res["gains"][str(k)]["rr"]))))
    res["tests"] = {str(k): paired_tests(res["gains"][str(k)], reference="rr")
                    for k in answers}
    res["seconds"] = time.perf_counter() - t0
    return res


def markdown(res: dict) -> str:
    names = [n for n in res["gains"][str(res["answers"][0])] if n != "rr"]
    label = {n: (f"G({n.split('_')[1]}): any pair of routes of <= {n.split('_')[1]} moves" if n.startswith("bound")
                 else f"CRED's query (`{res.get('compare_file', '?')}`)") for n in names}
    lines = [f"GridWorld, 15 x 15 maps with the training map's start and goal (fewest moves {res['fewest_moves']}): "
             f"the most information any pair of routes of at most L moves can carry, in any terrain "
             f"(`python -m evaluate.design --part bound`; exact enumeration of {res['candidates']:,} feature differences), at the "
             f"beliefs of `cred compare-queries` (users 0-{res['users'] - 1} of seed {res['seed']}, beliefs made "
             f"with {res.get('belief_horizon', 'S-1')} walks); trajectory horizon "
             f"{res.get('horizon', {}).get('rule', 'S-1')} ("
             + ", ".join(f"{v} moves on {m}" for m, v in res.get("horizon", {}).get("moves", {}).items())
             + "); mean over users, and the paired difference to RR's query", "",
             "| query | " + " | ".join(f"gain after {k} | − RR (Holm p)" for k in res["answers"]) + " |",
             "|---|" + "---|---|" * len(res["answers"])]
    rows = [("rr", f"RR's query on the training map (walks of <= "
                   f"{next(iter(res.get('horizon', {}).get('moves', {}).values()), '?')} moves)")] + [(n, label[n]) for n in names]
    for n, text in rows:
        cells = []
        for k in map(str, res["answers"]):
            v = res["gains"][k][n]
            t = res["tests"][k].get(n)
            cells.append(f"{np.mean(v):.3f}")
            if t is None:
                cells.append("–")
            else:  # paired_tests gives RR − row; the table shows row − RR
                p = "n/a" if t["p_holm"] is None else f"{t['p_holm']:.3g}"
                cells.append(f"{-t['mean_diff']:+.3f} ({p})")
        lines.append(f"| {text} | " + " | ".join(cells) + " |")
    lines += ["", "RR's |psi| (L2), mean: " + ", ".join(
        f"{np.mean(res['rr_psi_norm'][str(k)]):.0f} after {k}" for k in res["answers"]) + "; the bound's best psi "
        "(terrain counts of route A minus route B, brick, gravel, sand, grass) per user:", ""]
    for k in map(str, res["answers"]):
        for n in names:
            if n.startswith("bound"):
                lines.append(f"- after {k}, {label[n].split(':')[0]}: " + "; ".join(
                    f"{tuple(p)} |psi| {np.linalg.norm(p):.0f}" for p in res["best_psi"][k][n]))
    lines += ["", "Users whose row is above RR's query: " + "; ".join(
        f"after {k}: " + ", ".join(f"{label[n].split(':')[0]} {sum(x > r for x, r in zip(res['gains'][k][n], res['gains'][k]['rr']))}"
                                   f" of {len(res['gains'][k]['rr'])}" for n in names) for k in map(str, res["answers"])) + "."]
    if "rr_stored_max_abs_diff" in res:
        lines += ["", "RR's gains recomputed here against the same users' RR gains in the CRED file (same beliefs "
                  "and query seeds): largest absolute difference " + ", ".join(
                      f"{v:.2g} after {k}" for k, v in res["rr_stored_max_abs_diff"].items()) + "."]
    lines += ["", "p: two-sided paired Wilcoxon signed-rank over users; Holm over the rows at each count. Each "
              f"bound is screened with {res['screen_samples']} belief samples and its best {res['recheck']} "
              "rechecked with the methods' 5,000 in float64."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lengths", type=int, nargs="+", default=[28, 34, 40, 56])
    p.add_argument("--recheck", type=int, default=500)
    p.add_argument("--horizon", default=DEFAULT_HORIZON,
                   help="trajectory horizon of RR's query (credtorch.planning.horizon; default 2e)")
    p.add_argument("--compare", type=Path, default=COMPARE_FILE,
                   help="the same-belief comparison (cred compare-queries JSON) CRED's gains are read from")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design" / "bound")
    a = p.parse_args(argv)
    if not 1 <= a.users <= 10:
        print("grid_bound: --users must be 1..10 (the ground truth has ten users)", file=sys.stderr)
        raise SystemExit(2)
    torch.set_num_threads(1)
    res = run(a.users, a.seed, a.lengths, a.recheck, horizon=a.horizon, compare_file=a.compare)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "grid_bound.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "grid_bound.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
