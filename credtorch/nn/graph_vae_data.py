"""The graph VAE's data (:mod:`credtorch.nn.graph_vae`): pieces of real street networks around a node,
canonical in node order (:class:`StreetPiece`, :func:`canonical_piece`), drawn from Helsinki's train and
held-out sectors (:func:`sample_pieces`) or from San Francisco (:func:`sf_pieces`), the normalisation a
configuration records (:func:`normalisation`) and the statistics that compare pieces
(:func:`piece_statistics`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import networkx as nx
import numpy as np

from credtorch.envs import osm_build, osm_maps
from credtorch.envs.street import MAX_GRADE, TRAINING_FEATURE_UNIT
from credtorch.errors import CredError
from credtorch.nn.meta_policy_data import HOLDOUT_M, _test_center, _xy, add_random_terrain, extract_graph

#: Angles (degrees, counter-clockwise from east, around the bundled helsinki map's centre) of the
#: validation sector: a piece wholly inside it is a validation piece, wholly outside it a training piece.
VAL_SECTOR_DEG: tuple[float, float] = (200.0, 280.0)

#: Node elevations of a piece come from a random terrain over the nodes within this distance (m, straight
#: line) of its centre (module docstring).
TERRAIN_CONTEXT_M = 400.0


#: Pieces are cut within this route length (m) of their centre at most.
MAX_PIECE_RADIUS_M = 400.0


# -- data ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StreetPiece:
    """A two-way street network of ``n`` nodes in canonical order (node 0 the start), float64.

    Shapes:
        xy: ``[n, 2]`` metres relative to node 0 (rotated / mirrored in sampled pieces).
        elevation: ``[n]`` metres relative to node 0.
        pairs: ``[m, 2]`` long, the edges as node pairs ``i < j``, sorted.
        length: ``[m]`` metres; travel_time: ``[m]`` seconds.

    ``node_ids``: the source graph's id of each node (empty for a decoded piece); ``source``: where it
    was cut.
    """

    xy: np.ndarray
    elevation: np.ndarray
    pairs: np.ndarray
    length: np.ndarray
    travel_time: np.ndarray
    source: str = ""
    node_ids: tuple = ()

    @property
    def num_nodes(self) -> int:
        return int(self.xy.shape[0])

    def to_graph(self, name: str = "street_piece") -> nx.MultiDiGraph:
        """Both directions of every edge, with ``length``, ``travel_time`` and the signed
        ``elevation_change = elevation[v] - elevation[u]``; nodes ``0 .. n-1`` with ``x``, ``y`` (metres)
        and ``elevation``."""
        G = nx.MultiDiGraph(name=name)
        for i in range(self.num_nodes):
            G.add_node(i, x=float(self.xy[i, 0]), y=float(self.xy[i, 1]), elevation=float(self.elevation[i]))
        for (i, j), length, tt in zip(self.pairs.tolist(), self.length.tolist(), self.travel_time.tolist()):
            for u, v in ((i, j), (j, i)):
                G.add_edge(u, v, length=float(length), travel_time=float(tt),
                           elevation_change=elevation_change(self.elevation, u, v))
        return G


def elevation_change(elevation: np.ndarray, u: int, v: int) -> float:
    """The signed elevation change of edge ``u -> v``: ``elevation[v] - elevation[u]`` (so it sums to 0
    around every loop)."""
    return float(elevation[v]) - float(elevation[u])


def canonical_piece(G: nx.MultiDiGraph, center: Any, elevation: dict[Any, float], xy: dict[Any, np.ndarray],
                    source: str = "") -> StreetPiece:
    """The two-way piece of ``G`` (all its nodes) in canonical order from ``center`` (module docstring).
    ``elevation`` and ``xy`` (metres, any origin) give each node's position."""
    best: dict[tuple[Any, Any], tuple[float, float]] = {}
    for u, v, d in G.edges(data=True):
        if u == v:
            continue
        key = (u, v) if u < v else (v, u)
        cand = (float(d["length"]), float(d["travel_time"]))
        if key not in best or cand < best[key]:
            best[key] = cand
    U = nx.Graph()
    U.add_nodes_from(G.nodes)
    for (u, v), (length, _tt) in best.items():
        U.add_edge(u, v, length=length)
    hops = nx.single_source_shortest_path_length(U, center)
    route = nx.single_source_dijkstra_path_length(U, center, weight="length")
    order = sorted(hops, key=lambda n: (hops[n], route[n], n))  # the centre's component only
    index = {n: i for i, n in enumerate(order)}
    rows = sorted((min(index[u], index[v]), max(index[u], index[v]), length, tt)
                  for (u, v), (length, tt) in best.items() if u in index and v in index)
    origin = np.asarray(xy[center], dtype=np.float64)
    return StreetPiece(
        xy=np.stack([np.asarray(xy[n], dtype=np.float64) - origin for n in order]),
        elevation=np.array([float(elevation[n]) - float(elevation[center]) for n in order]),
        pairs=np.array([[r[0], r[1]] for r in rows], dtype=np.int64).reshape(-1, 2),
        length=np.array([r[2] for r in rows], dtype=np.float64),
        travel_time=np.array([r[3] for r in rows], dtype=np.float64),
        source=source, node_ids=tuple(order),
    )


@lru_cache(maxsize=1)
def _helsinki() -> tuple[nx.MultiDiGraph, list[Any], np.ndarray, dict[Any, int]]:
    """The Helsinki extract, its nodes (sorted), their positions ``[n, 2]`` in metres relative to the
    bundled helsinki test map's centre, and node -> row."""
    G = extract_graph("helsinki")
    nodes = sorted(G.nodes)
    center = _test_center(G)
    xy = np.stack([_xy(G, n) - center for n in nodes])  # [n, 2]
    return G, nodes, xy, {n: i for i, n in enumerate(nodes)}


def _in_val_sector(xy: np.ndarray) -> np.ndarray:
    """Whether each position ``[n, 2]`` (relative to the test map's centre) lies in the validation sector."""
    angle = np.degrees(np.arctan2(xy[:, 1], xy[:, 0])) % 360.0
    lo, hi = VAL_SECTOR_DEG
    return (angle >= lo) & (angle < hi)


def sample_pieces(n: int, rng: np.random.Generator, split: str = "train", max_nodes: int = 12,
                  min_nodes: int = 6) -> list[StreetPiece]:
    """``n`` random pieces of the Helsinki extract of ``split`` (``"train"`` or ``"val"``, module
    docstring), each with ``min_nodes`` to ``max_nodes`` nodes, random terrain, rotation and mirroring."""
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    G, nodes, xy, row = _helsinki()
    far = np.linalg.norm(xy, axis=1) >= HOLDOUT_M
    in_val = _in_val_sector(xy)
    allowed = far & (in_val if split == "val" else ~in_val)  # [n_nodes] bool
    centers = [nodes[i] for i in np.flatnonzero(allowed)]
    out: list[StreetPiece] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > 200 * n + 1000:
            raise CredError(f"could not cut {n} {split} pieces of {min_nodes}-{max_nodes} nodes from the "
                            f"Helsinki extract")
        c = centers[int(rng.integers(len(centers)))]
        k = int(rng.integers(min_nodes, max_nodes + 1))
        dist = nx.single_source_dijkstra_path_length(G, c, cutoff=MAX_PIECE_RADIUS_M, weight="length")
        if len(dist) < k:
            continue
        radius = sorted(dist.values())[k - 1]
        H = osm_build.cut_graph(G, c, radius)
        if H is None or not min_nodes <= H.number_of_nodes() <= max_nodes:
            continue
        rows = [row[m] for m in H.nodes]
        if not allowed[rows].all():
            continue  # near the test map, or straddling the validation sector's edge
        # random terrain over the centre's surroundings (module docstring)
        near = np.flatnonzero(np.linalg.norm(xy - xy[row[c]], axis=1) <= TERRAIN_CONTEXT_M)
        context = nx.Graph()
        context.add_nodes_from((nodes[i], {"x": G.nodes[nodes[i]]["x"], "y": G.nodes[nodes[i]]["y"]})
                               for i in near)
        add_random_terrain(context, rng)
        elev = {m: context.nodes[m]["elevation"] for m in H.nodes}
        phi = rng.uniform(0.0, 2.0 * np.pi)
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        if rng.random() < 0.5:
            rot = rot @ np.diag([1.0, -1.0])
        pos = {m: rot @ xy[row[m]] for m in H.nodes}
        piece = canonical_piece(H, c, elev, pos, source=f"helsinki:{c}")
        if piece.num_nodes >= min_nodes and len(piece.pairs):
            out.append(piece)
    return out


def sf_pieces(n: int, rng: np.random.Generator, max_nodes: int = 12, min_nodes: int = 6,
              shared_dir: str | Path | None = None) -> list[StreetPiece]:
    """``n`` random pieces of downtown San Francisco with its real elevations (floored at 0 m as the
    bundled pieces are), for evaluation only (module docstring: they overlap the sf test maps). A
    :class:`CredError` when the shared data is absent."""
    G = nx.MultiDiGraph(osm_maps.load_san_francisco(shared_dir))
    osm_maps.floor_elevations(G)
    nodes = sorted(G.nodes)
    pos = {m: _xy(G, m) for m in nodes}
    elev = {m: float(G.nodes[m]["elevation"]) for m in nodes}
    out: list[StreetPiece] = []
    for _ in range(200 * n + 1000):
        if len(out) >= n:
            break
        c = nodes[int(rng.integers(len(nodes)))]
        k = int(rng.integers(min_nodes, max_nodes + 1))
        dist = nx.single_source_dijkstra_path_length(G, c, weight="length")
        if len(dist) < k:
            continue
        H = osm_build.cut_graph(G, c, sorted(dist.values())[k - 1])
        if H is None or not min_nodes <= H.number_of_nodes() <= max_nodes:
            continue
        out.append(canonical_piece(H, c, elev, pos, source=f"san_francisco:{c}"))
    return out


def normalisation(pieces: Sequence[StreetPiece]) -> dict[str, Any]:
    """The :class:`GraphVAEConfig` normalisation fields from training pieces (see its docstring)."""
    xy = np.concatenate([p.xy[1:] for p in pieces])
    el = np.concatenate([p.elevation[1:] for p in pieces])
    ll = np.log(np.concatenate([p.length for p in pieces]).clip(min=1e-3))
    lt = np.log(np.concatenate([p.travel_time for p in pieces]).clip(min=1e-3))
    # mean features over the directed edges (both directions of each pair): ascent = max(0, change)
    mean_length = float(np.concatenate([p.length for p in pieces]).mean())
    mean_tt = float(np.concatenate([p.travel_time for p in pieces]).mean())
    rises = np.concatenate([np.abs(p.elevation[p.pairs[:, 1]] - p.elevation[p.pairs[:, 0]]) for p in pieces])
    mean_ascent = float(rises.mean()) / 2.0  # one direction climbs |change|, the other 0
    means = np.array([mean_length, mean_tt, mean_ascent])
    return {
        "xy_scale_m": float(np.sqrt((xy ** 2).mean())),
        "elev_scale_m": float(max(np.sqrt((el ** 2).mean()), 1e-3)),
        "log_length": (float(ll.mean()), float(ll.std())),
        "log_travel_time": (float(lt.mean()), float(lt.std())),
        "log_length_range": (float(ll.min()), float(ll.max())),
        "log_travel_time_range": (float(lt.min()), float(lt.max())),
        "feature_scale": tuple(float(x) for x in means / np.asarray(TRAINING_FEATURE_UNIT)),
    }


# -- statistics of pieces --------------------------------------------------------------------------------
def piece_statistics(pieces: Sequence[StreetPiece]) -> dict[str, float]:
    """Means over pieces of simple street-network statistics, to compare decoded samples with real pieces."""
    nodes = np.array([p.num_nodes for p in pieces], dtype=np.float64)
    edges = np.array([len(p.pairs) for p in pieces], dtype=np.float64)
    length = np.concatenate([p.length for p in pieces])
    tt = np.concatenate([p.travel_time for p in pieces])
    grade = np.concatenate([np.abs(p.elevation[p.pairs[:, 1]] - p.elevation[p.pairs[:, 0]]) / p.length.clip(1e-6)
                            for p in pieces])
    relief = np.array([p.elevation.max() - p.elevation.min() for p in pieces])
    return {
        "nodes": float(nodes.mean()),
        "edges": float(edges.mean()),
        "mean_degree": float((2 * edges / nodes).mean()),
        "loops_per_map": float((edges - nodes + 1).mean()),  # independent cycles of a connected graph
        "mean_edge_length_m": float(length.mean()),
        "median_edge_length_m": float(np.median(length)),
        "mean_travel_time_s": float(tt.mean()),
        "mean_speed_kph": float((length / tt).mean() * 3.6),
        "mean_abs_grade": float(np.minimum(grade, MAX_GRADE).mean()),
        "mean_relief_m": float(relief.mean()),
    }
