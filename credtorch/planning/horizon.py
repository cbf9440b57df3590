"""The trajectory horizon ``T``: the most moves of any trajectory a method shows a person.

The paper (Sec. III) gives every trajectory one fixed horizon ``T``. Here ``T`` is a setting of the
experiment, shared by every method's trajectories (RR's random walks, MBP's epsilon-greedy rollouts,
CR's and CRED's counterfactual routes, in the training map and in every designed environment), and it is
*not* the planner's own convergence bound (``TabularMDP.horizon``: ``S - 1`` under the ``route-cost``
model, the most moves a simple route can take, which value iteration needs and which stays internal).

A :class:`Horizon` is a rule that gives each map its ``T``:

- ``2e`` (the default): twice the goal eccentricity ``e`` (the most fewest-move hops from any state to
  the goal); 56 moves on the bundled 15 x 15 grids, 8 on the 3 x 3 street network. The finite-horizon
  models of :mod:`credtorch.envs.mdp` plan for ``2 e`` too, so this is the horizon the paper's model and
  credtorch's earlier models used. A map with its own episode limit (``meta["time_limit"]``: an
  environment of :mod:`credtorch.envs.mo_gym`, 100 moves in deep-sea-treasure) takes that limit instead.
- ``shortest``: the map's fewest-move count from the start to the goal (28 on the 15 x 15 grids): only
  a fewest-move route arrives.
- ``S-1``: the number of states minus one, the longest simple route (224 on a 15 x 15 grid), the bound
  the planner uses under ``route-cost``; kept for continuity with runs made before the horizon was a
  setting (RR's walks ran to it then).
- a positive integer ``n``: ``n`` moves on every map; a map whose goal needs more moves than ``n`` is a
  one-line :class:`~credtorch.errors.CredError`.

Under a finite-horizon planning model the planner cannot look further than its own horizon, so ``T`` is
capped there (:meth:`Horizon.moves`); under ``route-cost`` the optimal policy is stationary and any ``T``
works. A rollout of ``T`` moves stops earlier at the goal (:func:`credtorch.planning.base.rollout`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.errors import CredError

#: The named rules; any positive integer is a rule too.
HORIZON_RULES: tuple[str, ...] = ("2e", "shortest", "S-1")
#: The default rule (module docstring: the paper's fixed ``T``, the finite-horizon models' ``2 e``).
DEFAULT_HORIZON = "2e"
#: The rule every run stored before the horizon was a setting had (RR's walks ran to the planner's bound).
LEGACY_HORIZON = "S-1"


@dataclass(frozen=True)
class Horizon:
    """A trajectory-horizon rule (module docstring): ``"2e"``, ``"shortest"``, ``"S-1"`` or a positive integer
    written as a string (``"30"``). Build it with :func:`parse_horizon`."""

    rule: str = DEFAULT_HORIZON

    def __post_init__(self) -> None:
        if self.rule not in HORIZON_RULES and not (self.rule.isdigit() and int(self.rule) > 0):
            raise CredError(f"unknown horizon {self.rule!r}: give {', '.join(HORIZON_RULES)} or a positive "
                            "number of moves")

    def moves(self, mdp: TabularMDP) -> int:
        """``T`` of one map, in moves (capped at the planner's horizon under a finite-horizon model)."""
        if getattr(mdp, "is_rollout", False):  # a run environment: its own time limit, under every rule
            return int(mdp.time_limit)
        cache = mdp.meta.setdefault("_trajectory_horizon", {})
        if self.rule in cache:
            return cache[self.rule]
        hops = _hops(mdp)
        fewest = int(hops[mdp.start])
        if self.rule == "2e":
            T = int(mdp.meta.get("time_limit") or 0) or 2 * int(hops.max())
        elif self.rule == "shortest":
            T = fewest
        elif self.rule == "S-1":
            T = max(1, mdp.num_states - 1)
        else:
            T = int(self.rule)
            if T < fewest:
                raise CredError(f"{mdp.name}: horizon {T} is shorter than the {fewest} moves the goal needs")
        if mdp.model.finite_horizon:
            T = min(T, mdp.horizon)
        cache[self.rule] = T
        return T

    def of_batch(self, batch: MDPBatch) -> torch.Tensor:
        """``T`` of every map of a batch. Shape ``[E]`` long."""
        return torch.tensor([self.moves(m) for m in batch.mdps], dtype=torch.long)

    def __str__(self) -> str:
        return self.rule


def _hops(mdp: TabularMDP) -> torch.Tensor:
    """Fewest moves from each state to the goal, cached in the map's meta (``_`` keys are not copied)."""
    hops = mdp.meta.get("_hops_to_goal")
    if hops is None:
        hops = mdp.hops_to_goal()
        mdp.meta["_hops_to_goal"] = hops
    return hops


def parse_horizon(text: "str | int | Horizon | None") -> Horizon:
    """A :class:`Horizon` from a command-line value (``None``: the default rule); a one-line
    :class:`CredError` for anything else. Integers are normalised (``"030"`` is ``"30"``)."""
    if text is None:
        return Horizon()
    if isinstance(text, Horizon):
        return text
    t = str(text).strip()
    if t.lower() in ("s-1", "s - 1"):
        t = "S-1"
    if t.isdigit():
        t = str(int(t))
    return Horizon(t)
