"""Planners built on a weight-conditioned meta-policy (:mod:`credtorch.nn.meta_policy`), behind the one
:class:`~credtorch.planning.base.Planner` interface.

:class:`LearnedPlanner`
    One forward pass of the network gives a cost-to-go ``D(s; w)`` for every state; ``lookahead`` exact
    Bellman updates ``D <- T D`` (``(T D)(s) = min_a cost(s, a) + D(next)``, each as cheap as one sweep of
    value iteration) may refine it; the policy is greedy in ``cost(s, a) + D(next(s, a))`` with the exact
    one-step cost, ties broken toward the lowest action index within ``TIE_RTOL[float64] * B`` (the rule
    of value iteration and the metrics). It plans under the ``route-cost`` model only.

    *Loop repair* (``repair=True``, the default): along a cycle ``s_1 -> ... -> s_L -> s_1`` of greedy
    moves, ``(T D)(s_i) = cost_i + D(s_{i+1})``, so ``sum_i (T D - D)(s_i) = sum_i cost_i > 0`` (up to the
    tie tolerance): ``D`` is below ``T D`` somewhere on it (not a super-solution there, as ``D*`` and any
    policy's cost are), and the greedy route can circle forever. After the network and the lookahead, the
    greedy route from the start of every (map, weight) is walked exactly
    (:func:`_cycling`, with :meth:`LearnedPolicy.act`). Where it never
    arrives, (1) exact Bellman updates ``D <- T D`` are applied to that (map, weight) only, in blocks of 1,
    2, 4, ... (at most ``MAX_BLOCK``) updates with a check after each block, until its route arrives; they
    converge (with positive move costs and ``D >= 0``, ``T^k D = D*`` once ``k`` exceeds ``S + max D* /
    c_min``: a ``k``-move walk that has not arrived costs at least ``k c_min``), but a deficit fills by
    only a cycle's cost per update, so (2) after ``REPAIR_EXACT_AFTER`` (32) updates, or the map's most hops
    to the goal if fewer, the routes still circling are solved exactly, by Dijkstra's algorithm
    (:func:`~credtorch.planning.shortest_path.dijkstra_cost_to_go`). Why 32: one weight's Dijkstra solve
    costs about as much as 23 (256 x 256 grid) to 42 (128 x 128) of its Bellman updates (one thread, AMD
    EPYC), so the updates stop once they have cost about one exact solve, the rule of renting skis until the
    rent equals the price: a route's repair costs at most about twice the cheaper of the two in hindsight
    (updates alone, or an exact solve at once). Each check (about ``log2 S`` gathers over all states) costs
    a few updates more, and one check runs on every call.
    Routes that arrive are untouched, so repair changes no route that was not invalid;
    :attr:`LearnedPlanner.stats` counts the repaired routes, their updates and the exact solves. The routes
    from other states (MBP's epsilon-greedy detours) are not checked.

:class:`CheckedPlanner`
    Exact, with the network as a warm start. (1) The learned greedy action ``pi(s)`` in every state (the
    network and the lookahead, without loop repair: the solve below does that work anyway) is
    evaluated exactly: ``D_pi(s)``, the cost of following ``pi`` from ``s`` to the goal (``inf`` where it
    never arrives), by pointer doubling in ``ceil(log2 S) + 1`` steps. (2) Bellman updates
    ``D <- min(D, T D)`` from ``D_pi`` until nothing changes. ``D_pi`` is the cost of a policy, so ``D_pi >=
    D*`` and ``T D_pi <= D_pi``; the updates decrease monotonically to the unique fixed point of ``T``,
    ``D*`` (positive move costs: Bellman-Ford from above), so the result is exact (up to the tie
    tolerance: :func:`~credtorch.planning.cost_to_go.exact_cost_to_go`), whatever the network predicted. The network only decides how many
    updates that takes: one when ``pi`` is optimal everywhere, up to value iteration's own count (``S - 1``
    at most) when it is useless. Where ``EXACT_AFTER`` (32, loop repair's number and reason) updates have
    not settled it, the plan call's ``D*`` is solved from scratch by Dijkstra's algorithm instead
    (:func:`~credtorch.planning.shortest_path.dijkstra_cost_to_go`; the two agree to about ``1e-12``
    relative, within the tie tolerance). So the warm start is the cheaper check where the learned policy is
    nearly optimal on a small map (the 15 x 15 maps: 14 updates for 100 weights), and Dijkstra where the
    routes are long: 100 weights on a 128 x 128 grid take 246 updates (5.5 s) from the learned policy
    against 0.69 s by Dijkstra (one thread, AMD EPYC). (3) The policy is
    greedy in the exact ``cost + D*(next)`` with value iteration's tie tolerance, so its route from *any*
    state is optimal (the epsilon-greedy MBP leaves the start's route). Among optimal actions it takes, by
    default (``ties="exact"``), value iteration's: the lowest index within ``ValueIteration(tie_dtype)``'s
    tie band, so its routes are value iteration's routes. :func:`~credtorch.learned.registry.make_planner` gives ``--planner checked``
    float32's band, as ``--planner exact`` plans in float32: near-zero weights (MBP's first belief mean)
    make many routes differ by less than float32's band and more than float64's, and with float64's band
    the checked planner takes other routes there than the exact one (every MBP run of a seed differs from
    its first query). Float32's band admits actions up to ``2e-6 B`` worse per move; the metrics plan
    with float64's. With ``ties="learned"`` it keeps
    the learned action where that is optimal: then it differs from the learned planner's route exactly
    where that route was not optimal, but where optimal routes tie it may take another than value
    iteration, and MBP, whose epsilon-greedy rollouts meet many tied states on GridWorld, asks other
    questions (``results/meta_policy/checked_vs_exact.md``). A *fallback* is a route from the start that
    differs from the learned planner's. :attr:`CheckedPlanner.stats`
    counts routes, fallbacks, learned routes that never arrive or revisit a state, the updates used and the plan calls solved by Dijkstra.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

import torch
from torch import Tensor, nn

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.errors import CredError
from credtorch.nn.meta_policy import cost_to_go
from credtorch.planning.base import Planner, Policy
from credtorch.planning.cost_to_go import (CheckedPolicy, along, check_ties, evaluate_policy, exact_cost_to_go,
                                          move_totals, successors)
from credtorch.planning.problem import Problem
from credtorch.planning.shortest_path import dijkstra_cost_to_go
from credtorch.planning.value_iteration import TIE_RTOL, greedy_actions


#: Recorded in a ``--planner learned`` run's network fingerprints (:func:`credtorch.queries.methods.network_fingerprints`):
#: bumped when the learned planner's routes change without a checkpoint change (what each version changed:
#: CHANGELOG.md).
LEARNED_PLANNER_VERSION = "4-chunks-dijkstra-repair"
#: The same for ``--planner checked``.
CHECKED_PLANNER_VERSION = "3-dijkstra-after-32"


class LearnedPolicy(Policy):
    """The greedy policy of a cost-to-go ``D`` ``[E, B, S]`` (stationary: ``steps_left`` is ignored)."""

    def __init__(self, problem: Problem, D: Tensor) -> None:
        self.problem, self.D = problem, D
        self.batch, self.weights = problem.batch, problem.weights

    def q_values(self) -> Tensor:
        """``Q(s, a) = B - cost(s, a) - D(next)`` for every state, ``-inf`` for invalid actions; the goal's
        own row is irrelevant. Shape ``[E, B, S, A]`` float64."""
        E = self.problem.cost.shape[0]
        return self.batch.goal_bonus.view(E, 1, 1, 1) - move_totals(self.problem, self.D)

    def actions(self) -> Tensor:
        """The greedy action of every state, ``[E, B, S]`` long: what :meth:`act` returns, for all states
        at once (the same values, the same tie rule)."""
        return _greedy_table(self.problem, self.D)

    def act(self, states: Tensor, steps_left: Tensor) -> Tensor:
        E, B = states.shape
        ar_e, ar_b = torch.arange(E).view(E, 1), torch.arange(B).view(1, B)
        cost = self.problem.cost[ar_e, ar_b, states]  # [E, B, A]
        nxt = self.batch.next_state[ar_e, states]  # [E, B, A]
        d = self.D[ar_e.view(E, 1, 1), ar_b.view(1, B, 1), nxt]
        tol = (TIE_RTOL[torch.float64] * self.batch.goal_bonus).view(E, 1, 1)
        return greedy_actions(-(cost + d), tol)


def _greedy_table(problem: Problem, D: Tensor) -> Tensor:
    """Greedy actions of every state in ``cost(s, a) + D(next(s, a))``, the learned policy's tie rule.
    ``D`` ``[E, B, S]`` -> ``[E, B, S]`` long."""
    tol = (TIE_RTOL[torch.float64] * problem.batch.goal_bonus).view(-1, 1, 1, 1)
    return greedy_actions(-move_totals(problem, D), tol)


@dataclass
class RepairStats:
    """What loop repair (module docstring) did over every (environment, weight) a :class:`LearnedPlanner`
    planned for."""

    routes: int = 0
    repaired: int = 0  # routes from the start that never arrived after the network and the lookahead
    solved: int = 0  # of those: still circling after the cap of updates, so solved exactly
    extra_updates: list[int] = field(default_factory=list)  # per repaired route: updates from the network's D
    exact_solves: int = 0  # Dijkstra calls (each solves every still-circling weight of its batch at once)

    def as_dict(self) -> dict:
        u = self.extra_updates
        return {"routes": self.routes, "repaired": self.repaired, "solved_exactly": self.solved,
                "repaired_rate": self.repaired / self.routes if self.routes else 0.0,
                "mean_extra_updates": float(np.mean(u)) if u else 0.0, "max_extra_updates": max(u, default=0),
                "exact_solves": self.exact_solves}


class LearnedPlanner(Planner):
    """``plan(mdps, weights)`` with a meta-policy network (module docstring)."""

    def __init__(self, net: nn.Module, lookahead: int = 0, config: dict | None = None, repair: bool = True) -> None:
        if lookahead < 0:
            raise ValueError("lookahead must be >= 0")
        prepare = getattr(net, "for_inference", None)  # the grid U-Nets' faster layout
        self.net = prepare() if prepare is not None else net.eval()
        self.lookahead, self.config, self.repair = lookahead, config or {}, repair
        self.stats = RepairStats()
        #: loop repair's updates from the network's values before the rest is solved exactly (``None``:
        #: ``REPAIR_EXACT_AFTER``, or a map's most hops to the goal where fewer: module docstring)
        self.max_extra_updates: int | None = None

    #: loop repair checks the routes after blocks of 1, 2, 4, ... updates, at most this many per block
    MAX_BLOCK = 32
    #: loop repair's Bellman updates per route before it solves the route exactly (module docstring)
    REPAIR_EXACT_AFTER = 32

    @property
    def domain(self) -> str:
        return self.net.config.domain

    def cost_to_go(self, problem: Problem) -> Tensor:
        with torch.no_grad():
            D = cost_to_go(self.net, problem)
        for _ in range(self.lookahead):  # in place: D is the network's fresh table
            problem.bellman(D, out=D)
        return D

    def plan(self, mdps: TabularMDP | MDPBatch, weights: Tensor, repair: bool | None = None) -> LearnedPolicy:
        """The greedy policy of the network's cost-to-go after ``lookahead`` updates and, unless ``repair``
        (default: the planner's own setting) is false, loop repair."""
        batch = MDPBatch.of(mdps)
        names = tuple(batch.mdps[0].feature_names)
        if names != tuple(self.net.config.feature_names):
            raise CredError(f"the meta-policy was trained on features {list(self.net.config.feature_names)}, "
                            f"the map has {list(names)}")
        problem = Problem.of(batch, weights)
        D = self.cost_to_go(problem)
        return LearnedPolicy(problem, self.repair_loops(problem, D) if (self.repair if repair is None else repair)
                             else D)

    def repair_loops(self, problem: Problem, D: Tensor) -> Tensor:
        """``D`` ``[E, B, S]`` with exact Bellman updates where the greedy route from the start never arrives
        (module docstring: loop repair); counted in :attr:`stats`."""
        E, B, S, _ = problem.cost.shape
        ar_e, start = torch.arange(E), problem.batch.start
        can = (problem.hops[ar_e, start] >= 0).view(E, 1)  # a start that cannot reach the goal is left
        bad = _cycling(problem, D) & can  # [E, B]
        st = self.stats
        st.routes += E * B
        if not bool(bad.any()):
            return D
        cols = bad.any(0)  # the weights with a circling route on some map: only those are worked on
        sub = _weight_columns(problem, cols)
        Ds, todo = D[:, cols], bad[:, cols]
        used = torch.zeros(todo.shape, dtype=torch.long)
        # per map: REPAIR_EXACT_AFTER or its most hops to the goal where fewer, or the set cap
        cap = (problem.hops.amax(1).clamp_max(self.REPAIR_EXACT_AFTER) if self.max_extra_updates is None else
               torch.full((E,), self.max_extra_updates, dtype=torch.long)).view(E, 1)
        # the updates run on a working set of the columns still being repaired, compacted when a quarter of
        # it is done (a column's updates and checks depend on that column alone, so this changes no value)
        work = torch.arange(Ds.shape[1])
        wsub, Dw = sub, Ds  # Ds is this method's own copy, so the updates may write into it
        buf = torch.empty_like(Dw)  # the update's table, written in place (no first touch per update)
        block = 1
        while bool((todo & (used < cap)).any()):
            for _ in range(block):
                active = (todo & (used < cap))[:, work]
                if not bool(active.any()):
                    break
                torch.where(active.unsqueeze(-1), wsub.bellman(Dw, out=buf), Dw, out=Dw)
                used[:, work] += active
            if Dw is not Ds:  # (until the first compaction the working set is Ds itself)
                Ds[:, work] = Dw
            todo[:, work] = _cycling(wsub, Dw) & can
            block = min(2 * block, self.MAX_BLOCK)
            live = (todo & (used < cap))[:, work].any(0)
            if 0 < int(live.sum()) <= 0.75 * len(work):
                work = work[live]
                wsub, Dw = _weight_columns(sub, work), Ds[:, work]
                buf = torch.empty_like(Dw)
        if bool(todo.any()):  # the rest exactly, by Dijkstra
            c2 = todo.any(0)
            sub2 = _weight_columns(sub, c2)
            Ds[:, c2] = torch.where(todo[:, c2].unsqueeze(-1), dijkstra_cost_to_go(sub2, todo[:, c2]), Ds[:, c2])
            st.exact_solves += 1
        D = D.clone()
        D[:, cols] = Ds
        st.repaired += int(bad.sum())
        st.solved += int(todo.sum())
        st.extra_updates += used[bad[:, cols]].tolist()
        return D


def _weight_columns(problem: Problem, cols: Tensor) -> Problem:
    """The same maps under the weights ``cols`` (``[B]`` bool) only."""
    return replace(problem, weights=problem.weights[:, cols], cost=problem.cost[:, cols],
                   cbar=problem.cbar[:, cols], scale=problem.scale[:, cols])


def _cycling(problem: Problem, D: Tensor) -> Tensor:
    """Whether the greedy route of ``D`` ``[E, B, S]`` from each map's start never arrives. ``[E, B]`` bool.

    The route is walked with :meth:`LearnedPolicy.act` (its moves, ties included), all ``E * B`` routes in
    step: a deterministic route that enters a state twice circles forever, so each walk stops at the goal
    or at its first revisit, within ``S`` moves. A walk costs its route's length in small steps, where
    following every state's pointer by doubling (:func:`along`) costs ``log2 S`` passes over all states:
    on a 256 x 256 grid 0.02 s against 1.2 s for 100 weights."""
    E, B, S, _ = problem.cost.shape
    policy = LearnedPolicy(problem, D)
    ar_e, ar_b = torch.arange(E).view(E, 1), torch.arange(B).view(1, B)
    goal = problem.batch.goal.view(E, 1)
    cur = problem.batch.start.view(E, 1).expand(E, B).clone()
    seen = torch.zeros(E, B, S, dtype=torch.bool)
    seen[ar_e, ar_b, cur] = True
    walking = cur != goal  # [E, B]
    circling = torch.zeros(E, B, dtype=torch.bool)
    never = torch.zeros(E, dtype=torch.long)
    for _ in range(S):
        if not bool(walking.any()):
            break
        a = policy.act(cur, never)
        nxt = torch.where(walking, problem.batch.next_state[ar_e, cur, a], cur)
        again = walking & seen[ar_e, ar_b, nxt]
        circling |= again
        seen[ar_e, ar_b, nxt] = True
        walking &= ~again & (nxt != goal)
        cur = nxt
    return circling | walking


def route_is_simple(ro) -> Tensor:
    """Whether each rollout reaches the goal without entering a state twice. ``[E, B]`` bool."""
    st = ro.states  # [E, B, T + 1], -1 after the end
    S = ro.batch.num_states
    E, B, T1 = st.shape
    counts = torch.zeros(E, B, S + 1, dtype=torch.long)
    counts.scatter_add_(2, torch.where(st < 0, S, st), torch.ones_like(st))
    return ro.reached_goal & (counts[..., :S].amax(-1) <= 1)


@dataclass
class CheckStats:
    """Counts over every (environment, weight) a :class:`CheckedPlanner` planned for."""

    routes: int = 0
    fallback: int = 0  # routes from the start that differ from the learned planner's (it was not optimal)
    invalid: int = 0  # of those: the learned route never arrived or entered a state twice
    updates: list[int] = field(default_factory=list)  # Bellman updates per plan call
    states: list[int] = field(default_factory=list)  # largest map (states) per plan call
    dijkstra: int = 0  # plan calls whose updates did not settle within EXACT_AFTER, solved by Dijkstra

    @property
    def fallback_rate(self) -> float:
        return self.fallback / self.routes if self.routes else 0.0

    def as_dict(self) -> dict:
        return {"routes": self.routes, "fallback": self.fallback, "invalid": self.invalid,
                "fallback_rate": self.fallback_rate, "plans": len(self.updates),
                "mean_updates": float(np.mean(self.updates)) if self.updates else 0.0,
                "max_updates": max(self.updates) if self.updates else 0, "dijkstra": self.dijkstra}


class CheckedPlanner(Planner):
    """The learned planner made exact: its policy warm-starts exact Bellman updates (module docstring)."""

    def __init__(self, learned: LearnedPlanner, ties: str = "exact", tie_dtype: torch.dtype = torch.float64) -> None:
        self.learned, self.ties, self.tie_dtype = learned, check_ties(ties), tie_dtype
        self.stats = CheckStats()

    #: Bellman updates from the learned policy's cost before the plan call is solved by Dijkstra instead
    #: (module docstring: loop repair's rule and number)
    EXACT_AFTER = LearnedPlanner.REPAIR_EXACT_AFTER

    def plan(self, mdps: TabularMDP | MDPBatch, weights: Tensor) -> CheckedPolicy:
        policy = self.learned.plan(mdps, weights, repair=False)  # the network's own policy warms the solve
        problem = policy.problem
        learned_actions = policy.actions()  # [E, B, S], what the learned policy's act() returns
        D_pi = evaluate_policy(problem, learned_actions)
        D, updates = exact_cost_to_go(problem, D_pi, self.EXACT_AFTER)
        if D is None:  # not settled: solved from scratch (module docstring)
            D = dijkstra_cost_to_go(problem)
            self.stats.dijkstra += 1
        checked = CheckedPolicy(problem, D, learned_actions, self.ties, self.tie_dtype)
        # the route from the start differs from the learned one iff it meets a state where the two policies
        # act differently: OR of that along the checked policy's moves (pointer doubling, no rollout)
        E = problem.cost.shape[0]
        ar_e, start = torch.arange(E), problem.batch.start
        other = checked.actions != learned_actions
        other[ar_e, :, problem.batch.goal] = False
        _, met = along(successors(problem, checked.actions), other, torch.logical_or)
        differs = met[ar_e, :, start]  # [E, B]
        # a deterministic route that never arrives is one that cycles: exactly the invalid learned routes
        invalid = torch.isinf(D_pi[ar_e, :, start])
        s = self.stats
        s.routes += differs.numel()
        s.fallback += int(differs.sum())
        s.invalid += int((differs & invalid).sum())
        s.updates.append(updates)
        s.states.append(problem.batch.num_states)
        return checked


