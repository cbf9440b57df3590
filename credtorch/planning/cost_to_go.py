"""Exact cost-to-go on a :class:`~credtorch.planning.problem.Problem`: the cost of a deterministic policy
(pointer doubling), Bellman updates from above to ``D*``, and the greedy policy of an exact ``D*``.

``exact_cost_to_go`` starts from a policy's cost ``D_pi >= D*`` (with ``T D_pi <= D_pi``) and applies
``D <- min(D, T D)`` until nothing changes by more than a tolerance: the updates decrease monotonically to
the unique fixed point of ``T`` (positive move costs: Bellman-Ford from above). :class:`CheckedPolicy` is
greedy in the exact ``cost + D*(next)`` with value iteration's tie band, so its route from any state is
optimal; the Dijkstra planner (:mod:`credtorch.planning.shortest_path`) and the checked planner
(:mod:`credtorch.learned.planners`) plan with it.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from credtorch.planning.base import Policy
from credtorch.planning.problem import Problem
from credtorch.planning.value_iteration import TIE_RTOL, tie_tolerance


def move_totals(problem: Problem, D: Tensor) -> Tensor:
    """``cost(s, a) + D(next(s, a))`` for every state and action (``inf`` for invalid actions).
    ``D`` ``[E, B, S]`` -> ``[E, B, S, A]`` float64."""
    E, B, S, A = problem.cost.shape
    nxt = problem.batch.next_state.reshape(E, 1, S * A).expand(E, B, S * A)
    return problem.cost + D.gather(2, nxt).view(E, B, S, A)


def successors(problem: Problem, actions: Tensor) -> Tensor:
    """Where the deterministic policy ``actions`` ``[E, B, S]`` moves from each state, the goal absorbing.
    Shape ``[E, B, S]`` long."""
    E, B, S, A = problem.cost.shape
    nxt_all = problem.batch.next_state.unsqueeze(1).expand(E, B, S, A)
    ptr = nxt_all.gather(3, actions.unsqueeze(-1)).squeeze(-1).clone()
    ptr[torch.arange(E), :, problem.batch.goal] = problem.batch.goal.view(E, 1)
    return ptr


def along(ptr: Tensor, acc: Tensor | None, op) -> tuple[Tensor, Tensor | None]:
    """Pointer doubling: ``acc`` ``[E, B, S]`` (or ``[E, B, S, D]``, a vector per state) combined by ``op``
    over the first ``2^k >= 2 S`` moves of the policy whose successors are ``ptr`` ``[E, B, S]``, and where
    those moves end. After round ``k``, ``acc`` covers the first ``2^k`` moves; the goal is absorbing, so
    its own ``acc`` must be the identity of ``op``. ``acc=None``: only where the moves end."""
    S = ptr.shape[2]
    for _ in range(max(1, math.ceil(math.log2(max(S, 2)))) + 1):
        if acc is not None:
            idx = ptr if acc.dim() == 3 else ptr.unsqueeze(-1).expand_as(acc)
            acc = op(acc, acc.gather(2, idx))
        ptr = ptr.gather(2, ptr)
    return ptr, acc


def evaluate_policy(problem: Problem, actions: Tensor) -> Tensor:
    """``D_pi(s)``: the exact cost of following the deterministic policy ``actions`` ``[E, B, S]`` from every
    state to the goal, ``inf`` where it never arrives (a cycle, an invalid action, padding), by pointer
    doubling (:func:`along`). Shape ``[E, B, S]`` float64."""
    E = problem.cost.shape[0]
    acc = problem.cost.gather(3, actions.unsqueeze(-1)).squeeze(-1).clone()
    acc[torch.arange(E), :, problem.batch.goal] = 0.0
    ptr, acc = along(successors(problem, actions), acc, torch.add)
    return torch.where(ptr == problem.batch.goal.view(E, 1, 1), acc, float("inf"))


def exact_cost_to_go(problem: Problem, D0: Tensor, max_updates: int | None = None) -> tuple[Tensor | None, int]:
    """``D*`` from a cost-to-go ``D0 >= D*`` with ``T D0 <= D0`` (a policy's cost): ``D <- min(D, T D)``
    until no state improves by more than ``eps = TIE_RTOL[float64] * B / S`` (module docstring). Returns
    ``(D, number of updates)``; ``(None, max_updates)`` when ``max_updates`` updates have not settled it.

    Why a tolerance and not exact equality: summing a route's costs in another order moves the last bits,
    and such one-ulp decreases ripple along routes for as many updates as a route has moves. Stopped with
    ``D - T D <= eps`` everywhere, summing along an optimal route from ``s`` gives ``D*(s) <= D(s) <= D*(s)
    + S eps = D*(s) + TIE_RTOL * B``: exact up to value iteration's own tie tolerance."""
    E, B, S, _ = problem.cost.shape
    eps = (TIE_RTOL[torch.float64] * problem.batch.goal_bonus / S).view(E, 1, 1)
    # two tables used in turn (``D0`` itself is only read), a difference table and a flag table, written in
    # place: the same operations as allocating them for every update, without the first touch of each
    D, new, diff = D0, torch.empty_like(D0), torch.empty_like(D0)
    flag = torch.empty(D0.shape, dtype=torch.bool)
    for k in range(1, S + 2):
        if max_updates is not None and k > max_updates:
            return None, max_updates
        torch.minimum(D, problem.bellman(D, out=new), out=new)
        # D - new: inf where a state first reaches the goal, nan (not > eps) where neither does
        if not bool(torch.gt(torch.sub(D, new, out=diff), eps, out=flag).any()):
            return new, k
        D, new = new, (torch.empty_like(D0) if D is D0 else D)
    raise RuntimeError("Bellman updates did not settle within S + 1 sweeps")  # impossible: positive costs


#: how :class:`CheckedPolicy` chooses among optimal actions: ``"exact"``, value iteration's rule (the
#: lowest index), so its routes are exact value iteration's; ``"learned"``, the learned action where it is
#: optimal (else the lowest index)
CHECKED_TIES: tuple[str, ...] = ("exact", "learned")


def check_ties(ties: str) -> str:
    if ties not in CHECKED_TIES:
        raise ValueError(f"ties must be one of {CHECKED_TIES}, got {ties!r}")
    return ties


class CheckedPolicy(Policy):
    """Greedy in the exact ``cost + D*(next)``; among the optimal actions (within ``tie_tolerance(tie_dtype)
    * B`` of the best, value iteration's band for that dtype) the lowest index (``ties="exact"``) or the
    learned one where it is optimal (``ties="learned"``, else the lowest index). ``D`` ``[E, B, S]`` exact,
    ``learned`` ``[E, B, S]`` the learned actions."""

    def __init__(self, problem: Problem, D: Tensor, learned: Tensor | None, ties: str = "exact",
                 tie_dtype: torch.dtype = torch.float64) -> None:
        check_ties(ties)
        self.problem, self.D, self.learned = problem, D, learned
        self.batch, self.weights = problem.batch, problem.weights
        E = problem.cost.shape[0]
        total = move_totals(problem, D)  # [E, B, S, A]
        tol = (tie_tolerance(tie_dtype) * self.batch.goal_bonus).view(E, 1, 1, 1)
        optimal = total <= total.amin(-1, keepdim=True) + tol
        lowest = optimal.to(torch.int8).argmax(-1)
        if ties == "exact":
            #: the action of every state, ``[E, B, S]``: the policy is a table, so ``act`` is a lookup
            self.actions = lowest
        else:
            keep = optimal.gather(3, learned.unsqueeze(-1)).squeeze(-1)
            self.actions = torch.where(keep, learned, lowest)

    def act(self, states: Tensor, steps_left: Tensor) -> Tensor:
        E, B = states.shape
        return self.actions[torch.arange(E).view(E, 1), torch.arange(B).view(1, B), states]
