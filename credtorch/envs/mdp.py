"""The tabular MDP that both domains compile to, and that every planner consumes.

States are grid cells or street nodes; action ``a`` in state ``s`` moves to ``next_state[s, a]`` and
yields the feature vector ``features[s, a]`` (shape ``[D]``). A route ``xi = (s_0, a_0, ..., s_n)`` has
features ``Phi(xi) = sum_t features[s_t, a_t]``: what a person is shown and what the preference model
scores (``w . Phi``, :mod:`credtorch.belief.likelihood`). The goal is absorbing: a route ends when it
enters it.

What the *planner* maximises is the paper's discounted MDP (Sec. III, "Model": ``{S, A, T, R, gamma}``)
with a reward per move and a goal reward,

    return(xi) = sum_{t < n} gamma^t (w . features[s_t, a_t] - c(s_t, a_t)) + gamma^(n-1) B [s_n = goal],

where ``c`` is a per-move cost and ``B`` the goal reward, paid with the move that enters the goal (so it
is discounted by ``gamma^(n-1)`` when ``gamma < 1``). A :class:`PlanningModel` fixes ``gamma``, ``c``,
``B`` and the horizon; three are defined (:data:`MODELS`, ``docs`` of each below), all chosen so that for
every ``||w|| <= 1`` the optimal route reaches the goal:

``route-cost`` (the default)
    ``gamma = 1``, ``c(s, a) = kappa * max(||features[s, a]||_2, f_min)`` with ``kappa = 1 + delta``
    (:data:`ROUTE_COST_DELTA`) and ``f_min = 1e-3 * median ||features||`` over valid moves, no horizon
    (value iteration runs to convergence), ``B = (kappa + 1) * c_max * e + 1`` with ``c_max`` the largest
    ``max(||f||, f_min)`` and ``e`` the largest number of moves any state needs to reach the goal.
    By Cauchy-Schwarz ``w . f - c <= (1 - kappa) ||f|| < 0`` for every move and every ``||w|| <= 1``, so
    every cycle strictly lowers the return: the optimal route never enters a state twice, and it is a
    shortest path under the positive move costs ``c - w . f`` (Bellman-Ford: value iteration converges
    exactly after at most ``S - 1`` sweeps). The fewest-hop route from any state costs at most
    ``(kappa + 1) c_max e < B``, so reaching the goal beats stopping. Preferences still matter: on a grid
    a move onto terrain ``k`` costs ``kappa - w_k`` in ``[delta, 2 + delta]``, a ratio of up to ``41``
    between terrains, so detours through preferred terrain pay (route diversity is measured in
    ``results/test_maps/planning_models.md``). It is the "per-step cost scaled to each move's features" the
    model-choice study compared; the cost is the known part of the reward every user shares (the
    paper's "strong bias in the reward function towards reaching the goal").
``discounted``
    ``gamma`` = :data:`DISCOUNT`, no move cost, horizon ``T = 2 e``, and the goal reward that makes every
    cycle lose for every ``||w|| <= 1``: removing a cycle of length ``L`` from a route changes its return
    by ``gamma^k [C + (gamma^L - 1) R_rest]`` with ``|C| <= c_max (1 - gamma^L) / (1 - gamma)`` and
    ``R_rest >= gamma^T B - c_max / (1 - gamma)``, which is positive when
    ``B > 2 c_max / ((1 - gamma) gamma^T)``; ``B`` is that bound plus 1. The price is that an extra move
    then costs more than any feature gain can repay, so routes shrink toward the fewest-hop ones
    (measured in ``results/test_maps/planning_models.md``).
``undiscounted`` (no move cost; kept as an option)
    ``gamma = 1``, no move cost, horizon ``T = 2 e``, ``B = 2 T c_max + 1``: every route of at most ``T``
    moves has ``|w . Phi| <= T c_max``, so goal-reaching routes win. Nothing forbids cycles: under
    positive weights the optimal route walks back and forth until the horizon runs out.
``native`` (an environment's own reward: :mod:`credtorch.envs.mo_gym`)
    ``gamma = 1``, no move cost, no goal reward (``B = 0``): the return is ``w . Phi`` of at most ``T``
    moves, the scalarised return ``w . sum_t r_t`` of an environment whose per-step vector reward is the
    feature vector. The "goal" is the absorbing sink that every terminating transition enters; ``T`` is the
    map's own time limit (``meta["time_limit"]``) where it has one, else ``2 e``. Nothing makes a route end
    early: a weight whose best return never terminates walks until ``T`` (a truncated episode).

A map whose ``meta`` holds ``"time_limit"`` plans for that many moves under every finite-horizon model.
Ties between actions are judged relative to ``tie_scale`` (``B``, or where ``B = 0`` the largest return
``T c_max`` any ``||w|| <= 1`` can reach; :mod:`credtorch.planning.value_iteration`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Sequence

import torch

from credtorch.errors import CredError

#: ``delta`` of the ``route-cost`` model: each move costs ``(1 + delta) ||f||``.
ROUTE_COST_DELTA = 0.05
#: ``gamma`` of the ``discounted`` model.
DISCOUNT = 0.95


@dataclass(frozen=True)
class PlanningModel:
    """How the planner turns weights into rewards (module docstring): ``discount`` (``gamma``),
    ``step_cost`` (``kappa``, the move cost per unit of feature norm; 0 for none), ``finite_horizon``
    (``True``: ``T = 2 e`` moves; ``False``: value iteration to convergence, no horizon)."""

    name: str
    discount: float = 1.0
    step_cost: float = 0.0
    finite_horizon: bool = True
    #: ``False``: no goal reward (``B = 0``), the ``native`` model
    goal_reward: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must lie in (0, 1], got {self.discount}")
        if self.step_cost < 0:
            raise ValueError("step_cost must be >= 0")
        if not self.finite_horizon and not (self.discount == 1.0 and self.step_cost > 1.0):
            raise ValueError("value iteration to convergence needs gamma = 1 and step_cost > 1 "
                             "(every cycle must cost something)")


MODELS: dict[str, PlanningModel] = {m.name: m for m in [
    PlanningModel("route-cost", discount=1.0, step_cost=1.0 + ROUTE_COST_DELTA, finite_horizon=False),
    PlanningModel("discounted", discount=DISCOUNT),
    PlanningModel("undiscounted"),
    PlanningModel("native", goal_reward=False),
]}
DEFAULT_MODEL = MODELS["route-cost"]


def planning_model(name: "str | PlanningModel") -> PlanningModel:
    """A model by name (:data:`MODELS`); an unknown name is a :class:`CredError`."""
    if isinstance(name, PlanningModel):
        return name
    try:
        return MODELS[name]
    except KeyError:
        raise CredError(f"unknown planning model {name!r} (known: {', '.join(MODELS)})") from None


def goal_reward(model: PlanningModel, c_max: float, e: int, horizon: int) -> float:
    """The goal reward ``B`` of ``model`` on a map whose largest move norm (floored) is ``c_max`` and whose
    goal eccentricity is ``e`` (module docstring)."""
    if model.step_cost > 0 and model.discount == 1.0:
        return (model.step_cost + 1.0) * c_max * e + 1.0
    if model.discount < 1.0:
        g = model.discount
        return 2.0 * (c_max + model.step_cost * c_max) / ((1.0 - g) * g ** horizon) + 1.0
    return 2.0 * horizon * (c_max + model.step_cost * c_max) + 1.0


def breadth_first_hops(neighbours: "Sequence[Sequence[int]]", source: int) -> list[int]:
    """Fewest hops from ``source`` to every node of a graph given as ``neighbours[u]`` (the nodes one hop
    from ``u``), by breadth-first search; ``-1`` where ``source`` cannot reach. ``len(neighbours)`` nodes."""
    hops = [-1] * len(neighbours)
    hops[source] = 0
    queue = deque([source])
    while queue:
        u = queue.popleft()
        for v in neighbours[u]:
            if hops[v] < 0:
                hops[v] = hops[u] + 1
                queue.append(v)
    return hops


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A deterministic MDP over ``S`` states with at most ``A`` actions per state, under a
    :class:`PlanningModel` (module docstring).

    Shapes:
        next_state: ``[S, A]`` long; for an invalid action it is the state itself.
        features:   ``[S, A, D]`` float64; zero for invalid actions.
        valid:      ``[S, A]`` bool.
        move_cost:  ``[S, A]`` float64, ``c(s, a)`` of the model (derived; zero for invalid actions).

    ``horizon`` is the most moves a route may take: ``2 e`` under a finite-horizon model (or
    ``meta["time_limit"]`` where the map has one), ``S - 1`` (the longest simple route) when value iteration
    runs to convergence. ``goal_bonus`` is the goal reward ``B`` (0 under ``native``); ``tie_scale`` the
    scale of returns that action ties are judged against (``B``; ``horizon * c_max`` where ``B = 0``).

    ``state_labels[s]`` is how a state is named to users: ``(row, col)`` in a grid, the node id in a street
    graph. ``action_labels`` names the actions when they mean the same thing in every state (a grid).
    """

    name: str
    next_state: torch.Tensor
    features: torch.Tensor
    valid: torch.Tensor
    start: int
    goal: int
    feature_names: tuple[str, ...]
    state_labels: Sequence[Any]
    horizon: int = 0
    goal_bonus: float = 0.0
    action_labels: tuple[str, ...] | None = None
    meta: dict = field(default_factory=dict)
    model: PlanningModel = DEFAULT_MODEL
    move_cost: torch.Tensor | None = None
    tie_scale: float = 0.0

    def __post_init__(self) -> None:
        S, A = self.next_state.shape
        if self.features.shape[:2] != (S, A) or self.valid.shape != (S, A):
            raise ValueError(f"inconsistent MDP shapes {tuple(self.next_state.shape)}, "
                             f"{tuple(self.features.shape)}, {tuple(self.valid.shape)}")
        if self.features.shape[2] != len(self.feature_names):
            raise ValueError("one feature name per feature dimension")
        if len(self.state_labels) != S:
            raise ValueError("one label per state")
        for what, s in (("start", self.start), ("goal", self.goal)):
            if not 0 <= s < S:
                raise CredError(f"{self.name}: {what} state {s} is not on the map")
        if not torch.isfinite(self.features[self.valid]).all():
            raise CredError(f"{self.name}: features must be finite")
        dist = self.hops_to_goal()
        if dist[self.start] < 0:
            raise CredError(f"{self.name}: the goal {self.state_labels[self.goal]} cannot be reached "
                            f"from the start {self.state_labels[self.start]}")
        dead = [s for s in (~self.valid.any(1)).nonzero().flatten().tolist() if s != self.goal]
        if dead:
            raise CredError(f"{self.name}: state {self.state_labels[dead[0]]} has no way out")
        e = int(dist.max())  # the goal eccentricity
        m = self.model
        norms = self.features.norm(dim=-1) * self.valid  # [S, A]
        c_max = float(norms.max()) if self.valid.any() else 0.0
        if m.step_cost > 0:
            f_min = 1e-3 * float(norms[self.valid].median()) if self.valid.any() else 0.0
            f_min = f_min if f_min > 0 else 1e-3
            floored = norms.clamp_min(f_min) * self.valid
            c_max = float(floored.max())
            object.__setattr__(self, "move_cost", m.step_cost * floored)
        else:
            object.__setattr__(self, "move_cost", torch.zeros_like(norms))
        if self.horizon <= 0:
            limit = int(self.meta.get("time_limit") or 0)
            object.__setattr__(self, "horizon", (limit or 2 * e) if m.finite_horizon else max(1, S - 1))
        if self.horizon < dist[self.start]:
            raise CredError(f"{self.name}: horizon {self.horizon} is shorter than the "
                            f"{int(dist[self.start])} moves the goal needs")
        if self.goal_bonus <= 0.0 and m.goal_reward:
            object.__setattr__(self, "goal_bonus", goal_reward(m, c_max, e, self.horizon))
        if not m.goal_reward:
            object.__setattr__(self, "goal_bonus", 0.0)
        object.__setattr__(self, "tie_scale", self.goal_bonus if self.goal_bonus > 0
                           else max(self.horizon * c_max, 1e-12))

    def __repr__(self) -> str:
        """One line: the map's name, sizes, features, endpoints and planning model (not its tensors)."""
        labels = self.state_labels
        return (f"TabularMDP({self.name}: {self.num_states} states, {self.num_actions} actions, features "
                f"{', '.join(self.feature_names)}, start {labels[self.start]!r}, goal {labels[self.goal]!r}, "
                f"model {self.model.name}, horizon {self.horizon})")

    def model_summary(self) -> dict:
        """What the planner optimised, enough to recompute a route's return (module docstring):
        ``{"name", "discount", "goal_reward", "horizon", "step_cost"}``; ``horizon`` is ``None`` when value
        iteration runs to convergence, ``step_cost`` is ``kappa`` (each move costs ``kappa * max(||f||,
        f_min)``, see ``move_cost``)."""
        m = self.model
        return {"name": m.name, "discount": m.discount, "goal_reward": self.goal_bonus,
                "horizon": self.horizon if m.finite_horizon else None, "step_cost": m.step_cost}

    def with_model(self, model: "str | PlanningModel") -> "TabularMDP":
        """The same map under another planning model (horizon and goal reward recomputed)."""
        model = planning_model(model)
        if model == self.model:
            return self
        return TabularMDP(
            name=self.name, next_state=self.next_state, features=self.features, valid=self.valid,
            start=self.start, goal=self.goal, feature_names=self.feature_names,
            state_labels=self.state_labels, action_labels=self.action_labels,
            meta={k: v for k, v in self.meta.items() if not k.startswith("_")}, model=model,
        )

    # -- sizes -------------------------------------------------------------------------------------
    @property
    def num_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[2])

    # -- structure ---------------------------------------------------------------------------------
    def hops_to_goal(self) -> torch.Tensor:
        """Fewest moves from each state to the goal (``-1`` where unreachable). Shape ``[S]``."""
        S = self.num_states
        hops = torch.full((S,), -1, dtype=torch.long)
        hops[self.goal] = 0
        frontier = torch.zeros(S, dtype=torch.bool)
        frontier[self.goal] = True
        k = 0
        while True:  # level-synchronous breadth-first search backwards from the goal
            k += 1
            frontier = (self.valid & frontier[self.next_state]).any(1) & (hops < 0)
            if not bool(frontier.any()):
                return hops
            hops[frontier] = k

    def label_of(self, s: int) -> Any:
        return self.state_labels[s]

    def index_of(self, label: Any) -> int:
        """The state index of a user-facing label; raises :class:`CredError` when there is none."""
        lookup = self.meta.get("_label_index")
        if lookup is None:
            lookup = {self._key(l): i for i, l in enumerate(self.state_labels)}
            self.meta["_label_index"] = lookup
        try:
            return lookup[self._key(label)]
        except (KeyError, TypeError):
            raise CredError(f"{self.name}: {label!r} is not a state of this map") from None

    @staticmethod
    def _key(label: Any) -> Any:
        return tuple(label) if isinstance(label, (list, tuple)) else label

    def with_endpoints(self, start: int | None = None, goal: int | None = None,
                       horizon: int | None = None) -> "TabularMDP":
        """The same map with another start and/or goal; horizon and bonus are recomputed."""
        return TabularMDP(
            name=self.name, next_state=self.next_state, features=self.features, valid=self.valid,
            start=self.start if start is None else start, goal=self.goal if goal is None else goal,
            feature_names=self.feature_names, state_labels=self.state_labels,
            horizon=horizon or 0, action_labels=self.action_labels,
            meta={k: v for k, v in self.meta.items() if not k.startswith("_")}, model=self.model,
        )


@dataclass(frozen=True, eq=False)
class MDPBatch:
    """``E`` MDPs stacked for batched planning; smaller ones are padded with invalid actions and
    unreachable self-looping states, which change no value or route.

    Shapes:
        next_state: ``[E, S, A]`` long; features: ``[E, S, A, D]``; valid: ``[E, S, A]`` bool;
        start, goal, horizon: ``[E]`` long; goal_bonus, tie_scale: ``[E]`` float64; move_cost: ``[E, S, A]``
        float64.
    All MDPs of a batch share one :class:`PlanningModel` (``model``).
    """

    mdps: tuple[TabularMDP, ...]
    next_state: torch.Tensor
    features: torch.Tensor
    valid: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    horizon: torch.Tensor
    goal_bonus: torch.Tensor
    move_cost: torch.Tensor
    model: PlanningModel = DEFAULT_MODEL
    tie_scale: torch.Tensor | None = None  # [E] float64, TabularMDP.tie_scale

    @classmethod
    def of(cls, mdps: "TabularMDP | Sequence[TabularMDP] | MDPBatch") -> "MDPBatch":
        if isinstance(mdps, MDPBatch):
            return mdps
        if isinstance(mdps, TabularMDP):
            mdps = [mdps]
        mdps = tuple(mdps)
        if not mdps:
            raise ValueError("an MDP batch needs at least one MDP")
        D = mdps[0].feature_dim
        if any(m.feature_dim != D for m in mdps):
            raise ValueError("all MDPs of a batch must have the same feature dimension")
        if any(m.model != mdps[0].model for m in mdps):
            raise ValueError("all MDPs of a batch must share one planning model")
        S = max(m.num_states for m in mdps)
        A = max(m.num_actions for m in mdps)
        E = len(mdps)
        same = all(m.num_states == S and m.num_actions == A for m in mdps)
        if same:
            next_state = torch.stack([m.next_state for m in mdps])
            features = torch.stack([m.features for m in mdps])
            valid = torch.stack([m.valid for m in mdps])
            move_cost = torch.stack([m.move_cost for m in mdps])
        else:
            next_state = torch.arange(S).view(1, S, 1).repeat(E, 1, A)
            features = torch.zeros(E, S, A, D, dtype=torch.float64)
            valid = torch.zeros(E, S, A, dtype=torch.bool)
            move_cost = torch.zeros(E, S, A, dtype=torch.float64)
            for e, m in enumerate(mdps):
                s, a = m.num_states, m.num_actions
                next_state[e, :s, :a] = m.next_state
                features[e, :s, :a] = m.features
                valid[e, :s, :a] = m.valid
                move_cost[e, :s, :a] = m.move_cost
        return cls(
            mdps=mdps, next_state=next_state, features=features, valid=valid,
            start=torch.tensor([m.start for m in mdps]), goal=torch.tensor([m.goal for m in mdps]),
            horizon=torch.tensor([m.horizon for m in mdps]),
            goal_bonus=torch.tensor([m.goal_bonus for m in mdps], dtype=torch.float64),
            move_cost=move_cost, model=mdps[0].model,
            tie_scale=torch.tensor([m.tie_scale for m in mdps], dtype=torch.float64),
        )

    @property
    def num_envs(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def num_states(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def num_actions(self) -> int:
        return int(self.next_state.shape[2])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[3])
