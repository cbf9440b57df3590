"""How far a meta-policy's own cost-to-go is from the exact one, by distance to the goal.

    python -m evaluate.learned_planner --part cost_to_go    # results/meta_policy/by_hops/cost_to_go_error.json

The network's ``D`` (lookahead 0: :func:`credtorch.nn.meta_policy.cost_to_go`) against Dijkstra's ``D*``
(:func:`credtorch.planning.shortest_path.dijkstra_cost_to_go`) on the grids of the part ``quality``'s
``held_out`` group with sides of at least ``--min-side`` and of its ``larger`` group, ``--weights`` unit-ball
weights per map: per band of fewest moves to the goal (:data:`credtorch.study.meta_policy_maps.HOP_BANDS`), the median over
(weight, state) pairs of the relative error ``|D - D*| / D*`` and of the absolute one in mean move costs,
``|D - D*| / cbar``. A greedy action compares neighbouring cells' cost-to-go, which differ by about one
move cost, so the second is the one that decides actions (``results/meta_policy/by_hops/README.md``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.envs.mdp import MDPBatch
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import cost_to_go
from credtorch.planning.problem import Problem
from credtorch.planning.shortest_path import dijkstra_cost_to_go
from credtorch.study.meta_policy_maps import HOP_BANDS, band_names, hop_bands, maps_of

def errors_by_band(net: torch.nn.Module, maps: list, weights: list[torch.Tensor]) -> dict[str, dict]:
    """``{band: {"relative": median |D - D*| / D*, "move_costs": median |D - D*| / cbar, "pairs": n}}`` over
    every map's (weight, state) pairs in the band (``None`` medians where it has none)."""
    rel: dict[int, list] = {j: [] for j in range(len(HOP_BANDS))}
    ab: dict[int, list] = {j: [] for j in range(len(HOP_BANDS))}
    for m, w in zip(maps, weights):
        p = Problem.of(MDPBatch.of(m), w)
        with torch.no_grad():
            D = cost_to_go(net, p)[0].double()
        exact = dijkstra_cost_to_go(p)[0]
        band = hop_bands(p.hops[0])
        err = (D - exact).abs()
        for j in rel:
            sel = band == j
            if sel.any():
                rel[j].append((err[:, sel] / exact[:, sel]).flatten())
                ab[j].append((err[:, sel] / p.cbar[0].view(-1, 1)).flatten())

    def median(xs):
        return float(torch.cat(xs).median()) if xs else None

    return {name: {"relative": median(rel[j]), "move_costs": median(ab[j]),
                   "pairs": int(sum(len(x) for x in rel[j]))} for j, name in enumerate(band_names())}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, help="default: the shipped checkpoints/meta_policy/gridworld")
    p.add_argument("--held-out", type=int, default=60, help="held-out maps drawn (then kept if side >= --min-side)")
    p.add_argument("--min-side", type=int, default=40)
    p.add_argument("--larger", type=int, default=8)
    p.add_argument("--weights", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("results/meta_policy/by_hops/cost_to_go_error.json"))
    a = p.parse_args(argv)
    if min(a.held_out, a.larger, a.weights) < 1:
        p.error("--held-out, --larger and --weights must be at least 1")
    torch.set_num_threads(1)
    planner = load_planner(a.checkpoint) if a.checkpoint else load_planner(domain="gridworld")
    groups = maps_of("gridworld", a.held_out, larger=a.larger)
    out = {"checkpoint": str(a.checkpoint or "checkpoints/meta_policy/gridworld"), "weights_per_map": a.weights}
    for g in ("held_out", "larger"):
        maps = [m for m in groups[g] if g == "larger" or m.meta["shape"][0] >= a.min_side]
        weights = [sample_unit_ball(a.weights, m.feature_dim, torch.Generator().manual_seed(i)) for i, m in enumerate(maps)]
        out[g] = {"maps": len(maps), "bands": errors_by_band(planner.net, maps, weights)}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
