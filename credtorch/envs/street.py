"""The street-routing domain on OpenStreetMap graphs (paper, Sec. V-A "OpenStreetMap Navigation").

Graphs follow osmnx's conventions: a directed ``MultiDiGraph`` as ``osmnx.save_graphml`` writes it, edge
attributes ``length`` [m] and ``travel_time`` [s], optional node attribute ``elevation`` [m] and node
coordinates ``x``, ``y`` (lon, lat). States are nodes; the actions at a node are its outgoing edges, so
parallel edges are separate actions and the planner takes whichever is best for the weights.

Features of a directed edge ``u -> v``, in this order: ``length``, ``travel_time``,
``ascent = max(0, elevation(v) - elevation(u))`` (0 without elevations). A signed elevation sum would
telescope to ``elevation(goal) - elevation(start)`` on every route and could never be learned from route
choice; ascent can. An edge may carry ``elevation_change`` (signed, ``v`` minus ``u``) instead of node
elevations, as the synthetic training network does.

Feature scale: the planner and the preference model see each feature divided by a per-map
scale, ``features[s, a, k] = raw_k(edge) / scale_k`` (``feature_scale`` in the MDP's meta; ``cred plan
--json`` prints it, and multiplying back gives metres, seconds and metres of ascent). Every feature is put
on one common footing, an edge mean of about 3 (:data:`TRAINING_FEATURE_UNIT`), so that a weight means
"per typical street" for each feature and on every map:

* the training network and every network designed from it (raw means 3 m, 3.5 s and 0.25 m: length
  U[1, 5], travel time U[2, 5], ascent max(0, U[-1, 1])) use :data:`TRAINING_FEATURE_SCALE` = (1, 1,
  1/12): length and travel time keep the paper's units, ascent is counted in units of 1/12 m, so its edge
  mean is 3 like the others;
* a real map is expressed in the training network's units: ``scale_k = TRAINING_FEATURE_SCALE_k *
  mean_k(map) / TRAINING_FEATURE_MEAN_k``, ``mean_k(map)`` the mean of ``raw_k`` over its edges; a
  feature that is 0 on every edge (ascent without elevation) keeps scale 1.

Why ascent is rescaled (a poorly identified feature otherwise): in the paper's units ascent is an
order of magnitude smaller than length and time on the training network (a route's ascent about 1
against lengths and times of 10-30), so under a weight prior uniform in the unit ball the ascent weight
hardly changes which route a user prefers, and it is learned poorly (the errors measured in the paper's
units: CHANGELOG.md, 2026-12-25). Dividing a feature by a constant only re-parametrises the
linear reward ``w . Phi`` (the paper's model, Sec. III); what changes is that the unit-ball prior and the
simulated users' weights (K-Means centres of unit-ball draws) give every feature a comparable effect,
as feature normalisation does in APReL. In raw units, too, a weight learned on 1-5 m streets would meet
80 m streets, and length (tens of metres) would drown travel time (seconds). Simulated users answer on the
same scaled features.

Grade cap: an edge's rise is capped at ``MAX_GRADE * length`` (35 %, above San Francisco's
steepest streets, about 31.5 %): elevation rasters sampled at both ends of a short edge give grades up to
150 %, an artefact. Synthetic edges with ``elevation_change`` are not capped.

Start and goal when not given: the start is the node nearest the centroid of all node coordinates, the
goal the node farthest from it by shortest route length (ties: the smaller position in node order).

Feature sets (:data:`STREET_FEATURE_SETS`; ``StreetMap.to_mdp(feature_set=...)``): the default
``length-time-ascent`` above; ``ascent-descent``, the paper's own set (Sec. V-A: "distance, travel time,
and elevation changes (ascents/descents)"), adds ``descent = max(0, elevation(u) - elevation(v))`` under the
same grade cap; ``major-roads`` adds ``major_road``, the metres of the edge when it is a major road: OSM
``highway`` of class motorway, trunk or primary (or their ``_link``), or a speed of at least
:data:`MAJOR_ROAD_KPH` km/h (osmnx's ``speed_kph``), 0 otherwise, a proxy of the traffic a rider shares
the road with (OSM wiki, Key:highway: motorway, trunk and primary are a country's most important roads);
``ascent-descent-major`` has all five. A feature beyond the default three is put on the same footing of an
edge mean of 3 (:data:`FEATURE_UNITS`). The training network and the networks that read street
features (the graph VAE, the planner surrogate) know the default set only.

The training network ``street_3x3`` (:class:`StreetGrid`) is the paper's simplified network: a 3 x 3 grid
of 9 nodes and 12 two-way streets; street ``i`` has length ``U[1, 5]``, travel time ``U[2, 5]`` and signed
elevation change ``U[-1, 1]`` (ascent one way, its opposite the other way): 36 environment parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import torch

from credtorch.envs.mdp import TabularMDP
from credtorch.errors import CredError, reason

STREET_FEATURES: tuple[str, ...] = ("length", "travel_time", "ascent")
#: Largest rise per metre of edge length that an elevation raster may give an edge (see above).
MAX_GRADE = 0.35
#: Mean features of an edge of the training network's distribution: length U[1, 5], travel time U[2, 5],
#: ascent max(0, U[-1, 1]).
TRAINING_FEATURE_MEAN: tuple[float, ...] = (3.0, 3.5, 0.25)
#: The training network's own scale: the paper's units for length and travel time, ascent in 1/12 m, so
#: that every feature's edge mean is about :data:`TRAINING_FEATURE_UNIT` (module docstring).
TRAINING_FEATURE_SCALE: tuple[float, ...] = (1.0, 1.0, 1.0 / 12.0)
#: The common edge mean of every feature as the planner sees it on the training network (3, 3.5, 3).
TRAINING_FEATURE_UNIT: tuple[float, ...] = tuple(m / s for m, s in zip(TRAINING_FEATURE_MEAN, TRAINING_FEATURE_SCALE))


#: Speed from which an edge counts as a major road in the ``major_road`` feature (module docstring).
MAJOR_ROAD_KPH = 50.0
#: OSM ``highway`` classes of a major road (and their ``_link`` ramps).
MAJOR_ROAD_CLASSES: frozenset = frozenset({"motorway", "trunk", "primary"})
#: The edge mean each feature has as the planner sees it (:data:`TRAINING_FEATURE_UNIT` for the default
#: three; 3 for the others).
FEATURE_UNITS: dict[str, float] = {**dict(zip(STREET_FEATURES, TRAINING_FEATURE_UNIT)), "descent": 3.0,
                                   "major_road": 3.0}
#: The feature sets a street map compiles with (module docstring); the first is the default.
STREET_FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "length-time-ascent": STREET_FEATURES,
    "ascent-descent": STREET_FEATURES + ("descent",),
    "major-roads": STREET_FEATURES + ("major_road",),
    "ascent-descent-major": STREET_FEATURES + ("descent", "major_road"),
}


def map_feature_scale(features: np.ndarray, valid: np.ndarray,
                      names: "tuple[str, ...]" = STREET_FEATURES) -> np.ndarray:
    """``mean_k(map) / unit_k`` of each raw feature over the valid moves (1 where the feature is 0
    everywhere), so that each scaled feature's edge mean is its :data:`FEATURE_UNITS` entry (for the default
    three, ``TRAINING_FEATURE_SCALE_k * mean_k(map) / TRAINING_FEATURE_MEAN_k``): ``[S, A, D]``, ``[S, A]``
    -> ``[D]``; ``names`` the ``D`` features."""
    mean = features[valid].mean(axis=0) if valid.any() else np.zeros(features.shape[-1])
    return np.where(mean > 0, mean / np.asarray([FEATURE_UNITS[n] for n in names]), 1.0)


@dataclass(frozen=True, eq=False)
class StreetMap:
    """A directed street graph with a start and a goal node (node ids as in the graph)."""

    name: str
    graph: nx.MultiDiGraph
    start: Any = None
    goal: Any = None

    def __post_init__(self) -> None:
        G = self.graph
        if G.number_of_nodes() < 2:
            raise CredError(f"{self.name}: a street map needs at least two nodes")
        if not G.is_directed():
            raise CredError(f"{self.name}: the street graph must be directed")
        have_elev = [("elevation" in d) for _, d in G.nodes(data=True)]
        if any(have_elev) and not all(have_elev):
            missing = next(n for n, d in G.nodes(data=True) if "elevation" not in d)
            raise CredError(f"{self.name}: node {missing} has no elevation while others have one")
        for u, v, k, d in G.edges(keys=True, data=True):
            for attr in ("length", "travel_time"):
                if attr not in d:
                    raise CredError(f"{self.name}: edge {u} -> {v} has no '{attr}' attribute")
                try:
                    x = float(d[attr])
                except (TypeError, ValueError):
                    raise CredError(f"{self.name}: edge {u} -> {v} has a non-numeric {attr} "
                                    f"{d[attr]!r}") from None
                if not math.isfinite(x) or x < 0:
                    raise CredError(f"{self.name}: edge {u} -> {v} has {attr} {x}: it must be finite "
                                    f"and non-negative")
        start = self.start if self.start is not None else default_start(G)
        goal = self.goal if self.goal is not None else default_goal(G, start)
        for what, n in (("start", start), ("goal", goal)):
            if n not in G:
                raise CredError(f"{self.name}: {what} node {n!r} is not in the graph")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "goal", goal)

    def to_mdp(self, feature_scale: "tuple[float, ...] | None" = None,
               feature_set: str = "length-time-ascent") -> TabularMDP:
        """The MDP with the features of ``feature_set`` (:data:`STREET_FEATURE_SETS`) divided by
        ``feature_scale`` (default: this map's own, module docstring)."""
        if feature_set not in STREET_FEATURE_SETS:
            raise CredError(f"unknown street feature set {feature_set!r} (choose from "
                            f"{', '.join(STREET_FEATURE_SETS)})")
        names = STREET_FEATURE_SETS[feature_set]
        G = self.graph
        nodes = list(G.nodes)
        index = {n: i for i, n in enumerate(nodes)}
        out = [list(G.out_edges(n, keys=True, data=True)) for n in nodes]
        S, A, D = len(nodes), max(1, max(len(o) for o in out)), len(names)
        next_state = np.repeat(np.arange(S)[:, None], A, axis=1)
        valid = np.zeros((S, A), dtype=bool)
        features = np.zeros((S, A, D))
        for s, edges in enumerate(out):
            for a, (u, v, _k, d) in enumerate(edges):
                next_state[s, a] = index[v]
                valid[s, a] = True
                features[s, a] = [EDGE_FEATURES[n](G, u, v, d) for n in names]
        scale = (map_feature_scale(features, valid, names) if feature_scale is None
                 else np.asarray(feature_scale, dtype=np.float64))
        return TabularMDP(
            name=self.name, next_state=torch.from_numpy(next_state),
            features=torch.from_numpy(features / scale), valid=torch.from_numpy(valid),
            start=index[self.start], goal=index[self.goal], feature_names=names,
            state_labels=nodes, meta={"domain": "street", "feature_scale": [float(x) for x in scale]},
        )

    @classmethod
    def load(cls, path: str | Path, name: str | None = None, start: Any = None,
             goal: Any = None) -> "StreetMap":
        """Read an osmnx GraphML file; a missing or unreadable file is a :class:`CredError`."""
        path = Path(path)
        return cls(name=name or path.stem, graph=read_graphml(path), start=start, goal=goal)


def read_graphml(path: str | Path, what: str = "map file") -> nx.MultiDiGraph:
    """An osmnx GraphML file as a ``MultiDiGraph``; a missing or unreadable file is a one-line
    :class:`CredError` (``what`` names the file in it)."""
    path = Path(path)
    if not path.is_file():
        raise CredError(f"no such {what}: {path}")
    import osmnx as ox  # lazy: heavy package osmnx, imported only when used (only GraphML needs it)

    try:
        G = ox.load_graphml(path)
    except Exception as e:  # noqa: BLE001 - any parse failure is the file's fault
        raise CredError(f"{path}: not a readable GraphML street graph ({reason(e)})") from None
    return G if isinstance(G, nx.MultiDiGraph) else nx.MultiDiGraph(G)


def edge_ascent(G: nx.MultiDiGraph, u: Any, v: Any, data: dict) -> float:
    """``max(0, rise)`` of edge ``u -> v``: ``elevation_change`` if the edge has one, else node elevations,
    capped at ``MAX_GRADE * length`` (module docstring)."""
    cap = math.inf
    if "elevation_change" in data:
        rise = float(data["elevation_change"])
    elif "elevation" in G.nodes[u] and "elevation" in G.nodes[v]:
        rise = float(G.nodes[v]["elevation"]) - float(G.nodes[u]["elevation"])
        cap = MAX_GRADE * float(data["length"])
    else:
        rise = 0.0
    if not math.isfinite(rise):
        raise CredError(f"edge {u} -> {v} has a non-finite elevation change")
    return min(max(0.0, rise), cap)


def edge_descent(G: nx.MultiDiGraph, u: Any, v: Any, data: dict) -> float:
    """``max(0, fall)`` of edge ``u -> v``: :func:`edge_ascent` of the edge run the other way (the same
    source and grade cap)."""
    if "elevation_change" in data:
        data = {**data, "elevation_change": -float(data["elevation_change"])}
    return edge_ascent(G, v, u, data)


def edge_major_road(G: nx.MultiDiGraph, u: Any, v: Any, data: dict) -> float:
    """The edge's ``length`` when it is a major road (module docstring: OSM ``highway`` motorway, trunk or
    primary or their ``_link``, or ``speed_kph >= MAJOR_ROAD_KPH``), else 0. A ``highway`` may be a list
    (osmnx merges ways): major when any of its classes is."""
    hw = data.get("highway", "")
    classes = hw if isinstance(hw, (list, tuple)) else str(hw).strip("[]").replace("'", "").split(",")
    major = any(c.strip().removesuffix("_link") in MAJOR_ROAD_CLASSES for c in classes)
    try:
        major = major or float(data.get("speed_kph", 0.0)) >= MAJOR_ROAD_KPH
    except (TypeError, ValueError):
        pass
    return float(data["length"]) if major else 0.0


#: Each street feature of a directed edge ``u -> v`` with attributes ``data``: ``f(G, u, v, data) -> float``.
EDGE_FEATURES: dict = {
    "length": lambda G, u, v, d: float(d["length"]),
    "travel_time": lambda G, u, v, d: float(d["travel_time"]),
    "ascent": edge_ascent,
    "descent": edge_descent,
    "major_road": edge_major_road,
}


def default_start(G: nx.MultiDiGraph) -> Any:
    """The node nearest the centroid of the node coordinates (first node when there are none)."""
    nodes = list(G.nodes)
    try:
        xy = np.array([[float(G.nodes[n]["x"]), float(G.nodes[n]["y"])] for n in nodes])
    except (KeyError, TypeError, ValueError):
        return nodes[0]
    d = ((xy - xy.mean(axis=0)) ** 2).sum(axis=1)
    return nodes[int(np.argmin(d))]


def default_goal(G: nx.MultiDiGraph, start: Any) -> Any:
    """The node farthest from ``start`` by shortest route length among those reachable from it."""
    if start not in G:
        return start
    dist = nx.single_source_dijkstra_path_length(G, start, weight="length")
    order = {n: i for i, n in enumerate(G.nodes)}
    return max(dist, key=lambda n: (dist[n], -order[n]))


# -- the synthetic training network ----------------------------------------------------------------
GRID_SIDE = 3
#: Streets of the 3 x 3 network as (u, v) node pairs, node id = row * 3 + col: horizontal, then vertical.
GRID_STREETS: tuple[tuple[int, int], ...] = tuple(
    [(r * 3 + c, r * 3 + c + 1) for r in range(3) for c in range(2)]
    + [(r * 3 + c, (r + 1) * 3 + c) for r in range(2) for c in range(3)]
)
#: Bounds of each street's (length, travel_time, elevation_change), as in the paper.
STREET_PARAM_LOW = (1.0, 2.0, -1.0)
STREET_PARAM_HIGH = (5.0, 5.0, 1.0)


@dataclass(frozen=True, eq=False)
class StreetGrid:
    """The 3 x 3 training network. ``params`` has shape ``[12, 3]``: per street (length in metres, travel
    time in seconds, elevation change in metres from the lower- to the higher-numbered node), the units of
    the real maps (the paper's test ranges, [0.9, 405] and [0.1, 291], are metres and seconds). Start node 0,
    goal node 8. It has no coordinates: :func:`credtorch.apps.viz.to_scale_positions` draws it to scale."""

    name: str
    params: np.ndarray
    start: int = 0
    goal: int = 8

    def __post_init__(self) -> None:
        p = np.asarray(self.params, dtype=np.float64).reshape(len(GRID_STREETS), 3)
        if not np.isfinite(p).all() or (p[:, :2] < 0).any():
            raise CredError(f"{self.name}: street lengths and travel times must be finite and >= 0")
        object.__setattr__(self, "params", p)

    @classmethod
    def bounds(cls) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the flattened 36 parameters. Shapes ``[36]``, ``[36]``."""
        n = len(GRID_STREETS)
        return np.tile(STREET_PARAM_LOW, n), np.tile(STREET_PARAM_HIGH, n)

    @classmethod
    def sample(cls, rng: np.random.Generator, name: str = "street_3x3") -> "StreetGrid":
        lo, hi = cls.bounds()
        return cls(name=name, params=rng.uniform(lo, hi))

    def to_graph(self) -> nx.MultiDiGraph:
        G = nx.MultiDiGraph(name=self.name)
        for n in range(GRID_SIDE * GRID_SIDE):
            r, c = divmod(n, GRID_SIDE)
            G.add_node(n, x=float(c), y=float(GRID_SIDE - 1 - r))
        for (u, v), (length, tt, rise) in zip(GRID_STREETS, self.params):
            G.add_edge(u, v, length=length, travel_time=tt, elevation_change=rise)
            G.add_edge(v, u, length=length, travel_time=tt, elevation_change=-rise)
        return G

    def to_mdp(self) -> TabularMDP:
        mdp = StreetMap(self.name, self.to_graph(), start=self.start, goal=self.goal).to_mdp(
            feature_scale=TRAINING_FEATURE_SCALE)
        mdp.meta["domain"] = "street"
        mdp.meta["street_params"] = self.params.ravel().tolist()
        return mdp
