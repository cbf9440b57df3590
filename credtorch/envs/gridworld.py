"""The terrain GridWorld domain (paper, Sec. V-A "GridWorld Navigation").

A map is a rectangle of cells, each of one terrain: brick, gravel, sand or grass (in this order, the
feature order). Moves: up, down, left, right; none off the map. The features of a move are the one-hot
terrain of the cell it enters, so ``Phi(xi)`` counts how many cells of each terrain a trajectory enters
(the start cell is not counted). The goal defaults to the bottom-right cell, the start to the top-left.

Map file format (JSON)::

    {"name": "...", "legend": {"b": "brick", "v": "gravel", "s": "sand", "g": "grass"},
     "rows": ["bvsg...", ...], "start": [row, col], "goal": [row, col]}

Legend letters are the file's choice; terrain names are the domain's. ``start``/``goal`` are optional.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from credtorch.envs.mdp import TabularMDP
from credtorch.errors import CredError

TERRAINS: tuple[str, ...] = ("brick", "gravel", "sand", "grass")
#: Colours as in the paper's Fig. 2: brick red, gravel gray, sand moccasin, grass green.
TERRAIN_COLOURS: dict[str, str] = {"brick": "firebrick", "gravel": "gray", "sand": "moccasin",
                                   "grass": "forestgreen"}
#: (d_row, d_col) of the actions, in action-index order.
MOVES: tuple[tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
MOVE_NAMES: tuple[str, ...] = ("up", "down", "left", "right")
DEFAULT_LEGEND: dict[str, str] = {"b": "brick", "v": "gravel", "s": "sand", "g": "grass"}


@dataclass(frozen=True, eq=False)
class GridWorld:
    """A terrain map. ``terrain[r, c]`` is an index into :data:`TERRAINS`. Shape ``[H, W]``."""

    name: str
    terrain: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int]

    def __post_init__(self) -> None:
        t = np.asarray(self.terrain)
        if t.ndim != 2 or t.size == 0:
            raise CredError(f"{self.name}: a grid map needs at least one row and one column")
        if t.min() < 0 or t.max() >= len(TERRAINS):
            raise CredError(f"{self.name}: terrain indices must lie in 0..{len(TERRAINS) - 1}")
        H, W = t.shape
        for what, (r, c) in (("start", self.start), ("goal", self.goal)):
            if not (0 <= r < H and 0 <= c < W):
                raise CredError(f"{self.name}: {what} [{r}, {c}] is off the {H} x {W} map")
        object.__setattr__(self, "terrain", t.astype(np.int64))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.terrain.shape)  # type: ignore[return-value]

    def to_mdp(self) -> TabularMDP:
        """Compile to the tabular MDP; state ``s = r * W + c``, actions in :data:`MOVES` order."""
        H, W = self.shape
        rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        rows, cols = rows.ravel(), cols.ravel()  # [S]
        S, A, D = H * W, len(MOVES), len(TERRAINS)
        next_state = np.repeat(np.arange(S)[:, None], A, axis=1)  # [S, A]
        valid = np.zeros((S, A), dtype=bool)
        for a, (dr, dc) in enumerate(MOVES):
            r2, c2 = rows + dr, cols + dc
            ok = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W)
            valid[:, a] = ok
            next_state[ok, a] = r2[ok] * W + c2[ok]
        onehot = np.eye(D)[self.terrain.ravel()]  # [S, D]
        features = onehot[next_state] * valid[..., None]  # [S, A, D]
        return TabularMDP(
            name=self.name,
            next_state=torch.from_numpy(next_state),
            features=torch.from_numpy(features).to(torch.float64),
            valid=torch.from_numpy(valid),
            start=self.start[0] * W + self.start[1],
            goal=self.goal[0] * W + self.goal[1],
            feature_names=TERRAINS,
            state_labels=[(int(r), int(c)) for r, c in zip(rows, cols)],
            action_labels=MOVE_NAMES,
            meta={"domain": "gridworld", "shape": (H, W), "terrain": self.terrain},
        )

    # -- files -------------------------------------------------------------------------------------
    def to_json(self) -> dict:
        inv = {v: k for k, v in DEFAULT_LEGEND.items()}
        return {"name": self.name, "legend": DEFAULT_LEGEND,
                "rows": ["".join(inv[TERRAINS[i]] for i in row) for row in self.terrain],
                "start": list(self.start), "goal": list(self.goal)}

    @classmethod
    def from_json(cls, data: object, source: str = "grid map") -> "GridWorld":
        """Parse the JSON format above; every problem is a :class:`CredError` naming it."""
        if not isinstance(data, dict):
            raise CredError(f"{source}: a grid map is a JSON object")
        name = data.get("name", Path(source).stem)
        legend = data.get("legend", DEFAULT_LEGEND)
        rows = data.get("rows")
        if not isinstance(legend, dict) or not legend:
            raise CredError(f"{source}: 'legend' must map letters to terrain names")
        for letter, terr in legend.items():
            if not isinstance(letter, str) or len(letter) != 1:
                raise CredError(f"{source}: legend key {letter!r} is not a single letter")
            if terr not in TERRAINS:
                raise CredError(f"{source}: legend maps {letter!r} to unknown terrain {terr!r} "
                                f"(known: {', '.join(TERRAINS)})")
        if not isinstance(rows, list) or not rows or not all(isinstance(r, str) for r in rows):
            raise CredError(f"{source}: 'rows' must be a non-empty list of strings")
        width = len(rows[0])
        if width == 0:
            raise CredError(f"{source}: row 0 is empty")
        terrain = np.zeros((len(rows), width), dtype=np.int64)
        for r, row in enumerate(rows):
            if len(row) != width:
                raise CredError(f"{source}: row {r} has {len(row)} cells, row 0 has {width} (ragged rows)")
            for c, letter in enumerate(row):
                if letter not in legend:
                    raise CredError(f"{source}: unknown terrain letter {letter!r} at row {r}, column {c}")
                terrain[r, c] = TERRAINS.index(legend[letter])
        H, W = terrain.shape
        start = _cell(data.get("start", [0, 0]), "start", source)
        goal = _cell(data.get("goal", [H - 1, W - 1]), "goal", source)
        return cls(name=str(name), terrain=terrain, start=start, goal=goal)

    @classmethod
    def load(cls, path: str | Path) -> "GridWorld":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CredError(f"no such map file: {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CredError(f"{path}: not valid JSON ({e})") from None
        return cls.from_json(data, source=str(path))


def _cell(value: object, what: str, source: str) -> tuple[int, int]:
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        raise CredError(f"{source}: '{what}' must be [row, col] with two integers")
    return int(value[0]), int(value[1])
