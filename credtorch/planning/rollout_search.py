"""Search in a copied simulator: the best episode for a weight in a deterministic continuous-state
environment, without a tabular model.

A rollout domain (:class:`credtorch.envs.gym_rollout.RolloutEnvironment`) has no exact planner, but where its
environment is *deterministic* and *copyable* (its whole dynamic state can be read and set), episodes can be
searched in a copy of it. What the search needs is a :class:`BatchSimulator`:

- ``reset() -> (state [S], obs [O])``: the state and observation that ``reset(seed=reset_seed)`` gives;
- ``step(states [N, S], actions [N]) -> (states [N, S], obs [N, O], rewards [N, D], terminated [N])``;
- ``key_low``, ``key_high`` ``[O]``: finite bounds of the observation (the search's grid);
- ``num_actions``, ``reward_dim`` and ``steps`` (the simulator steps taken so far).

:class:`ClassicControlSimulator` serves any environment that keeps its dynamic state in
``env.unwrapped.state`` (Gymnasium's classic-control convention: mountain car, cart-pole, acrobot), one
``step`` call per state; :class:`MountainCarSimulator` is MO-Gymnasium's ``mo-mountaincar-v0`` with the
dynamics of its ``step`` written over arrays (the same float64 operations, ``math.cos``: the states agree
bit for bit, ``tests/test_rollout_search.py``), about 100x faster.

**The search** (:func:`search`) is a breadth-first *bucketed beam* over time: from the start, every kept
state is expanded by every action; a terminated successor ends an episode; the others are merged by the cell
of a ``resolution``-per-dimension grid over the observation bounds, each cell keeping its state of highest
scalarised return so far ``w . sum_t r_t`` (ties: the first in expansion order). After ``horizon`` layers the
best of the terminated episodes and the still-running (truncated) ones, ``argmax w . Phi``, is the plan. The
features must be the sums of the vector reward (``Phi = sum_t r_t``), so that a partial return is a partial
score. Merging is what makes it approximate: two states in one cell are treated as one, so a finer grid
finds better plans at a higher cost (on mountain car the time-only optimum, 99 time penalties, is found from
``resolution = 300`` on, and 600, 1,000 and 2,000 find no better plan for the four weights measured). With
no merging (a grid so fine that no two states share a cell) the search is exhaustive over action sequences of
``horizon`` moves, which the tests check against brute force. Every plan is *replayed* from the reset state
(:func:`replay`) and its features are the replay's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from credtorch.envs.mo_rollout import make_mo_env
from credtorch.errors import CredError


@dataclass(frozen=True)
class RolloutPlan:
    """An episode from the reset state: ``actions``, its features ``phi`` ``[D]`` (the sum of the vector
    reward), whether it ``terminated`` before the horizon, and the ``weight`` it was searched for."""

    actions: tuple[int, ...]
    phi: tuple[float, ...]
    terminated: bool
    weight: tuple[float, ...] = ()


class BatchSimulator(Protocol):
    """What :func:`search` needs of an environment (module docstring)."""

    num_actions: int
    reward_dim: int
    key_low: np.ndarray
    key_high: np.ndarray
    steps: int

    def reset(self) -> tuple[np.ndarray, np.ndarray]: ...

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(eq=False)
class ClassicControlSimulator:
    """Any environment whose dynamic state is ``env.unwrapped.state`` (a float sequence; setting it restores
    the environment), stepped one state at a time through ``env.unwrapped.step``. ``make()`` gives a fresh
    environment; ``key_low`` / ``key_high`` default to its observation space's bounds (which must then be
    finite)."""

    make: Callable[[], object]
    reset_seed: int = 0
    key_low: np.ndarray | None = None
    key_high: np.ndarray | None = None
    steps: int = 0
    env: object = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.env = self.make()
        self.env.reset(seed=self.reset_seed)
        u = self.env.unwrapped
        if getattr(u, "state", None) is None:
            raise CredError(f"{type(u).__name__} keeps no state in env.unwrapped.state: it cannot be copied for a "
                            "search (give a BatchSimulator of its own)")
        self.num_actions = int(self.env.action_space.n)
        space = self.env.observation_space
        self.key_low = np.asarray(space.low if self.key_low is None else self.key_low, dtype=np.float64)
        self.key_high = np.asarray(space.high if self.key_high is None else self.key_high, dtype=np.float64)
        if not (np.isfinite(self.key_low).all() and np.isfinite(self.key_high).all()):
            raise CredError(f"{type(u).__name__}: its observation space is unbounded; give key_low and key_high "
                            "for the search's grid")
        _, _, r, _ = self.step(self.reset()[0][None], np.zeros(1, dtype=np.int64))
        self.reward_dim = int(r.shape[1])
        self.steps = 0

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        obs, _ = self.env.reset(seed=self.reset_seed)
        return np.array(self.env.unwrapped.state, dtype=np.float64), np.asarray(obs, dtype=np.float64)

    def step(self, states, actions):
        u = self.env.unwrapped
        out_s, out_o, out_r, out_t = [], [], [], []
        for s, a in zip(states, actions):
            u.state = np.array(s, dtype=np.float64)
            o, r, term, _, _ = u.step(int(a))
            out_s.append(np.array(u.state, dtype=np.float64))
            out_o.append(np.asarray(o, dtype=np.float64))
            out_r.append(np.atleast_1d(np.asarray(r, dtype=np.float64)))
            out_t.append(bool(term))
        self.steps += len(actions)
        return np.stack(out_s), np.stack(out_o), np.stack(out_r), np.asarray(out_t)


_cos = np.frompyfunc(math.cos, 1, 1)


@dataclass(eq=False)
class MountainCarSimulator:
    """MO-Gymnasium's ``mo-mountaincar-v0`` over arrays (module docstring): the state is ``(position,
    velocity)`` float64, the observation the same, the reward ``(time, reverse, forward)`` penalties (the
    time penalty is 0 on the move that reaches the goal)."""

    reset_seed: int = 0
    steps: int = 0

    def __post_init__(self) -> None:
        env = make_mo_env("mo-mountaincar-v0")
        u = env.unwrapped
        if getattr(u, "reward_dim", 3) != 3:
            raise CredError("MountainCarSimulator serves mo-mountaincar-v0's three objectives only")
        self.force, self.gravity = float(u.force), float(u.gravity)
        self.min_position, self.max_position = float(u.min_position), float(u.max_position)
        self.max_speed, self.goal_position = float(u.max_speed), float(u.goal_position)
        self.goal_velocity = float(u.goal_velocity)
        env.reset(seed=self.reset_seed)
        self._start = np.array(u.state, dtype=np.float64)
        env.close()
        self.num_actions, self.reward_dim = 3, 3
        self.key_low = np.array([self.min_position, -self.max_speed])
        self.key_high = np.array([self.max_position, self.max_speed])

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        return self._start.copy(), self._start.copy()

    def step(self, states, actions):
        states = np.asarray(states, dtype=np.float64)
        a = np.asarray(actions, dtype=np.int64)
        pos, vel = states[:, 0], states[:, 1]
        vel = vel + ((a - 1) * self.force + _cos(3 * pos).astype(np.float64) * (-self.gravity))  # the env's order
        vel = np.clip(vel, -self.max_speed, self.max_speed)
        pos = np.clip(pos + vel, self.min_position, self.max_position)
        vel = np.where((pos == self.min_position) & (vel < 0), 0.0, vel)
        term = (pos >= self.goal_position) & (vel >= self.goal_velocity)
        r = np.stack([np.where(term, 0.0, -1.0), -(a == 0).astype(np.float64), -(a == 2).astype(np.float64)], 1)
        self.steps += len(a)
        out = np.stack([pos, vel], 1)
        return out, out.copy(), r, term


@dataclass
class SearchStats:
    """Simulator steps and seconds spent by :func:`search` calls that share it."""

    steps: int = 0
    seconds: float = 0.0
    searches: int = 0


def _cells(obs: np.ndarray, low: np.ndarray, high: np.ndarray, resolution: int) -> np.ndarray:
    """One integer cell id per row of ``obs`` ``[N, O]`` on a ``resolution``-per-dimension grid."""
    idx = np.floor((obs - low) / np.maximum(high - low, 1e-300) * resolution).astype(np.int64)
    idx = np.clip(idx, 0, resolution - 1)
    key = np.zeros(len(obs), dtype=np.int64)
    for j in range(obs.shape[1]):
        key = key * resolution + idx[:, j]
    return key


def search(sim: BatchSimulator, weight, horizon: int, resolution: int = 300,
           start: tuple[np.ndarray, np.ndarray] | None = None, stats: SearchStats | None = None) -> RolloutPlan:
    """The bucketed beam search of the module docstring for ``weight`` ``[D]`` from ``start`` (``(state,
    obs)``; default the reset state), at most ``horizon`` moves: the best plan found (its features from the
    search's own sums; :func:`replay` confirms them in the environment)."""
    if resolution < 1 or horizon < 1:
        raise CredError(f"search: resolution and horizon must be at least 1, got {resolution} and {horizon}")
    w = np.asarray(weight, dtype=np.float64)
    t0, steps0 = time.perf_counter(), sim.steps
    state, obs = sim.reset() if start is None else start
    S = np.asarray(state, dtype=np.float64)[None]
    ret = np.zeros((1, sim.reward_dim))
    A = sim.num_actions
    layers: list[tuple[np.ndarray, np.ndarray]] = []  # per layer: (parent index, action) of each kept state
    best_score, best = -np.inf, None  # best: (layer, index into that layer's expansion, phi, terminated)
    for t in range(horizon):
        n = len(S)
        parent = np.repeat(np.arange(n), A)
        act = np.tile(np.arange(A), n)
        S2, O2, r, term = sim.step(np.repeat(S, A, axis=0), act)
        R2 = np.repeat(ret, A, axis=0) + r
        score = R2 @ w
        if term.any():
            i = int(np.flatnonzero(term)[np.argmax(score[term])])
            if score[i] > best_score:
                best_score, best = float(score[i]), (t, parent[i], int(act[i]), R2[i], True)
        live = np.flatnonzero(~term)
        if len(live) == 0:
            layers.append((parent[:0], act[:0]))
            break
        cells = _cells(O2[live], sim.key_low, sim.key_high, resolution)
        order = np.lexsort((-score[live], cells))  # per cell, the highest score first (stable: first expanded)
        c = cells[order]
        keep = live[order[np.r_[True, c[1:] != c[:-1]]]]
        keep.sort()
        S, ret = S2[keep], R2[keep]
        layers.append((parent[keep], act[keep]))
    else:
        score = ret @ w
        i = int(np.argmax(score))
        if score[i] > best_score:
            best_score, best = float(score[i]), (horizon, i, -1, ret[i], False)
    if best is None:
        raise CredError("search: no episode found")
    t_end, idx, last, phi, terminated = best
    actions: list[int] = [] if last < 0 else [last]
    # walk the parents back: idx indexes the kept states of layer t_end - 1 (or, for a terminated plan, the
    # parent of the terminating move in that layer)
    for t in range(t_end - 1, -1, -1):
        par, act = layers[t]
        actions.append(int(act[idx]))
        idx = int(par[idx])
    actions.reverse()
    if stats is not None:
        stats.steps += sim.steps - steps0
        stats.seconds += time.perf_counter() - t0
        stats.searches += 1
    return RolloutPlan(tuple(actions), tuple(float(x) for x in phi), bool(terminated),
                       tuple(float(x) for x in w))


def replay(sim: BatchSimulator, actions, start: tuple[np.ndarray, np.ndarray] | None = None):
    """Run ``actions`` from ``start`` (default: the reset state) in ``sim``: ``(states [n + 1, S], obs
    [n + 1, O], rewards [n, D], terminated)``, stopping at termination."""
    state, obs = sim.reset() if start is None else start
    states, observations, rewards = [np.asarray(state, dtype=np.float64)], [np.asarray(obs, dtype=np.float64)], []
    terminated = False
    for a in actions:
        s, o, r, term = sim.step(states[-1][None], np.array([a]))
        states.append(s[0])
        observations.append(o[0])
        rewards.append(r[0])
        if term[0]:
            terminated = True
            break
    R = np.stack(rewards) if rewards else np.zeros((0, sim.reward_dim))
    return np.stack(states), np.stack(observations), R, terminated
