"""States of a searchable simulator labelled with their best plans for every weight: the data that plan
distillation (:mod:`credtorch.nn.lightning.plan_distillation`) trains the weight-conditioned Q-network on.

For each stored state ``s`` the planner's weight-independent plans from ``s``
(:func:`credtorch.planning.minecart_search.plans_from`) are kept as their first actions ``first [P]`` and
their features from ``s`` on, ``phi [P, D]``. The label of ``(s, w)`` for any weight is then exact and
cheap: the plan ``p* = argmax_p w . phi_p``, its first action ``a* = first[p*]`` and its return-to-go
``G = phi[p*]`` (:meth:`PlanLabels.labels`). Nothing about the weights is fixed when the states are
labelled, so one labelled state serves every weight.

The states: every state the search policy itself visits from the reset state for many weights
(:func:`expert_tree`: a new search at every state, so that the labels along an episode agree with each
other), every state one move off them (:func:`off_states`, each other action taken once: where
epsilon-greedy rollouts and the network's own mistakes go), and, over rounds of DAgger (Ross, Gordon and
Bagnell, AISTATS 2011), the states the current network visits when it runs for random weights with and
without random moves (:func:`visited_states`), labelled and added before training on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from credtorch.nn.mo_q_network import serve_weights
from credtorch.planning.minecart_search import motion_key, plans_from


def state_key(s: tuple) -> tuple:
    """A dataset key of a simulator state: position, speed, heading (as the search merges them) and load."""
    return (*motion_key(s), round(float(s[3][0]), 4), round(float(s[3][1]), 4))


@dataclass
class PlanLabels:
    """``obs [S, obs_dim]`` float32, ``first [S, P]`` long (``-1``: no plan), ``phi [S, P, D]`` float64,
    ``keys`` the states' :func:`state_key` (for deduplication); the first ``core`` states are those the
    search policy visits from the reset state (training draws half of each batch from them: every greedy
    episode runs there)."""

    obs: Tensor
    first: Tensor
    phi: Tensor
    keys: list
    core: int = 0

    def __len__(self) -> int:
        return self.obs.shape[0]

    def labels(self, idx: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
        """For states ``idx [B]`` and weights ``w [B, D]``: the best plan's first action ``[B]`` and its
        features from the state on ``[B, D]`` (float64; ties: the first plan)."""
        phi = self.phi[idx]  # [B, P, D]
        score = torch.einsum("bpd,bd->bp", phi, w.to(torch.float64))
        score = score.masked_fill(self.first[idx] < 0, float("-inf"))
        p = score.argmax(dim=1)
        ar = torch.arange(idx.shape[0])
        return self.first[idx][ar, p], phi[ar, p]

    @staticmethod
    def build(rows: list[tuple[np.ndarray, list[int], list[np.ndarray]]], keys: list) -> "PlanLabels":
        """From ``(obs, first actions, phis)`` rows (states without a plan dropped)."""
        keep = [(r, k) for r, k in zip(rows, keys) if r[1]]
        P = max(len(r[1]) for r, _ in keep)
        D = len(keep[0][0][2][0])
        first = torch.full((len(keep), P), -1, dtype=torch.long)
        phi = torch.zeros((len(keep), P, D), dtype=torch.float64)
        for i, ((_, f, ph), _) in enumerate(keep):
            first[i, :len(f)] = torch.tensor(f)
            phi[i, :len(f)] = torch.from_numpy(np.stack(ph))
        obs = torch.from_numpy(np.stack([r[0] for r, _ in keep]).astype(np.float32))
        return PlanLabels(obs, first, phi, [k for _, k in keep])

    def merged(self, other: "PlanLabels") -> "PlanLabels":
        P = max(self.first.shape[1], other.first.shape[1])

        def pad(x, fill):
            extra = P - x.shape[1]
            if extra == 0:
                return x
            shape = (x.shape[0], extra, *x.shape[2:])
            return torch.cat([x, torch.full(shape, fill, dtype=x.dtype)], dim=1)

        return PlanLabels(torch.cat([self.obs, other.obs]), torch.cat([pad(self.first, -1), pad(other.first, -1)]),
                          torch.cat([pad(self.phi, 0.0), pad(other.phi, 0.0)]), self.keys + other.keys, self.core)


def observation(sim, s: tuple) -> np.ndarray:
    """The environment's observation of simulator state ``s`` ``[7]`` float32 (MO-Gymnasium's ``get_state``)."""
    sim.restore(s)
    return np.asarray(sim.u.get_state(), dtype=np.float32)


class Continuations:
    """The rest of every plan found so far, by the states it passes: ``at(s)`` lists ``(actions, Phi)`` of
    the plans' remainders from ``s`` on. A state labelled after a plan through it was found keeps that
    plan's remainder among its candidates, so the search policy never drops a plan it is following for a
    worse one that a new search from the middle of it happens to find (the search keeps only a few stops
    at each mine)."""

    def __init__(self) -> None:
        self.table: dict[tuple, list] = {}

    def at(self, s: tuple) -> list:
        return self.table.get(state_key(s), [])

    def seed(self, sim, plans) -> None:
        """Start from the reset state's plans (:func:`credtorch.planning.minecart_search.candidate_plans`,
        searched with more stops per mine than the labels): the reset state's candidates and every
        remainder."""
        s0 = sim.reset()
        full = [(list(p.actions), np.asarray(p.phi)) for p in plans]
        self.table.setdefault(state_key(s0), []).extend((tuple(a), ph) for a, ph in full)
        self.register(sim, s0, full)

    def register(self, sim, s: tuple, plans: list) -> None:
        for actions, phi in plans:
            sim.restore(s)
            acc = np.zeros(len(phi))
            for t, a in enumerate(actions[:-1]):
                r, term = sim.step(a)
                acc += r
                if term:
                    break
                ns = sim.snapshot()
                self.table.setdefault(state_key(ns), []).append((tuple(actions[t + 1:]), np.asarray(phi) - acc))


def label_state(sim, s: tuple, arrivals: int, extra=()) -> tuple[tuple, list]:
    """One row of :class:`PlanLabels` for simulator state ``s`` (its observation, the plans' first actions
    and features) from a new search and the ``extra`` candidates ``(actions, Phi)``; and the new search's
    plans ``[(actions, Phi)]`` (the extra ones are registered already)."""
    new = [(list(a), np.asarray(ph)) for a, ph, _, _ in plans_from(sim, s, arrivals=arrivals)]
    plans = new + [(list(a), np.asarray(ph)) for a, ph in extra]
    return (observation(sim, s), [int(a[0]) for a, _ in plans], [ph for _, ph in plans]), new


def label_states(sim, states: list[tuple], arrivals: int = 3, extras=None) -> list:
    """:func:`label_state` of each of ``states`` (serial, in order), ``extras[i]`` the extra candidates of
    state ``i``."""
    extras = extras or [()] * len(states)
    return [label_state(sim, s, arrivals, e) for s, e in zip(states, extras)]


def expert_tree(sim, weights: np.ndarray, continuations: Continuations, arrivals: int = 3,
                time_limit: int = 60):
    """The states the *search policy* visits from the reset state for every weight ``[N, D]``: at each state
    the first move of its best plan for the weight (:func:`label_state` with the remainders of the plans
    found before, :class:`Continuations`), so that the policy is a function of the state and the weight
    alone, as the network must be. Weights that take the same move go on together, so every state is
    searched once. Returns the states (breadth first), their rows, and each weight's episode features
    ``[N, D]`` and whether it terminated ``[N]``."""
    states, rows = [], []
    phi = np.zeros((len(weights), weights.shape[1]))
    done = np.zeros(len(weights), dtype=bool)
    frontier = [(sim.reset(), np.arange(len(weights)), np.zeros((len(weights), weights.shape[1])), 0)]
    seen: dict = {}
    while frontier:
        nxt = []
        for s, idx, acc, t in frontier:
            k = state_key(s)
            if k not in seen:
                seen[k] = len(rows)
                states.append(s)
                row, plans = label_state(sim, s, arrivals, continuations.at(s))
                continuations.register(sim, s, plans)
                rows.append(row)
            row = rows[seen[k]]
            if not row[1] or t >= time_limit:
                phi[idx] = acc
                continue
            scores = weights[idx] @ np.stack(row[2]).T  # [n, P]
            first = np.asarray(row[1])[np.argmax(scores, axis=1)]
            for a in np.unique(first):
                sub = first == a
                sim.restore(s)
                r, term = sim.step(int(a))
                acc2 = acc[sub] + r
                if term:
                    phi[idx[sub]] = acc2
                    done[idx[sub]] = True
                else:
                    nxt.append((sim.snapshot(), idx[sub], acc2, t + 1))
        frontier = nxt
    return states, rows, phi, done


def off_states(sim, states: list[tuple], known: set) -> list[tuple]:
    """The states one move (each action once) from each of ``states`` that are neither terminal nor
    ``known`` (keys), deduplicated, in order."""
    out = []
    for s in states:
        for a in range(6):
            sim.restore(s)
            _, term = sim.step(a)
            if term:
                continue
            ns = sim.snapshot()
            k = state_key(ns)
            if k not in known:
                known.add(k)
                out.append(ns)
    return out


def visited_states(sim, net, weights: np.ndarray, epsilon: float, rng: np.random.Generator,
                   time_limit: int = 60) -> list[tuple]:
    """The simulator states the network's policy visits from the reset state for each weight ``[N, D]``
    (epsilon-greedy: a uniform random action with probability ``epsilon``, drawn from ``rng``), at most
    ``time_limit`` moves an episode."""
    out = []
    for w in weights:
        s = sim.reset()
        ws = serve_weights(torch.as_tensor(w)[None])
        for _ in range(time_limit):
            out.append(s)
            if rng.random() < epsilon:
                a = int(rng.integers(0, 6))
            else:
                a = int(net.act(torch.from_numpy(observation(sim, s))[None], ws)[0])
            sim.restore(s)
            _, term = sim.step(a)
            if term:
                break
            s = sim.snapshot()
    return out
