"""credtorch: CRED (counterfactual reasoning and environment design) for active preference learning.

The data flow (see README): a map becomes an environment, compiled to a :class:`TabularMDP`; a planner
turns reward weights into trajectories; a belief over weights is updated from pairwise answers; query
generators pick the most informative pair of trajectories by mutual information.
"""

from credtorch.errors import CredError

__all__ = ["CredError"]
__version__ = "0.1.0"
