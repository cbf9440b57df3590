"""Batch queries on GridWorld with CR: b = 1 (30 rounds) against b = 5 (6 rounds) and b = 10 (3 rounds), with
every batch rule of BATCH_METHODS (greedy, medoids, boundary_medoids, successive_elimination, dpp), 30 questions
for each of the first 5 ground-truth users of seed 0. Paired by user against b = 1: two-sided Wilcoxon
signed-rank, Holm-corrected per column over the comparisons against b = 1. Writes ``OUT/batch.json``
(``batch.md`` beside it is the written account of those numbers).

    python -m evaluate.queries --part batches            # OUT = results/queries/batches
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import wilcoxon

from credtorch.core.users import ground_truth_users
from credtorch.queries.batch import BATCH_METHODS
from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP
from credtorch.study.experiment import RunSpec, execute_run
from credtorch.study.stats import holm

QUESTIONS, USERS, SEED = 30, 5, 0
CONFIGS = [(1, "greedy")] + [(b, method) for b in (5, 10) for method in BATCH_METHODS]
METRICS = ("reward_difference_pct", "policy_accuracy", "jaccard")
COLUMNS = ("info_per_question", "entropy_drop_per_question", "wall_s", "cpu_s", "learning_s", "cpu_s_per_question",
           "learning_s_per_question") + METRICS


def runs(train: str, tests: tuple, users) -> list[dict]:
    """One CR run per user and (batch size, batch rule): its timings, learning and final test-map metrics."""
    rows = []
    for u in range(USERS):
        for b, method in CONFIGS:
            spec = RunSpec("cr", train, tuple(users[u].tolist()), QUESTIONS // b, SEED, tests, u,
                           batch=b, batch_method=method)
            t0, c0 = time.perf_counter(), time.process_time()
            res, _ = execute_run(spec)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            last = res["log"][-1]["metrics"]
            asked = res["log"][-1].get("questions", QUESTIONS)  # a round may ask fewer than b (its note)
            row = {"user": u, "batch": b, "method": method, "rounds": QUESTIONS // b, "questions": asked, "wall_s": wall, "cpu_s": cpu,
                   "info_per_question": sum(r["info_gain"] or 0.0 for r in res["log"][1:]) / asked,
                   "final_entropy": res["log"][-1]["entropy"],
                   # what was learned: the belief's entropy drop (nats) per question answered
                   "entropy_drop_per_question": (res["log"][0]["entropy"] - res["log"][-1]["entropy"]) / asked,
                   # propose + answer + update of every round, without the per-round metrics
                   "learning_s": sum(r["seconds"] for r in res["log"][1:])}
            # the time each answered question cost: the whole run's CPU time, and the rounds' own time, per question
            row["cpu_s_per_question"] = cpu / asked
            row["learning_s_per_question"] = row["learning_s"] / asked
            for m in METRICS:
                row[m] = float(np.mean([last[t][m] for t in tests]))
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def summaries(rows: list[dict]) -> tuple[dict, dict]:
    """The mean of every setting, and each setting against b = 1 paired by user (Holm per column)."""
    summary = {}
    for b, method in CONFIGS:
        sel = [r for r in rows if r["batch"] == b and r["method"] == method]
        summary[f"b{b}_{method}"] = {k: float(np.mean([r[k] for r in sel])) for k in
                                     ("questions", "wall_s", "cpu_s", "learning_s", "cpu_s_per_question", "learning_s_per_question",
                                      "info_per_question", "entropy_drop_per_question",
                                      "final_entropy") + METRICS}
    tests_ = {}
    base = sorted([r for r in rows if r["batch"] == 1], key=lambda r: r["user"])
    for b, method in CONFIGS[1:]:
        other = sorted([r for r in rows if r["batch"] == b and r["method"] == method], key=lambda r: r["user"])
        tests_[f"b{b}_{method}_vs_b1"] = {}
        for k in COLUMNS:
            x = np.array([r[k] for r in other]) - np.array([r[k] for r in base])
            p = float(wilcoxon(x).pvalue) if np.any(x != 0) else 1.0
            tests_[f"b{b}_{method}_vs_b1"][k] = {"mean_diff": float(x.mean()), "wilcoxon_p": p}
    # Holm over the comparisons against b = 1, per column (each column is its own family)
    for k in COLUMNS:
        names = list(tests_)
        for name, p_holm in zip(names, holm([tests_[n][k]["wilcoxon_p"] for n in names])):
            tests_[name][k]["holm_p"] = float(p_holm)
    return summary, tests_


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/queries/batches"), help="folder of batch.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)  # one core; the timings are of a shared machine, CPU time is the steadier one
    train, tests = DEFAULT_TRAIN_MAP["gridworld"], tuple(DEFAULT_TEST_MAPS["gridworld"])
    users = ground_truth_users("gridworld", 4, seed=SEED)[:USERS]
    rows = runs(train, tests, users)
    summary, tests_ = summaries(rows)
    # "tests" describes the statistics; the test maps are DEFAULT_TEST_MAPS["gridworld"]
    out = {"setup": {"domain": "gridworld", "method": "cr", "train": train,
                     "tests": "paired by user against b = 1: two-sided Wilcoxon signed-rank (wilcoxon_p), Holm-adjusted "
                              "per column over the comparisons against b = 1 (holm_p)", "users": USERS,
                     "seed": SEED, "threads": 1, "questions": QUESTIONS, "configs": CONFIGS,
                     "test_metrics": "mean over the 3 test maps of the final belief (Table I metrics)",
                     "info_per_question": "sum over rounds of the batch's joint mutual information (nats) on the belief "
                                          "before the round, divided by the questions answered"},
           "runs": rows, "summary": summary, "paired_wilcoxon": tests_}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "batch.json").write_text(json.dumps(out, indent=1))
    print(json.dumps({"summary": summary, "paired_wilcoxon": tests_}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
