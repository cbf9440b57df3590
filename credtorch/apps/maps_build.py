"""``cred maps build``: a street map from any OpenStreetMap data, with elevation from a raster.

    cred maps build (--pbf FILE | --osm FILE | --graphml FILE) --center LAT,LON --radius M
                    [--dem RASTER.tif] [--network all|drive|walk] --out FILE.graphml

The map is made by the rules of the bundled maps (:mod:`credtorch.envs.osm_build`, whose docstring gives
each step), so that ``cred plan``, ``cred run`` and ``cred ask`` treat it as they treat ``helsinki``:

1. The street network of the source (:func:`read_network`), unsimplified where the source is raw:

   - ``--pbf``: an OSM PBF extract read by pyrosm (``osm_build.read_pbf_graph``, steps 1-2 of the bundled
     maps), as pyrosm's network type of ``--network`` (:data:`osm_build.NETWORKS`: ``all`` is the
     bundled maps' ``all_public``; ``drive`` pyrosm's ``driving``; ``walk`` its ``walking``, every way
     two-way).
   - ``--osm``: OSM XML (``osm_sources.read_osm_xml_graph``: ``osmnx.graph_from_xml``), keeping the ways
     that osmnx's network type of ``--network`` selects (``all_public``, ``drive``, ``walk``: the Overpass
     filter osmnx would have downloaded with, applied to the ways' tags).
   - ``--graphml``: an osmnx GraphML graph (``osm_sources.read_graphml_network``), as it is (simplified or
     not, its own edge lengths), with the same osmnx filter on the tags it has.

2. Simplification (unless osmnx simplified the graph already), ``street_count``, speeds and travel times
   on the whole network: steps 3-4 of the bundled maps (``osm_build.prepare_network``; every way at the
   speed of its own traffic, ``osm_build.WAY_SPEEDS_KPH``; a GraphML file's own speeds are replaced).
3. The map: the street node nearest ``--center`` (great circle), and the largest strongly connected
   component of the nodes within ``--radius`` metres of route length from it (steps 6-7,
   ``osm_sources.cut_at_point``). The center must lie inside the bounding box of the data, and the map must
   have at least two nodes. Start and goal are then those every street map gets
   (:class:`credtorch.envs.street.StreetMap`): the node nearest the centroid, and the node farthest from
   it by route length.
4. Elevation, where ``--dem`` names a raster (a GeoTIFF of heights in metres, any CRS): each node gets the
   value of the raster cell that holds it (``osm_sources.raster_elevations``; osmnx's
   ``add_node_elevations_raster`` takes the same cell). Every node of the map must be covered (inside the
   raster, not on a nodata cell): otherwise the build stops and names how many are not, unless
   ``--drop-uncovered``, which removes the uncovered nodes from the network before step 3 (as the bundled
   San Francisco graph was made). Without ``--dem``, a GraphML file's own node elevations are kept when
   every node of the map has one.
5. The raster-artefact rule of the bundled San Francisco maps (``osm_maps.floor_elevations``): node
   elevations below ``--elevation-floor`` (default ``osm_build.ELEVATION_FLOOR_M``, 0 m: rasters give
   values below sea level over water) are set to it (``none`` keeps them), then edge ``grade`` and
   ``grade_abs`` are computed from the node elevations. The 35 % cap on an edge's rise is applied where
   every street map is read (:mod:`credtorch.envs.street`).
6. Canonical order (step 8, byte-identical output for the same input), graph attributes ``source``,
   ``network_type``, ``center_node``, ``network_radius_m``, ``center_point`` (the ``LAT,LON`` asked for)
   and, with elevation, ``elevation_source`` and ``elevation_floor_m``; written atomically
   (:func:`credtorch.safeio.write_atomic`): a failed build leaves any earlier file as it was, and an
   existing ``--out`` is replaced only with ``--force``.

Every input error (a missing or unreadable file, a center outside the data, a radius that leaves fewer
than two nodes, a raster that does not cover the map, a bad ``--center``, a radius that is not positive,
an ``--out`` that is not ``.graphml`` or whose folder is missing) is a :class:`CredError`: one line, exit
status 2. Map data (c) OpenStreetMap contributors, ODbL 1.0.
"""

from __future__ import annotations

import locale
import math
import tempfile
from pathlib import Path
from typing import Any

import networkx as nx

from credtorch.envs import osm_build, osm_maps, osm_sources
from credtorch.envs.street import StreetMap
from credtorch.errors import CredError
from credtorch.safeio import write_atomic

#: The source options, each with the reader of :func:`read_network`.
SOURCES: tuple[str, ...] = ("pbf", "osm", "graphml")


def parse_center(text: str) -> tuple[float, float]:
    """``"LAT,LON"`` (degrees, WGS 84) -> ``(lat, lon)``; latitude in [-90, 90], longitude in [-180, 180]."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError:
        raise CredError(f"--center must be LAT,LON in degrees (for example 60.17,24.94), got {text!r}") from None
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise CredError(f"--center {text!r}: latitude must be in [-90, 90] and longitude in [-180, 180]")
    return lat, lon


def parse_floor(text: str | float | None) -> float | None:
    """``--elevation-floor``: metres, or ``"none"`` (no floor) -> ``None``."""
    if text is None or (isinstance(text, str) and text.strip().lower() == "none"):
        return None
    try:
        floor = float(text)
    except ValueError:
        raise CredError(f"--elevation-floor must be metres or 'none', got {text!r}") from None
    if not math.isfinite(floor):
        raise CredError(f"--elevation-floor must be finite metres or 'none', got {text!r}")
    return floor


def check_out(out: str | Path, force: bool = False) -> Path:
    """The ``--out`` path: it must end in ``.graphml``, its folder must exist, and an existing file is
    replaced only with ``force``."""
    out = Path(out)
    if out.suffix.lower() != ".graphml":
        raise CredError(f"--out must end in .graphml, got {out.name!r}")
    if not out.parent.is_dir():
        raise CredError(f"the folder {out.parent} of --out does not exist")
    if out.is_dir():
        raise CredError(f"--out {out} is a folder")
    if out.exists() and not force:
        raise CredError(f"{out} exists: pass --force to replace it")
    return out


def read_network(kind: str, path: str | Path, network: str = "all") -> tuple[nx.MultiDiGraph, bool, str, str]:
    """Step 1 of the module docstring: ``(G, simplified, network_type, reader)``: the street network of the
    ``kind`` source (one of :data:`SOURCES`) at ``path``, whether osmnx simplified it already, the network
    type it was read as and the reader for ``created_with`` (``"pyrosm X"`` or ``None``)."""
    pyrosm_type, osmnx_type, both_ways = osm_sources.network_spec(network)
    path = Path(path)
    if kind == "pbf":
        import pyrosm  # lazy: heavy package pyrosm, imported only when used

        if not path.is_file():
            raise CredError(f"no such OSM PBF file: {path}")
        G = osm_build.read_pbf_graph(path, pyrosm_type, oneway=not both_ways)
        return G, False, pyrosm_type, f"pyrosm {pyrosm.__version__}"
    if kind == "osm":
        return osm_sources.read_osm_xml_graph(path, network), False, osmnx_type, None
    if kind == "graphml":
        G, simplified = osm_sources.read_graphml_network(path, network)
        return G, simplified, osmnx_type, None
    raise CredError(f"unknown source {kind!r} (known: {', '.join(SOURCES)})")


def build_street_map(kind: str, path: str | Path, center: tuple[float, float], radius_m: float, *,
                     dem: str | Path | None = None, network: str = "all", drop_uncovered: bool = False,
                     elevation_floor: float | None = osm_build.ELEVATION_FLOOR_M,
                     candidates: int = osm_build.CENTER_CANDIDATES) -> nx.MultiDiGraph:
    """The street map of the module docstring (steps 1-6 but the writing), in canonical order.

    ``kind``/``path``: the source (:func:`read_network`); ``center``: ``(lat, lon)``; ``radius_m``: the
    network radius [m]; ``dem``: an elevation raster or ``None``; ``network``: a key of
    :data:`credtorch.envs.osm_build.NETWORKS`; ``drop_uncovered``: drop the nodes the raster does not cover
    instead of stopping; ``elevation_floor``: the artefact floor [m] or ``None``; ``candidates``: see
    :func:`credtorch.envs.osm_sources.cut_at_point`."""
    lat, lon = center
    radius_m = osm_build.check_radius(radius_m)
    if dem is not None and not Path(dem).is_file():
        raise CredError(f"no such elevation raster: {dem}")
    if drop_uncovered and dem is None:
        raise CredError("--drop-uncovered drops the nodes a raster does not cover: give --dem")
    G, simplified, network_type, reader = read_network(kind, path, network)
    G = osm_build.prepare_network(G, simplified=simplified)

    elevations: dict[Any, float] | None = None
    if dem is not None and drop_uncovered:
        elevations = osm_sources.raster_elevations(G, dem)
        if len(elevations) < 2:
            raise CredError(f"the raster {dem} does not cover the data: {len(elevations)} of its "
                            f"{G.number_of_nodes()} street nodes fall on it (raster "
                            f"{osm_sources.raster_bounds_text(dem)})")
        G = G.subgraph(sorted(elevations)).copy()
    node, H = osm_sources.cut_at_point(G, lat, lon, radius_m, candidates)

    source = None
    if dem is not None:
        if elevations is None:
            elevations = osm_sources.raster_elevations(H, dem)
        missing = [n for n in H.nodes if n not in elevations]
        if missing:
            how = "at all" if len(missing) == H.number_of_nodes() else (
                f"({len(missing)} of its {H.number_of_nodes()} nodes fall outside it or on nodata cells)")
            raise CredError(f"the raster {dem} does not cover the map {how}: raster "
                            f"{osm_sources.raster_bounds_text(dem)}; use a smaller --radius, another "
                            f"--center or --drop-uncovered")
        nx.set_node_attributes(H, {n: float(elevations[n]) for n in H.nodes}, name="elevation")
        source = Path(dem).name
    else:
        have = [n for n, d in H.nodes(data=True) if "elevation" in d]
        if have and len(have) < H.number_of_nodes():
            raise CredError(f"{path}: {H.number_of_nodes() - len(have)} of the map's {H.number_of_nodes()} "
                            f"nodes have no elevation: give --dem")
        if have:
            source = Path(path).name
        else:
            for _, _, d in H.edges(data=True):  # grades without elevations would be stale
                d.pop("grade", None)
                d.pop("grade_abs", None)
    if dem is not None:
        import rasterio  # lazy: heavy package rasterio, imported only when used

        reader = ", ".join(t for t in (reader, f"rasterio {rasterio.__version__}") if t)
    attrs = osm_build.cut_graph_attrs(Path(path).name, network_type, node, radius_m, reader)
    attrs["center_point"] = f"{lat:.7f},{lon:.7f}"
    if source is not None:
        floor = -math.inf if elevation_floor is None else float(elevation_floor)
        osm_maps.floor_elevations(H, floor)
        attrs["elevation_source"] = source
        if elevation_floor is not None:
            attrs["elevation_floor_m"] = float(elevation_floor)
    H = osm_build.canonical_graph(H, attrs)
    osm_build.check_street_graph(H, Path(path).name)
    return H


def write_graphml(G: nx.MultiDiGraph, out: str | Path) -> Path:
    """``G`` as osmnx GraphML (``osm_build.save_map``) at ``out``, atomically
    (:func:`credtorch.safeio.write_atomic`): written beside, then renamed over ``out``."""
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="cred-maps-build-") as tmp:
        text = osm_build.save_map(G, Path(tmp) / "map.graphml").read_text(encoding="utf-8")
    if "utf" not in locale.getpreferredencoding(False).lower().replace("-", ""):
        # write_atomic writes in the locale's encoding: keep the file valid UTF-8 XML whatever it is
        text = text.encode("ascii", "xmlcharrefreplace").decode("ascii")
    write_atomic(out, text)
    return out


# -- the command ---------------------------------------------------------------------------------------
def cmd_maps_build(args) -> int:
    kind, path = next((k, getattr(args, k)) for k in SOURCES if getattr(args, k) is not None)
    center = parse_center(args.center)
    radius = osm_build.check_radius(args.radius)
    floor = parse_floor(args.elevation_floor)
    out = check_out(args.out, args.force)
    if not Path(path).is_file():
        raise CredError(f"no such file: {path}")
    G = build_street_map(kind, path, center, radius, dem=args.dem, network=args.network,
                         drop_uncovered=args.drop_uncovered, elevation_floor=floor)
    m = StreetMap(out.stem, G)
    write_graphml(G, out)
    route = nx.shortest_path_length(G, m.start, m.goal, weight="length")
    print(f"wrote {out}: {G.number_of_nodes()} nodes, {G.number_of_edges()} edges, center node "
          f"{G.graph['center_node']}, start {m.start}, goal {m.goal} ({route:.0f} m by the shortest route)")
    if "elevation_source" in G.graph:
        elev = [float(d["elevation"]) for _, d in G.nodes(data=True)]
        print(f"  elevation from {G.graph['elevation_source']}: {min(elev):.1f} to {max(elev):.1f} m")
    print("  map data (c) OpenStreetMap contributors, ODbL 1.0")
    return 0


def register(groups: dict) -> None:
    """Add ``cred maps build`` to ``groups["maps"]`` (see ``credtorch.apps.cli.COMMAND_MODULES``)."""
    b = groups["maps"].add_parser(
        "build", help=groups["help"]["build"],
        description="Build a street map in the bundled maps' conventions (speeds, travel times, start and "
                    "goal; see credtorch.apps.maps_build). Map data (c) OpenStreetMap contributors, ODbL 1.0.")
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument("--pbf", metavar="FILE", help="an OSM PBF extract (read by pyrosm)")
    src.add_argument("--osm", metavar="FILE", help="an OSM XML file (read by osmnx.graph_from_xml)")
    src.add_argument("--graphml", metavar="FILE", help="an osmnx GraphML street graph")
    b.add_argument("--center", required=True, metavar="LAT,LON",
                   help="the map's center in degrees; the nearest street node is its center node "
                        "(a negative latitude: --center=-33.9,18.4)")
    b.add_argument("--radius", required=True, type=float, metavar="M",
                   help="network radius: the map keeps the nodes within M metres of route length")
    b.add_argument("--dem", metavar="RASTER.tif", help="elevation raster (GeoTIFF, metres) for node elevations")
    b.add_argument("--network", choices=tuple(osm_build.NETWORKS), default="all",
                   help="which ways: all public ways (default, as the bundled maps), drive or walk")
    b.add_argument("--drop-uncovered", action="store_true",
                   help="drop the nodes the raster does not cover instead of stopping")
    b.add_argument("--elevation-floor", default=str(osm_build.ELEVATION_FLOOR_M), metavar="M|none",
                   help="elevations below M metres (raster artefacts over water) are set to M "
                        "(default 0; 'none' keeps them)")
    b.add_argument("--out", required=True, metavar="FILE.graphml", help="the map file to write")
    b.add_argument("--force", action="store_true", help="replace --out if it exists")
    b.set_defaults(func=cmd_maps_build)
