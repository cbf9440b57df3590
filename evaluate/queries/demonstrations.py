"""Demonstrations before the queries, on the street network: each simulated user first shows D = 3
demonstrations drawn from their own Boltzmann demonstration distribution on the training map
(``cred experiment --user-demonstrations 3``), against the same user with none. RR, MBP and CR, the 10
ground-truth users of seed 0, 15 queries, both under ``--sampler smc`` (so only the demonstrations differ;
the user's answers come from the same stream). Paired by user (demonstrations - none): two-sided Wilcoxon
signed-rank, Holm-corrected per metric and iteration over the three methods; intervals from a bootstrap over
users (10,000 resamples). Before any query (iteration 0) every method's belief is the same, so that
comparison is one test, not one per method. Writes ``OUT/demonstrations.json`` and ``demonstrations.md``;
``--analyse-only`` recomputes the tests and the table from the stored runs.

    python -m evaluate.queries --part demonstrations     # OUT = results/queries/demonstrations
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import wilcoxon

from credtorch.envs.maps import load_environment
from credtorch.core.users import ground_truth_users
from credtorch.queries.methods import DEFAULT_TRAIN_MAP, paper_test_maps
from credtorch.study.experiment import RunSpec, execute_run
from credtorch.study.stats import holm

DOMAIN, SEED, USERS, ITERATIONS, DEMOS = "street", 0, 10, 15, 3
METHODS = ("rr", "mbp", "cr")
METRICS = ("reward_difference_pct", "policy_accuracy", "jaccard")
AT = (0, 3, ITERATIONS)  # after the demonstrations alone, after 3 answers, at the end


def runs(train: str, tests: tuple, users) -> list[dict]:
    """Every (user, method) with ``DEMOS`` demonstrations and with none: the metrics at ``AT``."""
    rows = []
    for u in range(USERS):
        for method in METHODS:
            for d in (0, DEMOS):
                spec = RunSpec(method, train, tuple(users[u].tolist()), ITERATIONS, SEED, tests, u, sampler="smc",
                               user_demonstrations=d)
                c0 = time.process_time()
                res, _ = execute_run(spec)
                row = {"user": u, "method": method, "demonstrations": d, "cpu_s": time.process_time() - c0,
                       "shown": res.get("user_demonstrations", [])}
                for it in AT:
                    m = res["log"][it]["metrics"]
                    for k in METRICS:
                        row[f"{k}@{it}"] = float(np.mean([m[t][k] for t in tests]))
                    row[f"entropy@{it}"] = res["log"][it]["entropy"]
                rows.append(row)
                print(json.dumps({k: v for k, v in row.items() if k != "shown"}), flush=True)
    return rows


def bootstrap_ci(x: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    idx = rng.integers(0, len(x), size=(10_000, len(x)))
    means = x[idx].mean(1)
    return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def comparisons_of(rows: list[dict]) -> list[dict]:
    """With − without demonstrations per iteration of ``AT``, metric and method (module docstring)."""
    rng = np.random.default_rng(0)
    comparisons = []
    for it in AT:
        for k in METRICS + ("entropy",):
            raw = []
            for method in METHODS[:1] if it == 0 else METHODS:  # before any query the methods share the belief
                a = np.array([r[f"{k}@{it}"] for r in rows if r["method"] == method and r["demonstrations"] == DEMOS])
                b = np.array([r[f"{k}@{it}"] for r in rows if r["method"] == method and r["demonstrations"] == 0])
                diff = a - b
                p = 1.0 if np.allclose(diff, 0) else float(wilcoxon(a, b).pvalue)
                raw.append(p)
                comparisons.append({"iteration": it, "metric": k, "method": "all" if it == 0 else method,
                                    "with": float(a.mean()),
                                    "without": float(b.mean()), "diff": float(diff.mean()),
                                    "ci": bootstrap_ci(diff, rng), "p": p})
            for c, adj in zip(comparisons[-len(raw):], holm(raw)):
                c["holm_p"] = float(adj)
    return comparisons


def markdown(rows: list[dict], comparisons: list[dict], tests: tuple) -> str:
    names = {"reward_difference_pct": "reward diff. %", "policy_accuracy": "accuracy", "jaccard": "Jaccard",
             "entropy": "entropy (nats)"}
    lines = [f"# {DEMOS} demonstrations before the queries against none ({DOMAIN}, seed {SEED}, {USERS} users, "
             f"{ITERATIONS} queries, SMC)", "",
             "Made by `python -m evaluate.queries --part demonstrations`. Test-map metrics (mean over the test maps "
             f"{', '.join(tests)}) after the demonstrations alone (iteration 0), after 3 answers and at the end; "
             "with − without: mean paired difference over users [95 % bootstrap interval], Holm p over the three "
             "methods (two-sided paired Wilcoxon; at iteration 0, before any query, the methods share the belief: one "
             "test, its p uncorrected).", "",
             "| iteration | metric | method | with | without | with − without | Holm p |", "|---|---|---|---|---|---|---|"]
    for c in comparisons:
        lines.append(f"| {c['iteration']} | {names[c['metric']]} | {c['method'].upper() if c['method'] != 'all' else 'all'} | {c['with']:.3f} | "
                     f"{c['without']:.3f} | {c['diff']:+.3f} [{c['ci'][0]:+.3f}, {c['ci'][1]:+.3f}] | "
                     f"{c['holm_p']:.2g} |")
    cpu = {d: np.mean([r["cpu_s"] for r in rows if r["demonstrations"] == d]) for d in (0, DEMOS)}
    lines += ["", f"CPU time per run: {cpu[0]:.1f} s without, {cpu[DEMOS]:.1f} s with the demonstrations."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--analyse-only", action="store_true", help="the tests and the table from the stored runs")
    parser.add_argument("--out", type=Path, default=Path("results/queries/demonstrations"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    train, tests = DEFAULT_TRAIN_MAP[DOMAIN], paper_test_maps(DOMAIN)
    dim = load_environment(train).to_mdp().feature_dim
    users = ground_truth_users(DOMAIN, dim, seed=SEED)[:USERS]
    if args.analyse_only:
        rows = json.loads((args.out / "demonstrations.json").read_text())["rows"]
    else:
        rows = runs(train, tests, users)
    comparisons = comparisons_of(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "demonstrations.json").write_text(json.dumps({"domain": DOMAIN, "seed": SEED, "users": USERS,
                                                               "iterations": ITERATIONS, "demonstrations": DEMOS,
                                                               "sampler": "smc", "rows": rows,
                                                               "comparisons": comparisons}, indent=1))
    text = markdown(rows, comparisons, tests)
    (args.out / "demonstrations.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
