"""What an environment (a map of a domain) must provide to run every method and metric on it.

A *domain* is a family of maps that share one feature vector (GridWorld's four terrains, the street
features, a MO-Gymnasium environment's reward components). A *map* is one environment of it. Everything
credtorch does with a map goes through its tabular compilation :class:`~credtorch.envs.mdp.TabularMDP`:

- RR (random rollouts), MBP (mean-belief policy) and CR (counterfactual routes) need only ``to_mdp()``:
  they roll trajectories out in the compiled MDP and plan in it exactly (value iteration);
- the metrics (reward difference, policy accuracy, Jaccard: :mod:`credtorch.core.metrics`) plan in the
  compiled MDP of every evaluation map;
- environment design (MBP+ED, CRED) needs a *design space* besides: a
  :class:`~credtorch.envs.design_space.DesignSpace` (a box of parameters ``theta`` ``[2, d]`` and
  ``environments(theta [n, d]) -> list[TabularMDP]``), given when the domain is registered
  (:func:`credtorch.envs.registry.register_domain`); a domain without one runs RR, MBP and CR, and asking
  it for MBP+ED or CRED is a one-line :class:`~credtorch.errors.CredError`.

:class:`Environment` is that contract as a :class:`typing.Protocol` (structural: nothing needs to inherit
from it). :class:`~credtorch.envs.gridworld.GridWorld`, :class:`~credtorch.envs.street.StreetMap`,
:class:`~credtorch.envs.street.StreetGrid` and :class:`~credtorch.envs.mo_gym.MOGymEnvironment` satisfy it.

The compiled MDP (:mod:`credtorch.envs.mdp`) must be deterministic, with ``next_state`` ``[S, A]``,
``features`` ``[S, A, D]`` (the per-move feature vectors whose sum ``Phi(xi)`` the reward ``w . Phi``
scores), ``valid`` ``[S, A]``, one ``start`` and one absorbing ``goal`` state reachable from it, and one
``feature_names`` entry per feature. ``meta["domain"]`` names the domain (the registry sets it to the
registered name where ``to_mdp`` leaves it out); ``meta["time_limit"]`` (optional) is the environment's own
episode limit in moves, which finite-horizon planning models plan for.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from credtorch.envs.mdp import TabularMDP


@runtime_checkable
class Environment(Protocol):
    """One map of a domain (module docstring). ``name``: how the map is called (``--map NAME`` loads it
    through the registry); ``to_mdp()``: its exact tabular compilation, planned under the default
    ``route-cost`` model or, for an environment with its own reward, under the model the domain names
    (``native``: :mod:`credtorch.envs.mdp`)."""

    name: str

    def to_mdp(self) -> TabularMDP:
        """The map as a deterministic tabular MDP (:class:`~credtorch.envs.mdp.TabularMDP`)."""
        ...


def feature_names(env: Environment) -> tuple[str, ...]:
    """The names of the map's ``D`` features, in feature order (from its compiled MDP)."""
    names = getattr(env, "feature_names", None)
    return tuple(names) if names is not None else tuple(env.to_mdp().feature_names)
