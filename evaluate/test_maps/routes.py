"""Route diversity of the test maps: how many distinct optimal routes the ground-truth users take, and how
many of them detour (take more moves than the map's fewest-move route).

    python -m evaluate.test_maps --part routes --out results/test_maps     # the default maps, seeds 0 1 2
    python -m evaluate.test_maps --part routes --maps crossroads_pass credtorch/envs/maps/mill_creek.json --seeds 0

Definitions (everything exact: float64 value iteration, :class:`credtorch.planning.ValueIteration`, under
each map's default planning model, ``route-cost``; see :mod:`credtorch.envs.mdp`):

- The *optimal route* of a weight vector ``w`` is the state sequence ``(s_0 = start, ..., s_n = goal)`` of
  the deterministic rollout of its greedy optimal policy (:func:`credtorch.planning.base.rollout`; ties
  between actions within the planner's tie tolerance go to the lowest action index). Two routes are *the
  same* when their state sequences are identical; its *moves* are ``n``.
- The *fewest-move route length* of a map is ``mdp.hops_to_goal()[mdp.start]``: the fewest moves from the
  start to the goal, whatever the terrain. A route *detours* (is *longer*) when its moves exceed it.
- The *users* of seed ``S`` are the experiment's 10 ground-truth users,
  ``ground_truth_weights(D, num_users=10, seed=S)`` with ``D`` the map's feature dimension (GridWorld 4,
  street 3), as :func:`credtorch.study.experiment.plan_runs` draws them (there from the training map, which has
  the same dimension as the test maps of its domain).
- Per map and seed: ``user_routes``, the number of distinct optimal routes among the 10 users;
  ``detouring_users``, how many of the 10 users' routes are longer than the fewest-move route;
  ``detouring_routes``, how many of the distinct user routes are longer; and the users' moves.
- Per map (independent of the seed): ``ball_routes``, the number of distinct optimal routes of
  ``--weights`` (200) weights uniform in the unit ball drawn with ``--ball-seed`` (0), counted by
  :func:`credtorch.core.metrics.route_diversity` (the count of the part ``planning_models`` and
  ``results/test_maps/planning_models.md``), and how many of those are longer than the fewest-move route.

On a street map a move is an edge, so "longer" means more edges than the fewest-edge route, not more
metres.

Maps are given by bundled name or by path (``.json`` grid, ``.graphml`` street); the default is every
bundled test map (role ``test`` in :data:`credtorch.envs.maps.BUNDLED`), among them the two whose users'
routes differ most (their files and how they were made: :mod:`credtorch.envs.maps`):

- ``mill_creek``: a 15 x 15 GridWorld scene: meadows in a small valley between a farm (start, top left)
  and a mill hamlet (goal, bottom right), a brick lane along the north and east edges that bends north at
  column 5 and west at row 7, a gravel cart track along the west and south edges that bends at row 4 and
  column 6, and a sandy creek bed that winds from a spring below the lane to the mill. The bends go
  against the direction of travel, so a user who likes the lane's, the track's or the creek's terrain pays
  two extra moves per bend to stay on it.
- ``sf_central``: downtown San Francisco, 750 m around 37.795, -122.403, with elevation (216 nodes, 448
  edges; primary to residential roads, service roads, foot ways, pedestrian streets and steps at 2.5 to 50
  km/h). It is a piece of the same graph as ``san_francisco`` and shares 82 nodes with ``sf_north`` and
  129 with ``sf_south`` (those two halves cover that graph).

Writes ``OUT/routes.json`` and ``OUT/routes.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.core.metrics import route_diversity
from credtorch.core.users import ground_truth_weights
from credtorch.envs.maps import BUNDLED, load_environment
from credtorch.envs.mdp import TabularMDP
from credtorch.planning.base import rollout
from credtorch.planning.value_iteration import ValueIteration

Route = tuple[int, ...]

#: The maps measured by default: the bundled test maps.
DEFAULT_MAPS: tuple[str, ...] = tuple(n for n, m in BUNDLED.items() if m.role == "test")
NUM_USERS = 10
REPO = Path(__file__).resolve().parents[2]


def optimal_routes(mdp: TabularMDP, weights: torch.Tensor) -> list[Route]:
    """The optimal route (state sequence, start to goal) of each of ``weights`` ``[B, D]`` on ``mdp``:
    exact float64 value iteration and its deterministic rollout, as :func:`credtorch.core.metrics.route_diversity`
    computes them."""
    ro = rollout(ValueIteration(torch.float64).plan(mdp, weights.to(torch.float64)))
    return [tuple(ro.states[0, b, : int(ro.length[0, b]) + 1].tolist()) for b in range(weights.shape[0])]


def fewest_moves(mdp: TabularMDP) -> int:
    """The fewest moves from the start to the goal (``mdp.hops_to_goal()[mdp.start]``)."""
    return int(mdp.hops_to_goal()[mdp.start])


@dataclass(frozen=True)
class RouteCount:
    """The optimal routes of a set of weights on one map, counted (module docstring)."""

    weights: int  # how many weight vectors
    distinct: int  # distinct optimal routes (identical state sequences are one route)
    detouring_weights: int  # weights whose route takes more moves than the fewest-move route
    detouring_distinct: int  # distinct routes that take more moves than the fewest-move route
    fewest_moves: int  # the fewest moves from start to goal
    moves: tuple[int, ...]  # the moves of each weight's route, in weight order


def count_routes(mdp: TabularMDP, weights: torch.Tensor) -> RouteCount:
    """Count the optimal routes of ``weights`` ``[B, D]`` on ``mdp`` (:class:`RouteCount`)."""
    routes = optimal_routes(mdp, weights)
    if any(r[-1] != mdp.goal for r in routes):
        raise RuntimeError(f"{mdp.name}: an optimal route does not reach the goal")
    fewest = fewest_moves(mdp)
    moves = tuple(len(r) - 1 for r in routes)
    distinct = set(routes)
    return RouteCount(weights=len(routes), distinct=len(distinct),
                      detouring_weights=sum(m > fewest for m in moves),
                      detouring_distinct=sum(len(r) - 1 > fewest for r in distinct),
                      fewest_moves=fewest, moves=moves)


def users(dim: int, seed: int) -> torch.Tensor:
    """The experiment's 10 ground-truth users of ``seed`` for feature dimension ``dim``. Shape ``[10, dim]``."""
    return ground_truth_weights(dim, num_users=NUM_USERS, seed=seed)


def ball_weights(n: int, dim: int, seed: int) -> torch.Tensor:
    """``n`` weights uniform in the unit ball, from a generator seeded with ``seed``. Shape ``[n, dim]``."""
    return sample_unit_ball(n, dim, torch.Generator().manual_seed(seed))


def map_label(name_or_path: str) -> str:
    """A map's name for the tables: the bundled name, or the file's stem."""
    return name_or_path if name_or_path in BUNDLED else Path(name_or_path).stem


def map_source(name_or_path: str) -> str:
    """How the map was given, for the JSON: a bundled name, or its path (relative to the repository root
    when it lies inside it)."""
    if name_or_path in BUNDLED:
        return name_or_path
    path = Path(name_or_path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def checked_count(mdp: TabularMDP, weights: torch.Tensor) -> RouteCount:
    """:func:`count_routes`, with its number of distinct routes checked against the library's count
    (:func:`credtorch.core.metrics.route_diversity`, which plans and rolls out the same way but returns no
    routes): the distinct counts this script reports are route_diversity's."""
    c = count_routes(mdp, weights)
    lib = route_diversity(mdp, weights).distinct
    if lib != c.distinct:  # the same rollouts: a mismatch is a bug here
        raise RuntimeError(f"{mdp.name}: {c.distinct} distinct routes here, {lib} by route_diversity")
    return c


def measure_map(name_or_path: str, seeds: Sequence[int], num_weights: int = 200, ball_seed: int = 0) -> dict:
    """Every number of the module docstring for one map: ``{"map", "source", "domain", "states",
    "feature_dim", "fewest_moves", "ball_routes", "ball_detouring_routes", "seeds": {seed: {"user_routes",
    "detouring_users", "detouring_routes", "user_moves"}}}``."""
    mdp = load_environment(name_or_path).to_mdp()
    d = mdp.feature_dim
    ball = checked_count(mdp, ball_weights(num_weights, d, ball_seed))
    per_seed = {}
    for seed in seeds:
        c = checked_count(mdp, users(d, seed))
        per_seed[str(seed)] = {"user_routes": c.distinct, "detouring_users": c.detouring_weights,
                               "detouring_routes": c.detouring_distinct, "user_moves": list(c.moves)}
    return {"map": map_label(name_or_path), "source": map_source(name_or_path),
            "domain": mdp.meta.get("domain", "street"), "states": mdp.num_states, "feature_dim": d,
            "fewest_moves": ball.fewest_moves, "ball_routes": ball.distinct,
            "ball_detouring_routes": ball.detouring_distinct, "seeds": per_seed}


def markdown(rows: list[dict], args: argparse.Namespace) -> str:
    seeds = [str(s) for s in args.seeds]
    lines = [f"# Optimal routes on the test maps ({NUM_USERS} ground-truth users per seed; "
             f"{args.weights} unit-ball weights, seed {args.ball_seed})", "",
             "Written by `python -m evaluate.test_maps --part routes` (definitions in its docstring). Per seed: "
             "distinct optimal routes of the 10 users / users whose route is longer than the fewest-move "
             "route / distinct user routes that are longer. Ball: distinct optimal routes of the "
             f"{args.weights} weights (of them longer than the fewest-move route). Exact float64 value "
             "iteration, `route-cost` model.", "",
             "| map | domain | states | fewest moves | "
             + " | ".join(f"seed {s}: routes / detouring users / detouring routes" for s in seeds)
             + " | ball routes (longer) |",
             "|---|---|---|---|" + "---|" * len(seeds) + "---|"]
    for r in rows:
        cells = [f"{r['seeds'][s]['user_routes']} / {r['seeds'][s]['detouring_users']} / "
                 f"{r['seeds'][s]['detouring_routes']}" for s in seeds]
        lines.append(f"| {r['map']} | {r['domain']} | {r['states']} | {r['fewest_moves']} | "
                     + " | ".join(cells) + f" | {r['ball_routes']} ({r['ball_detouring_routes']}) |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", nargs="+", default=list(DEFAULT_MAPS),
                   help="bundled map names or map files (default: the bundled test maps and the new ones)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="ground-truth user seeds")
    p.add_argument("--weights", type=int, default=200, help="unit-ball weights for the ball route count")
    p.add_argument("--ball-seed", type=int, default=0, help="seed of the unit-ball weights")
    p.add_argument("--out", default="results/test_maps", help="folder for routes.json and routes.md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for m in args.maps:
        t0 = time.perf_counter()
        r = measure_map(m, args.seeds, args.weights, args.ball_seed)
        rows.append(r)
        per = ", ".join(f"seed {s}: {v['user_routes']} routes, {v['detouring_users']} detouring users, "
                        f"{v['detouring_routes']} detouring routes" for s, v in r["seeds"].items())
        print(f"{r['map']:>16} ({r['states']} states, fewest {r['fewest_moves']} moves): {per}; "
              f"ball: {r['ball_routes']} routes ({r['ball_detouring_routes']} longer) "
              f"[{time.perf_counter() - t0:.1f} s]", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    recorded = {**vars(args), "maps": [map_source(m) for m in args.maps]}
    (out / "routes.json").write_text(json.dumps({"args": recorded, "rows": rows}, indent=1) + "\n")
    (out / "routes.md").write_text(markdown(rows, args))
    print(f"wrote {out / 'routes.md'} and {out / 'routes.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
