"""The one planner interface, the policies it returns, and deterministic batched rollouts.

A :class:`Planner` maps reward weights to a :class:`Policy` in a batch of MDPs; the exact planner is value
iteration (:mod:`credtorch.planning.value_iteration`), a learned weight-conditioned meta-policy can
implement the same interface. A :class:`Policy` is non-stationary, as the optimal policy of a finite-horizon
MDP is: it chooses an action from the state and the number of moves left.

Dimension order everywhere: environments ``E``, then weights ``B``, then states ``S``, then actions ``A``;
``D`` is the feature dimension and ``T`` the horizon.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from credtorch.core.types import Trajectory
from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.planning.horizon import Horizon


def as_weights(weights: torch.Tensor, batch: MDPBatch) -> torch.Tensor:
    """Weights ``[B, D]`` (shared by all environments) or ``[E, B, D]`` as float64 ``[E, B, D]``."""
    w = torch.as_tensor(weights, dtype=torch.float64)
    if w.ndim == 1:
        w = w[None]
    if w.ndim == 2:
        w = w[None].expand(batch.num_envs, -1, -1)
    if w.ndim != 3 or w.shape[0] != batch.num_envs or w.shape[2] != batch.feature_dim:
        raise ValueError(f"weights of shape {tuple(w.shape)} do not fit {batch.num_envs} environments "
                         f"with {batch.feature_dim} features")
    return w


def transition_rewards(batch: MDPBatch, weights: torch.Tensor,
                       dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``r[e, b, s, a] = w[e, b] . features[e, s, a] - move_cost[e, s, a] + goal_bonus[e] * [next is the
    goal]``, ``-inf`` for invalid actions (the planning model of :mod:`credtorch.envs.mdp`). Shape
    ``[E, B, S, A]``, a view of a weights-last ``[E, A, S, B]`` tensor (the layout value iteration runs on)."""
    w = as_weights(weights, batch).to(dtype)  # [E, B, D]
    E, S, A, D = batch.features.shape
    f = batch.features.to(dtype).permute(0, 2, 1, 3).reshape(E, A * S, D)  # [E, A * S, D]
    r = torch.bmm(f, w.transpose(1, 2)).view(E, A, S, -1)  # [E, A, S, B]
    to_goal = (batch.next_state == batch.goal.view(-1, 1, 1)).transpose(1, 2)  # [E, A, S]
    bonus = batch.goal_bonus.view(-1, 1, 1) * to_goal - batch.move_cost.transpose(1, 2)  # [E, A, S]
    r += bonus.to(dtype).unsqueeze(3)
    r.masked_fill_(~batch.valid.transpose(1, 2).unsqueeze(3), float("-inf"))
    return r.permute(0, 3, 2, 1)


class Policy(ABC):
    """A batch of ``B`` policies in each of ``E`` environments."""

    batch: MDPBatch
    weights: torch.Tensor  # [E, B, D]

    @property
    def batch_shape(self) -> tuple[int, int]:
        """``(E, B)``."""
        return int(self.weights.shape[0]), int(self.weights.shape[1])

    @abstractmethod
    def act(self, states: torch.Tensor, steps_left: torch.Tensor) -> torch.Tensor:
        """Actions ``[E, B]`` (long) in states ``[E, B]`` with ``steps_left`` ``[E]`` moves left."""


class Planner(ABC):
    """Turns reward weights into policies: ``plan(mdps, weights [B, D] or [E, B, D]) -> Policy``."""

    @abstractmethod
    def plan(self, mdps: TabularMDP | MDPBatch, weights: torch.Tensor) -> Policy:
        ...


@dataclass(frozen=True, eq=False)
class Rollouts:
    """Deterministic rollouts of a batch of policies from each environment's start.

    Shapes: states ``[E, B, T + 1]`` (``-1`` after the trajectory ends), actions ``[E, B, T]`` (``-1``
    after the end), features ``[E, B, D]`` (``Phi``), length and reached_goal ``[E, B]``.
    """

    batch: MDPBatch
    states: torch.Tensor
    actions: torch.Tensor
    features: torch.Tensor
    length: torch.Tensor
    reached_goal: torch.Tensor

    def __repr__(self) -> str:
        """One line (not the tensors): ``Rollouts(1 map x 3 weights, 12-28 moves, 3 of 3 reach the goal)``;
        with one rollout, the :class:`~credtorch.core.types.Trajectory`'s own line inside."""
        E, B = self.length.shape
        if E * B == 1:
            return f"{type(self).__name__}({self.trajectory(0, 0)!r})"
        lo, hi = int(self.length.min()), int(self.length.max())
        moves = f"{lo} moves" if lo == hi else f"{lo}-{hi} moves"
        return (f"{type(self).__name__}({E} map{'s' * (E != 1)} x {B} weight{'s' * (B != 1)}, {moves}, "
                f"{int(self.reached_goal.sum())} of {E * B} reach the goal)")

    def trajectory(self, e: int, b: int) -> Trajectory:
        n = int(self.length[e, b])
        return Trajectory(
            states=tuple(int(s) for s in self.states[e, b, : n + 1]),
            actions=tuple(int(a) for a in self.actions[e, b, :n]),
            features=self.features[e, b].clone(),
            reached_goal=bool(self.reached_goal[e, b]),
            env=self.batch.mdps[e],
        )

    def visited(self, e: int) -> torch.Tensor:
        """Which states each rollout of environment ``e`` visits. Shape ``[B, S]`` bool."""
        st = self.states[e]  # [B, T + 1]
        B, S = st.shape[0], self.batch.num_states
        out = torch.zeros(B, S + 1, dtype=torch.bool)
        out.scatter_(1, torch.where(st < 0, S, st), True)
        return out[:, :S]


def rollout(policy: Policy, horizon: "Horizon | None" = None) -> Rollouts:
    """Roll every policy out from the start for at most ``T`` moves, stopping at the goal.

    ``horizon``: the trajectory horizon rule (:class:`~credtorch.planning.horizon.Horizon`) whose ``T`` of
    each map caps the rollouts shown as queries; ``None``: the planner's own bound ``batch.horizon``
    (``S - 1`` under ``route-cost``, which no optimal route reaches), for routes that are not shown to a
    person (the metrics, training data)."""
    batch = policy.batch
    E, B = policy.batch_shape
    cap = batch.horizon if horizon is None else horizon.of_batch(batch)  # [E]
    T = int(cap.max())
    ar_e = torch.arange(E).view(E, 1).expand(E, B)
    s = batch.start.view(E, 1).expand(E, B).clone()
    done = s == batch.goal.view(E, 1)
    states = torch.full((E, B, T + 1), -1, dtype=torch.long)
    actions = torch.full((E, B, T), -1, dtype=torch.long)
    states[:, :, 0] = s
    feats = torch.zeros(E, B, batch.feature_dim, dtype=torch.float64)
    length = torch.zeros(E, B, dtype=torch.long)
    for t in range(T):
        steps_left = cap - t  # [E]
        live = ~done & (steps_left.view(E, 1) > 0)
        if not live.any():
            break
        a = policy.act(s, steps_left.clamp(min=1))  # [E, B]
        nxt = batch.next_state[ar_e, s, a]  # [E, B]
        feats += torch.where(live[..., None], batch.features[ar_e, s, a], 0.0)
        s = torch.where(live, nxt, s)
        actions[:, :, t] = torch.where(live, a, -1)
        states[:, :, t + 1] = torch.where(live, s, -1)
        length += live.long()
        done = done | (s == batch.goal.view(E, 1))
    reached = s == batch.goal.view(E, 1)
    return Rollouts(batch, states, actions, feats, length, reached)


def route_returns(ro: "Rollouts", weights: torch.Tensor) -> torch.Tensor:
    """The planning model's return of each rollout under ``weights`` ``[D]`` (one vector for all) or
    ``[E, B, D]``, *without* the goal reward: ``sum_t gamma^t (w . f_t - c_t)`` in float64. Shape ``[E, B]``.
    Under the undiscounted model it is ``w . Phi``."""
    batch = ro.batch
    E, B, T = ro.actions.shape
    w = torch.as_tensor(weights, dtype=torch.float64)
    w = w.view(1, 1, -1).expand(E, B, -1) if w.ndim == 1 else w
    live = ro.actions >= 0  # [E, B, T]
    s = ro.states[:, :, :T].clamp(min=0)
    a = ro.actions.clamp(min=0)
    ar_e = torch.arange(E).view(E, 1, 1)
    f = batch.features[ar_e, s, a]  # [E, B, T, D]
    r = (f * w.unsqueeze(2)).sum(-1) - batch.move_cost[ar_e, s, a]  # [E, B, T]
    disc = batch.model.discount ** torch.arange(T, dtype=torch.float64)
    return (r * live * disc).sum(-1)



def objective_returns(ro: "Rollouts", weights: torch.Tensor) -> torch.Tensor:
    """What the planner maximises, for each rollout under ``weights`` (as :func:`route_returns`): its
    return *with* the goal reward, ``sum_t gamma^t (w . f_t - c_t) + B gamma^(n - 1) [goal reached on move
    n]``, ``B`` the map's ``goal_bonus``. The optimal route's is the optimal value at the start. Shape
    ``[E, B]``, float64."""
    R = route_returns(ro, weights)
    mdp = ro.batch
    B = torch.as_tensor(mdp.goal_bonus, dtype=torch.float64).view(-1, 1)
    gamma = float(mdp.model.discount)
    n = ro.length.to(torch.float64)
    return R + B * gamma ** (n - 1).clamp_min(0) * ro.reached_goal.to(torch.float64)

def random_valid_actions(batch: MDPBatch, states: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """An action drawn uniformly among the valid ones of each state ``[E, B]`` -> ``[E, B]``."""
    E, B = states.shape
    valid = batch.valid[torch.arange(E).view(E, 1), states]  # [E, B, A]
    u = torch.rand(valid.shape, generator=generator)
    return torch.where(valid, u, -1.0).argmax(dim=2)


class RandomPolicy(Policy):
    """``B`` walkers per environment taking uniformly random valid actions (random rollouts)."""

    def __init__(self, batch: MDPBatch, num: int, generator: torch.Generator) -> None:
        self.batch, self.num, self.generator = batch, num, generator

    @property
    def batch_shape(self) -> tuple[int, int]:
        return self.batch.num_envs, self.num

    def act(self, states: torch.Tensor, steps_left: torch.Tensor) -> torch.Tensor:
        return random_valid_actions(self.batch, states, self.generator)


class EpsilonGreedy(Policy):
    """``base``'s action, replaced with probability ``epsilon`` by a uniformly random valid action."""

    def __init__(self, base: Policy, epsilon: float, generator: torch.Generator) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
        self.base, self.epsilon, self.generator = base, epsilon, generator
        self.batch, self.weights = base.batch, base.weights

    @property
    def batch_shape(self) -> tuple[int, int]:
        return self.base.batch_shape

    def act(self, states: torch.Tensor, steps_left: torch.Tensor) -> torch.Tensor:
        greedy = self.base.act(states, steps_left)
        explore = torch.rand(states.shape, generator=self.generator) < self.epsilon
        return torch.where(explore, random_valid_actions(self.batch, states, self.generator), greedy)
