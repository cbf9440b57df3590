"""Demonstrations given as routes (``--demonstrations FILE`` of ``cred run``, ``cred ask`` and ``cred serve``):
read, checked against a map and turned into :class:`~credtorch.belief.evidence.DemonstrationEvidence` that
starts a belief before the first query.

The file is JSON: a list of one or more demonstrations, each a route given as its list of states as the map
names them (``[row, col]`` on a grid, node ids on a street map), or an object whose ``"states"`` is that list
(what ``cred plan --json`` prints; a single such object is one demonstration). A route starts at the map's
start and takes valid moves of the map until it enters the goal, within the horizon's moves. Where two
valid actions lead from one state to the same next state, the route names the lowest-numbered one (no
bundled map has such a pair).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import torch

from credtorch.belief.evidence import demonstrations
from credtorch.core.types import Trajectory, json_label
from credtorch.errors import CredError


def _label(x: Any) -> Any:
    """A state label as JSON gives it, made hashable: a list becomes a tuple."""
    return tuple(_label(v) for v in x) if isinstance(x, list) else x


def canonical_routes(routes: Any) -> tuple[tuple[Any, ...], ...]:
    """``routes`` (lists of state labels, as read from JSON or stored in a session) as tuples of labels, grid
    labels as ``(row, col)`` tuples: the form a spec or a session config holds and compares."""
    return tuple(tuple(_label(s) for s in r) for r in routes)


def read_demonstrations(path: str | Path) -> tuple[tuple[Any, ...], ...]:
    """The routes of a demonstrations file (module docstring), not yet checked against a map; a one-line
    CredError for a file that cannot be read, is not JSON, or holds no list of routes (or an empty one)."""
    path = Path(path)
    where = f"--demonstrations {path}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CredError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CredError(f"{where}: unreadable ({getattr(e, 'strerror', None) or e})") from None
    except json.JSONDecodeError as e:
        raise CredError(f"{where}: not JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    if isinstance(data, dict) and "states" in data:
        data = [data]
    if not isinstance(data, list):
        raise CredError(f"{where}: a demonstrations file is a JSON list of routes (each a list of states), "
                        f"not a {type(data).__name__}")
    if not data:
        raise CredError(f"{where}: the list of demonstrations is empty (give at least one route)")
    routes = []
    for i, item in enumerate(data, 1):
        states = item.get("states") if isinstance(item, dict) else item
        if not isinstance(states, list) or len(states) < 2:
            raise CredError(f"{where}: demonstration {i} is not a route (a list of at least two states, or an "
                            "object with one as \"states\")")
        routes.append(states)
    return canonical_routes(routes)


def _where(mdp, s: int) -> str:
    return json.dumps(json_label(mdp.state_labels[s]))


def demonstration_trajectories(routes: Sequence[Sequence[Any]], mdp, moves: int) -> list:
    """Each route (labels of ``mdp``'s states) as a :class:`~credtorch.core.types.Trajectory` of ``mdp``; a
    one-line CredError naming the demonstration and what is wrong: an empty list, a state that is not on the
    map, a start that is not the map's start, a step that is not a valid move of the map, going on after the
    goal, not ending at the goal, or more than ``moves`` moves (the horizon)."""
    if not routes:
        raise CredError("the list of demonstrations is empty (give at least one route)")
    valid, nxt = mdp.valid.tolist(), mdp.next_state.tolist()
    out = []
    for i, route in enumerate(routes, 1):
        name = f"demonstration {i}"
        states = []
        for label in route:
            try:
                states.append(mdp.index_of(label))
            except CredError:
                raise CredError(f"{name}: {json.dumps(json_label(label))} is not a state of {mdp.name}") from None
        if states[0] != mdp.start:
            raise CredError(f"{name} starts at {_where(mdp, states[0])}, not at {mdp.name}'s start "
                            f"{_where(mdp, mdp.start)}")
        actions = []
        for t, (s, s2) in enumerate(zip(states[:-1], states[1:])):
            if s == mdp.goal:
                raise CredError(f"{name} enters the goal {_where(mdp, mdp.goal)} after {t} moves and goes on; a "
                                "route ends when it enters the goal")
            moves_to = [a for a in range(mdp.num_actions) if valid[s][a] and nxt[s][a] == s2]
            if not moves_to:
                raise CredError(f"{name}: move {t + 1}, from {_where(mdp, s)} to {_where(mdp, s2)}, is not a valid "
                                f"move of {mdp.name}")
            actions.append(moves_to[0])
        if states[-1] != mdp.goal:
            raise CredError(f"{name} ends at {_where(mdp, states[-1])}, not at the goal {_where(mdp, mdp.goal)}")
        if len(actions) > moves:
            raise CredError(f"{name} takes {len(actions)} moves to the goal, more than the horizon's {moves}")
        phi = mdp.features[states[:-1], actions].to(torch.float64).sum(0)
        out.append(Trajectory(tuple(states), tuple(actions), phi, True, mdp))
    return out


def demonstration_evidence(routes: Sequence[Sequence[Any]], mdp, moves: int, temperature: float = 1.0) -> list:
    """:class:`~credtorch.belief.evidence.DemonstrationEvidence` of each route (checked by
    :func:`demonstration_trajectories`), with one likelihood of ``mdp`` whose trajectory set has at most
    ``moves`` moves (the horizon) and temperature ``temperature``."""
    return demonstrations(demonstration_trajectories(routes, mdp, moves), mdp, temperature, moves)


def routes_json(routes: Sequence[Sequence[Any]]) -> list:
    """Routes as JSON lists (grid labels ``[row, col]``), as a run or a session records them."""
    return [[json_label(s) for s in r] for r in routes]
