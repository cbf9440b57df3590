"""The two domains (terrain GridWorld, street routing) and the tabular MDP they compile to."""

from credtorch.envs.gridworld import TERRAINS, GridWorld
from credtorch.envs.maps import BUNDLED, load_environment, load_mdp
from credtorch.envs.mdp import TabularMDP
from credtorch.envs.street import STREET_FEATURES, StreetGrid, StreetMap

__all__ = ["TERRAINS", "STREET_FEATURES", "GridWorld", "StreetMap", "StreetGrid", "TabularMDP",
           "BUNDLED", "load_environment", "load_mdp"]
