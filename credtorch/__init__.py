"""credtorch: CRED (counterfactual reasoning and environment design) for active preference learning.

The data flow (see README): a map becomes an environment, compiled to a :class:`TabularMDP`; a planner
turns reward weights into trajectories; a belief over weights is updated from pairwise answers; query
generators pick the most informative pair of trajectories by mutual information.
"""

import importlib

from credtorch.errors import CredError

__all__ = ["CredError", "RewardModel", "load_planner", "load_reward"]

_LAZY = {"load_planner": "credtorch.learned.registry", "load_reward": "credtorch.apps.reward",
         "RewardModel": "credtorch.apps.reward"}


def __getattr__(name: str):
    """``credtorch.load_planner``, ``credtorch.load_reward`` and ``credtorch.RewardModel``, imported on first
    use (so that ``import credtorch`` stays light)."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'credtorch' has no attribute {name!r}")
__version__ = "0.1.0"
