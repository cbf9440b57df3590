"""MO-Gymnasium environments as domains: ``mo:<env id>`` (e.g. ``mo:deep-sea-treasure-v0``).

MO-Gymnasium (Alegre et al., "MO-Gym: A Library of Multi-Objective Reinforcement Learning
Environments", BNAIC 2022; the ``mo-gymnasium`` package) gives each step a vector reward ``r_t`` in
``R^D``. Here that vector is the move's feature vector, ``features[s, a] = r(s, a)``, so the paper's reward
``w . Phi(xi) = w . sum_t r_t`` is the environment's linearly scalarised return, and preference learning
learns the scalarisation weights ``w`` a person has.

Compilation (:func:`compile_env`): the states reachable from the reset state are enumerated by
breadth-first search, calling the environment's own ``step`` from every state for every action (the
state is set through a per-environment :class:`Adapter`; each transition is taken twice and must agree,
so a stochastic environment is refused). A transition the environment calls terminal leads to one
absorbing *sink* state, which the :class:`~credtorch.envs.mdp.TabularMDP` calls its goal; nothing leaves
it and it yields no features. Tabular environments compiled so far (:data:`ADAPTERS`):

- ``deep-sea-treasure-v0`` (Vamplew et al. 2011, the convex map of Yang et al. 2019) and its
  ``-concave-v0`` and ``-mirrored-v0`` maps: a submarine on an 11 x 11 grid (11 x 20 mirrored); features
  ``(treasure, time)``: the treasure's value on the move that reaches it (the episode then terminates),
  ``-1`` time per move; a move into rock or off the grid stays put. Time limit 100 moves (the registered
  ``max_episode_steps``).
- ``fruit-tree-v0`` (Yang et al. 2019): a full binary tree of depth 6; two actions (left, right); the six
  nutrients of the fruit at the leaf reached on the 6th move, zero before; every episode terminates
  after 6 moves (no time limit is registered: the horizon is the longest route to the sink, 6).

- ``four-room-v0`` (Barreto et al. 2017): a 13 x 13 grid of four rooms holding 12 shapes (4 squares, 4
  triangles, 4 circles); the state is the agent's cell and one bit per shape (collected or not), as its
  observation; actions left, up, right, down; features ``(square, triangle, circle)``: ``e_k`` on the move
  that collects a shape of type ``k`` (entering it again yields nothing), ``(1, 1, 1)`` on the move into
  the goal (the episode then terminates); a move into a wall or off the grid stays put. 593,921 reachable
  states with the sink; time limit 200 moves (the registered ``max_episode_steps``). Its tasks weigh shapes
  either way (collect some, avoid others), so its ground-truth users are not folded into the positive
  orthant (with positive weights every optimum collects all twelve). Its size costs: compiling takes
  about 40 s on one CPU core, and exact value iteration keeps ``T + 1 = 201`` value tables of every state per weight,
  about 1 GB per weight in float64 (half in float32).

Not compiled: the stochastic tabular ones (:data:`STOCHASTIC`: ``resource-gathering-v0``'s enemy attacks,
``breakable-bottles-v0``, ``fishwood-v0``) and the continuous-state ones (``mo-mountaincar-v0``,
``mo-lunar-lander-v3``, MuJoCo, ...): asking for one is a one-line :class:`~credtorch.errors.CredError`
(saying "it is stochastic" for the former).

Planning: under the ``native`` model (:mod:`credtorch.envs.mdp`): no move cost, no goal reward,
undiscounted (``gamma = 1``: MO-Gymnasium environments define no discount, the agent chooses one; their
``pareto_front(gamma)`` at ``gamma = 1`` is the undiscounted front checked against), and a finite horizon
``T``: the environment's time limit. The planner maximises ``w . sum_{t < T} r_t`` with the environment's
termination; an episode that has not terminated after ``T`` moves is truncated, as the TimeLimit wrapper
truncates it. Weights whose optimum never terminates (deep-sea-treasure with a negative time weight: each
move then *earns* ``-w_time > 0``) are planned exactly too: their best route wanders for all ``T`` moves
(ending on a treasure on the last move when that pays). MO-Gymnasium's objectives are all maximised, so
the front speaks for weights in the positive orthant; the domains are registered with
``positive_weights`` (the ground-truth users lie there: :func:`credtorch.core.users.ground_truth_users`;
four-room excepted, above) while the belief's prior stays the unit ball (the sign of each weight is
learned too).

Environment design: deep-sea-treasure's three maps offer a design space (:data:`DESIGN_SPACES`,
:mod:`credtorch.envs.mo_design`: each treasure's value scaled by a factor in ``[0.5, 1.5]``), so MBP+ED and
CRED run there; fruit-tree (one of three fixed depths) and four-room offer none and run RR, MBP and CR.
deep-sea-treasure's other maps serve as its test maps (:data:`TEST_MAPS`).
"""

from __future__ import annotations

import warnings
from array import array
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable

import numpy as np
import torch

from credtorch.envs.mdp import MODELS, TabularMDP
from credtorch.errors import CredError, reason

#: The prefix of MO-Gymnasium domains and maps.
PREFIX = "mo:"
#: Label of the absorbing sink every terminating transition enters.
SINK_LABEL = "end"


@dataclass(frozen=True)
class Adapter:
    """How to read and set an environment's full state (a tuple of ints) on ``env.unwrapped``, the names
    of its actions and features, and whether its domain's ground-truth users weigh every objective
    positively (``positive_weights``: objectives all to be maximised)."""

    get: Callable[[Any], tuple]
    set: Callable[[Any, tuple], None]
    action_labels: tuple[str, ...]
    feature_names: tuple[str, ...]
    positive_weights: bool = True


def _get_current(env) -> tuple:
    return tuple(int(x) for x in env.current_state)


def _set_current(env, key: tuple) -> None:
    env.current_state = np.array(key, dtype=np.int32)
    if hasattr(env, "terminal"):  # fruit-tree remembers it
        env.terminal = False


def _get_four_room(env) -> tuple:
    (row, col), collected = env.state  # python ints already (the environment's own tuples)
    return (row, col) + collected


def _set_four_room(env, key: tuple) -> None:
    env.state = ((key[0], key[1]), tuple(key[2:]))


_DST = Adapter(_get_current, _set_current, ("up", "down", "left", "right"), ("treasure", "time"))
_FRUIT = Adapter(_get_current, _set_current, ("left", "right"),
                 ("protein", "carbs", "fats", "vitamins", "minerals", "water"))
#: four-room's state: the agent's cell and one bit per shape cell (collected or not), as its observation;
#: its tasks weigh shapes positively or negatively (Barreto et al. 2017), so its users are not positive only
_FOUR_ROOM = Adapter(_get_four_room, _set_four_room, ("left", "up", "right", "down"),
                     ("square", "triangle", "circle"), positive_weights=False)
#: Environment ids that compile, and their adapters.
ADAPTERS: dict[str, Adapter] = {
    "deep-sea-treasure-v0": _DST, "deep-sea-treasure-concave-v0": _DST, "deep-sea-treasure-mirrored-v0": _DST,
    "fruit-tree-v0": _FRUIT, "four-room-v0": _FOUR_ROOM,
}
#: Environments with a design space (:mod:`credtorch.envs.mo_design`), and its name.
DESIGN_SPACES: dict[str, str] = {e: "dst_treasure_scale" for e in
                                 ("deep-sea-treasure-v0", "deep-sea-treasure-concave-v0", "deep-sea-treasure-mirrored-v0")}
#: Tabular environments that are stochastic, and why: the compilation needs a deterministic MDP.
STOCHASTIC: dict[str, str] = {
    "resource-gathering-v0": "an enemy attacks with probability 0.1 on its cells",
    "breakable-bottles-v0": "a bottle drops with a probability",
    "fishwood-v0": "fish and wood are caught with a probability",
}
#: Default test maps of each domain (the training map itself is always evaluated too).
TEST_MAPS: dict[str, tuple[str, ...]] = {
    "deep-sea-treasure-v0": ("mo:deep-sea-treasure-concave-v0", "mo:deep-sea-treasure-mirrored-v0"),
}


def _make(env_id: str):
    try:
        import mo_gymnasium  # lazy: optional package mo-gymnasium
    except ImportError:
        raise CredError("MO-Gymnasium domains need the mo-gymnasium package (pip install mo-gymnasium)") from None
    import gymnasium  # lazy: optional package gymnasium

    if env_id not in gymnasium.registry:
        raise CredError(f"mo:{env_id}: no such MO-Gymnasium environment")
    if env_id in STOCHASTIC:
        raise CredError(f"mo:{env_id} cannot be compiled to a tabular MDP: it is stochastic ({STOCHASTIC[env_id]}), "
                        f"and the compiled MDP must be deterministic")
    if env_id not in ADAPTERS:
        raise CredError(f"mo:{env_id} cannot be compiled to a tabular MDP (no adapter for its state; the tabular "
                        f"ones are {', '.join('mo:' + k for k in ADAPTERS)})")
    try:
        with warnings.catch_warnings():  # deep-sea-treasure's reward bounds are cast to float32, with a warning
            warnings.simplefilter("ignore", UserWarning)
            return mo_gymnasium.make(env_id)
    except Exception as e:
        raise CredError(f"mo:{env_id}: the environment could not be made ({reason(e)})") from None


def compile_env(env_id: str, configure: Callable[[Any], None] | None = None, name: str = "") -> TabularMDP:
    """The exact tabular compilation of MO-Gymnasium's ``env_id`` (module docstring), planned under the
    ``native`` model. States: those reachable from ``reset(seed=0)``, in breadth-first order, then the sink
    (the goal, ``S - 1``). ``features[s, a]`` ``[S, A, D]`` is the step's vector reward (float32 in the
    environment, stored as float64). ``meta``: ``domain`` (``mo:<env id>``), ``env_id``, ``time_limit`` (the
    horizon ``T``) and ``time_limit_source`` (``"max_episode_steps"`` or ``"longest route"``).
    ``configure(env.unwrapped)``, called before the reset, changes the environment (a designed one:
    :mod:`credtorch.envs.mo_design`); ``name``: the map's name (default ``mo:<env id>``)."""
    adapter = ADAPTERS.get(env_id)
    env = _make(env_id)
    u = env.unwrapped
    if configure is not None:
        configure(u)
    if not hasattr(env.action_space, "n"):
        raise CredError(f"mo:{env_id} cannot be compiled to a tabular MDP: its actions are not discrete")
    A = int(env.action_space.n)
    env.reset(seed=0)
    start = adapter.get(u)
    index = {start: 0}
    order = [start]
    nexts: list[int] = []  # per state and action, the next state's index (-1: terminal)
    rewards = array("d")  # per state and action, the step's vector reward (flat)
    D = None
    for key in order:  # breadth-first: ``order`` grows while it is read
        for a in range(A):
            outcomes = []
            for _ in range(2):
                adapter.set(u, key)
                _, r, terminated, truncated, _ = u.step(a)
                outcomes.append((bool(terminated), adapter.get(u), np.asarray(r, dtype=np.float64).ravel().tolist()))
            (term, nxt, r), (term2, nxt2, r2) = outcomes
            if term != term2 or nxt != nxt2 or r != r2:
                raise CredError(f"mo:{env_id} cannot be compiled to a tabular MDP: a step from {key} with action "
                                f"{a} gave two different outcomes (the environment is stochastic)")
            if D is None:
                D = len(r)
                if D != len(adapter.feature_names):
                    raise CredError(f"mo:{env_id}: its reward has {D} components, its adapter names "
                                    f"{len(adapter.feature_names)}")
            rewards.extend(r)
            if term:
                nexts.append(-1)
                continue
            if nxt not in index:
                index[nxt] = len(order)
                order.append(nxt)
            nexts.append(index[nxt])
    env.close()
    S = len(order) + 1
    sink = S - 1
    next_state = torch.tensor(nexts, dtype=torch.long).view(S - 1, A)
    next_state = torch.cat([torch.where(next_state < 0, sink, next_state), torch.full((1, A), sink)])
    features = torch.cat([torch.frombuffer(rewards, dtype=torch.float64).clone().view(S - 1, A, D),
                          torch.zeros(1, A, D, dtype=torch.float64)])
    valid = torch.ones(S, A, dtype=torch.bool)
    valid[sink] = False
    limit = env.spec.max_episode_steps if env.spec is not None else None
    source = "max_episode_steps"
    if not limit:
        limit, source = _longest_route(next_state, valid, sink), "longest route"
    return TabularMDP(
        name=name or PREFIX + env_id, next_state=next_state, features=features, valid=valid, start=0, goal=sink,
        feature_names=adapter.feature_names, state_labels=[*order, SINK_LABEL],
        action_labels=adapter.action_labels,
        meta={"domain": PREFIX + env_id, "env_id": env_id, "time_limit": int(limit), "time_limit_source": source},
        model=MODELS["native"],
    )


def _longest_route(next_state: torch.Tensor, valid: torch.Tensor, sink: int) -> int:
    """The most moves any route takes to the sink, for an environment without a time limit; a cycle among
    the other states (episodes that need not end) is a :class:`CredError` (give the environment a time
    limit)."""
    S, A = next_state.shape
    nxt, val = next_state.tolist(), valid.tolist()
    memo: dict[int, int] = {sink: 0}
    on_path: set[int] = set()

    def depth(s: int) -> int:  # iterative enough for the small trees and grids compiled here
        if s in memo:
            return memo[s]
        if s in on_path:
            raise CredError("the environment has no time limit and routes that never end: give it one "
                            "(max_episode_steps)")
        on_path.add(s)
        memo[s] = 1 + max(depth(nxt[s][a]) for a in range(A) if val[s][a])
        on_path.discard(s)
        return memo[s]

    return max(depth(s) for s in range(S))


@lru_cache(maxsize=16)
def _compiled(env_id: str) -> TabularMDP:
    return compile_env(env_id)


def pareto_front(env_id: str, gamma: float = 1.0) -> np.ndarray:
    """The environment's own published front, ``env.unwrapped.pareto_front(gamma)``. Shape ``[K, D]``."""
    env = _make(env_id)
    try:
        return np.asarray(env.unwrapped.pareto_front(gamma=gamma), dtype=np.float64)
    except AttributeError:
        raise CredError(f"mo:{env_id} publishes no Pareto front") from None
    finally:
        env.close()


def convex_coverage_set(front: np.ndarray) -> np.ndarray:
    """The points of ``front`` ``[K, D]`` that maximise ``w . v`` for some ``w`` in the positive orthant, by
    checking each point on a dense set of simplex weights (exact for ``D = 2``: every breakpoint of the
    upper envelope lies between two sampled weights once they are dense enough; for ``D > 2`` an inner
    approximation). Shape ``[K', D]``."""
    K, D = front.shape
    rng = np.random.default_rng(0)
    if D == 2:
        t = np.linspace(0.0, 1.0, 20001)
        w = np.stack([t, 1 - t], 1)
    else:
        w = rng.dirichlet(np.ones(D), size=20000)
    keep = np.unique((w @ front.T).argmax(1))
    return front[keep]


@dataclass(frozen=True, eq=False)
class MOGymEnvironment:
    """One MO-Gymnasium environment as a map of its domain ``mo:<env_id>``; ``to_mdp()`` compiles it
    (once per process) under the ``native`` model."""

    env_id: str
    name: str = field(default="")

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", PREFIX + self.env_id)

    @property
    def feature_names(self) -> tuple[str, ...]:
        return ADAPTERS[self.env_id].feature_names

    def to_mdp(self) -> TabularMDP:
        mdp = _compiled(self.env_id)
        return mdp.with_endpoints()  # a fresh copy: callers may cache things in its meta


def _description(env_id: str) -> str:
    return f"MO-Gymnasium {env_id}: features {', '.join(ADAPTERS[env_id].feature_names)}"
