"""Batch queries: b = 1 (30 rounds) against b = 5 (6 rounds) and b = 10 (3 rounds), with every batch rule of
BATCH_METHODS (greedy, medoids, boundary_medoids, successive_elimination, dpp), a budget of 30 questions that
every run asks in full (:class:`credtorch.core.loop.LoopConfig`), for the ground-truth users of ``--seeds``
(``--users`` each; a user is ``(seed, user)``), with ``--method`` (CR or CRED) on ``--domain``. Paired by user
against b = 1: two-sided Wilcoxon signed-rank, Holm-corrected per column over the comparisons against b = 1.
The test metrics of a run: its final belief's Table I metrics, each the mean over the first group of the
domain's test maps (the maps whose users' routes differ; :data:`credtorch.queries.methods.TEST_MAP_GROUPS`) and,
apart, over the paper's test maps. Writes ``OUT/batch.json`` and ``OUT/batch.md`` (the table).

    python -m evaluate.queries --part batches --out results/queries/batches                        # CR, GridWorld
    python -m evaluate.queries --part batches --domain street --seeds 0 1 2 --users 10 --out DIR   # 30 users
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import wilcoxon

from credtorch.core.users import ground_truth_users
from credtorch.envs.maps import load_environment
from credtorch.queries.batch import BATCH_METHODS
from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, first_test_maps, paper_test_maps
from credtorch.study.experiment import RunSpec, execute_run
from credtorch.study.stats import holm

QUESTIONS = 30
CONFIGS = [(1, "greedy")] + [(b, method) for b in (5, 10) for method in BATCH_METHODS]
METRICS = ("reward_difference_pct", "policy_accuracy", "jaccard")
COLUMNS = ("info_per_question", "entropy_drop_per_question", "wall_s", "cpu_s", "learning_s", "cpu_s_per_question",
           "learning_s_per_question") + METRICS


def one_run(task) -> dict:
    """One run of ``method`` for one user and (batch size, batch rule): its timings, learning and final
    test-map metrics (means over ``groups``' maps)."""
    method, train, tests, groups, seed, u, w, b, rule = task
    torch.set_num_threads(1)  # one core a run; CPU time is the steadier timing on a shared machine
    spec = RunSpec(method, train, tuple(w), QUESTIONS // b, seed, tests, u, batch=b, batch_method=rule)
    t0, c0 = time.perf_counter(), time.process_time()
    res, _ = execute_run(spec)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    last = res["log"][-1]["metrics"]
    # the questions answered: a round with no two different routes to ask about (CR's counterfactual routes
    # all alike once the belief is narrow) asks none, at b = 1 as in a batch
    asked = sum(len(r.get("batch") or []) if b > 1 else int(r.get("answer") is not None) for r in res["log"][1:])
    row = {"seed": seed, "user": u, "batch": b, "method": rule, "rounds": len(res["log"]) - 1, "questions": asked,
           "wall_s": wall, "cpu_s": cpu,
           "info_per_question": sum(r["info_gain"] or 0.0 for r in res["log"][1:]) / asked,
           "final_entropy": res["log"][-1]["entropy"],
           # what was learned: the belief's entropy drop (nats) per question answered
           "entropy_drop_per_question": (res["log"][0]["entropy"] - res["log"][-1]["entropy"]) / asked,
           # propose + answer + update of every round, without the per-round metrics
           "learning_s": sum(r["seconds"] for r in res["log"][1:])}
    row["cpu_s_per_question"] = cpu / asked
    row["learning_s_per_question"] = row["learning_s"] / asked
    for g, maps in groups.items():
        for m in METRICS:
            row[m if g == "first" else f"{m}_{g}"] = float(np.mean([last[t][m] for t in maps]))
    return row


def runs(method: str, domain: str, seeds, users: int, workers: int = 1) -> tuple[list[dict], dict]:
    """Every run (:func:`one_run`) of the users of ``seeds`` (``users`` each) under every setting of
    :data:`CONFIGS`, on ``workers`` processes; and the map groups the metrics average over."""
    train, tests = DEFAULT_TRAIN_MAP[domain], tuple(DEFAULT_TEST_MAPS[domain])
    groups = {"first": list(first_test_maps(domain))}
    if list(paper_test_maps(domain)) != groups["first"]:
        groups["paper_maps"] = list(paper_test_maps(domain))
    dim = load_environment(train).to_mdp().feature_dim
    tasks = [(method, train, tests, groups, seed, u, ws[u].tolist(), b, rule)
             for seed in seeds for ws in [ground_truth_users(domain, dim, seed=seed)[:users]]
             for u in range(users) for b, rule in CONFIGS]
    rows = []
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for row in pool.imap(one_run, tasks):
                rows.append(row)
                print(json.dumps(row), flush=True)
    else:
        for t in tasks:
            rows.append(one_run(t))
            print(json.dumps(rows[-1]), flush=True)
    return rows, groups


def summaries(rows: list[dict]) -> tuple[dict, dict]:
    """The mean of every setting, and each setting against b = 1 paired by user (Holm per column)."""
    summary = {}
    for b, method in CONFIGS:
        sel = [r for r in rows if r["batch"] == b and r["method"] == method]
        summary[f"b{b}_{method}"] = {k: float(np.mean([r[k] for r in sel])) for k in
                                     ("questions", "wall_s", "cpu_s", "learning_s", "cpu_s_per_question", "learning_s_per_question",
                                      "info_per_question", "entropy_drop_per_question",
                                      "final_entropy") + tuple(k for k in sel[0] if k.startswith(METRICS))}
    tests_ = {}
    base = sorted([r for r in rows if r["batch"] == 1], key=lambda r: (r["seed"], r["user"]))
    for b, method in CONFIGS[1:]:
        other = sorted([r for r in rows if r["batch"] == b and r["method"] == method],
                       key=lambda r: (r["seed"], r["user"]))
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


def markdown(summary: dict, tests_: dict, setup: dict) -> str:
    """``batch.md``: per setting the means over users, and each batch setting against b = 1 paired by user."""
    n = setup["units"]
    lines = [f"# Batch queries: {setup['method'].upper()} on {setup['domain']}, {n} users, {QUESTIONS} questions", "",
             f"Written by `python -m evaluate.queries --part batches` ({setup['command']}); definitions in its "
             f"docstring. Seeds {', '.join(map(str, setup['seeds']))}, {setup['users']} users each; test metrics: "
             f"the final belief's, mean over {', '.join(setup['groups']['first'])}. Means over users; "
             "CPU time of a whole run (1 thread) per question answered.", "",
             "| setting | questions asked | rounds | info / question (nats) | entropy drop / question | reward diff % | "
             "policy acc. | Jaccard | CPU s / question |", "|---|---|---|---|---|---|---|---|---|"]
    for b, method in CONFIGS:
        m = summary[f"b{b}_{method}"]
        lines.append(f"| b = {b}{'' if b == 1 else f' `{method}`'} | {m['questions']:.1f} | {m['rounds']:.1f} | "
                     f"{m['info_per_question']:.4f} | {m['entropy_drop_per_question']:.4f} | "
                     f"{m['reward_difference_pct']:.3f} | {m['policy_accuracy']:.4f} | {m['jaccard']:.4f} | "
                     f"{m['cpu_s_per_question']:.3f} |")
    lines += ["", "Against b = 1, paired by user: mean difference (two-sided Wilcoxon signed-rank p, Holm over the "
              f"{len(CONFIGS) - 1} comparisons of each column).", "",
              "| setting | entropy drop / question | reward diff % | policy acc. | Jaccard | CPU s / question |",
              "|---|---|---|---|---|---|"]
    for name, t in tests_.items():
        cells = [f"{t[k]['mean_diff']:+.4f} (p {t[k]['wilcoxon_p']:.3g}, Holm {t[k]['holm_p']:.3g})"
                 for k in ("entropy_drop_per_question", "reward_difference_pct", "policy_accuracy", "jaccard",
                           "cpu_s_per_question")]
        lines.append(f"| {name.replace('_vs_b1', '')} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/queries/batches"), help="folder of batch.json, batch.md")
    p.add_argument("--domain", choices=("gridworld", "street"), default="gridworld")
    p.add_argument("--method", choices=("cr", "cred"), default="cr")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="ground-truth user seeds")
    p.add_argument("--users", type=int, default=5, help="users per seed")
    p.add_argument("--workers", type=int, default=1, help="processes (one thread each)")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows, groups = runs(a.method, a.domain, a.seeds, a.users, a.workers)
    summary, tests_ = summaries(rows)
    for k, v in summary.items():
        v["rounds"] = float(np.mean([r["rounds"] for r in rows if f"b{r['batch']}_{r['method']}" == k]))
    setup = {"domain": a.domain, "method": a.method, "train": DEFAULT_TRAIN_MAP[a.domain], "groups": groups,
             "tests": "paired by user against b = 1: two-sided Wilcoxon signed-rank (wilcoxon_p), Holm-adjusted "
                      "per column over the comparisons against b = 1 (holm_p)", "users": a.users, "seeds": a.seeds,
             "units": len(a.seeds) * a.users, "threads": 1, "questions": QUESTIONS, "configs": CONFIGS,
             "command": " ".join(["--domain", a.domain, "--method", a.method, "--seeds", *map(str, a.seeds),
                                  "--users", str(a.users)]),
             "test_metrics": "the final belief's Table I metrics, mean over the maps of groups['first'] (and, "
                             "suffixed, groups['paper_maps'])",
             "info_per_question": "sum over rounds of the batch's joint mutual information (nats) on the belief "
                                  "before the round, divided by the questions answered"}
    out = {"setup": setup, "runs": rows, "summary": summary, "paired_wilcoxon": tests_}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "batch.json").write_text(json.dumps(out, indent=1))
    (a.out / "batch.md").write_text(markdown(summary, tests_, setup))
    print(f"wrote {a.out / 'batch.json'} and {a.out / 'batch.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
