"""Evaluate a run's learned reward on test maps (the same JSON as ``cred evaluate --json``, without the
pictures): the metrics when the run knows its true weights, and the learned reward's optimal routes.

    python evaluate/evaluate_run.py --run runs/u0 --maps crossroads_pass coastal_village forest_desert

A bad run folder or argument prints one line on stderr and exits with status 2, like ``cred``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field

import torch

from credtorch.errors import CredError
from credtorch.study.run_folder import evaluate_run


@dataclass
class Args:
    run: str = ""
    """a folder written by ``cred run`` (run.json and belief_samples.npy)"""
    maps: list[str] = field(default_factory=lambda: ["crossroads_pass", "coastal_village", "forest_desert"])
    """bundled map names or map files to evaluate on"""
    samples: int = 100
    """belief samples per metric (evenly strided)"""


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True)
    p.add_argument("--maps", nargs="+", default=Args().maps)
    p.add_argument("--samples", type=int, default=Args.samples)
    return Args(**vars(p.parse_args(argv)))


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    torch.set_num_threads(1)  # no randomness here: the metrics are deterministic given the samples
    try:
        result = evaluate_run(args.run, args.maps, args.samples)
    except CredError as e:
        sys.stderr.write(f"evaluate_run.py: error: {e}\n")
        return 2
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
