"""The experiment with ``--planner checked`` against ``--planner exact``: is Table I the same, paired by user?

    cred experiment --domain gridworld --seed 0 --planner checked --methods mbp cr cred --out results/meta_policy/checked/gridworld
    cred experiment --domain street --seed 0 --planner checked --methods mbp cr cred --out results/meta_policy/checked/street
    python -m evaluate.learned_planner --part checked_vs_exact \\
        --pair gridworld results/cred_surrogate/seed0/gridworld/results.json results/meta_policy/checked/gridworld/results.json \\
        --pair street results/cred_surrogate/seed0/street/results.json results/meta_policy/checked/street/results.json \\
        --out results/meta_policy/checked_vs_exact.md

The same users (same seed: the same ground-truth weights and answer streams) run once with each planner.
The exact reference must hold the same methods as the checked run was made with: ``results/cred_surrogate``
(CRED with the surrogate design, the other methods as in ``results/route_cost``).
The checked planner's routes are exact-optimal (:class:`credtorch.learned.planners.CheckedPlanner`), and
among tied routes it takes value iteration's, with the float32 tie band ``--planner exact`` uses; float32
rounding at the band's edge can still send a run elsewhere, so queries, answers and beliefs may differ
from the exact run's, and the question is whether the final metrics do. For
each domain, method and Table I metric (test maps, last iteration; a user's value is their mean over the
test maps): the mean of each planner, the paired difference checked - exact with its 95 % bootstrap
interval over users, and a two-sided paired Wilcoxon test, Holm-corrected over all comparisons of the
table. "Same" means no significant difference; the seed-to-seed spread of the exact runs (seeds 0-2 in
``results/route_cost``) is the noise to compare the differences with.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from credtorch.study import stats
from credtorch.study.report import METRICS, final_iteration, method_name, methods


def compare(exact: dict, checked: dict) -> list[dict]:
    rows = []
    for m in methods(checked):
        if m not in methods(exact):
            continue
        it = final_iteration(checked, m)
        for metric in METRICS:
            units, a = stats.user_values(checked, m, metric, it)
            _, b = stats.user_values(exact, m, metric, it, units=units)
            t = stats.paired_wilcoxon(a, b)
            rows.append({"method": m, "metric": metric, "iteration": it, "users": t.n, "checked": t.mean_a,
                         "exact": t.mean_b, "diff": t.mean_diff, "ci": [t.diff.low, t.diff.high], "p": t.p,
                         "note": t.note})
    p_holm = stats.holm([r["p"] for r in rows])
    for r, q in zip(rows, p_holm):
        r["p_holm"] = float(q)
        r["significant"] = bool(np.isfinite(q) and q < stats.ALPHA)
    return rows


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pair", nargs=3, action="append", metavar=("DOMAIN", "EXACT_JSON", "CHECKED_JSON"),
                   required=True)
    p.add_argument("--out", type=Path, default=Path("results/meta_policy/checked_vs_exact.md"))
    a = p.parse_args(argv)
    out: dict = {}
    lines = ["# `--planner checked` against `--planner exact` (`python -m evaluate.learned_planner --part checked_vs_exact`)", "",
             "Same seed, same users; test maps at the last iteration; paired over users: mean difference "
             "checked − exact [95 % bootstrap CI], two-sided paired Wilcoxon, Holm over the rows of a domain.", ""]
    for domain, exact_path, checked_path in a.pair:
        from credtorch.study.pooling import read_results

        rows = compare(read_results(exact_path), read_results(checked_path))
        out[domain] = rows
        lines += [f"## {domain}", "", "| method | metric | users | exact | checked | checked − exact [95 % CI] | "
                  "Holm p | significant |", "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {method_name(r['method'])} | {r['metric']} | {r['users']} | {r['exact']:.4g} | "
                         f"{r['checked']:.4g} | {r['diff']:+.3g} [{r['ci'][0]:+.3g}, {r['ci'][1]:+.3g}] | "
                         f"{'– (identical)' if r['note'] == 'all differences zero' else format(r['p_holm'], '.3g')} | "
                         f"{'yes' if r['significant'] else 'no'} |")
        lines.append("")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    a.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    print("\n".join(lines))
    return out


if __name__ == "__main__":
    main()
