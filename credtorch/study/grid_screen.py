"""An exact screen of GridWorld design spaces: how informative can counterfactual queries on a 15 x 15
map be? (``evaluate/design/screen.py`` runs it and writes the results; ``evaluate/design/grid_vae.py``
screens a candidate grid VAE's space with it.)

At each of the first ``users`` users' beliefs after 3 and 10 random answers (seed ``seed``, as
``cred compare-queries`` builds them; seed 7 is the tuning seed, apart from the reported seed 0), CR's
counterfactual weights (one draw, seeded) are planned **exactly** in ``maps`` maps of each space, and
the best pair's information gain over all maps is reported beside RR's query on the training map:

* ``vae``: uniform points of the grid VAE's design box (CRED's GridWorld design space);
* ``blocks5``, ``blocks3``, ``blocks1``: terrains of uniform random blocks of 5 x 5, 3 x 3 and 1 x 1 cells;
* ``maze``, ``maze_loops``, ``maze_mixed``: corridors of one terrain between walls of others, to make
  goal-directed routes long (every terrain can be walked, so a wall is only a dearer terrain). The
  corridors are a uniform random spanning tree (Wilson's algorithm) of the cells at even (row, column),
  which holds the training map's start (0, 0) and goal (14, 14), carved in a random corridor terrain;
  ``maze`` fills every other cell with one other random terrain, ``maze_loops`` also opens each
  remaining wall between two corridor cells with probability 0.15 (so there are several corridor
  routes), and ``maze_mixed`` gives each wall cell its own random terrain other than the corridor's.
  Under weights that prefer the corridor terrain enough (a move costs ``kappa - w_k``, a ratio of up
  to 41 between terrains) the optimal route follows the corridor until a shortcut through a wall saves
  more than about 20 corridor moves (at ``w`` = the corridor's unit vector, 28-44 moves in six mazes,
  mean 36; at the wall's, 28 in all six).

Every trajectory, RR's walks and CR's routes in every map, is capped at the trajectory horizon ``horizon``
(:mod:`credtorch.planning.horizon`; default ``2e``, 56 moves on the 15 x 15 maps; the screens in
``results/query_anatomy/`` ran RR's walks to ``S-1``, 224 moves), recorded in the output; the beliefs' random
queries are walks of :data:`credtorch.study.compare.BELIEF_HORIZON`. Every map keeps the training map's start and goal. The best gain of many random maps bounds from below
what a design in that space can reach; the screen shows whether a different 15 x 15 terrain space would
close the gap to RR (``results/query_anatomy/report.md`` has why it cannot: the size of ``psi``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from credtorch.core.users import ground_truth_weights
from credtorch.envs.gridworld import TERRAINS, GridWorld
from credtorch.envs.mdp import MDPBatch
from credtorch.planning.horizon import DEFAULT_HORIZON, parse_horizon
from credtorch.queries.counterfactual import Counterfactual
from credtorch.queries.methods import design_space
from credtorch.study.compare import BELIEF_HORIZON, ask, compare_seeds, query_seed, random_answer_beliefs, training_map

SPACES = ("vae", "blocks5", "blocks3", "blocks1", "maze", "maze_loops", "maze_mixed")


def maze_terrain(H: int, W: int, kind: str, rng: np.random.Generator) -> np.ndarray:
    """One ``[H, W]`` maze of ``kind`` (module docstring); odd ``H`` and ``W`` keep the last row and
    column on the lattice of even cells, so the corners are corridor cells."""
    R, C = (H + 1) // 2, (W + 1) // 2  # lattice of corridor cells at (2i, 2j)
    n = R * C
    # Wilson's algorithm: loop-erased random walks give a uniform spanning tree of the R x C lattice
    in_tree = np.zeros(n, dtype=bool)
    in_tree[rng.integers(n)] = True
    nxt = np.full(n, -1)
    open_cell = np.zeros((H, W), dtype=bool)
    for v0 in rng.permutation(n):
        v = v0
        while not in_tree[v]:  # walk until the tree, remembering the last exit of each cell
            i, j = divmod(int(v), C)
            nb = [(i + di) * C + (j + dj) for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1))
                  if 0 <= i + di < R and 0 <= j + dj < C]
            nxt[v] = nb[rng.integers(len(nb))]
            v = nxt[v]
        v = v0
        while not in_tree[v]:
            in_tree[v] = True
            (i, j), (k, l) = divmod(int(v), C), divmod(int(nxt[v]), C)
            open_cell[2 * i, 2 * j] = open_cell[i + k, j + l] = True
            v = nxt[v]
    open_cell[::2, ::2] = True
    if kind == "maze_loops":
        walls = np.zeros((H, W), dtype=bool)
        walls[::2, 1::2] = walls[1::2, ::2] = True  # between two lattice cells
        open_cell |= walls & ~open_cell & (rng.random((H, W)) < 0.15)
    corridor, wall = rng.choice(len(TERRAINS), size=2, replace=False)
    if kind == "maze_mixed":
        other = rng.integers(len(TERRAINS) - 1, size=(H, W))
        fill = other + (other >= corridor)  # uniform over the terrains other than the corridor's
    else:
        fill = np.full((H, W), wall)
    return np.where(open_cell, corridor, fill).astype(np.int64)


def maps_of(space: str, n: int, env, rng: torch.Generator, vae_dir: Path | None = None) -> list:
    """``n`` maps of ``space`` (module docstring) with ``env``'s start and goal; ``vae_dir``: the grid VAE
    checkpoint whose latent box ``vae`` is (default: the shipped one, CRED's design space)."""
    H, W = env.shape
    if space == "vae":
        ds = design_space("gridworld", env, grid_vae=vae_dir)
        lo, hi = ds.bounds
        return ds.environments(lo + torch.rand(n, ds.dim, generator=rng, dtype=torch.float64) * (hi - lo))
    if space.startswith("maze"):
        seeds = torch.randint(0, 2**62, (n,), generator=rng).tolist()
        return [GridWorld(f"{space}_{i}", maze_terrain(H, W, space, np.random.default_rng(sd)),
                          env.start, env.goal).to_mdp() for i, sd in enumerate(seeds)]
    b = int(space.removeprefix("blocks"))
    nb = -(-max(H, W) // b)
    lab = torch.randint(0, len(TERRAINS), (n, nb, nb), generator=rng).numpy()
    t = lab.repeat(b, 1).repeat(b, 2)[:, :H, :W]
    return [GridWorld(f"{space}_{i}", t[i], env.start, env.goal).to_mdp() for i in range(n)]


def screen(users: int, maps: int, seed: int, answers=(3, 10), chunk: int = 256,
           spaces: tuple[str, ...] = SPACES, vae_dir: Path | None = None, horizon: str = DEFAULT_HORIZON) -> dict:
    rule = parse_horizon(horizon)
    env, train = training_map("gridworld")
    weights = ground_truth_weights(train.feature_dim, 10, seed=seed)[:users]
    cr = Counterfactual().with_horizon(rule)
    out = {"seed": seed, "users": users, "maps": maps, "answers": list(answers), "spaces": list(spaces),
           "horizon": {"rule": rule.rule, "moves": {train.name: rule.moves(train)}}, "belief_horizon": BELIEF_HORIZON,
           "rr": {str(k): [] for k in answers},
           "best": {str(k): {s: [] for s in spaces} for k in answers},
           "best_size": {str(k): {s: [] for s in spaces} for k in answers}}
    for u in range(users):
        beliefs = random_answer_beliefs(train, weights[u], seed, u, answers)
        base = compare_seeds(seed, u)[2]
        for k in answers:
            qs = int(query_seed(base, k))
            # a fresh RR per query (its pool from this query's seed), as ``cred compare-queries`` asks it
            out["rr"][str(k)].append(float(ask("rr", "gridworld", env, train, beliefs[k], qs, rule.rule)[0].info_gain))
            w = cr.counterfactual_weights(beliefs[k], torch.Generator().manual_seed(qs))
            for s in spaces:
                i = SPACES.index(s)  # each space's maps depend on the query and the space, not on the others run
                mdps = [m.with_model(train.model.name) for m in
                        maps_of(s, maps, env, torch.Generator().manual_seed(qs + 1 + i), vae_dir)]
                best, size = 0.0, 0.0
                for c in range(0, maps, chunk):
                    for q in cr.queries_for_weights(beliefs[k], MDPBatch.of(mdps[c:c + chunk]), w):
                        if q is not None and q.info_gain > best:  # None: a map without two different routes
                            best, size = float(q.info_gain), float(q.psi.norm())
                out["best"][str(k)][s].append(best)
                out["best_size"][str(k)][s].append(size)
            print(f"user {u} k {k}: rr {out['rr'][str(k)][-1]:.3f} "
                  + " ".join(f"{s} {out['best'][str(k)][s][-1]:.3f}" for s in spaces), flush=True)
    if vae_dir is not None:
        out["vae_dir"] = str(vae_dir)
    return out
