"""Search in MO-Gymnasium's minecart simulator: the best episode for a weight, found in seconds.

``minecart-deterministic-v0`` (Abels et al. 2019; MO-Gymnasium's deterministic mine configuration) is a
continuous-state environment, so no tabular planner applies, but it is deterministic and its state is
small (the cart's position, speed, heading, load and whether it has left the base; the mines never
change), so the simulator can be *copied* (:meth:`MinecartSimulator.snapshot` /
:meth:`~MinecartSimulator.restore`) and searched. A good episode has three legs:

1. drive from the base to a mine and stop inside its radius (``mineable`` at rest: MINE only works there);
2. mine ``j`` times (the cart does not move; each MINE adds the mine's yield, capped by the capacity);
3. drive home (the episode terminates when the cart re-enters the base and sells its load).

Every move of legs 1 and 3 costs fuel only (``-0.02`` a move, ``-0.12`` for ACCELERATE), and the load sold
does not depend on the route, so for any weight with a fuel component the best episode through mine ``m``
with ``j`` MINE actions is the one whose two drives burn the least fuel. Each drive is found by A* over the
simulator's own moves (LEFT, RIGHT, ACCELERATE, BRAKE, NONE: weaving between LEFT and RIGHT steers at no
extra cost) with states merged when they agree to 1e-4 (:func:`motion_key`), under an admissible bound of the fuel
still to burn (:func:`_fuel_to_go`). Legs 1 and 3 are searched jointly over the ``arrivals`` cheapest
arrival states at each mine. Beside the mine trips, the plan that only leaves the base and comes back.

The resulting plans (:func:`candidate_plans`) are weight-independent; :func:`best_plan` picks the best of
them for a weight, ``argmax_plan w . Phi(plan)``. Every plan is *replayed* in a fresh MO-Gymnasium
environment (:func:`replay`) and its features ``Phi = sum_t r_t`` are the replay's, so nothing here rests on
the search's own bookkeeping. The search is restricted to single-mine round trips and to speeds reached with
at most ``max_accels`` ACCELERATE moves per drive: a plan outside that family could score higher, and
:func:`front_gap` measures the plans against MO-Gymnasium's reference front (``pareto_front(gamma=1)``,
which is built from the same family by a kinematic approximation).
"""

from __future__ import annotations

import heapq
import math
import time
import warnings
from functools import lru_cache
from dataclasses import dataclass

import numpy as np
from credtorch.envs.mo_rollout import make_mo_env

ENV_ID = "minecart-deterministic-v0"
MINE, LEFT, RIGHT, ACCEL, BRAKE, NONE = range(6)
#: The moves a drive is searched over (MINE does nothing away from a mine).
DRIVE_MOVES = (LEFT, RIGHT, ACCEL, BRAKE, NONE)


@dataclass(frozen=True)
class Plan:
    """An episode from the reset state: ``actions`` (ints), its features ``phi`` ``[3]`` (ore 1, ore 2, fuel:
    the replayed sums of the vector reward), and its ``mine`` (``-1``: none) and ``mines`` (MINE actions)."""

    actions: tuple[int, ...]
    phi: tuple[float, float, float]
    mine: int
    mines: int


class MinecartSimulator:
    """The unwrapped minecart environment with a copyable state (module docstring). ``step(a) -> (reward
    [3] float64, terminated)``; ``snapshot()`` / ``restore(s)`` save and set the cart's state."""

    def __init__(self, env=None) -> None:
        if env is None:
            env = make_mo_env(ENV_ID)
        self.env = env
        self.u = self.env.unwrapped
        if not hasattr(self.u, "cart"):
            raise TypeError("MinecartSimulator needs a minecart environment")
        self.u.reset(seed=0)
        self.frame_skip = int(self.u.frame_skip)
        self.mine_pos = np.stack([np.asarray(m.pos, dtype=np.float64) for m in self.u.mines])
        from mo_gymnasium.envs.minecart import minecart as mc  # lazy: optional package mo-gymnasium

        self.mc = mc
        self.mine_radius = mc.MINE_RADIUS * mc.MINE_SCALE * mc.CART_SCALE
        self.base_radius = mc.BASE_RADIUS * mc.BASE_SCALE
        self.fuel = {a: -self.frame_skip * (mc.FUEL_IDLE + (mc.FUEL_ACC if a == ACCEL else 0.0)
                                            + (mc.FUEL_MINE if a == MINE else 0.0)) for a in range(6)}
        self.steps = 0

    def reset(self):
        self.u.reset(seed=0)
        return self.snapshot()

    def snapshot(self) -> tuple:
        c = self.u.cart
        return (c.pos.copy(), float(c.speed), float(c.angle), c.content.copy(), bool(c.departed), bool(self.u.end))

    def restore(self, s: tuple) -> None:
        c = self.u.cart
        c.pos, c.speed, c.angle, c.content, c.departed = s[0].copy(), s[1], s[2], s[3].copy(), s[4]
        self.u.end = s[5]

    def step(self, a: int) -> tuple[np.ndarray, bool]:
        self.steps += 1
        _, r, term, _, _ = self.u.step(int(a))
        return np.asarray(r, dtype=np.float64), bool(term)

    def nearest_mine(self, pos: np.ndarray) -> tuple[int, float]:
        d = np.linalg.norm(self.mine_pos - pos, axis=1)
        m = int(np.argmin(d))
        return m, float(d[m])


def motion_key(s: tuple) -> tuple:
    """States that agree to 1e-4 in position, 1e-5 in speed and 1e-2 degrees in heading are merged."""
    return (round(float(s[0][0]), 4), round(float(s[0][1]), 4), round(s[1], 5), round(s[2] % 360.0, 2), s[4])


def _fuel_to_go(sim: MinecartSimulator, s: tuple, target: np.ndarray, radius: float, stop: bool) -> float:
    """A lower bound of the fuel a drive from ``s`` still burns to come within ``radius`` of ``target``
    (plus one BRAKE when it must ``stop``): with ``k`` more ACCELERATE moves the cart covers at most
    ``frame_skip (v + 0.03 k)`` a move, each ACCELERATE costs 0.12 and every other move 0.02."""
    d = max(0.0, float(np.linalg.norm(s[0] - target)) - radius)
    brake = sim.fuel[BRAKE] if stop else 0.0
    if d <= 0.0:
        return brake if (stop and s[1] >= sim.mc.EPS_SPEED) else 0.0
    fs, acc = sim.frame_skip, sim.mc.ACCELERATION * sim.frame_skip
    best = math.inf
    for k in range(0, 8):
        v = min(s[1] + acc * k, sim.mc.MAX_SPEED)
        if v <= 0.0:
            continue
        per_move = fs * v + (fs * acc if k else 0.0)
        moves = math.ceil(d / per_move - 1e-9)
        best = min(best, sim.fuel[ACCEL] * min(k, moves) + sim.fuel[NONE] * max(0, moves - k))
    return best + brake


def drive(sim: MinecartSimulator, start: tuple, goal, target: np.ndarray, radius: float, stop: bool,
          bound: float, max_accels: int, goals: int = 1, slack: float = 0.0) -> list[tuple[float, list, tuple]]:
    """A* over :data:`DRIVE_MOVES` from ``start`` to the states where ``goal(state, terminated)`` holds,
    the cost the fuel burnt (``-`` the fuel reward): the cheapest ``goals`` goal states (distinct), each as
    ``(fuel, moves, state)``, within ``slack`` of the cheapest and ``bound`` in all. ``max_accels``: the most
    ACCELERATE moves in a drive."""
    h0 = _fuel_to_go(sim, start, target, radius, stop)
    pq = [(h0, 0.0, 0, 0, (), start)]
    seen = {motion_key(start): 0.0}
    found: list[tuple[float, list, tuple]] = []
    n = 1
    while pq:
        f, g, _, accels, moves, s = heapq.heappop(pq)
        if f > bound or (found and (len(found) >= goals or f > found[0][0] + slack + 1e-9)):
            break
        for a in DRIVE_MOVES:
            if a == BRAKE and s[1] < sim.mc.EPS_SPEED:
                continue
            if a == ACCEL and accels >= max_accels:
                continue
            sim.restore(s)
            _, term = sim.step(a)
            ns = sim.snapshot()
            ng = round(g + sim.fuel[a], 9)
            if goal(ns, term):
                if not any(motion_key(ns) == motion_key(x[2]) for x in found):
                    found.append((ng, list(moves) + [a], ns))
                    found.sort(key=lambda x: x[0])
                continue
            if term:
                continue
            k = motion_key(ns)
            if seen.get(k, math.inf) <= ng:
                continue
            seen[k] = ng
            n += 1
            heapq.heappush(pq, (ng + _fuel_to_go(sim, ns, target, radius, stop), ng, n, accels + (a == ACCEL),
                                (*moves, a), ns))
    return found[:goals]


@dataclass
class SearchStats:
    """What :func:`candidate_plans` cost: simulator ``steps`` and wall ``seconds``."""

    steps: int = 0
    seconds: float = 0.0


#: The most MINE actions of one plan (a full cart of the default mines takes at most 2).
MAX_MINES = 8


def plans_from(sim: MinecartSimulator, state: tuple, arrivals: int = 3, max_accels: int = 3,
               bound: float = 1.0, every_load: bool = False) -> list[tuple[list[int], np.ndarray, int, int]]:
    """The weight-independent plans from ``state`` (module docstring): for every mine and every number of
    MINE actions up to a full cart, the round trip of least fuel over the ``arrivals`` cheapest stops at the
    mine (a cart already at rest at a mine may mine there at once), and the drive straight home. Each as
    ``(actions, Phi [3] from state on, mine, MINE actions)``, ``Phi`` summed in the simulator; a state from
    which no plan ends the episode gives ``[]``.

    With ``every_load`` the plans do not depend on what the mines yield: every mine and every count of
    1..:data:`MAX_MINES` MINE actions is kept, whether or not the simulator's own mines would add to the
    load (the drives and the fuel do not depend on the yields; :mod:`credtorch.envs.minecart_design` gives
    the ore such a plan delivers under any yields)."""
    home = np.zeros(2)
    out: list[tuple[list[int], np.ndarray, int, int]] = []
    if state[5]:
        return out
    for m in range(len(sim.mine_pos)):

        def at_mine(s, term, m=m):
            if term or s[1] >= sim.mc.EPS_SPEED:
                return False
            near, d = sim.nearest_mine(s[0])
            return near == m and d <= sim.mine_radius

        stops = [(0.0, [], state)] if at_mine(state, False) else []
        stops += drive(sim, state, at_mine, sim.mine_pos[m], sim.mine_radius, True, bound, max_accels,
                       goals=arrivals, slack=0.1)
        best: dict[int, tuple[float, list]] = {}
        for fuel_out, moves_out, s_mine in stops:
            # mine until the cart is full or the mine yields nothing more; the drive home starts from the
            # state after the first MINE (mining does not move the cart)
            s, loads, after_first = s_mine, [], None
            for j in range(1, MAX_MINES + 1):
                sim.restore(s)
                before = float(np.sum(s[3]))
                sim.step(MINE)
                s = sim.snapshot()
                if not every_load and float(np.sum(s[3])) <= before + 1e-12:
                    break
                loads.append(j)
                after_first = after_first or s
                if every_load:  # mining does not move the cart: one MINE gives the drive home its start
                    loads = list(range(1, MAX_MINES + 1))
                    break
            if not loads:
                continue
            back = drive(sim, after_first, lambda st, term: term, home, sim.base_radius, False, bound,
                         max_accels)
            if not back:
                continue
            for j in loads:
                total = fuel_out + back[0][0]
                if j not in best or total < best[j][0] - 1e-12:
                    best[j] = (total, moves_out + [MINE] * j + back[0][1])
        for j, (_, actions) in sorted(best.items()):
            out.append((actions, rollout(sim, state, actions)[0], m, j))
    home_now = drive(sim, state, lambda st, term: term, home, sim.base_radius, False, bound, max_accels)
    if home_now:
        out.append((home_now[0][1], rollout(sim, state, home_now[0][1])[0], -1, 0))
    return out


def rollout(sim: MinecartSimulator, state: tuple, actions) -> tuple[np.ndarray, list[tuple], bool]:
    """Run ``actions`` in the simulator from ``state``: ``(Phi [3], the states before each action,
    terminated)``."""
    sim.restore(state)
    total, states, term = np.zeros(3), [], False
    for a in actions:
        states.append(sim.snapshot())
        r, term = sim.step(a)
        total += r
    return total, states, term


def candidate_plans(sim: MinecartSimulator | None = None, arrivals: int = 6, max_accels: int = 3,
                    bound: float = 1.0, stats: SearchStats | None = None) -> list[Plan]:
    """The weight-independent plans from the reset state (:func:`plans_from`), each replayed in a fresh
    MO-Gymnasium environment (:func:`replay`), sorted by mine (``-1``: none, last), then MINE actions."""
    sim = sim or MinecartSimulator()
    t0, steps0 = time.perf_counter(), sim.steps
    plans = [replay(a, mine=m, mines=j) for a, _, m, j in plans_from(sim, sim.reset(), arrivals, max_accels, bound)]
    if stats is not None:
        stats.steps += sim.steps - steps0
        stats.seconds += time.perf_counter() - t0
    return plans


@lru_cache(maxsize=1)
def reference_plans() -> tuple[Plan, ...]:
    """The plans of :func:`candidate_plans` with its defaults, searched once per process (about 2 s)."""
    return tuple(candidate_plans())


def replay(actions, mine: int = -1, mines: int = 0, env_id: str = ENV_ID) -> Plan:
    """Run ``actions`` from the reset state in a fresh MO-Gymnasium environment (its TimeLimit included):
    the :class:`Plan` with the replayed ``Phi``. An action sequence that does not end the episode exactly
    at its last move raises ``ValueError``."""
    env = make_mo_env(env_id)
    env.reset(seed=0)
    total = np.zeros(3)
    for t, a in enumerate(actions):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Gymnasium's checker: a vector reward is not a float
            _, r, term, trunc, _ = env.step(int(a))
        total += np.asarray(r, dtype=np.float64)
        if (term or trunc) and t != len(actions) - 1:
            raise ValueError(f"the plan ends at move {t + 1} of {len(actions)}")
    env.close()
    if not term:
        raise ValueError("the plan does not bring the cart home")
    return Plan(tuple(int(a) for a in actions), tuple(float(x) for x in total), int(mine), int(mines))


def plan_matrix(plans: list[Plan]) -> np.ndarray:
    """The plans' features ``[P, 3]`` float64."""
    return np.asarray([p.phi for p in plans], dtype=np.float64)


def best_plan(plans: list[Plan], w) -> Plan:
    """``argmax_plan w . Phi(plan)`` (ties: the first plan)."""
    w = np.asarray(w, dtype=np.float64)
    return plans[int(np.argmax(plan_matrix(plans) @ w))]


def front_gap(plans: list[Plan], front: np.ndarray) -> np.ndarray:
    """For each point ``v`` of the reference ``front`` ``[K, 3]``: ``max_plan min_i (Phi_i - v_i)``, how far the
    best plan is from weakly dominating ``v`` (``>= 0``: some plan dominates it). ``[K]``."""
    P = plan_matrix(plans)
    return np.array([float(np.max(np.min(P - v, axis=1))) for v in np.asarray(front, dtype=np.float64)])
