"""Shared value types of the preference loop, as the paper names them.

A :class:`Trajectory` ``xi`` has features ``Phi(xi)`` (shape ``[D]``); a :class:`Query` asks "do you prefer
``A`` or ``B``?" about two trajectories shown in one environment; an :class:`Answer` is ``I = +1`` when ``A``
is preferred and ``-1`` when ``B`` is (paper, Eq. 1). ``psi = Phi(A) - Phi(B)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from credtorch.errors import CredError

if TYPE_CHECKING:
    from credtorch.envs.mdp import TabularMDP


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
        return [_jsonable(self.env.state_labels[s]) for s in self.states]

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
    """A pairwise preference query: two trajectories shown in the environment they were planned in."""

    a: Trajectory
    b: Trajectory
    env: "TabularMDP"
    info_gain: float = float("nan")

    @property
    def psi(self) -> torch.Tensor:
        """``Phi(A) - Phi(B)``. Shape ``[D]``."""
        return self.a.features - self.b.features

    def __repr__(self) -> str:
        """Two lines, one per route (:meth:`Trajectory.__repr__`), headed by the map and the gain."""
        return (f"Query(on {self.env.name}, information gain {self.info_gain:.4g} nats)\n  A: {self.a!r}\n"
                f"  B: {self.b!r}")


@dataclass(frozen=True)
class Answer:
    """``+1``: the user prefers ``A``; ``-1``: prefers ``B``; ``0``: about equal (a weak preference,
    Biyik et al. 2019, :mod:`credtorch.belief.likelihood`)."""

    value: int

    def __post_init__(self) -> None:
        if self.value not in (1, -1, 0):
            raise CredError(f"an answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {self.value!r}")


def _label_text(label: Any) -> str:
    label = _jsonable(label)
    return f"({', '.join(map(str, label))})" if isinstance(label, list) else str(label)


def _rounded(values: torch.Tensor, limit: int = 8) -> str:
    """``[2, 20, 4.5]``: a vector's first ``limit`` entries to 4 significant digits."""
    xs = [f"{float(x):.4g}" for x in values.flatten()[:limit]]
    return "[" + ", ".join(xs) + (", ..." if values.numel() > limit else "") + "]"


def _jsonable(label: Any) -> Any:
    if isinstance(label, tuple):
        return [_jsonable(x) for x in label]
    if hasattr(label, "item"):
        return label.item()
    return label
