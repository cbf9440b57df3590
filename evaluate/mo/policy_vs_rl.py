"""The meta-policy of a continuous-state environment against per-weight RL: quality and time.

    python -m evaluate.mo --part policy_vs_rl --out results/mo/minecart-deterministic-v0

Writes ``per_weight.json`` and ``per_weight.md`` (:func:`credtorch.study.mo_policy_bench.per_weight_comparison`:
a few simplex weights, each with one policy trained for it alone, beside the shipped meta-policy; and the
seconds to serve 20 counterfactual weights each way) and ``front.md`` (the shipped checkpoint's front
quality, from its config.json and quality.json).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from credtorch.study.mo_policy_bench import comparison_table, per_weight_comparison
from evaluate._study import write_result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="minecart-deterministic-v0")
    p.add_argument("--weights", type=int, default=3, help="weights with a policy trained for each")
    p.add_argument("--steps", type=int, default=20_000, help="training steps of each per-weight policy")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--policies", type=Path, help="where the per-weight policies are kept and read back "
                   "(default: OUT/per_weight_policies, not committed)")
    p.add_argument("--train-only", action="store_true", help="train the per-weight policies, compare nothing")
    a = p.parse_args(argv)
    policies = a.policies or a.out / "per_weight_policies"
    if a.train_only:
        from credtorch.study.mo_policy_bench import per_weight_policies

        for w, _, seconds in per_weight_policies(a.env, a.weights, a.steps, a.seed, policies):
            print(f"w = {w.round(3).tolist()}: {seconds:.0f} s")
        return 0
    result = per_weight_comparison(a.env, a.weights, a.steps, a.seed, folder=policies)
    write_result(a.out, "per_weight", result, comparison_table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
