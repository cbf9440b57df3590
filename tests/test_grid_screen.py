"""credtorch.study.grid_screen: the maze design spaces of the GridWorld screen."""

from __future__ import annotations

import numpy as np
import torch

from credtorch.study import grid_screen


def _corridor_reach(t: np.ndarray, corridor: int, start=(0, 0)) -> set:
    """Cells of terrain ``corridor`` reachable from ``start`` through 4-neighbours of that terrain."""
    from collections import deque

    H, W = t.shape
    seen, todo = {start}, deque([start])
    while todo:
        r, c = todo.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            n = (r + dr, c + dc)
            if 0 <= n[0] < H and 0 <= n[1] < W and n not in seen and t[n] == corridor:
                seen.add(n)
                todo.append(n)
    return seen


def test_maze_corridors_are_a_spanning_tree_of_the_even_cells():
    for seed in range(20):
        t = grid_screen.maze_terrain(15, 15, "maze", np.random.default_rng(seed))
        corridor = t[0, 0]
        assert len(np.unique(t)) == 2
        n = 8 * 8  # corridor lattice: the cells at even (row, column)
        assert (t[::2, ::2] == corridor).all()
        assert int((t == corridor).sum()) == n + (n - 1)  # n cells joined by n - 1 openings: a tree
        reach = _corridor_reach(t, corridor)
        assert len(reach) == 2 * n - 1 and (14, 14) in reach  # connected, so start and goal are joined
        assert t.tolist() == grid_screen.maze_terrain(15, 15, "maze", np.random.default_rng(seed)).tolist()
        loops = grid_screen.maze_terrain(15, 15, "maze_loops", np.random.default_rng(seed))
        assert int((loops == loops[0, 0]).sum()) >= 2 * n - 1
        mixed = grid_screen.maze_terrain(15, 15, "maze_mixed", np.random.default_rng(seed))
        c = mixed[0, 0]
        assert len(_corridor_reach(mixed, c)) == 2 * n - 1 == int((mixed == c).sum())  # walls never share it


def test_maze_trees_are_uniform_over_the_spanning_trees():
    """On the 2 x 3 lattice (a 3 x 5 map) Wilson's algorithm draws each of the 15 spanning trees with
    probability 1/15; a depth-first maze would draw only the 8 Hamiltonian paths."""
    rng = np.random.default_rng(0)
    counts: dict = {}
    draws = 6000
    for _ in range(draws):
        t = grid_screen.maze_terrain(3, 5, "maze", rng)
        key = tuple((t == t[0, 0]).ravel().tolist())
        counts[key] = counts.get(key, 0) + 1
    assert len(counts) == 15
    assert all(abs(c - draws / 15) < 5 * (draws / 15 * 14 / 15) ** 0.5 for c in counts.values())


def test_maze_routes_follow_the_corridor_when_it_is_preferred():
    """The point of the maze spaces: a weight that prefers the corridor's terrain makes the exact route
    longer than the 28 moves of the fewest-move route; one that prefers the walls' takes 28."""
    from credtorch.envs.gridworld import GridWorld
    from credtorch.planning import ValueIteration, rollout

    lengths = {"corridor": [], "wall": []}
    for seed in range(6):
        t = grid_screen.maze_terrain(15, 15, "maze", np.random.default_rng(seed))
        corridor = int(t[0, 0])
        wall = int(next(x for x in np.unique(t) if x != corridor))
        mdp = GridWorld("m", t, (0, 0), (14, 14)).to_mdp().with_model("route-cost")
        for which, k in (("corridor", corridor), ("wall", wall)):
            w = torch.zeros(1, mdp.feature_dim, dtype=torch.float64)
            w[0, k] = 1.0
            ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
            assert bool(ro.reached_goal[0, 0])
            lengths[which].append(int(ro.length[0, 0]))
    assert min(lengths["corridor"]) >= 28 and np.mean(lengths["corridor"]) > 32
    assert np.mean(lengths["wall"]) < np.mean(lengths["corridor"])
