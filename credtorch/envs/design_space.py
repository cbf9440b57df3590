"""Design spaces: environment parameters ``theta`` in a box, and the environments they make (the upper level
of environment design, :mod:`credtorch.queries.design`, searches them).

- :class:`DesignSpace`: the interface (``bounds`` ``[2, d]``, ``environments(theta [n, d])``, ``name``);
- :class:`StreetDesignSpace`: the 36 edge features of the 3 x 3 street network directly (length, travel
  time, elevation change of each of the 12 streets), within the training ranges, as the paper found best.

Spaces that decode a latent vector through a network (the grid and graph VAEs) lie above the networks, in
:mod:`credtorch.queries.design` and :mod:`credtorch.queries.graph_design`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch

from credtorch.envs.mdp import TabularMDP
from credtorch.envs.street import StreetGrid


class DesignSpace(ABC):
    """Environment parameters ``theta`` in a box, and the environments they make. ``name`` names the space
    (a surrogate checkpoint of :mod:`credtorch.nn.surrogate` is stored and checked under it)."""

    name: str = "design_space"

    @property
    @abstractmethod
    def bounds(self) -> torch.Tensor:
        """Lower and upper bounds of ``theta``. Shape ``[2, d]``."""

    @abstractmethod
    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        """The environment of each row of ``theta`` ``[n, d]``."""

    @property
    def dim(self) -> int:
        return int(self.bounds.shape[1])


class StreetDesignSpace(DesignSpace):
    """The 36 street parameters of the 3 x 3 training network, within the training ranges."""

    name = "street_params"

    def __init__(self) -> None:
        lo, hi = StreetGrid.bounds()
        self._bounds = torch.tensor(np.stack([lo, hi]), dtype=torch.float64)

    @property
    def bounds(self) -> torch.Tensor:
        return self._bounds

    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        return [StreetGrid(f"designed_street_{i}", t.numpy()).to_mdp() for i, t in enumerate(theta)]
