"""Does a short per-weight fine-tuning bring the meta-policy's network to the front where it misses it?

    python -m evaluate.mo --part fine_tuning --out results/mo/mo-mountaincar-v0

Writes ``fine_tuning.json`` and ``fine_tuning.md`` (:func:`credtorch.study.mo_policy_bench.
fine_tuning_comparison`: the first quality weights on which the shipped network alone is more than 1 % of
the front's range from the front, each fine-tuned for a few thousand steps of per-weight RL, beside
per-weight RL from scratch at the same budget).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from credtorch.study.mo_policy_bench import fine_tuning_comparison, fine_tuning_table
from evaluate._study import write_result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="mo-mountaincar-v0")
    p.add_argument("--weights", type=int, default=6, help="missed quality weights fine-tuned")
    p.add_argument("--steps", type=int, nargs="+", default=[1000, 3000], help="fine-tuning update steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    result = fine_tuning_comparison(a.env, a.weights, tuple(a.steps), a.seed)
    write_result(a.out, "fine_tuning", result, fine_tuning_table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
