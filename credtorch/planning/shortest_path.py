"""Exact planning under the ``route-cost`` model by Dijkstra's algorithm: the fast exact solver of the
planners' shortest-path problem, and the exact step of loop repair.

Under ``route-cost`` (:mod:`credtorch.envs.mdp`) every move costs ``c(s, a) - w . f(s, a) > 0``, ``V*(s) =
B - D*(s; w)`` and ``D*`` is the shortest-path distance to the goal in the move graph weighted by those
costs (:mod:`credtorch.planning.problem`). Value iteration finds it in as many sweeps over all states as the
longest optimal route has moves (``O(S^1.5)`` work on an ``n x n`` grid); Dijkstra's algorithm from the goal
on the reversed graph finds it in ``O(S log S)`` (Dijkstra 1959; ``scipy.sparse.csgraph.dijkstra``, in C).
Parallel moves between two states (street multigraphs) keep their cheapest cost; the distances are float64
and exact to summation order (a route's costs added in another order than value iteration's: the last
bits differ, which the planners' tie tolerance absorbs).

The weights of a map go into one call, up to ``CHUNK_STATES`` states: disjoint copies of the graph, every
copy's goal a source (``min_only=True``), so a copy's distances are to its own goal, and small maps pay the
Python overhead once per map, not per weight; big maps go a copy or a few at a time, whose heap stays in
cache (72 weights of a 256 x 256 grid: 2.5 s in one call).

:class:`ShortestPathPlanner` is the exact planner built on it: greedy in ``cost + D*(next)`` with value
iteration's tie rule (:class:`~credtorch.planning.cost_to_go.CheckedPolicy` with ``ties="exact"``), so its
routes are value iteration's routes up to near-ties at the band's edge.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from torch import Tensor

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.planning.base import Planner
from credtorch.planning.cost_to_go import CheckedPolicy
from credtorch.planning.problem import Problem


#: at most this many states (weights x states of a map) go into one Dijkstra call
CHUNK_STATES = 1 << 16


def dijkstra_cost_to_go(problem, only: Tensor | None = None) -> Tensor:
    """``D*(s; w)`` of every (map, weight, state) of a :class:`~credtorch.planning.problem.Problem`: 0 at the
    goal, ``inf`` where the goal cannot be reached and on padding states. ``[E, B, S]`` float64. ``only``
    ``[E, B]`` bool: solve those (map, weight) pairs alone, the others' rows stay ``inf`` (loop repair
    solves only its still-circling routes)."""
    E, B, S, A = problem.cost.shape
    out = torch.full((E, B, S), float("inf"), dtype=torch.float64)
    if B == 0:
        return out
    for e, m in enumerate(problem.batch.mdps):
        chosen = torch.arange(B) if only is None else only[e].nonzero().flatten()  # the weights to solve
        if len(chosen) == 0:
            continue
        n = m.num_states
        valid = problem.batch.valid[e, :n]  # [n, A]
        src = torch.arange(n).view(n, 1).expand(n, A)[valid]
        dst = problem.batch.next_state[e, :n][valid]
        out[e, chosen, :n] = distances_to(n, src, dst, problem.cost[e, chosen, :n][:, valid], int(m.goal))
    return out


def distances_to(n: int, src: Tensor, dst: Tensor, cost: Tensor, goal: int) -> Tensor:
    """Shortest-path distances to ``goal`` in ``b`` weightings of one directed graph of ``n`` nodes: moves
    ``src[v] -> dst[v]`` (``[V]`` long) costing ``cost[:, v]`` (``[b, V]`` float64, positive; ``inf``:
    no move). ``[b, n]`` float64, ``inf`` where the goal cannot be reached. Moves that stay are dropped
    (they never shorten a route), parallel moves keep their cheapest cost, and the weightings run as
    disjoint copies, up to ``CHUNK_STATES`` nodes per call (module docstring). Each distance is
    ``fl(c_1 + fl(c_2 + ...))`` summed from the goal back, as a Bellman update of the cost-to-go sums it."""
    nb = cost.shape[0]
    out = torch.full((nb, n), float("inf"), dtype=torch.float64)
    keep = src != dst
    src, dst, cost = src[keep], dst[keep], cost[:, keep]
    # one edge per (tail, head) pair, the cheapest of its parallel moves
    pair, inv = torch.unique(dst * n + src, return_inverse=True)
    cheapest = torch.full((nb, len(pair)), float("inf"), dtype=torch.float64)
    cheapest.scatter_reduce_(1, inv.view(1, -1).expand(nb, -1), cost.double(), reduce="amin")
    head, tail = pair // n, pair % n  # reversed graph: an edge from each move's head to its tail
    k = max(1, CHUNK_STATES // n)  # weightings per call: one graph of k disjoint copies
    for i in range(0, nb, k):
        b = min(k, nb - i)
        offset = (torch.arange(b) * n).view(b, 1)
        rows, cols = (head.view(1, -1) + offset).flatten(), (tail.view(1, -1) + offset).flatten()
        graph = csr_matrix((cheapest[i:i + b].flatten().numpy(), (rows.numpy(), cols.numpy())),
                           shape=(b * n, b * n))
        goals = (torch.arange(b) * n + goal).numpy()
        dist = dijkstra(graph, directed=True, indices=goals, min_only=True)
        out[i:i + b] = torch.from_numpy(np.ascontiguousarray(dist)).view(b, n)
    return out


class ShortestPathPlanner(Planner):
    """Exact planning under ``route-cost`` by :func:`dijkstra_cost_to_go` (module docstring); ``tie_dtype``
    picks value iteration's tie band (float64's by default, float32's to choose among optimal actions as
    ``ValueIteration()`` does)."""

    def __init__(self, tie_dtype: torch.dtype = torch.float64) -> None:
        self.tie_dtype = tie_dtype

    def plan(self, mdps: TabularMDP | MDPBatch, weights: Tensor):
        problem = Problem.of(MDPBatch.of(mdps), weights)
        return CheckedPolicy(problem, dijkstra_cost_to_go(problem), None, "exact", self.tie_dtype)
