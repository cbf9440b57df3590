"""Street maps from any OSM data (``cred maps build``, :mod:`credtorch.apps.maps_build`): the way filters
of osmnx's network types, readers of OSM XML and GraphML, the cut at a point and node elevations from a
GeoTIFF raster. The bundled maps' own rules (speeds, the cut, canonical order) are those of
:mod:`credtorch.envs.osm_build`, which these stages reuse.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Iterable

import networkx as nx
import numpy as np

from credtorch.envs.osm_build import CENTER_CANDIDATES, NETWORKS, _present, check_radius, cut_graph
from credtorch.envs.street import read_graphml
from credtorch.errors import CredError, reason


def network_filter(osmnx_type: str) -> tuple[tuple[str, str, str], ...]:
    """osmnx's way filter of network type ``osmnx_type`` (the Overpass QL that ``osmnx.graph_from_point``
    would download with, ``osmnx._overpass._get_network_filter``) as rules ``(key, op, pattern)``: op
    ``""`` (the tag must be present), ``"~"`` (its value must match the regular expression ``pattern``) or
    ``"!~"`` (it must be absent or not match). Overpass matches a regular expression anywhere in the value,
    as :func:`re.search` does."""
    from osmnx import _overpass  # lazy: heavy package osmnx, imported only when used

    try:
        text = _overpass._get_network_filter(osmnx_type)
    except ValueError:
        raise CredError(f"unknown osmnx network type {osmnx_type!r}") from None
    pattern = re.compile(r'\["([^"]+)"(?:(!?~)"([^"]*)")?\]')
    rules, end = [], 0
    for m in pattern.finditer(text):
        if m.start() != end:
            break
        rules.append((m.group(1), m.group(2) or "", m.group(3) or ""))
        end = m.end()
    if end != len(text.strip()) or not rules:  # osmnx changed its filter syntax: fail loudly, never silently
        raise RuntimeError(f"cannot read osmnx's {osmnx_type!r} network filter: {text!r}")
    return tuple(rules)


def way_passes(data: dict, rules: Iterable[tuple[str, str, str]]) -> bool:
    """Whether an edge's tags ``data`` pass every rule of :func:`network_filter`. An edge merged from
    several ways holds a list of their values: it passes a ``"~"`` rule when every value matches and a
    ``"!~"`` rule when none does (every merged way passes)."""
    for key, op, pat in rules:
        value = data.get(key)
        values = [str(v) for v in (value if isinstance(value, (list, tuple, set)) else [value]) if _present(v)]
        if op == "":
            if not values:
                return False
        elif op == "~":
            if not values or not all(re.search(pat, v) for v in values):
                return False
        elif any(re.search(pat, v) for v in values):
            return False
    return True


def filter_network(G: nx.MultiDiGraph, osmnx_type: str) -> nx.MultiDiGraph:
    """In place: remove the edges of ``G`` whose tags fail osmnx's filter of ``osmnx_type``
    (:func:`way_passes`), then the nodes left without an edge. Returns ``G``."""
    rules = network_filter(osmnx_type)
    G.remove_edges_from([(u, v, k) for u, v, k, d in G.edges(keys=True, data=True) if not way_passes(d, rules)])
    G.remove_nodes_from([n for n in list(G.nodes) if G.degree(n) == 0])
    return G


def two_way(G: nx.MultiDiGraph) -> nx.MultiDiGraph:
    """In place: every edge with ``oneway`` true gets its reverse (``reversed`` flipped, ``geometry``
    reversed), and ``oneway`` becomes false on both: a walking network, which osmnx builds bidirectional
    (``osmnx.settings.bidirectional_network_types``). Returns ``G``."""
    add = []
    for u, v, _k, d in G.edges(keys=True, data=True):
        if d.get("oneway") in (True, "True", "true", 1):
            d["oneway"] = False
            back = dict(d, reversed=not bool(d.get("reversed", False)))
            if "geometry" in d and hasattr(d["geometry"], "reverse"):
                back["geometry"] = d["geometry"].reverse()
            add.append((v, u, back))
    for v, u, back in add:
        G.add_edge(v, u, **back)
    return G


def read_osm_xml_graph(path: str | Path, network: str = "all") -> nx.MultiDiGraph:
    """The unsimplified street network of an OSM XML file (API 0.6, as ``osmnx.graph_from_xml`` reads it):
    ``graph_from_xml(path, bidirectional=<walk>, simplify=False, retain_all=True)``, every way kept whole
    with osmnx's node and edge attributes and great-circle edge lengths [m], then the ways that osmnx's
    network type :data:`NETWORKS` ``[network]`` would not have downloaded removed (:func:`filter_network`;
    the tags it needs are read for it and dropped after). ``network``: a key of :data:`NETWORKS`."""
    import osmnx as ox  # lazy: heavy package osmnx, imported only when used

    _pyrosm_type, osmnx_type, both_ways = network_spec(network)
    path = Path(path)
    if not path.is_file():
        raise CredError(f"no such OSM XML file: {path}")
    rules = network_filter(osmnx_type)
    keep = list(ox.settings.useful_tags_way)
    extra = sorted({key for key, _, _ in rules} - set(keep))
    ox.settings.useful_tags_way = keep + extra
    try:
        G = ox.graph_from_xml(path, bidirectional=both_ways, simplify=False, retain_all=True)
    except Exception as e:  # noqa: BLE001 - any parse failure is the file's fault
        raise CredError(f"{path}: not a readable OSM XML file ({reason(e)})") from None
    finally:
        ox.settings.useful_tags_way = keep
    G = filter_network(G, osmnx_type)
    for _, _, d in G.edges(data=True):
        for key in extra:
            d.pop(key, None)
        d["length"] = float(d["length"])
    if G.number_of_edges() == 0:
        raise CredError(f"{path}: no ways of the {network} street network in the file")
    return G


def read_graphml_network(path: str | Path, network: str = "all") -> tuple[nx.MultiDiGraph, bool]:
    """A street network from an osmnx GraphML file, and whether osmnx simplified it already (its graph
    attribute ``simplified``). It must be in longitude/latitude (EPSG:4326) with edge ``length`` [m]; edges
    failing osmnx's filter of :data:`NETWORKS` ``[network]`` are removed (:func:`filter_network`, on the tags
    the file has), and a walking network is made two-way (:func:`two_way`)."""
    import osmnx as ox  # lazy: heavy package osmnx, imported only when used

    _pyrosm_type, osmnx_type, both_ways = network_spec(network)

    path = Path(path)
    G = read_graphml(path, "GraphML file")
    crs = G.graph.get("crs", ox.settings.default_crs)
    try:
        projected = ox.projection.is_projected(crs)
    except Exception:  # noqa: BLE001 - an unknown CRS string
        raise CredError(f"{path}: unknown CRS {crs!r}") from None
    if projected:
        raise CredError(f"{path}: the graph is projected ({crs}); give one in longitude/latitude (EPSG:4326)")
    for n, d in G.nodes(data=True):
        if not all(isinstance(d.get(a), (int, float)) and math.isfinite(d[a]) for a in ("x", "y")):
            raise CredError(f"{path}: node {n} has no numeric 'x'/'y' coordinates")
    for u, v, d in G.edges(data=True):
        if not isinstance(d.get("length"), (int, float)) or not math.isfinite(d["length"]) or d["length"] < 0:
            raise CredError(f"{path}: edge {u} -> {v} has no numeric 'length'")
    G = filter_network(G, osmnx_type)
    if both_ways:
        two_way(G)
    if G.number_of_edges() == 0:
        raise CredError(f"{path}: no edges of the {network} street network in the graph")
    return G, bool(G.graph.get("simplified", False))


def network_spec(network: str) -> tuple[str, str, bool]:
    """``(pyrosm network type, osmnx network type, two-way)`` of ``cred maps build --network``
    (:data:`NETWORKS`); a :class:`CredError` for an unknown one."""
    if network not in NETWORKS:
        raise CredError(f"unknown network {network!r} (known: {', '.join(NETWORKS)})")
    return NETWORKS[network]


def data_bounds(G: nx.MultiDiGraph) -> tuple[float, float, float, float]:
    """``(lon_min, lat_min, lon_max, lat_max)`` of the node coordinates of ``G``."""
    xs = [float(d["x"]) for _, d in G.nodes(data=True)]
    ys = [float(d["y"]) for _, d in G.nodes(data=True)]
    return min(xs), min(ys), max(xs), max(ys)


def nodes_by_distance(G: nx.MultiDiGraph, lat: float, lon: float) -> tuple[list[Any], np.ndarray]:
    """The nodes of ``G`` by great-circle distance [m] from ``(lat, lon)`` (``osmnx.distance.great_circle``),
    nearest first, ties by node id, and those distances. Shapes ``[N]``, ``[N]``."""
    import osmnx as ox  # lazy: heavy package osmnx, imported only when used

    nodes = sorted(G.nodes)
    ys = np.array([float(G.nodes[n]["y"]) for n in nodes])
    xs = np.array([float(G.nodes[n]["x"]) for n in nodes])
    d = np.asarray(ox.distance.great_circle(lat, lon, ys, xs), dtype=np.float64)
    order = np.argsort(d, kind="stable")  # stable: equal distances keep id order
    return [nodes[i] for i in order], d[order]


def cut_at_point(G: nx.MultiDiGraph, lat: float, lon: float, radius_m: float,
                 candidates: int = CENTER_CANDIDATES) -> tuple[Any, nx.MultiDiGraph]:
    """The center node and the map of a given point (``cred maps build --center``), in place of step 5:
    the point must lie in the bounding box of the nodes (:func:`data_bounds`); of its ``candidates``
    nearest nodes within ``radius_m`` of it (:func:`nodes_by_distance`), the nearest whose map
    (:func:`cut_graph`: steps 6-7) contains it and has at least two nodes. A point on the node of a map cut
    by :func:`build_pbf_graph` gives that node and the same map."""
    radius_m = check_radius(radius_m)
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise CredError(f"the center must be finite numbers, got {lat}, {lon}")
    x0, y0, x1, y1 = data_bounds(G)
    if not (y0 <= lat <= y1 and x0 <= lon <= x1):
        raise CredError(f"the center {lat:g},{lon:g} is outside the data (lat {y0:.6f} to {y1:.6f}, "
                        f"lon {x0:.6f} to {x1:.6f})")
    order, dist = nodes_by_distance(G, lat, lon)
    if dist[0] > radius_m:
        raise CredError(f"the nearest street node is {dist[0]:.0f} m from the center {lat:g},{lon:g}, "
                        f"farther than the radius {radius_m:g} m")
    for node, d in zip(order[:max(1, int(candidates))], dist):
        if d > radius_m:
            break
        H = cut_graph(G, node, radius_m)
        if H is not None and H.number_of_nodes() >= 2:
            return node, H
    raise CredError(f"a radius of {radius_m:g} m around {lat:g},{lon:g} leaves fewer than two nodes that "
                    f"can reach each other: use a larger --radius")


def raster_elevations(G: nx.MultiDiGraph, raster_path: str | Path, band: int = 1) -> dict[Any, float]:
    """Node elevations [m] from a raster (a GeoTIFF of heights in metres): the value of the cell that
    holds each node, as ``osmnx.elevation.add_node_elevations_raster`` samples it (``rasterio``'s
    ``DatasetReader.sample``), for the nodes the raster covers: inside its extent, on a cell that is not
    nodata, with a finite value. Node coordinates (EPSG:4326) are transformed to the raster's CRS when it
    has another. Returns ``{node: elevation}`` for the covered nodes only (osmnx's function would give
    nodes outside the extent of a raster without a nodata value 0 m, and assumes the graph's CRS)."""
    try:
        import rasterio  # lazy: heavy package rasterio, imported only when used
        import rasterio.transform  # lazy: heavy package rasterio, imported only when used
        import rasterio.warp  # lazy: heavy package rasterio, imported only when used
    except ImportError:
        raise CredError("elevation from a raster needs the package rasterio: pip install rasterio") from None

    raster_path = Path(raster_path)
    if not raster_path.is_file():
        raise CredError(f"no such elevation raster: {raster_path}")
    try:
        src = rasterio.open(raster_path)
    except Exception as e:  # noqa: BLE001 - any open failure is the file's fault
        raise CredError(f"{raster_path}: not a readable raster ({reason(e)})") from None
    with src:
        if src.crs is None:
            raise CredError(f"{raster_path}: the raster has no coordinate reference system")
        if not 1 <= band <= src.count:
            raise CredError(f"{raster_path}: no band {band} (the raster has {src.count})")
        nodes = list(G.nodes)
        xs = [float(G.nodes[n]["x"]) for n in nodes]
        ys = [float(G.nodes[n]["y"]) for n in nodes]
        if src.crs.to_epsg() != 4326:
            xs, ys = rasterio.warp.transform("EPSG:4326", src.crs, xs, ys)
        rows, cols = rasterio.transform.rowcol(src.transform, xs, ys)
        inside = [i for i, (r, c) in enumerate(zip(np.atleast_1d(rows), np.atleast_1d(cols)))
                  if 0 <= r < src.height and 0 <= c < src.width]
        out: dict[Any, float] = {}
        try:
            values = list(src.sample([(xs[i], ys[i]) for i in inside], indexes=band, masked=True))
        except Exception as e:  # noqa: BLE001 - a corrupt raster body
            raise CredError(f"{raster_path}: cannot read the raster ({reason(e)})") from None
        for i, v in zip(inside, values):
            if np.ma.is_masked(v):
                continue
            e = float(np.asarray(v).reshape(-1)[0])
            if math.isfinite(e):
                out[nodes[i]] = e
    return out


def raster_bounds_text(raster_path: str | Path) -> str:
    """The extent of a raster in its own CRS, for messages: ``"x a to b, y c to d (CRS)"``."""
    import rasterio  # lazy: heavy package rasterio, imported only when used

    with rasterio.open(raster_path) as src:
        b = src.bounds
        return f"x {b.left:.6f} to {b.right:.6f}, y {b.bottom:.6f} to {b.top:.6f} ({src.crs})"
