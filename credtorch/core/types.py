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


@dataclass(frozen=True)
class Answer:
    """``+1``: the user prefers ``A``; ``-1``: prefers ``B``; ``0``: about equal (a weak preference,
    Biyik et al. 2019, :mod:`credtorch.belief.likelihood`)."""

    value: int

    def __post_init__(self) -> None:
        if self.value not in (1, -1, 0):
            raise CredError(f"an answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {self.value!r}")


def _jsonable(label: Any) -> Any:
    if isinstance(label, tuple):
        return [_jsonable(x) for x in label]
    if hasattr(label, "item"):
        return label.item()
    return label
