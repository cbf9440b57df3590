"""Environment design on MO-Gymnasium's deep-sea-treasure: the treasures' values as a box.

``theta`` ``[K]`` scales the value of each of the map's ``K`` treasures (10 on every deep-sea-treasure
map, in row-major order of their cells) by a factor in ``[0.5, 1.5]``; the rest of the map (rock, the
time penalty, the time limit) is the environment's own. A designed environment is the real environment
(``mo_gymnasium.make``, TimeLimit included) with its ``sea_map`` replaced by the scaled one before the
reset (its constructor accepts only its three published maps), compiled by
:func:`credtorch.envs.mo_gym.compile_env` like the others: so MBP+ED and CRED run on
``mo:deep-sea-treasure-v0`` and its concave and mirrored maps (CRED by Bayesian optimisation on exact
planning: no surrogate ships for this space). A designed map is named by its treasures' values,
``mo:deep-sea-treasure-v0 treasures 0.7,8.2,...``; ``meta["treasure_values"]`` holds them.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from credtorch.envs.mdp import TabularMDP
from credtorch.envs.mo_gym import DESIGN_SPACES, PREFIX, _make, compile_env
from credtorch.errors import CredError
from credtorch.envs.design_space import DesignSpace

#: The range of each treasure's scale factor.
SCALE_RANGE = (0.5, 1.5)


class TreasureScaleSpace(DesignSpace):
    """The treasures of ``env_id``'s map, each scaled by ``theta_k`` in :data:`SCALE_RANGE` (module
    docstring)."""

    name = "dst_treasure_scale"

    def __init__(self, env_id: str) -> None:
        if env_id not in DESIGN_SPACES:
            raise CredError(f"mo:{env_id} has no treasure design space")
        env = _make(env_id)
        self.env_id = env_id
        self.sea_map = np.array(env.unwrapped.sea_map, dtype=np.float64)
        env.close()
        self.treasure = self.sea_map > 0  # rock is -10, water 0
        self.values = self.sea_map[self.treasure]  # [K], row-major

    @property
    def bounds(self) -> torch.Tensor:
        K = len(self.values)
        return torch.tensor([[SCALE_RANGE[0]] * K, [SCALE_RANGE[1]] * K], dtype=torch.float64)

    def treasure_values(self, scale) -> np.ndarray:
        """The treasures' values under the scale factors ``scale`` ``[K]``."""
        return self.values * np.asarray(scale, dtype=np.float64)

    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        theta = torch.as_tensor(theta, dtype=torch.float64).reshape(-1, len(self.values))
        return [self.environment(row.tolist()) for row in theta]

    def environment(self, scale) -> TabularMDP:
        """The designed environment of one ``scale`` ``[K]``, compiled."""
        values = self.treasure_values(scale)
        sea_map = self.sea_map.copy()
        sea_map[self.treasure] = values

        def configure(u) -> None:
            u.sea_map = sea_map

        name = f"{PREFIX}{self.env_id} treasures {','.join(f'{v:.3g}' for v in values)}"
        mdp = compile_env(self.env_id, configure=configure, name=name)
        mdp.meta["treasure_values"] = values.tolist()
        return mdp


@lru_cache(maxsize=8)
def treasure_space(env_id: str) -> TreasureScaleSpace:
    """The design space of ``mo:<env_id>`` (one per process)."""
    return TreasureScaleSpace(env_id)
