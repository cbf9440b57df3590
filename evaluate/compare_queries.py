"""Every method's query scored on the same beliefs, both domains (:mod:`credtorch.study.compare`).

    python evaluate/compare_queries.py                       # 10 users, beliefs after 3 and 10 answers
    python evaluate/compare_queries.py --users 3 --answers 2 --out /tmp/cq   # a quick look

Writes ``OUT/{gridworld,street}.json`` (every value, :func:`credtorch.study.compare.compare_queries`) and
``OUT/{gridworld,street}.md`` (the table: mean information gain with its 95 % bootstrap interval over
users, seconds per query, CRED - baseline with the paired Wilcoxon p and the Holm p).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from credtorch.study.compare import compare_queries, markdown_table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", choices=("gridworld", "street"), default=["gridworld", "street"])
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--answers", type=int, nargs="+", default=[3, 10])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/compare_queries"))
    p.add_argument("--note", default="", help="a line appended to each table (e.g. how busy the cores were)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    for domain in args.domains:
        t0 = time.perf_counter()
        res = compare_queries(domain, args.answers, args.users, args.seed,
                              progress=lambda u, k, m: sys.stderr.write(f"\r{domain}: user {u} k {k} {m:7}"))
        sys.stderr.write(f"\r{domain}: done in {time.perf_counter() - t0:.0f} s{' ' * 20}\n")
        (args.out / f"{domain}.json").write_text(json.dumps(res, indent=1) + "\n")
        table = markdown_table(res) + (f"\n{args.note}\n" if args.note else "")
        (args.out / f"{domain}.md").write_text(table)
        print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
