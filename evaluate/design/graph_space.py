"""MBP+ED and CRED with the street graph VAE's latent space as their design space, in the street experiment of one seed.

    python -m evaluate.design --part graph_space --seed 0 --out results/design/graph_space/street

The experiment designs in the 36 raw street parameters by default; this runs ``cred experiment --design-space
street_graph_vae_latent`` for ``--seed``: MBP+ED's :class:`~credtorch.queries.design.EnvironmentDesign` and
CRED's :class:`~credtorch.queries.design.SurrogateDesign` (with its own surrogate,
``checkpoints/surrogate/street_graph_vae_latent``) search
:func:`credtorch.queries.graph_design.load_street_latent_space`, everything else as ``cred experiment`` has it
(the same users, seeds, maps and metrics). The runs of the three methods that design nothing (RR, MBP, CR)
are copied from ``--baseline`` first (:mod:`evaluate.reproduction.seed_runs`; a run spec's design space is empty for
them, so they are the same runs), and ``cred experiment`` runs the rest and assembles the folder into
``results.json``, ``table.md`` and ``report.md``; ``comparison.md`` beside it pairs CRED over the graph latent
with CRED over the raw parameters (``--raw``, the same seed's run with the default CRED) by user. The runs
record the design space and the fingerprints of its networks (the graph VAE and its surrogate), so a resume
reruns them when either changes.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPACE = "street_graph_vae_latent"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", type=Path, default=ROOT / "results" / "route_cost" / "seed0" / "street")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design" / "graph_space" / "street")
    p.add_argument("--raw", type=Path, default=ROOT / "results" / "cred_surrogate" / "seed0" / "street",
                   help="the same seed's experiment with CRED over the raw parameters, for the comparison")
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)

    subprocess.run([sys.executable, str(ROOT / "evaluate" / "reproduction" / "seed_runs.py"), str(a.baseline / "results.json"),
                    str(a.out / "runs"), "--except", "cred", "mbp-ed"], check=True)
    subprocess.run(["cred", "experiment", "--domain", "street", "--seed", str(a.seed), "--design-space", SPACE,
                    "--workers", str(a.workers), "--out", str(a.out)], check=True)
    if (a.raw / "results.json").exists():
        print(compare(a.raw, a.out, a.out.parent / "comparison.md"))


def compare(raw: Path, graph: Path, out: Path) -> str:
    """CRED over the raw street parameters (``raw/results.json``) against CRED over the graph VAE's latent
    (``graph/results.json``), paired by user: information gain over iterations 1-10 and the test-map metrics
    at the final iteration (a user's value: the mean over the test maps); two-sided paired Wilcoxon."""
    import numpy as np

    from credtorch.study.report import final_iteration
    from credtorch.study.stats import bootstrap_mean_ci, paired_wilcoxon, user_log_means, user_values

    def per_user(path: Path) -> dict[str, list[float]]:
        from credtorch.study.pooling import read_results

        res = read_results(path)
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
