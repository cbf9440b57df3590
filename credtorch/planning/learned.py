"""Planners built on a weight-conditioned meta-policy (:mod:`credtorch.nn.meta_policy`), behind the one
:class:`~credtorch.planning.base.Planner` interface.

:class:`LearnedPlanner`
    One forward pass of the network gives a cost-to-go ``D(s; w)`` for every state; ``lookahead`` exact
    Bellman updates ``D <- T D`` (``(T D)(s) = min_a cost(s, a) + D(next)``, each as cheap as one sweep of
    value iteration) may refine it; the policy is greedy in ``cost(s, a) + D(next(s, a))`` with the exact
    one-step cost, ties broken toward the lowest action index within ``TIE_RTOL[float64] * B`` (the rule
    of value iteration and the metrics). It plans under the ``route-cost`` model only.

:class:`CheckedPlanner`
    Runs the learned planner, rolls every policy out, scores each route exactly (its features and move
    costs are exact sums along it, in float64) and falls back to exact value iteration for every
    (environment, weight) whose route is invalid (it does not reach the goal or enters a state twice) or
    is worse than the exact optimum by more than ``rtol * |optimum|`` (plus the tie tolerance). Cheaper
    than a full exact solve where it applies: a **certificate** from the learned cost-to-go. Let ``D`` be
    the learned cost-to-go, ``delta = max_s max(0, D(s) - (T D)(s))`` its largest Bellman violation and
    ``c_min > 0`` the smallest move cost; then ``h = (1 - lambda) D`` with ``lambda = delta / (delta +
    c_min)`` satisfies ``h <= T h`` (for every move ``h(s) - cost - h(s') <= (1 - lambda)(cost + delta) -
    cost <= delta - lambda (delta + c_min) = 0``), and since ``T`` is monotone and ``T^n h -> D*``
    (Bellman-Ford on positive costs), ``h <= D*``: a proven lower bound on the optimal cost. A route of
    exact cost ``C`` with ``C - h(start) <= tolerance`` is within the tolerance of the optimum without
    solving the MDP: one Bellman update (``O(S A)``) instead of value iteration (``O(S A K)`` over ``K``
    sweeps). Only the uncertified (environment, weight) pairs are solved exactly. With ``rtol = 0`` (the
    default: "optimal", up to the tie tolerance) a certificate almost never holds, since ``h(start)`` is a
    strict lower bound; it pays with a tolerance such as ``rtol = 0.005``. The planner counts what
    happened (:attr:`CheckedPlanner.stats`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS, Problem, cost_to_go, load_meta_policy
from credtorch.planning.base import Planner, Policy, rollout, route_returns
from credtorch.planning.value_iteration import TIE_RTOL, ValueIteration, greedy_actions


class LearnedPolicy(Policy):
    """The greedy policy of a cost-to-go ``D`` ``[E, B, S]`` (stationary: ``steps_left`` is ignored)."""

    def __init__(self, problem: Problem, D: Tensor) -> None:
        self.problem, self.D = problem, D
        self.batch, self.weights = problem.batch, problem.weights

    def q_values(self) -> Tensor:
        """``Q(s, a) = B - cost(s, a) - D(next)`` for every state, ``-inf`` for invalid actions; the goal's
        own row is irrelevant. Shape ``[E, B, S, A]`` float64."""
        E, B, S, A = self.problem.cost.shape
        nxt = self.batch.next_state.reshape(E, 1, S * A).expand(E, B, S * A)
        total = self.problem.cost + self.D.gather(2, nxt).view(E, B, S, A)
        return self.batch.goal_bonus.view(E, 1, 1, 1) - total

    def act(self, states: Tensor, steps_left: Tensor) -> Tensor:
        E, B = states.shape
        ar_e, ar_b = torch.arange(E).view(E, 1), torch.arange(B).view(1, B)
        cost = self.problem.cost[ar_e, ar_b, states]  # [E, B, A]
        nxt = self.batch.next_state[ar_e, states]  # [E, B, A]
        d = self.D[ar_e.view(E, 1, 1), ar_b.view(1, B, 1), nxt]
        tol = (TIE_RTOL[torch.float64] * self.batch.goal_bonus).view(E, 1, 1)
        return greedy_actions(-(cost + d), tol)


class LearnedPlanner(Planner):
    """``plan(mdps, weights)`` with a meta-policy network (module docstring)."""

    def __init__(self, net: nn.Module, lookahead: int = 0, config: dict | None = None) -> None:
        if lookahead < 0:
            raise ValueError("lookahead must be >= 0")
        self.net, self.lookahead, self.config = net.eval(), lookahead, config or {}

    @property
    def domain(self) -> str:
        return self.net.config.domain

    def cost_to_go(self, problem: Problem) -> Tensor:
        with torch.no_grad():
            D = cost_to_go(self.net, problem)
        for _ in range(self.lookahead):
            D = problem.bellman(D)
        return D

    def plan(self, mdps: TabularMDP | MDPBatch, weights: Tensor) -> LearnedPolicy:
        batch = MDPBatch.of(mdps)
        names = tuple(batch.mdps[0].feature_names)
        if names != tuple(self.net.config.feature_names):
            from credtorch.errors import CredError

            raise CredError(f"the meta-policy was trained on features {list(self.net.config.feature_names)}, "
                            f"the map has {list(names)}")
        problem = Problem.of(batch, weights)
        return LearnedPolicy(problem, self.cost_to_go(problem))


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
    certified: int = 0  # accepted by the certificate, no exact solve
    checked_exactly: int = 0  # solved exactly to compare
    fallback: int = 0  # replaced by the exact route
    invalid: int = 0  # of the fallbacks: the learned route was invalid

    @property
    def fallback_rate(self) -> float:
        return self.fallback / self.routes if self.routes else 0.0

    def as_dict(self) -> dict:
        return {"routes": self.routes, "certified": self.certified, "checked_exactly": self.checked_exactly,
                "fallback": self.fallback, "invalid": self.invalid, "fallback_rate": self.fallback_rate}


class CheckedPolicy(Policy):
    """The learned policy, with exact value iteration's policy wherever the check replaced it."""

    def __init__(self, learned: LearnedPolicy, exact: dict[int, tuple[Tensor, Policy]]) -> None:
        self.learned, self.exact = learned, exact
        self.batch, self.weights = learned.batch, learned.weights

    def act(self, states: Tensor, steps_left: Tensor) -> Tensor:
        a = self.learned.act(states, steps_left)
        for e, (idx, policy) in self.exact.items():
            a[e, idx] = policy.act(states[e, idx].view(1, -1), steps_left[e:e + 1])[0]
        return a


class CheckedPlanner(Planner):
    """The learned planner, checked and corrected by exact planning (module docstring)."""

    def __init__(self, learned: LearnedPlanner, rtol: float = 0.0, certificate: bool = True) -> None:
        if rtol < 0:
            raise ValueError("rtol must be >= 0")
        self.learned, self.rtol, self.certificate = learned, rtol, certificate
        self.exact = ValueIteration(torch.float64)
        self.stats = CheckStats()

    def plan(self, mdps: TabularMDP | MDPBatch, weights: Tensor) -> CheckedPolicy:
        policy = self.learned.plan(mdps, weights)
        problem, batch = policy.problem, policy.batch
        E, B = policy.batch_shape
        ro = rollout(policy)
        ok = route_is_simple(ro)
        cost = -route_returns(ro, policy.weights)  # exact route cost C, float64 [E, B]
        tie = TIE_RTOL[torch.float64] * batch.goal_bonus.view(E, 1)
        certified = torch.zeros(E, B, dtype=torch.bool)
        if self.certificate and self.rtol > 0:
            lower = certificate_lower_bound(problem, policy.D)  # [E, B]
            certified = ok & (cost - lower <= self.rtol * lower.abs() + tie)
        exact: dict[int, tuple[Tensor, Policy]] = {}
        s = self.stats
        s.routes += E * B
        s.certified += int(certified.sum())
        for e in range(E):
            idx = (~certified[e]).nonzero().view(-1)
            if idx.numel() == 0:
                continue
            s.checked_exactly += int(idx.numel())
            vi = self.exact.plan(batch.mdps[e], policy.weights[e, idx])
            best = -(vi.optimal_return()[0] - batch.goal_bonus[e])  # the optimal cost D*(start)
            worse = ~ok[e, idx] | (cost[e, idx] - best > self.rtol * best.abs() + tie[e])
            s.fallback += int(worse.sum())
            s.invalid += int((~ok[e, idx]).sum())
            if worse.any():
                exact[e] = (idx[worse], _Subset(vi, worse.nonzero().view(-1)))
        return CheckedPolicy(policy, exact)


class _Subset(Policy):
    """Columns ``cols`` of a one-environment policy, acting on ``[1, len(cols)]`` states."""

    def __init__(self, policy: Policy, cols: Tensor) -> None:
        self.policy, self.cols = policy, cols
        self.batch, self.weights = policy.batch, policy.weights[:, cols]

    def act(self, states: Tensor, steps_left: Tensor) -> Tensor:
        full = self.policy.batch.start.new_zeros(1, self.policy.weights.shape[1]) + self.policy.batch.goal.view(1, 1)
        full[0, self.cols] = states[0]
        return self.policy.act(full, steps_left)[:, self.cols]


def certificate_lower_bound(problem: Problem, D: Tensor) -> Tensor:
    """A proven lower bound ``h(start) <= D*(start)`` from any finite cost-to-go ``D`` ``[E, B, S]``
    (module docstring: ``h = (1 - lambda) D``). Shape ``[E, B]`` float64."""
    E, B, S, A = problem.cost.shape
    reach = problem.hops.unsqueeze(1) >= 0  # [E, 1, S]
    resid = torch.where(reach, D - problem.bellman(D), 0.0)
    delta = resid.clamp_min(0.0).amax(-1)  # [E, B]
    c_min = problem.cost.masked_fill(~problem.batch.valid.unsqueeze(1), float("inf")).amin((2, 3))
    lam = delta / (delta + c_min)
    start = D[torch.arange(E), :, problem.batch.start]  # [E, B]
    return (1.0 - lam) * start


def load_planner(path: str | Path | None = None, domain: str | None = None, *, checked: bool = False,
                 lookahead: int | None = None, rtol: float = 0.0) -> Planner:
    """A ready :class:`Planner` from a meta-policy checkpoint directory (``config.json`` + ``model.pt``,
    read with ``weights_only=True``): ``path``, or the shipped ``checkpoints/meta_policy/<domain>``.
    ``checked`` wraps it in a :class:`CheckedPlanner`; ``lookahead`` defaults to the checkpoint's
    ``planner.lookahead`` (0 when absent)."""
    if path is None:
        if domain is None:
            raise ValueError("give a checkpoint path or a domain")
        path = DEFAULT_CHECKPOINTS / domain
    net, meta = load_meta_policy(path)
    k = int(meta.get("planner", {}).get("lookahead", 0)) if lookahead is None else lookahead
    planner = LearnedPlanner(net, lookahead=k, config=meta)
    return CheckedPlanner(planner, rtol=rtol) if checked else planner


#: ``--planner`` choices: exact value iteration, the shipped meta-policy, or the meta-policy checked by
#: exact planning (:class:`CheckedPlanner`, ``rtol = 0``).
PLANNERS: tuple[str, ...] = ("exact", "learned", "checked")


def make_planner(name: str, domain: str, dtype: torch.dtype = torch.float32) -> Planner:
    """The planner called ``name`` (:data:`PLANNERS`) for ``domain``; the learned ones load the shipped
    checkpoint ``checkpoints/meta_policy/<domain>`` (a :class:`CredError` when it is missing)."""
    from credtorch.errors import CredError

    if name == "exact":
        return ValueIteration(dtype)
    if name not in PLANNERS:
        raise CredError(f"unknown planner {name!r} (choose from {', '.join(PLANNERS)})")
    return load_planner(domain=domain, checked=name == "checked")
