"""How close to the truth must a belief be for a given score? The test-map metrics of beliefs placed
around each ground-truth user.

    python -m evaluate.test_maps --part metric_sensitivity --out results/test_maps/metric_sensitivity.md

For each ground-truth user ``w`` (seed ``--seed``) and each spread ``eps``, a synthetic belief of
``--samples`` weights ``w + eps * N(0, I)`` is scored with the experiment's own metrics
(:func:`credtorch.core.metrics.policy_metrics`) on each test map; the table gives the means over users x maps.
It reads off what the paper's Table I asks of a belief: e.g. a GridWorld Jaccard of 0.97 needs the belief
within about ``eps`` of the truth per component. The last two columns isolate ties: samples that lose no
reward at all (their route is as good as the true one under the true weights) can still take another,
equally good route, and Jaccard counts that against them. For comparison, a Gaussian belief with standard deviation
``s`` per component has entropy ``d * (0.5 * log(2 pi e) + log s)`` nats, so the experiment's final
entropies translate into a spread. The table is printed and written to ``--out``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from credtorch.core.metrics import policy_metrics
from credtorch.core.users import ground_truth_weights
from credtorch.envs import load_environment
from credtorch.queries.methods import paper_test_maps


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--eps", type=float, nargs="+", default=[0.003, 0.01, 0.03, 0.1])
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/test_maps/metric_sensitivity.md"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(args.seed)
    lines = ["| domain | eps | Gaussian entropy (nats) | reward diff. % (mean / median) | policy accuracy | Jaccard "
             "| Jaccard of samples with no reward loss | share of those |", "|---|---|---|---|---|---|---|---|"]
    for line in lines:
        print(line, flush=True)
    for domain, dim in (("gridworld", 4), ("street", 3)):
        users = ground_truth_weights(dim, num_users=10, seed=args.seed)
        maps = [load_environment(n).to_mdp() for n in paper_test_maps(domain)]
        for eps in args.eps:
            rd, acc, jac, tie_jac = [], [], [], []
            for mdp in maps:
                for w in users:
                    samples = w + eps * torch.randn(args.samples, dim, generator=g, dtype=torch.float64)
                    m = policy_metrics(mdp, w, samples, args.samples)
                    rd.append(m.reward_difference_pct)
                    acc.append(m.policy_accuracy)
                    jac.append(m.jaccard)
                    lossless = m.per_sample["reward_difference_pct"].abs() < 1e-6
                    tie_jac.append(m.per_sample["jaccard"][lossless])
            h = dim * (0.5 * math.log(2 * math.pi * math.e) + math.log(eps))
            rd_t, ties = torch.tensor(rd), torch.cat(tie_jac)
            share = ties.numel() / (len(maps) * len(users) * args.samples)
            lines.append(f"| {domain} | {eps:g} | {h:.2f} | {rd_t.mean():.2f} / {rd_t.median():.2f} | "
                         f"{sum(acc) / len(acc):.3f} | {sum(jac) / len(jac):.3f} | "
                         f"{ties.mean() if ties.numel() else float('nan'):.3f} | {share:.2f} |")
            print(lines[-1], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
