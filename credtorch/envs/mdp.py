"""The tabular MDP that both domains compile to, and that every planner consumes.

Definition (paper, Sec. III "Model", specialised as issue #2 asks): a deterministic, finite-horizon,
undiscounted MDP. States are grid cells or street nodes; action ``a`` in state ``s`` moves to
``next_state[s, a]`` and yields the feature vector ``features[s, a]`` (shape ``[D]``). A trajectory
``xi`` of at most ``horizon`` moves has features ``Phi(xi) = sum_t features[s_t, a_t]`` and return

    return(xi) = w . Phi(xi) + goal_bonus * [xi reaches the goal]

The goal is absorbing: a trajectory ends when it enters it. Nothing else enters the return, so the
planner maximises exactly what the preference model scores (``w . Phi``) among goal-reaching routes.

Horizon and bonus (chosen so that for every ``||w|| <= 1`` the optimal trajectory reaches the goal):

- ``horizon = 2 * e`` where ``e`` is the largest number of moves any state needs to reach the goal
  (its goal eccentricity): every state can reach the goal in time, with room for detours as long as
  the shortest route again.
- ``goal_bonus = 2 * horizon * c_max + 1`` with ``c_max = max ||features[s, a]||_2`` over valid moves.
  Any trajectory of at most ``horizon`` moves has ``|w . Phi| <= horizon * c_max`` (Cauchy-Schwarz and
  ``||w|| <= 1``), so a goal-reaching trajectory scores at least ``goal_bonus - horizon * c_max``, more
  than the ``horizon * c_max`` any other can score.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Sequence

import torch

from credtorch.errors import CredError


@dataclass(frozen=True, eq=False)
class TabularMDP:
    """A deterministic finite-horizon MDP over ``S`` states with at most ``A`` actions per state.

    Shapes:
        next_state: ``[S, A]`` long; for an invalid action it is the state itself.
        features:   ``[S, A, D]`` float64; zero for invalid actions.
        valid:      ``[S, A]`` bool.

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
        dead = [s for s in range(S) if s != self.goal and not bool(self.valid[s].any())]
        if dead:
            raise CredError(f"{self.name}: state {self.state_labels[dead[0]]} has no way out")
        if self.horizon <= 0:
            object.__setattr__(self, "horizon", 2 * int(dist.max()))
        if self.horizon < dist[self.start]:
            raise CredError(f"{self.name}: horizon {self.horizon} is shorter than the "
                            f"{int(dist[self.start])} moves the goal needs")
        if self.goal_bonus <= 0.0:
            c_max = float(self.features[self.valid].norm(dim=-1).max()) if self.valid.any() else 0.0
            object.__setattr__(self, "goal_bonus", 2.0 * self.horizon * c_max + 1.0)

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
        S, A = self.next_state.shape
        preds: list[list[int]] = [[] for _ in range(S)]
        nxt, val = self.next_state.tolist(), self.valid.tolist()
        for s in range(S):
            for a in range(A):
                if val[s][a]:
                    preds[nxt[s][a]].append(s)
        dist = [-1] * S
        dist[self.goal] = 0
        queue = deque([self.goal])
        while queue:
            v = queue.popleft()
            for u in preds[v]:
                if dist[u] < 0:
                    dist[u] = dist[v] + 1
                    queue.append(u)
        return torch.tensor(dist)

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
            meta={k: v for k, v in self.meta.items() if not k.startswith("_")},
        )


@dataclass(frozen=True, eq=False)
class MDPBatch:
    """``E`` MDPs stacked for batched planning; smaller ones are padded with invalid actions and
    unreachable self-looping states, which change no value or route.

    Shapes:
        next_state: ``[E, S, A]`` long; features: ``[E, S, A, D]``; valid: ``[E, S, A]`` bool;
        start, goal, horizon: ``[E]`` long; goal_bonus: ``[E]`` float64.
    """

    mdps: tuple[TabularMDP, ...]
    next_state: torch.Tensor
    features: torch.Tensor
    valid: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    horizon: torch.Tensor
    goal_bonus: torch.Tensor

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
        S = max(m.num_states for m in mdps)
        A = max(m.num_actions for m in mdps)
        E = len(mdps)
        same = all(m.num_states == S and m.num_actions == A for m in mdps)
        if same:
            next_state = torch.stack([m.next_state for m in mdps])
            features = torch.stack([m.features for m in mdps])
            valid = torch.stack([m.valid for m in mdps])
        else:
            next_state = torch.arange(S).view(1, S, 1).repeat(E, 1, A)
            features = torch.zeros(E, S, A, D, dtype=torch.float64)
            valid = torch.zeros(E, S, A, dtype=torch.bool)
            for e, m in enumerate(mdps):
                s, a = m.num_states, m.num_actions
                next_state[e, :s, :a] = m.next_state
                features[e, :s, :a] = m.features
                valid[e, :s, :a] = m.valid
        return cls(
            mdps=mdps, next_state=next_state, features=features, valid=valid,
            start=torch.tensor([m.start for m in mdps]), goal=torch.tensor([m.goal for m in mdps]),
            horizon=torch.tensor([m.horizon for m in mdps]),
            goal_bonus=torch.tensor([m.goal_bonus for m in mdps], dtype=torch.float64),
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
