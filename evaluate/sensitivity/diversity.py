"""CR's and CRED's counterfactual weights: the paper's cosine rule against diversity measured on the weights'
optimal routes (:func:`credtorch.queries.counterfactual.route_diverse`), at the same beliefs.

    python -m evaluate.sensitivity --part diversity --out results/sensitivity/diversity

Per domain: the users of seeds 0, 1 and 2 (10 each), their beliefs after 3 and 10 random answers
(:func:`credtorch.study.compare.compare_queries`, horizon ``2e``), and the query of CR and of CRED under each rule;
per method and answer count the mean gain (nats), the paired difference routes − cosine with its 95 %
bootstrap interval over users, and the two-sided paired Wilcoxon p, Holm-corrected over the four
comparisons of a domain (2 methods x 2 answer counts). The routes rule would become the default only if it
is significantly better (Holm) for both methods at both counts; ``OUT/diversity.md`` says whether it is.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def routes_factory(method: str):
    from credtorch.queries.methods import make_generator

    return lambda domain, env, horizon: make_generator(method, domain, env, horizon=horizon, diversity="routes")


def main(argv: list[str] | None = None) -> int:
    from credtorch.study.compare import compare_queries_pooled
    from credtorch.study.stats import holm, paired_wilcoxon

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/sensitivity/diversity"))
    p.add_argument("--domains", nargs="+", choices=("gridworld", "street"), default=["gridworld", "street"])
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    lines = ["# Counterfactual weights: the cosine rule (the paper's) against route diversity", "",
             f"Same beliefs (compare-queries: users 0-{args.users - 1} of seeds {', '.join(map(str, args.seeds))}, "
             "beliefs after 3 and 10 random answers, horizon 2e); mean information gain (nats); routes − "
             "cosine: mean paired difference [95 % bootstrap CI over users], two-sided paired Wilcoxon p, "
             "Holm over the domain's four comparisons.", ""]
    verdicts = {}
    for domain in args.domains:
        res = compare_queries_pooled(domain, (3, 10), args.users, args.seeds, label=domain, methods=("cr", "cred"),
                                     variants={f"{m}@routes": routes_factory(m) for m in ("cr", "cred")})
        (args.out / f"{domain}.json").write_text(json.dumps(res, indent=1) + "\n")
        tests = {(m, k): paired_wilcoxon(res["users"][k][f"{m}@routes"], res["users"][k][m])
                 for m in ("cr", "cred") for k in ("3", "10")}
        adj = holm([t.p for t in tests.values()])
        lines += [f"## {domain}", "", "| method | answers | cosine | routes | routes − cosine | p | Holm p |",
                  "|---|---|---|---|---|---|---|"]
        better = True
        for (key, t), ph in zip(tests.items(), adj):
            m, k = key
            c = float(np.mean(res["users"][k][m]))
            r = float(np.mean(res["users"][k][f"{m}@routes"]))
            lines.append(f"| {m.upper()} | {k} | {c:.3f} | {r:.3f} | {t.mean_diff:+.3f} [{t.diff.low:+.3f}, "
                         f"{t.diff.high:+.3f}] | {t.p:.2g} | {ph:.2g} |")
            better = better and (t.mean_diff > 0 and ph < 0.05)
        verdicts[domain] = better
        lines += ["", f"Routes rule significantly better for both methods at both counts: "
                      f"{'yes' if better else 'no'}.", ""]
    adopt = all(verdicts.values())
    lines.append(f"Adopted as the default: {'yes' if adopt else 'no'} (needs a significant gain, after Holm, for CR "
                 "and CRED at 3 and 10 answers in every domain).")
    (args.out / "diversity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
