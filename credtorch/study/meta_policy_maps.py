"""The maps the meta-policies are evaluated on (``evaluate/learned_planner/quality.py`` and ``cost_to_go.py``)
and the bands of fewest moves to the goal their numbers are split by.

Map groups: ``test`` (the paper's test maps, :func:`credtorch.queries.methods.paper_test_maps`),
``held_out`` (maps from the training generators with a seed no training run uses), ``other_sizes`` (grids
of sides 96 and 128, start and goal in opposite corners; the bundled ``san_francisco`` map and a 900 m cut
of the unsimplified Helsinki extract), and on grids ``larger`` (generated maps of sides 80-128 with random start and goal, from another seed).
"""

from __future__ import annotations

import numpy as np
import torch

from credtorch.envs import load_mdp
from credtorch.nn.meta_policy_data import GRID_SIZES, random_grid, random_street
from credtorch.queries.methods import paper_test_maps
from credtorch.study.bench_scaling import grid_maps, street_maps

HELD_OUT_SEED = 987_654  # no training run draws from it

#: sides of the ``larger`` group's generated grids: beyond the training maps' (8-64)
LARGER_SIDES = (80, 96, 112, 128)


def maps_of(domain: str, held_out: int, larger: int = 0) -> dict[str, list]:
    """The map groups of ``domain`` (module docstring): ``held_out`` and ``larger`` generated maps."""
    rng = np.random.default_rng(HELD_OUT_SEED)
    groups = {"test": [load_mdp(n) for n in paper_test_maps(domain)]}
    if domain == "gridworld":
        groups["held_out"] = [random_grid(rng, int(rng.choice(GRID_SIZES)), f"held{i}") for i in range(held_out)]
        groups["other_sizes"] = grid_maps((96, 128), seed=HELD_OUT_SEED)
        if larger:  # their own map stream, so that their count moves no other group's maps
            big = np.random.default_rng(HELD_OUT_SEED + 1)
            groups["larger"] = [random_grid(big, LARGER_SIDES[i % len(LARGER_SIDES)], f"larger{i}")
                                for i in range(larger)]
    else:
        groups["held_out"] = [random_street(rng, f"held{i}") for i in range(held_out)]
        groups["other_sizes"] = [load_mdp("san_francisco")] + street_maps((900.0,))
    return groups


#: agreement by the fewest moves to the goal: band ``j`` holds the states with ``HOP_BANDS[j] < hops <=
#: HOP_BANDS[j + 1]`` (the last band: above its bound)
HOP_BANDS: tuple[int, ...] = (0, 16, 32, 64, 128)


def hop_bands(hops: torch.Tensor) -> torch.Tensor:
    """Each state's band of :data:`HOP_BANDS` (``[S]`` long), ``-1`` for the goal and the states that cannot
    reach it (``hops <= 0``), which no band counts."""
    band = torch.bucketize(hops, torch.tensor(HOP_BANDS[1:]), right=False)  # HOP_BANDS[j] < hops <= [j + 1]
    return torch.where(hops > 0, band, -1)


def band_names() -> list[str]:
    return [f"{lo + 1}-{hi}" for lo, hi in zip(HOP_BANDS, HOP_BANDS[1:])] + [f">{HOP_BANDS[-1]}"]
