"""Minecart's meta-policy beside search, random episodes and morl-baselines on the 100 quality weights, and
the seconds each way serves 20 counterfactual weights: ``front_table.json`` / ``.md`` in ``--out``.

    python -m evaluate.mo --part front --out results/mo/minecart-deterministic-v0
    python -m evaluate.mo --part front --env mo-mountaincar-v0 --out results/mo/mo-mountaincar-v0

The morl-baselines rows come from ``--out``/baselines.json when it is there (written by
the part ``reference_baselines`` in its own environment). The same numbers print with
``cred bench --mo-front --baselines results/mo/minecart-deterministic-v0/baselines.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--env", default="minecart-deterministic-v0")
    a = p.parse_args(argv)
    from credtorch.study.mo_front_bench import (ENV_ID, front_table, front_table_markdown, reference_table,
                                                serving_costs)

    torch.set_num_threads(1)
    if a.env == ENV_ID:
        table = front_table(a.out / "baselines.json")
        s = table["serving_20_weights"] = serving_costs()
        serving = (f"search {s['search_greedy_s']:.2f} s ({s['speedup_greedy']}x); with MBP's random moves (epsilon "
                   f"{s['epsilon']}), meta-policy {s['meta_epsilon_s']:.2f} s ({s['meta_epsilon_home']} of "
                   f"{s['weights']} home), search {s['search_epsilon_s']:.1f} s ({s['search_epsilon_searches']} "
                   f"searches, {s['search_epsilon_home']} home; {s['speedup_epsilon']}x).")
    else:
        table = reference_table(a.env)
        s = table["serving"]
        serving = (f"per-weight search {s['search_greedy_s']:.0f} s ({s['speedup_greedy']}x; the recorded seconds a "
                   f"weight times {s['weights']}); with MBP's random moves (epsilon {s['epsilon']}) the meta-policy "
                   f"takes {s['meta_epsilon_s']:.2f} s. The meta-policy's one training took {s['training_s']} s.")
    table["machine"] = f"{platform.machine()}, {torch.get_num_threads()} torch thread, {time.strftime('%Y-%m-%d')}"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "front_table.json").write_text(json.dumps(table, indent=1) + "\n")
    md = front_table_markdown(table) + (
        f"\nServing {s['weights']} counterfactual weights: greedy episodes, meta-policy {s['meta_greedy_s']:.2f} s, "
        + serving + "\n")
    (a.out / "front_table.md").write_text(md)
    print(md, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
