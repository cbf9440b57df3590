"""Exact value iteration, batched over weights and environments in one tensor operation.

Definition (the MDP and planning model of :mod:`credtorch.envs.mdp`): ``V_0(s) = 0``; for ``k = 1..T``

    Q_k(s, a) = r(s, a) + gamma V_{k-1}(next(s, a)),      V_k(s) = max_a Q_k(s, a),      V_k(goal) = 0,

with ``r(s, a) = w . features(s, a) - c(s, a) + B * [next(s, a) = goal]`` and ``r = -inf`` for invalid
actions. ``V_k(s)`` is the best return of at most ``k`` moves from ``s``; the goal is absorbing. Under a
finite-horizon model ``T`` is the horizon and the greedy policy is non-stationary (it reads ``Q_k`` with
``k`` moves left). Under the ``route-cost`` model every move costs more than any ``||w|| <= 1`` can repay,
so this is Bellman-Ford on positive costs: the recursion stops at the first ``K`` with ``V_K = V_{K-1}``
exactly (at most ``S - 1`` sweeps; once a sweep changes nothing, no later one can), and the policy is the
stationary greedy policy of ``V_K`` (``V_k = V_K`` for every ``k >= K``).

The greedy policy takes ``argmax_a Q_k(s, a)``, ties broken toward the lowest action
index, so rollouts are deterministic. A tie is any ``Q`` within ``tie_tolerance(dtype) * tie_scale`` of
the maximum (``tie_scale``: the goal bonus; under the ``native`` model, which has none, ``T c_max``;
:func:`greedy_actions`): two routes with the same features have the same return under every weight vector,
but their float sums differ in the last bits depending on the order of the moves, and
without a tolerance that rounding noise, not the weights, chose between them (on the GridWorld test maps
it cost about 0.04 of Jaccard similarity to beliefs at the true weights; ``python -m evaluate.test_maps --part metric_sensitivity``).
The tolerance is ``1e-9`` of the bonus in float64 (noise about ``1e-13``) and ``2e-6`` in float32 (noise
up to about ``1e-4`` absolute on a 15 x 15 grid); real differences between routes are
larger (a test compares with Dijkstra, where two routes differ by ``1.3e-3``). Use float64 where ties
matter (the metrics do).

Speed: the loop runs on a weights-last layout (``[E * S, B]`` values, ``[E, A, S, B]`` rewards) so that
every operation is a contiguous vector operation over the ``B`` weights, with preallocated outputs. The
default dtype is float32: rewards are accurate to about ``1e-7`` of the goal bonus, far below any real
difference between routes; pass ``dtype=torch.float64`` for more.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.planning.base import Planner, Policy, as_weights, transition_rewards


#: Relative tolerance of a tie between actions (times the MDP's goal bonus), per dtype; also the tolerance
#: with which :mod:`credtorch.core.metrics` counts an action as optimal.
TIE_RTOL = {torch.float64: 1e-9, torch.float32: 2e-6}


def tie_tolerance(dtype: torch.dtype) -> float:
    """``TIE_RTOL`` of ``dtype``; other dtypes get float32's."""
    return TIE_RTOL.get(dtype, TIE_RTOL[torch.float32])


def greedy_actions(q: torch.Tensor, tol: torch.Tensor | float) -> torch.Tensor:
    """The lowest action index whose value is within ``tol`` of the best: ``q`` ``[..., A]`` -> ``[...]``.
    ``tol`` broadcasts against ``q[..., :1]``. Invalid actions (``-inf``) are never chosen while a valid one
    exists."""
    near = q >= q.amax(dim=-1, keepdim=True) - tol
    return near.to(torch.int8).argmax(dim=-1)  # argmax returns the first maximal index


def finite_horizon_values(batch: MDPBatch, rewards: torch.Tensor, horizon: int) -> torch.Tensor:
    """The value functions. ``rewards`` ``[E, B, S, A]`` -> values ``[E, K + 1, S, B]`` (weights last).

    Finite-horizon model: ``K = horizon`` and ``values[:, k]`` is ``V_k``. Converging model (``route-cost``):
    ``values`` is ``[E, 2, S, B]`` holding ``(V_{K-1}, V_K)``, equal once converged, where ``K <= horizon``
    is the first sweep that changed nothing; the policy is stationary and reads ``values[:, -1]``.
    """
    E, B, S, A = rewards.shape
    r = rewards.permute(0, 3, 2, 1).contiguous()  # [E, A, S, B]; free when made by transition_rewards
    gamma = batch.model.discount
    converge = not batch.model.finite_horizon
    offsets = action_offsets(batch)
    if offsets is not None:
        return _value_iteration_shifted(batch, r, horizon, offsets, gamma, converge)
    offset = (torch.arange(E) * S).view(E, 1, 1)
    idx = (batch.next_state.permute(0, 2, 1) + offset).reshape(-1)  # [E * A * S] into [E * S]
    ar_e = torch.arange(E)
    values = r.new_zeros(E, 2 if converge else horizon + 1, S, B)
    buf = r.new_empty(E * A * S, B)
    for k in range(1, horizon + 1):
        cur, prev = (k % 2, 1 - k % 2) if converge else (k, k - 1)
        v_prev = values[:, prev].reshape(E * S, B)
        torch.index_select(v_prev, 0, idx, out=buf)
        q = buf.view(E, A, S, B)
        if gamma != 1.0:
            q *= gamma
        q += r  # Q_k, [E, A, S, B]
        v = values[:, cur]  # [E, S, B], written in place
        torch.amax(q, dim=1, out=v) if A > 4 else _max_over_actions(q, v)
        v[ar_e, batch.goal] = 0.0  # the goal is absorbing
        if converge and torch.equal(v, values[:, prev]):
            break
    if converge and cur == 0:
        values = values.flip(1)  # (V_{K-1}, V_K)
    return values


def action_offsets(batch: MDPBatch) -> list[int] | None:
    """``o_a`` when every valid action ``a`` moves from ``s`` to ``s + o_a`` in every environment (a grid:
    ``-W, +W, -1, +1``), else ``None``. Such MDPs are solved with shifted slices instead of a gather."""
    S = batch.num_states
    delta = batch.next_state - torch.arange(S).view(1, S, 1)  # [E, S, A]
    out = []
    for a in range(batch.num_actions):
        d = delta[:, :, a][batch.valid[:, :, a]]
        if d.numel() == 0 or bool((d != d[0]).any()):
            return None
        out.append(int(d[0]))
    return out


def _value_iteration_shifted(batch: MDPBatch, r: torch.Tensor, horizon: int, offsets: list[int],
                             gamma: float = 1.0, converge: bool = False) -> torch.Tensor:
    """The same recursion where ``next(s, a) = s + o_a``: ``Q_k[a] = r[a] + gamma V_{k-1}[s + o_a]`` reads a
    shifted slice of a zero-padded value table. Invalid actions have ``r = -inf``, so what they read from
    the padding never matters. ``r`` ``[E, A, S, B]`` -> values as :func:`finite_horizon_values` (a view)."""
    E, A, S, B = r.shape
    P = max(abs(o) for o in offsets)
    padded = r.new_empty(E, 2 if converge else horizon + 1, S + 2 * P, B)
    padded[:, :, :P] = 0.0
    padded[:, :, P + S:] = 0.0
    padded[:, 0] = 0.0
    tmp = r.new_empty(E, S, B)
    ar_e = torch.arange(E)
    cur = 0
    for k in range(1, horizon + 1):
        cur, prev = (k % 2, 1 - k % 2) if converge else (k, k - 1)
        v_prev = padded[:, prev]
        v = padded[:, cur, P:P + S]  # [E, S, B]
        for a, o in enumerate(offsets):
            dst = v if a == 0 else tmp
            if gamma == 1.0:
                torch.add(r[:, a], v_prev[:, P + o:P + o + S], out=dst)
            else:
                torch.add(r[:, a], v_prev[:, P + o:P + o + S], alpha=gamma, out=dst)
            if a > 0:
                torch.maximum(v, tmp, out=v)
        v[ar_e, batch.goal] = 0.0  # the goal is absorbing
        if converge and torch.equal(v, v_prev[:, P:P + S]):
            break
    out = padded[:, :, P:P + S]
    return out.flip(1) if converge and cur == 0 else out


def _max_over_actions(q: torch.Tensor, out: torch.Tensor) -> None:
    """``out = q.amax(1)`` for few actions: pairwise maxima are faster than a reduction over a short axis."""
    torch.maximum(q[:, 0], q[:, 1], out=out) if q.shape[1] > 1 else out.copy_(q[:, 0])
    for a in range(2, q.shape[1]):
        torch.maximum(out, q[:, a], out=out)


@dataclass(eq=False)
class ValueIterationPolicy(Policy):
    """Greedy policies of exact value iteration.

    Shapes: weights ``[E, B, D]``, rewards ``[E, B, S, A]``, values ``[E, T + 1, S, B]`` (weights last).
    """

    batch: MDPBatch
    weights: torch.Tensor
    rewards: torch.Tensor
    values: torch.Tensor

    @property
    def stationary(self) -> bool:
        """True under a converging model: every ``k`` reads the converged ``V_K`` (``values[:, -1]``)."""
        return not self.batch.model.finite_horizon

    def _index(self, steps: torch.Tensor) -> torch.Tensor:
        return torch.full_like(steps, self.values.shape[1] - 1) if self.stationary else steps

    def _v(self, steps: torch.Tensor) -> torch.Tensor:
        """``V_k`` with ``k = steps[e]`` per environment. Shape ``[E, B, S]``."""
        E = self.values.shape[0]
        return self.values[torch.arange(E), self._index(steps)].transpose(1, 2)

    def q_values(self, steps_left: int | None = None) -> torch.Tensor:
        """``Q_k(s, a)`` for every state, ``k = steps_left`` (default: each environment's horizon).
        Shape ``[E, B, S, A]``."""
        E, B, S, A = self.rewards.shape
        k = self.batch.horizon if steps_left is None else torch.full((E,), int(steps_left))
        v_prev = self._v(k - 1)  # [E, B, S]
        idx = self.batch.next_state.reshape(E, 1, S * A).expand(E, B, S * A)
        return self.rewards + self.batch.model.discount * v_prev.gather(2, idx).view(E, B, S, A)

    def state_values(self) -> torch.Tensor:
        """``V_T(s)`` at each environment's horizon. Shape ``[E, B, S]``."""
        return self._v(self.batch.horizon)

    def optimal_return(self) -> torch.Tensor:
        """``V_T(start)``: the best return, bonus included. Shape ``[E, B]``."""
        E = self.values.shape[0]
        return self.values[torch.arange(E), self._index(self.batch.horizon), self.batch.start]

    def act(self, states: torch.Tensor, steps_left: torch.Tensor) -> torch.Tensor:
        E, B = states.shape
        ar_e = torch.arange(E).view(E, 1)
        ar_b = torch.arange(B).view(1, B)
        r = self.rewards[ar_e, ar_b, states]  # [E, B, A]
        nxt = self.batch.next_state[ar_e, states]  # [E, B, A]
        k = self._index(steps_left - 1).view(E, 1, 1)
        v_prev = self.values[ar_e.view(E, 1, 1), k, nxt, ar_b.view(1, B, 1)]
        tol = (tie_tolerance(r.dtype) * self.batch.tie_scale).to(r.dtype).view(E, 1, 1)
        gamma = self.batch.model.discount
        return greedy_actions(r + (v_prev if gamma == 1.0 else gamma * v_prev), tol)  # [E, B]


class ValueIteration(Planner):
    """The exact planner: ``plan(mdps, weights)`` with weights ``[B, D]`` or ``[E, B, D]``."""

    def __init__(self, dtype: torch.dtype = torch.float32) -> None:
        self.dtype = dtype

    def plan(self, mdps: TabularMDP | MDPBatch, weights: torch.Tensor) -> ValueIterationPolicy:
        batch = MDPBatch.of(mdps)
        w = as_weights(weights, batch)
        r = transition_rewards(batch, w, self.dtype)
        values = finite_horizon_values(batch, r, int(batch.horizon.max()))
        return ValueIterationPolicy(batch, w, r, values)
