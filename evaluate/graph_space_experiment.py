"""CRED with the street graph VAE's latent space as its design space, in the street experiment of one seed.

    python evaluate/graph_space_experiment.py --seed 0 --out results/design_space_graph/street

The experiment's CRED designs in the 36 raw street parameters; this runs CRED's 10 users of ``--seed`` again
with :class:`~credtorch.queries.design.SurrogateDesign` over
:func:`credtorch.queries.graph_design.load_street_latent_space` (its own surrogate,
``checkpoints/surrogate/street_graph_vae_latent``), everything else as ``cred experiment`` has it
(:func:`credtorch.experiment.execute_run`: the same users, seeds, maps and metrics). The other four
methods' runs are copied from ``--baseline`` (:mod:`evaluate.seed_runs`), and ``cred experiment`` then
assembles the folder (it finds every run finished) into ``results.json``, ``table.md`` and ``report.md``,
comparable run by run with the baseline's CRED; ``comparison.md`` beside it pairs CRED over the graph
latent with CRED over the raw parameters (``--raw``, the same seed's run with the default CRED) by user.

A run spec has no design space, so these CRED runs record the default CRED's network fingerprints (the
raw-parameter surrogate), not the graph VAE's: run it into a fresh ``--out``, since ``cred experiment``
would redo them with the default design if that surrogate changed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def graph_cred(domain, env, planner):
    from credtorch.methods import surrogate_design
    from credtorch.queries.counterfactual import Counterfactual
    from credtorch.queries.graph_design import load_street_latent_space

    return surrogate_design(Counterfactual(planner=planner), load_street_latent_space())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", type=Path, default=ROOT / "results" / "route_cost" / "seed0" / "street")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design_space_graph" / "street")
    p.add_argument("--raw", type=Path, default=ROOT / "results" / "cred_surrogate" / "seed0" / "street",
                   help="the same seed's experiment with CRED over the raw parameters, for the comparison")
    a = p.parse_args(argv)
    torch.set_num_threads(1)

    from credtorch import methods
    from credtorch.experiment import ExperimentSpec, execute_run, plan_runs, run_file, write_atomic

    runs_dir = a.out / "runs"
    subprocess.run([sys.executable, str(ROOT / "evaluate" / "seed_runs.py"), str(a.baseline / "results.json"),
                    str(runs_dir), "--except", "cred"], check=True)
    methods.FACTORIES["cred"] = graph_cred
    _, runs = plan_runs(ExperimentSpec("street", seed=a.seed).resolved())
    for run in runs:
        if run.method != "cred" or run_file(runs_dir, run).exists():
            continue
        result, _ = execute_run(run)
        write_atomic(run_file(runs_dir, run), json.dumps(result))
        print(f"user {run.user} done", flush=True)
    subprocess.run(["cred", "experiment", "--domain", "street", "--seed", str(a.seed), "--workers", "1",
                    "--out", str(a.out)], check=True)
    if (a.raw / "results.json").exists():
        print(compare(a.raw, a.out, a.out.parent / "comparison.md"))


def compare(raw: Path, graph: Path, out: Path) -> str:
    """CRED over the raw street parameters (``raw/results.json``) against CRED over the graph VAE's latent
    (``graph/results.json``), paired by user: information gain over iterations 1-10 and the test-map metrics
    at the final iteration (a user's value: the mean over the test maps); two-sided paired Wilcoxon."""
    import numpy as np

    from credtorch.report import final_iteration
    from credtorch.stats import bootstrap_mean_ci, paired_wilcoxon, user_log_means, user_values

    def per_user(path: Path) -> dict[str, list[float]]:
        res = json.loads(path.read_text())
        out = {"info gain (it. 1-10)": user_log_means(res, "cred", "info_gain", range(1, 11))[1]}
        for metric in ("reward_difference_pct", "policy_accuracy", "jaccard"):
            out[metric] = user_values(res, "cred", metric, final_iteration(res, "cred"))[1]
        return out

    a, b = per_user(raw / "results.json"), per_user(graph / "results.json")
    lines = ["CRED's street design space, paired by user (10 users of seed 0): the 36 raw street parameters "
             "(the default) against the graph VAE's 8-D latent, both with SurrogateDesign; mean [95 % "
             "bootstrap CI over users]", "",
             "| quantity | raw parameters | graph VAE latent | raw − graph (p) |", "|---|---|---|---|"]
    for k in a:
        ca, cb = bootstrap_mean_ci(a[k]), bootstrap_mean_ci(b[k])
        t = paired_wilcoxon(a[k], b[k])
        lines.append(f"| {k} | {np.mean(a[k]):.3f} [{ca.low:.3f}, {ca.high:.3f}] | {np.mean(b[k]):.3f} "
                     f"[{cb.low:.3f}, {cb.high:.3f}] | {np.mean(np.array(a[k]) - np.array(b[k])):+.3f} (p {t.p:.3g}) |")
    text = "\n".join(lines) + "\n\np: two-sided paired Wilcoxon signed-rank over users.\n"
    out.write_text(text)
    return text


if __name__ == "__main__":
    main()
