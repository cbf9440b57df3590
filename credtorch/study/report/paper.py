"""The paper's numbers: Table I, and the report's comparison of the results with it."""

from __future__ import annotations

import numpy as np

from credtorch.study import stats
from credtorch.study.report.data import (DOMAIN_NAMES, METRICS, OURS, TABLE_HEADERS, final_iteration, method_name,
                                         paper_maps,
                                         methods, metric_values, _pm)
from credtorch.study.report.tables import _ci
from credtorch.study.stats import CONFIDENCE


#: Table I of the paper: domain -> method -> metric -> (mean, std), test maps, final iteration.
PAPER_TABLE: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "gridworld": {
        "rr": {"reward_difference_pct": (-4.43, 13.49), "policy_accuracy": (0.92, 0.07), "jaccard": (0.90, 0.22)},
        "mbp": {"reward_difference_pct": (-6.32, 17.05), "policy_accuracy": (0.93, 0.06), "jaccard": (0.91, 0.18)},
        "mbp-ed": {"reward_difference_pct": (-4.77, 15.26), "policy_accuracy": (0.92, 0.06), "jaccard": (0.91, 0.20)},
        "cr": {"reward_difference_pct": (-4.54, 13.88), "policy_accuracy": (0.92, 0.07), "jaccard": (0.89, 0.24)},
        "cred": {"reward_difference_pct": (-0.70, 6.58), "policy_accuracy": (0.98, 0.02), "jaccard": (0.97, 0.12)},
    },
    "street": {
        "rr": {"reward_difference_pct": (-0.33, 1.28), "policy_accuracy": (0.99, 0.01), "jaccard": (0.99, 0.02)},
        "mbp": {"reward_difference_pct": (-0.62, 2.35), "policy_accuracy": (0.99, 0.01), "jaccard": (0.97, 0.11)},
        "mbp-ed": {"reward_difference_pct": (-3.49, 10.62), "policy_accuracy": (0.97, 0.05), "jaccard": (0.92, 0.14)},
        "cr": {"reward_difference_pct": (-1.72, 7.49), "policy_accuracy": (0.98, 0.03), "jaccard": (0.97, 0.07)},
        "cred": {"reward_difference_pct": (-0.01, 0.05), "policy_accuracy": (1.00, 0.01), "jaccard": (1.00, 0.00)},
    },
}


def _paper_comparison(results: dict, n_resamples: int, seed: int) -> list[str]:
    dom = results.get("domain")
    out = ["## Comparison with the paper's Table I", ""]
    if dom not in PAPER_TABLE:
        return out + [f"No paper numbers for domain {dom!r}."]
    it = final_iteration(results)
    maps = paper_maps(results)
    where = "test maps" if maps is None else "the paper's test maps, " + ", ".join(maps)
    out += [f"Paper ({DOMAIN_NAMES[dom]}) vs here ({where}, iteration {it}), mean ± std over (user, map) "
            "values as the paper prints them (descriptive).", "",
            "| Method | " + " | ".join(f"{TABLE_HEADERS[m]} paper | here" for m in METRICS) + " |",
            "|---|" + "---|---|" * len(METRICS)]
    here = {}
    for m in methods(results):
        cells = []
        for met in METRICS:
            p = PAPER_TABLE[dom].get(m, {}).get(met)
            v = metric_values(results, m, met, it, maps) if it is not None else np.zeros(0)
            here[(m, met)] = v
            cells += ["–" if p is None else f"{p[0]:.2f} ± {p[1]:.2f}", _pm(v)]
        out.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    out.append("")
    if OURS not in methods(results):
        return out + ["CRED was not run: no comparison of CRED with the paper."]
    parts, meets_all, inside = [], True, []
    for met in METRICS:
        v = here[(OURS, met)]
        p = PAPER_TABLE[dom][OURS][met][0]
        if v.size == 0:
            meets_all = False
            parts.append(f"{TABLE_HEADERS[met]}: no values")
            continue
        ok = round(float(v.mean()), 2) >= p
        meets_all &= ok
        parts.append(f"{TABLE_HEADERS[met]} {v.mean():.2f} vs {p:.2f} ({'meets/beats' if ok else 'below'})")
        ci = stats.bootstrap_mean_ci(stats.user_values(results, OURS, met, it, maps)[1], n_resamples, CONFIDENCE, seed)
        inside.append(f"{TABLE_HEADERS[met]} {p:.2f} " + ("inside" if ci.contains(p) else "outside")
                      + f" {_ci(ci)}")
    out.append(("CRED **meets or beats** the paper's numbers on all three metrics" if meets_all else
                "CRED **does not meet** the paper's numbers on every metric")
               + " (means rounded to 2 decimals, higher is better): " + "; ".join(parts) + ".")
    if inside:
        out += ["", "The paper's CRED means against the 95 % bootstrap interval over users here: "
                + "; ".join(inside) + "."]
    return out
