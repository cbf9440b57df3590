"""Two sections of ``report.md`` that a verdict can be cited from: H2 measured against the ground truth, and
which methods are *level* with CRED by an equivalence test (:mod:`credtorch.study.inference`).

**H2 against the ground truth.** The paper's H2: CRED "reaches the ground truth reward the fastest,
converging within 15 iterations". Per simulated user, the iterations until the learned reward reaches the
ground truth: the first iteration from which the *training map's* policy accuracy (the share of states
where the belief's policy takes an action optimal for the true reward, :mod:`credtorch.core.metrics`) stays
at or above :data:`H2_ACCURACY` up to the budget, censored at the budget where it does not
(:func:`~credtorch.study.inference.iterations_to_truth`). Policy accuracy, not the weights' cosine: what the
person gets from the learned reward is its policy, and under the route-cost model the weights' scale
matters as well as their direction. The threshold was fixed here before it was applied to any results:
0.95, one state in twenty where the learned policy errs. CRED against each baseline, paired by user: a
Wilcoxon signed-rank test on the iterations (a censored user counted as the budget + 1), Holm's correction
over the baselines. **Holds** iff CRED's mean is below every baseline's and each adjusted p is below
alpha; **does not hold** iff a baseline is significantly faster; otherwise no significant difference.

**Level.** Two methods are called level on a metric only where the TOST of their users' paired values
shows equivalence within the margin of :data:`credtorch.study.inference.MARGINS` (set before the runs),
Holm-corrected over the baselines of that metric; otherwise the difference is "not significant", never
"level".
"""

from __future__ import annotations

import math

import numpy as np

from credtorch.study import stats
from credtorch.study.inference import MARGINS, compare_iterations_to_truth, iterations_to_truth, tost_paired
from credtorch.study.report.data import (ALPHA, OURS, TABLE_HEADERS, _p, final_iteration, iterations, method_name,
                                         methods)
from credtorch.study.report.tables import route_counts

#: The training map's policy accuracy from which a user's learned reward counts as the ground truth.
H2_ACCURACY = 0.95
#: The paper's claim: converging within this many iterations.
PAPER_H2_ITERATIONS = 15


def user_iterations_to_truth(results: dict, method: str, threshold: float = H2_ACCURACY):
    """``(units, iterations)``: per simulated user of ``method``, :func:`iterations_to_truth` of the training
    map's policy accuracy (``None``: censored), and the budget (the final iteration)."""
    fi = final_iteration(results)
    its = [i for i in iterations(results) if fi is not None and i <= fi]
    units = stats.all_units(results, methods(results))
    curves = stats.user_curves(results, method, "policy_accuracy", its, units, maps=[results["train_map"]])
    return units, [iterations_to_truth(its, c, threshold) for c in curves], fi


def test_map_section(results: dict, counts: dict | None = None) -> list[str]:
    """The section "Do the test maps tell the users apart?": per test map, the users' distinct optimal routes
    and how many users' routes detour (:func:`~credtorch.study.report.tables.route_counts`: the runs' true
    weights, the runs' planning model). A map where every user takes a fewest-move route measures little."""
    counts = route_counts(results) if counts is None else counts
    model = str((results.get("config") or {}).get("model", "undiscounted"))
    n = next((c[2] for c in counts.values() if isinstance(c, tuple)), 0)
    out = ["## Do the test maps tell the users apart?", "",
           f"Per test map, the optimal routes of the {n} users' true weights (exact value iteration, "
           f"planning model {model}): distinct routes, and users whose route takes more moves than the map's "
           "fewest-move route (detours).", "", "| Map | Distinct routes | Detouring users |", "|---|---|---|"]
    if not counts:
        return out[:2] + ["No true weights in the runs."]
    for name, c in counts.items():
        out.append(f"| {name} | {c[0]} | {c[1]}/{c[2]} |" if isinstance(c, tuple) else f"| {name} | – ({c}) | – |")
    return out


def h2_to_truth_section(results: dict, alpha: float = ALPHA) -> list[str]:
    """The section "H2 against the ground truth" (module docstring)."""
    ms = methods(results)
    out = ["## H2 against the ground truth", "",
           f"Per user: the first iteration from which the training map's ({results.get('train_map', '?')}) policy "
           f"accuracy stays >= {H2_ACCURACY} up to the budget (censored where it does not; threshold fixed "
           "before the analysis, credtorch/study/report/truth.py). CRED against each baseline: paired Wilcoxon "
           "signed-rank on the iterations, a censored user counted as budget + 1, Holm over the baselines.", ""]
    if OURS not in ms or len(ms) < 2 or not results.get("train_map"):
        return out + ["Verdict: cannot be assessed (needs CRED, a baseline and the training map's metrics)."]
    got = {m: user_iterations_to_truth(results, m) for m in ms}
    budget = got[OURS][2]
    out += ["| Method | Users reaching it | Within 15 | Median iteration (censored = budget + 1) | "
            "Mean | CRED − method (mean) | p | p (Holm) |", "|---|---|---|---|---|---|---|---|"]
    comps = {b: compare_iterations_to_truth(got[OURS][1], got[b][1], budget) for b in ms if b != OURS}
    adj = dict(zip(comps, stats.holm([c.p for c in comps.values()])))
    for m in ms:
        its = got[m][1]
        n = len(its)
        reached = sum(v is not None for v in its)
        within = sum(v is not None and v <= PAPER_H2_ITERATIONS for v in its)
        vals = np.array([budget + 1 if v is None else v for v in its], dtype=float)
        c = comps.get(m)
        tail = (["–", "–", "–"] if c is None else
                [f"{c.mean_diff:+.1f}", _p(c.p) if math.isfinite(c.p) else "–",
                 _p(adj[m]) if math.isfinite(adj[m]) else "–"])
        out.append(f"| {method_name(m)} | {reached}/{n} | {within}/{n} | {np.median(vals):g} | {vals.mean():.1f} | "
                   + " | ".join(tail) + " |")
    out.append("")
    faster = [b for b, c in comps.items() if c.mean_diff > 0 and math.isfinite(adj[b]) and adj[b] < alpha]
    ahead = [b for b, c in comps.items() if c.mean_diff < 0 and math.isfinite(adj[b]) and adj[b] < alpha]
    if faster:
        verdict = (f"does not hold here: {', '.join(method_name(b) for b in faster)} reach"
                   f"{'es' if len(faster) == 1 else ''} the ground truth significantly sooner")
    elif len(ahead) == len(comps):
        verdict = "holds here: CRED reaches the ground truth significantly sooner than every baseline"
    else:
        verdict = ("no significant difference here: CRED is not significantly sooner than "
                   + ", ".join(method_name(b) for b in comps if b not in ahead))
    within = sum(v is not None and v <= PAPER_H2_ITERATIONS for v in got[OURS][1])
    out.append(f"Verdict: H2 (against the ground truth) {verdict}; CRED's users reaching it within "
               f"{PAPER_H2_ITERATIONS} iterations: {within}/{len(got[OURS][1])}.")
    return out


def equivalence_section(results: dict, metrics, iteration: int | None = None, maps=None,
                        alpha: float = ALPHA) -> list[str]:
    """The section "Level with CRED?" (module docstring): per metric with a margin and per baseline, the
    paired TOST of the users' values (``iteration``: default the final one; ``maps``: default the test maps),
    Holm-corrected over the baselines of each metric."""
    ms = methods(results)
    if iteration is None:
        iteration = final_iteration(results)
    out = ["## Level with CRED? (equivalence, TOST)", "",
           "Two methods are *level* on a metric only where two one-sided paired t-tests over users show the "
           "difference of means within the margin set before the runs (credtorch/study/inference.py MARGINS), "
           f"Holm over the baselines; iteration {iteration}, {'test maps' if maps is None else ', '.join(maps)}. Otherwise a difference that is not "
           "significant is only that.", "",
           "| Metric (margin) | Baseline | CRED − baseline [90 % t-interval] | TOST p (Holm) | Level? |",
           "|---|---|---|---|---|"]
    if OURS not in ms:
        return out[:2] + ["Cannot be assessed (needs CRED)."]
    for met in metrics:
        if met not in MARGINS:
            continue
        units, a = stats.user_values(results, OURS, met, iteration, maps)
        tests = {}
        for b in ms:
            if b == OURS:
                continue
            _, v = stats.user_values(results, b, met, iteration, maps, units)
            try:
                tests[b] = tost_paired(a, v, MARGINS[met], alpha)
            except ValueError:
                continue
        adj = dict(zip(tests, stats.holm([t.p for t in tests.values()])))
        for b, t in tests.items():
            level = math.isfinite(adj[b]) and adj[b] < alpha
            out.append(f"| {TABLE_HEADERS.get(met, met)} (±{MARGINS[met]:g}) | {method_name(b)} | "
                       f"{t.mean_diff:+.3f} [{t.low:+.3f}, {t.high:+.3f}] | {_p(adj[b])} | "
                       f"{'level' if level else 'not shown level'} |")
    return out
