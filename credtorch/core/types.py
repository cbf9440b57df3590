"""Shared value types of the preference loop, as the paper names them.

A :class:`Trajectory` ``xi`` has features ``Phi(xi)`` (shape ``[D]``); a :class:`Query` asks "do you prefer
``A`` or ``B``?" about two trajectories shown in one environment (or, as a choice or a ranking, about
``K >= 2`` of them); a pair's :class:`Answer` is ``I = +1`` when ``A`` is preferred and ``-1`` when ``B`` is
(paper, Eq. 1). ``psi = Phi(A) - Phi(B)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from credtorch.errors import CredError

if TYPE_CHECKING:
    from credtorch.envs.mdp import TabularMDP


#: Query types by name (what :mod:`credtorch.belief.evidence` models and :mod:`credtorch.queries.acquisition` scores).
QUERY_TYPES = ("pair", "choice", "ranking")
#: The most trajectories one query of the loop shows (:func:`check_query_form`): a ranking's ``K!`` answers
#: are enumerated (720 at 6), and the person interfaces draw each route in a colour of its own.
MAX_QUERY_OPTIONS = 6


def check_query_form(query_type: str, k: int) -> tuple[str, int]:
    """``(query_type, k)`` if the loop can ask a query of ``k`` trajectories of type ``query_type``
    (:data:`QUERY_TYPES`): a pair shows exactly 2, a choice or a ranking ``2 <= k <=``
    :data:`MAX_QUERY_OPTIONS`; a one-line CredError otherwise."""
    if query_type not in QUERY_TYPES:
        raise CredError(f"unknown query type {query_type!r} (choose from {', '.join(QUERY_TYPES)})")
    if isinstance(k, bool) or not isinstance(k, int):
        raise CredError(f"K, the trajectories a query shows, is a whole number, not {k!r}")
    if k < 2:
        raise CredError(f"a query shows K >= 2 trajectories, got K = {k}")
    if query_type == "pair" and k != 2:
        raise CredError(f"a pair query shows 2 trajectories, not K = {k} (ask a choice or a ranking of {k})")
    if k > MAX_QUERY_OPTIONS:
        raise CredError(f"a query shows at most {MAX_QUERY_OPTIONS} trajectories, got K = {k}")
    return query_type, int(k)



def default_k(query_type: str) -> int:
    """The trajectories a query of ``query_type`` shows unless ``--k`` says: 2 for a pair, 3 for a choice or
    a ranking (a choice of 2 is a pair)."""
    return 2 if query_type == "pair" else 3


@dataclass(frozen=True, eq=False)
class Trajectory:
    """States (indices into ``env``) visited from the start, the actions taken, and ``Phi`` ``[D]``."""

    states: tuple[int, ...]
    actions: tuple[int, ...]
    features: torch.Tensor
    reached_goal: bool
    env: "TabularMDP | None" = None

    def __post_init__(self) -> None:
        if len(self.states) != len(self.actions) + 1:
            raise ValueError("a trajectory has one more state than actions")
        if self.features.ndim != 1:
            raise ValueError(f"trajectory features must have shape [D], got {tuple(self.features.shape)}")

    def labels(self) -> list[Any]:
        """The states as users name them (``[row, col]`` or node ids)."""
        if self.env is None:
            return list(self.states)
        return [json_label(self.env.state_labels[s]) for s in self.states]

    def __repr__(self) -> str:
        """One line: ``Trajectory(28 moves, (0, 0) -> (14, 14) on arid_highlands, reaches the goal,
        Φ=[2, 20, 4, 2])``; the states as users name them when the map is known (not the map's tensors)."""
        ends = [self.states[0], self.states[-1]]
        if self.env is not None:
            ends = [_label_text(self.env.state_labels[s]) for s in ends]
        where = f" on {self.env.name}" if self.env is not None else ""
        goal = "reaches the goal" if self.reached_goal else "does not reach the goal"
        return (f"{type(self).__name__}({len(self.actions)} moves, {ends[0]} -> {ends[1]}{where}, {goal}, "
                f"Φ={_rounded(self.features)})")


@dataclass(frozen=True, eq=False)
class Query:
    """A preference query: ``K >= 2`` trajectories shown in the environment they were planned in, and what is
    asked about them (``query_type``, :data:`credtorch.core.types.QUERY_TYPES`):

    ``"pair"`` (``K = 2``, the paper's)
        "do you prefer ``A`` or ``B``?" (answers :class:`Answer` ``+1``, ``-1``, ``0``);
    ``"choice"``
        "which of the ``K`` is best?" (answer: the index ``k`` of the route chosen; the softmax model of
        :class:`~credtorch.belief.evidence.ChoiceModel`);
    ``"ranking"``
        "order the ``K``, best first" (answer: a permutation of ``0..K-1``; Plackett-Luce,
        :class:`~credtorch.belief.evidence.RankingModel`).

    ``a`` and ``b`` are the first two trajectories (a pair's two), ``others`` the rest (``K - 2``; empty for a
    pair), so :attr:`routes` is ``(a, b, *others)``; build a query of any ``K`` with :meth:`of`.
    ``info_gain``: the mutual information of the query's answer and ``w`` (Eq. 2; nats).
    """

    a: Trajectory
    b: Trajectory
    env: "TabularMDP"
    info_gain: float = float("nan")
    others: tuple[Trajectory, ...] = ()
    query_type: str = "pair"

    def __post_init__(self) -> None:
        object.__setattr__(self, "others", tuple(self.others))
        check_query_form(self.query_type, 2 + len(self.others))

    @classmethod
    def of(cls, routes, env: "TabularMDP", info_gain: float = float("nan"), query_type: str = "pair") -> "Query":
        """The query of type ``query_type`` showing ``routes`` (``K >= 2`` trajectories, in this order)."""
        routes = tuple(routes)
        if len(routes) < 2:
            raise CredError(f"a query shows K >= 2 trajectories, got K = {len(routes)}")
        return cls(routes[0], routes[1], env, info_gain, routes[2:], query_type)

    @property
    def routes(self) -> tuple[Trajectory, ...]:
        """The ``K`` trajectories shown, in order: ``(a, b, *others)``."""
        return (self.a, self.b) + self.others

    @property
    def k(self) -> int:
        """``K``, the number of trajectories shown."""
        return 2 + len(self.others)

    @property
    def features(self) -> torch.Tensor:
        """``Phi`` of every route, in order. Shape ``[K, D]``."""
        return torch.stack([r.features for r in self.routes])

    @property
    def psi(self) -> torch.Tensor:
        """``Phi(A) - Phi(B)``. Shape ``[D]``."""
        return self.a.features - self.b.features

    def __repr__(self) -> str:
        """One line per route (:meth:`Trajectory.__repr__`), headed by the map and the gain (and, for a
        choice or a ranking, the query type)."""
        kind = "" if self.query_type == "pair" else f"{self.query_type} of {self.k}, "
        lines = "".join(f"\n  {route_letter(i)}: {r!r}" for i, r in enumerate(self.routes))
        return f"Query({kind}on {self.env.name}, information gain {self.info_gain:.4g} nats){lines}"


def route_letter(i: int) -> str:
    """The letter that names route ``i`` (0-based) of a query: A, B, C, ..."""
    return chr(ord("A") + i)


@dataclass(frozen=True)
class Answer:
    """The answer to a :class:`Query` of type ``query_type``. A pair's ``value``: ``+1``: the user prefers
    ``A``; ``-1``: prefers ``B``; ``0``: about equal (a weak preference, Biyik et al. 2019,
    :mod:`credtorch.belief.likelihood`). A choice's: the index (0-based) of the route chosen. A ranking's:
    the routes' indices, best first (a tuple)."""

    value: Any
    query_type: str = "pair"

    def __post_init__(self) -> None:
        if self.query_type == "pair":
            if self.value not in (1, -1, 0) or isinstance(self.value, bool):
                raise CredError(f"an answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {self.value!r}")
        elif self.query_type == "choice":
            if isinstance(self.value, bool) or not isinstance(self.value, int) or self.value < 0:
                raise CredError(f"a choice's answer is the index of the route chosen, not {self.value!r}")
        elif self.query_type == "ranking":
            object.__setattr__(self, "value", tuple(int(x) for x in self.value))
        else:
            raise CredError(f"unknown query type {self.query_type!r}")


def _label_text(label: Any) -> str:
    label = json_label(label)
    return f"({', '.join(map(str, label))})" if isinstance(label, list) else str(label)


def _rounded(values: torch.Tensor, limit: int = 8) -> str:
    """``[2, 20, 4.5]``: a vector's first ``limit`` entries to 4 significant digits."""
    xs = [f"{float(x):.4g}" for x in values.flatten()[:limit]]
    return "[" + ", ".join(xs) + (", ..." if values.numel() > limit else "") + "]"


def json_label(label: Any) -> Any:
    """A state label as JSON: a tuple as a list (nested), a numpy or torch scalar as a number."""
    if isinstance(label, tuple):
        return [json_label(x) for x in label]
    if hasattr(label, "item"):
        return label.item()
    return label
