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
from credtorch.envs.minecart_design import delivered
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


# -- labels under any mine yields (environment design on minecart) -------------------------------------
@dataclass
class LayoutPlanLabels:
    """States labelled for every weight *and* every mine layout (:mod:`credtorch.envs.minecart_design`).

    The plans from a state (:func:`credtorch.planning.minecart_search.plans_from` with ``every_load``) do not
    depend on the yields: each is kept as its first action ``first [S, P]`` (``-1``: no plan), its fuel
    ``fuel [S, P]``, its mine ``mine [S, P]`` (``-1``: straight home) and MINE actions ``mines [S, P]``. Under
    yields ``y`` ``[MINES, ORES]`` its features are ``(delivered(load, y[mine], mines), fuel)``
    (:func:`credtorch.envs.minecart_design.delivered`; straight home sells ``load``), so :meth:`labels` is
    exact for any layout. ``obs [S, 7]`` float32, ``load [S, ORES]`` float64, ``layout [S, MINES, ORES]`` the
    yields the state was visited under, ``keys`` its :func:`state_key` and the layout's index; the first
    ``core`` states are on the search policy's episodes."""

    obs: Tensor
    load: Tensor
    first: Tensor
    fuel: Tensor
    mine: Tensor
    mines: Tensor
    layout: Tensor
    keys: list
    core: int = 0

    def __len__(self) -> int:
        return self.obs.shape[0]

    def phi(self, idx: Tensor, yields: Tensor) -> Tensor:
        """The plans' features ``[B, P, 3]`` (float64) at states ``idx [B]`` under yields ``[B, MINES, ORES]``."""
        mine = self.mine[idx]  # [B, P]
        y = yields.to(torch.float64)[torch.arange(idx.shape[0])[:, None], mine.clamp_min(0)]  # [B, P, ORES]
        load = self.load[idx][:, None, :].expand(-1, mine.shape[1], -1)
        ore = delivered(load, y, torch.where(mine >= 0, self.mines[idx], 0))
        return torch.cat([ore, self.fuel[idx][..., None]], dim=-1)

    def labels(self, idx: Tensor, w: Tensor, yields: Tensor) -> tuple[Tensor, Tensor]:
        """For states ``idx [B]``, weights ``w [B, 3]`` and yields ``[B, MINES, ORES]``: the best plan's first
        action ``[B]`` and its features from the state on ``[B, 3]`` (float64; ties: the first plan)."""
        phi = self.phi(idx, yields)
        score = torch.einsum("bpd,bd->bp", phi, w.to(torch.float64)).masked_fill(self.first[idx] < 0, float("-inf"))
        p = score.argmax(dim=1)
        ar = torch.arange(idx.shape[0])
        return self.first[idx][ar, p], phi[ar, p]

    @staticmethod
    def build(rows: list, keys: list, layouts: list) -> "LayoutPlanLabels":
        """From rows ``(obs, load, table)`` (``table``: :func:`plan_table`'s ``(first, fuel, mine, mines)``
        lists), their keys and the yields ``[MINES, ORES]`` each was visited under; states without a plan
        dropped."""
        keep = [i for i, r in enumerate(rows) if r[2][0]]
        P = max(len(rows[i][2][0]) for i in keep)
        S = len(keep)
        first = torch.full((S, P), -1, dtype=torch.long)
        mine = torch.full((S, P), -1, dtype=torch.long)
        mines = torch.zeros((S, P), dtype=torch.long)
        fuel = torch.zeros((S, P), dtype=torch.float64)
        for n, i in enumerate(keep):
            f, fu, m, j = rows[i][2]
            first[n, :len(f)] = torch.tensor(f)
            fuel[n, :len(f)] = torch.tensor(fu, dtype=torch.float64)
            mine[n, :len(f)] = torch.tensor(m)
            mines[n, :len(f)] = torch.tensor(j)
        obs = torch.from_numpy(np.stack([rows[i][0] for i in keep]).astype(np.float32))
        load = torch.from_numpy(np.stack([rows[i][1] for i in keep]).astype(np.float64))
        layout = torch.from_numpy(np.stack([np.asarray(layouts[i], dtype=np.float64) for i in keep]))
        return LayoutPlanLabels(obs, load, first, fuel, mine, mines, layout, [keys[i] for i in keep])

    def merged(self, other: "LayoutPlanLabels") -> "LayoutPlanLabels":
        P = max(self.first.shape[1], other.first.shape[1])

        def pad(x, fill):
            extra = P - x.shape[1]
            return x if extra == 0 else torch.cat([x, torch.full((x.shape[0], extra), fill, dtype=x.dtype)], dim=1)

        return LayoutPlanLabels(torch.cat([self.obs, other.obs]), torch.cat([self.load, other.load]),
                                torch.cat([pad(self.first, -1), pad(other.first, -1)]),
                                torch.cat([pad(self.fuel, 0.0), pad(other.fuel, 0.0)]),
                                torch.cat([pad(self.mine, -1), pad(other.mine, -1)]),
                                torch.cat([pad(self.mines, 0), pad(other.mines, 0)]),
                                torch.cat([self.layout, other.layout]), self.keys + other.keys, self.core)


def plan_table(sim, s: tuple, arrivals: int = 3) -> tuple[list, list, list, list]:
    """The yield-independent plans from simulator state ``s`` (:func:`credtorch.planning.minecart_search.
    plans_from` with ``every_load``) as ``(first actions, fuel, mine, MINE actions)`` lists. The plans depend
    on the cart's motion only (its load does not steer it), so a table serves every state of the same
    :func:`~credtorch.planning.minecart_search.motion_key`."""
    plans = plans_from(sim, s, arrivals=arrivals, every_load=True)
    return ([int(a[0]) for a, _, _, _ in plans], [float(ph[2]) for _, ph, _, _ in plans],
            [int(m) for _, _, m, _ in plans], [int(j) if m >= 0 else 0 for _, _, m, j in plans])


def table_phi(load, yields, table) -> np.ndarray:
    """The features ``[P, 3]`` of a :func:`plan_table` from a state of cart load ``load`` ``[ORES]`` under
    ``yields`` ``[MINES, ORES]``."""
    first, fuel, mine, mines = table
    if not first:
        return np.zeros((0, 3))
    m = torch.tensor(mine)
    y = torch.as_tensor(np.asarray(yields, dtype=np.float64))[m.clamp_min(0)]
    load = torch.as_tensor(np.asarray(load, dtype=np.float64)).expand(len(first), -1)
    ore = delivered(load, y, torch.where(m >= 0, torch.tensor(mines), 0))
    return np.concatenate([ore.numpy(), np.asarray(fuel, dtype=np.float64)[:, None]], axis=1)


def plan_remainders(sim, plans: list) -> dict:
    """The rest of each plan from the reset state (``plans``: :func:`credtorch.planning.minecart_search.
    plans_from` with ``every_load``) at every state it passes, by motion: ``{motion key: [(action, fuel to go,
    mine, MINE actions to go)]}``. Added to those states' tables (:func:`with_remainders`), they keep a plan
    that the search policy is following among its candidates where a new search from the middle of it keeps
    fewer stops at each mine."""
    out: dict = {}
    s0 = sim.reset()
    for actions, phi, m, j in plans:
        s, fuel, mined = s0, float(phi[2]), 0
        for a in actions:
            left = j - mined if m >= 0 else 0
            out.setdefault(motion_key(s), []).append((int(a), fuel, int(m) if left > 0 else -1, int(left)))
            sim.restore(s)
            r, term = sim.step(int(a))
            fuel -= float(r[2])
            mined += int(a) == 0
            if term:
                break
            s = sim.snapshot()
    return out


def with_remainders(table: tuple, extra: list) -> tuple:
    """``table`` (:func:`plan_table`) with the ``extra`` rows ``(action, fuel, mine, MINE actions)``, keeping of
    the rows that agree in first action, mine and MINE actions the one that burns the least fuel (the others
    deliver the same ore for more fuel: never better for a weight on the simplex), in first-seen order."""
    best: dict = {}
    for a, f, m, j in list(zip(*table)) + list(extra):
        key = (int(a), int(m), int(j))
        if key not in best or f > best[key] + 1e-12:
            best[key] = float(f)
    keys = list(best)
    return ([k[0] for k in keys], [best[k] for k in keys], [k[1] for k in keys], [k[2] for k in keys])


def fill_tables(sim, states: list[tuple], tables: dict, arrivals: int = 3, extras: dict | None = None) -> None:
    """Add the :func:`plan_table` of every state of ``states`` whose motion is not in ``tables`` yet, with
    its ``extras`` (:func:`plan_remainders`) (serial; ``train/train_minecart_design.py`` spreads it over
    processes)."""
    for s in states:
        k = motion_key(s)
        if k not in tables:
            tables[k] = with_remainders(plan_table(sim, s, arrivals), (extras or {}).get(k, []))


def layout_expert(sims: list, layouts: list, weights: np.ndarray, tables: dict, fill, time_limit: int = 60):
    """The states the search policy visits from the reset state in every layout (``sims[l]`` a simulator of
    the environment with yields ``layouts[l]``) for every weight ``[N, 3]``: at each state the first move of
    the best plan of its :func:`plan_table` under that layout's yields. ``fill(states)`` adds the tables a
    depth of the search needs. Returns the visited ``(layout index, state)`` pairs (breadth first, distinct),
    the episodes' features ``[L, N, 3]`` and whether each terminated ``[L, N]``."""
    N = len(weights)
    phi = np.zeros((len(sims), N, 3))
    done = np.zeros((len(sims), N), dtype=bool)
    frontier = [(l, sim.reset(), np.arange(N), np.zeros((N, 3)), 0) for l, sim in enumerate(sims)]
    visited, seen = [], set()
    while frontier:
        fill([s for _, s, _, _, _ in frontier])
        nxt = []
        for l, s, idx, acc, t in frontier:
            key = (state_key(s), l)
            if key not in seen:
                seen.add(key)
                visited.append((l, s))
            table = tables[motion_key(s)]
            if not table[0] or t >= time_limit:
                phi[l, idx] = acc
                continue
            scores = weights[idx] @ table_phi(s[3], layouts[l], table).T  # [n, P]
            first = np.asarray(table[0])[np.argmax(scores, axis=1)]
            for a in np.unique(first):
                sub = first == a
                sims[l].restore(s)
                r, term = sims[l].step(int(a))
                if term:
                    phi[l, idx[sub]] = acc[sub] + r
                    done[l, idx[sub]] = True
                else:
                    nxt.append((l, sims[l].snapshot(), idx[sub], acc[sub] + r, t + 1))
        frontier = nxt
    return visited, phi, done


def layout_off_states(sims: list, visited: list, known: set) -> list:
    """The ``(layout index, state)`` pairs one move (each action once) off ``visited`` that are neither
    terminal nor ``known`` (keys ``(state_key, layout index)``), in order."""
    out = []
    for l, s in visited:
        for a in range(6):
            sims[l].restore(s)
            _, term = sims[l].step(a)
            if term:
                continue
            ns = sims[l].snapshot()
            k = (state_key(ns), l)
            if k not in known:
                known.add(k)
                out.append((l, ns))
    return out


def layout_visited(sims: list, layouts: list, net, weights: np.ndarray, epsilon: float, rng: np.random.Generator,
                   time_limit: int = 60) -> list:
    """The ``(layout index, state)`` pairs a layout-conditioned network visits from the reset state, one
    episode per layout and weight ``[N, 3]`` (weight ``n`` in layout ``n mod L``), epsilon-greedy with
    ``epsilon`` (random moves from ``rng``), at most ``time_limit`` moves an episode."""
    out = []
    for n, w in enumerate(weights):
        l = n % len(sims)
        sim = sims[l]
        y = torch.as_tensor(np.asarray(layouts[l], dtype=np.float64).reshape(1, -1))
        s = sim.reset()
        ws = serve_weights(torch.as_tensor(w)[None])
        for _ in range(time_limit):
            out.append((l, s))
            if rng.random() < epsilon:
                a = int(rng.integers(0, 6))
            else:
                a = int(net.act(torch.from_numpy(observation(sim, s))[None], ws, y)[0])
            sim.restore(s)
            _, term = sim.step(a)
            if term:
                break
            s = sim.snapshot()
    return out


def layout_rows(sims: list, items: list, tables: dict) -> list:
    """The rows of :meth:`LayoutPlanLabels.build` of ``(layout index, state)`` pairs whose tables are in
    ``tables``."""
    return [(observation(sims[l], s), np.asarray(s[3], dtype=np.float64), tables[motion_key(s)]) for l, s in items]
