"""Every planner by name (``--planner``): exact value iteration, exact shortest paths by Dijkstra, and the
planners on the shipped meta-policy checkpoints (:mod:`credtorch.learned.planners`)."""

from __future__ import annotations

from pathlib import Path

import torch

from credtorch.errors import CredError
from credtorch.learned.planners import CheckedPlanner, LearnedPlanner
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS, load_meta_policy
from credtorch.planning.base import Planner
from credtorch.planning.shortest_path import ShortestPathPlanner
from credtorch.planning.value_iteration import ValueIteration


def load_planner(path: str | Path | None = None, domain: str | None = None, *, checked: bool = False,
                 lookahead: int | None = None, tie_dtype: torch.dtype = torch.float64) -> Planner:
    """A ready :class:`Planner` from a meta-policy checkpoint directory (``config.json`` + ``model.pt``,
    read with ``weights_only=True``): ``path``, or the shipped ``checkpoints/meta_policy/<domain>``.
    ``checked`` wraps it in a :class:`CheckedPlanner` (with ``tie_dtype``'s tie band); ``lookahead`` defaults to the checkpoint's
    ``planner.lookahead`` (0 when absent); loop repair is on unless the checkpoint's ``planner.repair`` is
    false."""
    if path is None:
        if domain is None:
            raise ValueError("give a checkpoint path or a domain")
        path = DEFAULT_CHECKPOINTS / domain
    net, meta = load_meta_policy(path)
    k = int(meta.get("planner", {}).get("lookahead", 0)) if lookahead is None else lookahead
    planner = LearnedPlanner(net, lookahead=k, config=meta, repair=bool(meta.get("planner", {}).get("repair", True)))
    return CheckedPlanner(planner, tie_dtype=tie_dtype) if checked else planner


#: ``--planner`` choices: exact value iteration, the shipped meta-policy, the meta-policy made exact
#: (:class:`CheckedPlanner`), or exact shortest paths by Dijkstra
#: (:class:`~credtorch.planning.shortest_path.ShortestPathPlanner`, route-cost only: the fast exact planner).
PLANNERS: tuple[str, ...] = ("exact", "learned", "checked", "dijkstra")


def make_planner(name: str, domain: str, dtype: torch.dtype = torch.float32) -> Planner:
    """The planner called ``name`` (:data:`PLANNERS`) for ``domain``; the learned ones load the shipped
    checkpoint ``checkpoints/meta_policy/<domain>`` (a :class:`CredError` when it is missing). The checked
    one and Dijkstra take ``ValueIteration(dtype)``'s tie band (float32's by default, as ``"exact"``), so that
    they choose among optimal actions as the exact planner they stand in for does."""
    if name == "exact":
        return ValueIteration(dtype)
    if name == "dijkstra":
        return ShortestPathPlanner(dtype)
    if name not in PLANNERS:
        raise CredError(f"unknown planner {name!r} (choose from {', '.join(PLANNERS)})")
    return load_planner(domain=domain, checked=name == "checked", tie_dtype=dtype)
