"""Directions beyond the paper, at the same beliefs: environment design applied to RR's pool (RR+ED), CR's
pair chosen from counterfactual routes and random walks together (CR+walks), and the same inside CRED's
design (CRED+walks), against the paper's methods.

    python -m evaluate.sensitivity --part beyond --out results/sensitivity/beyond

Per domain: the users of seeds 0, 1 and 2 (10 each), beliefs after 3 and 10 random answers
(:func:`credtorch.study.compare.compare_queries`, horizon ``2e``, every trajectory capped at ``T``). Each new
generator is compared with every paper method (RR, MBP, MBP+ED, CR, CRED), paired by user: mean difference
with its 95 % bootstrap interval, two-sided paired Wilcoxon, Holm over the five comparisons of that
generator and answer count. A generator "beats every method" at a count when it is above each of them with
a Holm-significant difference. ``OUT/<domain>.json`` holds every value, ``OUT/beyond.md`` the tables.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

PAPER = ("rr", "mbp", "mbp-ed", "cr", "cred")
NAMES = {"rr": "RR", "mbp": "MBP", "mbp-ed": "MBP+ED", "cr": "CR", "cred": "CRED",
         "rr+ed": "RR+ED", "cr+walks": "CR+walks", "cred+walks": "CRED+walks"}


def factories() -> dict:
    from credtorch.queries.methods import design_space, surrogate_design
    from credtorch.queries.counterfactual import CounterfactualWithWalks
    from credtorch.queries.design import EnvironmentDesign
    from credtorch.queries.random_rollouts import RandomRollouts

    return {
        "rr+ed": lambda domain, env, h: EnvironmentDesign(RandomRollouts(), design_space(domain, env)).with_horizon(h),
        "cr+walks": lambda domain, env, h: CounterfactualWithWalks().with_horizon(h),
        "cred+walks": lambda domain, env, h: surrogate_design(CounterfactualWithWalks(),
                                                              design_space(domain, env)).with_horizon(h),
    }


def main(argv: list[str] | None = None) -> int:
    from credtorch.study.compare import compare_queries_pooled
    from credtorch.study.stats import holm, paired_wilcoxon

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/sensitivity/beyond"))
    p.add_argument("--domains", nargs="+", choices=("gridworld", "street"), default=["gridworld", "street"])
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", choices=tuple(NAMES)[5:], default=list(NAMES)[5:])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    made = factories()
    lines = ["# Beyond the paper: new query generators at the same beliefs", "",
             f"Users 0-{args.users - 1} of seeds {', '.join(map(str, args.seeds))}, beliefs after 3 and 10 random "
             "answers (compare-queries), horizon 2e for every trajectory. Mean information gain (nats); "
             "new − method: mean paired difference, Holm p over the five paper methods.", ""]
    for domain in args.domains:
        res = compare_queries_pooled(domain, (3, 10), args.users, args.seeds, label=domain, methods=PAPER,
                                     variants={v: made[v] for v in args.variants})
        (args.out / f"{domain}.json").write_text(json.dumps(res, indent=1) + "\n")
        lines += [f"## {domain}", "", "| generator | candidates / query | gain, 3 answers | gain, 10 answers | "
                  "− best paper method at 3 (Holm p) | − best at 10 (Holm p) | beats every method |",
                  "|---|---|---|---|---|---|---|"]
        for m in list(PAPER) + list(args.variants):
            g = {k: float(np.mean(res["users"][k][m])) for k in ("3", "10")}
            b = res["config"]["budget"].get(m, {})
            bud = f"{b.get('trajectories', 0):,} / {b.get('pairs', 0):,}" if b else "–"
            cells, beats = [], []
            if m in args.variants:
                for k in ("3", "10"):
                    tests = {o: paired_wilcoxon(res["users"][k][m], res["users"][k][o]) for o in PAPER}
                    adj = dict(zip(tests, holm([t.p for t in tests.values()])))
                    best = max(PAPER, key=lambda o: np.mean(res["users"][k][o]))
                    t = tests[best]
                    cells.append(f"{t.mean_diff:+.3f} vs {NAMES[best]} ({adj[best]:.2g})")
                    beats.append(all(tests[o].mean_diff > 0 and adj[o] < 0.05 for o in PAPER))
            lines.append(f"| {NAMES[m]} | {bud} | {g['3']:.3f} | {g['10']:.3f} | "
                         + (" | ".join(cells) if cells else "– | –")
                         + f" | {('yes' if all(beats) else 'no') if beats else '–'} |")
        lines.append("")
    (args.out / "beyond.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
