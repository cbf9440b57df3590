"""Evaluate a run's learned reward on test maps (the same numbers as ``cred evaluate``).

    python evaluate/evaluate_run.py --run runs/u0 --maps crossroads_pass coastal_village forest_desert
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

import torch

from credtorch.experiment import evaluate_run


@dataclass
class Args:
    run: str = ""
    """a folder written by ``cred run`` (run.json and belief_samples.npy)"""
    maps: list[str] = field(default_factory=lambda: ["crossroads_pass", "coastal_village", "forest_desert"])
    """bundled map names or map files to evaluate on"""
    samples: int = 100
    """belief samples per metric (evenly strided)"""


def parse() -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True)
    p.add_argument("--maps", nargs="+", default=Args().maps)
    p.add_argument("--samples", type=int, default=Args.samples)
    return Args(**vars(p.parse_args()))


if __name__ == "__main__":
    args = parse()
    torch.set_num_threads(1)  # no randomness here: the metrics are deterministic given the samples
    print(json.dumps(evaluate_run(args.run, args.maps, args.samples), indent=1))
