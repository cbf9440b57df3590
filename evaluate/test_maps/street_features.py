"""Which street features separate users: the distinct optimal routes of unit-ball users on each bundled
street map under each street feature set (:data:`credtorch.envs.street.STREET_FEATURE_SETS`).

    python -m evaluate.test_maps --part street_features --out results/test_maps/street_features.md

Definitions (exact: float64 value iteration under ``route-cost``, as :mod:`evaluate.test_maps.routes`): per map
and feature set, the map compiled with that set (each feature scaled to its edge mean,
:func:`credtorch.envs.street.map_feature_scale`); ``ball``: ``--users`` (40) weights uniform in the unit ball
of the set's dimension drawn with ``--seed`` (0), their distinct optimal routes (identical node sequences
are one route) and how many of the users' routes detour (more edges than the fewest-edge route);
``experiment``: the same for the experiment's ground-truth users of seeds 0-2 (10 each, K-Means centres,
:func:`credtorch.core.users.ground_truth_weights`) in that dimension. A feature that is 0 on every edge of a
map (ascent and descent without elevation) cannot move a route there.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.core.metrics import route_diversity
from credtorch.core.users import ground_truth_weights
from credtorch.envs.maps import BUNDLED, load_environment
from credtorch.envs.street import STREET_FEATURE_SETS
from credtorch.errors import CredError

#: The bundled street maps (training network excluded).
STREET_MAPS: tuple[str, ...] = tuple(n for n, m in BUNDLED.items() if m.domain == "street" and m.role == "test")


def measure(name: str, feature_set: str, users: int, seed: int) -> dict:
    """``{"ball": (distinct, detours), "experiment": [(distinct, detours) per seed 0-2], "elevation": bool}``
    for one map and feature set (module docstring)."""
    env = load_environment(name)
    mdp = env.to_mdp(feature_set=feature_set)
    d = mdp.feature_dim
    ball = route_diversity(mdp, sample_unit_ball(users, d, torch.Generator().manual_seed(seed)))
    exp = [route_diversity(mdp, ground_truth_weights(d, num_users=10, seed=s)) for s in (0, 1, 2)]
    has_elev = all("elevation" in a for _, a in env.graph.nodes(data=True))
    return {"ball": (ball.distinct, ball.detours), "experiment": [(e.distinct, e.detours) for e in exp],
            "elevation": has_elev, "states": mdp.num_states, "fewest": ball.fewest_moves}


def most_distinct_endpoints(name: str, trials: int = 300, seed: int = 0, min_edges: int = 12, users: int = 40,
                            user_seed: int = 0) -> tuple:
    """The start and goal of a bundled street map's graph that make its users' routes differ most:
    ``trials`` node pairs drawn uniformly (``numpy.random.default_rng(seed)``), of those whose goal is at
    least ``min_edges`` edges from the start the one whose optimal routes for ``users`` unit-ball weights
    (seed ``user_seed``, default feature set) are the most distinct (the first drawn among ties). Returns
    ``(start, goal, distinct routes, edges)``. How ``helsinki_long`` and ``sf_central_long`` were chosen
    (:mod:`credtorch.envs.maps`)."""
    import numpy as np

    from credtorch.envs.street import StreetMap

    G = load_environment(name).graph
    nodes = list(G.nodes)
    rng = np.random.default_rng(seed)
    W = sample_unit_ball(users, 3, torch.Generator().manual_seed(user_seed))
    best = None
    for _ in range(trials):
        i, j = (int(k) for k in rng.integers(len(nodes), size=2))
        if i == j:
            continue
        try:
            mdp = StreetMap(name, G, nodes[i], nodes[j]).to_mdp()
        except CredError:  # the goal is not reachable from this start
            continue
        edges = int(mdp.hops_to_goal()[mdp.start])
        if edges < min_edges:
            continue
        d = route_diversity(mdp, W).distinct
        if best is None or d > best[2]:
            best = (nodes[i], nodes[j], d, edges)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=list(STREET_MAPS), help="bundled street maps")
    p.add_argument("--users", type=int, default=40, help="unit-ball users per map")
    p.add_argument("--seed", type=int, default=0, help="seed of the unit-ball users")
    p.add_argument("--out", default="results/test_maps/street_features.md", help="markdown file to write")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    sets = list(STREET_FEATURE_SETS)
    rows = {}
    for name in args.maps:
        t0 = time.perf_counter()
        rows[name] = {fs: measure(name, fs, args.users, args.seed) for fs in sets}
        print(f"{name}: " + "; ".join(f"{fs} {r['ball'][0]} routes" for fs, r in rows[name].items())
              + f" [{time.perf_counter() - t0:.1f} s]", flush=True)
    lines = [f"# Which street features separate users ({args.users} unit-ball users, seed {args.seed})", "",
             "Written by `python -m evaluate.test_maps --part street_features` (definitions in its docstring). "
             "Per bundled street map and feature set: distinct optimal routes of the unit-ball users / users "
             "whose route detours (more edges than the fewest); in brackets the distinct routes of the "
             "experiment's 10 users of seeds 0, 1, 2. Exact float64 value iteration, `route-cost`.", "",
             "| map | states | fewest edges | elevation | " + " | ".join(f"`{fs}`" for fs in sets) + " |",
             "|---|---|---|---|" + "---|" * len(sets)]
    for name, r in rows.items():
        first = r[sets[0]]
        cells = [f"{v['ball'][0]} / {v['ball'][1]} ({', '.join(str(e[0]) for e in v['experiment'])})"
                 for v in r.values()]
        lines.append(f"| {name} | {first['states']} | {first['fewest']} | {'yes' if first['elevation'] else 'no'} | "
                     + " | ".join(cells) + " |")
    lines += ["", "Feature sets: " + "; ".join(f"`{fs}` = {', '.join(f)}" for fs, f in STREET_FEATURE_SETS.items())
              + " (credtorch/envs/street.py)."]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
