"""``cred maps build``: street maps from any OSM data, with elevation from a raster (credtorch.apps.maps_build)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import rasterio  # cred maps build --dem needs it: where it is missing these tests fail, they never skip

from credtorch.apps import maps_build
from credtorch.apps.cli import main
from credtorch.envs import osm_build, osm_sources
from credtorch.envs.maps import MAP_DIR
from credtorch.envs.street import StreetMap
from credtorch.errors import CredError

SHARED = osm_build.shared_osm_dir()
SF_XML = SHARED / "sf_downtown.osm"
SF_DEM = SHARED / "sf_downtown_dem.tif"
SF_GRAPHML = SHARED / osm_build.SAN_FRANCISCO_SOURCE
SF_CENTER = "37.795,-122.403"
#: Cell size [degrees] of the synthetic rasters, and their heights: ``A * col + B * row + offset`` metres,
#: the offset chosen to put 0 m in the middle of the data, so that the floor rule has something to do.
RES = 0.0002
A, B = 3.0, -2.0


def _load(path):
    import osmnx as ox

    return ox.load_graphml(path)


def _center_of(name: str) -> tuple[float, float]:
    """``(lat, lon)`` of the center node of bundled map ``name``."""
    G = _load(MAP_DIR / f"{name}.graphml")
    n = int(G.graph["center_node"])
    return float(G.nodes[n]["y"]), float(G.nodes[n]["x"])


def _center_text(name: str) -> str:
    lat, lon = _center_of(name)
    return f"{lat!r},{lon!r}"


def write_dem(path: Path, west: float, north: float, width: int, height: int, offset: float = 0.0,
              nodata_cols: int = 0) -> Path:
    """A GeoTIFF (EPSG:4326, ``RES`` degree cells, float32, nodata -9999) whose cell ``(row, col)`` holds
    ``A * col + B * row + offset`` metres; its first ``nodata_cols`` columns are nodata."""
    rows, cols = np.mgrid[0:height, 0:width]
    data = (A * cols + B * rows + offset).astype(np.float32)
    data[:, :nodata_cols] = -9999.0
    transform = rasterio.Affine(RES, 0.0, west, 0.0, -RES, north)
    with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=1, dtype="float32",
                       crs="EPSG:4326", transform=transform, nodata=-9999.0) as dst:
        dst.write(data, 1)
    return path


def dem_over(path: Path, G: nx.MultiDiGraph, margin: float = 0.002,
             nodata_cols: int = 0) -> tuple[Path, float, float, float]:
    """A synthetic raster over the nodes of ``G`` with ``margin`` degrees around, 0 m in its middle;
    returns it with its west and north edges and its offset."""
    x0, y0, x1, y1 = osm_sources.data_bounds(G)
    west, north = x0 - margin, y1 + margin
    width = int(math.ceil((x1 + margin - west) / RES))
    height = int(math.ceil((north - (y0 - margin)) / RES))
    offset = -(A * (width // 2) + B * (height // 2))
    return write_dem(path, west, north, width, height, offset, nodata_cols), west, north, offset


def expected_elevation(lon: float, lat: float, west: float, north: float, offset: float) -> float:
    """The height of the synthetic raster's cell holding ``(lon, lat)``, computed from the cell formula."""
    col, row = math.floor((lon - west) / RES), math.floor((north - lat) / RES)
    return A * col + B * row + offset


def run(argv):
    """``cred`` with ``argv``: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own usage errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def assert_one_line_error(rc, out, err, what=""):
    assert rc == 2, (what, rc, out, err)
    assert err.startswith("cred") and err.count("\n") == 1 and "Traceback" not in err, (what, err)


# -- module fixtures: each map built once ----------------------------------------------------------------
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("maps_build")


@pytest.fixture(scope="module")
def karhula_dem(work):
    return dem_over(work / "karhula_dem.tif", _load(MAP_DIR / "karhula.graphml"))


@pytest.fixture(scope="module")
def karhula_map(work, karhula_dem):
    """``cred maps build`` of pyrosm's test extract (Karhula) with the synthetic raster: the file, stdout."""
    out = work / "karhula_250.graphml"
    rc, stdout, err = run(["maps", "build", "--pbf", osm_build.pyrosm_extract("karhula"),
                           "--center", _center_text("karhula"), "--radius", 250, "--dem", karhula_dem[0],
                           "--out", out])
    assert rc == 0, err
    return out, stdout


@pytest.fixture(scope="module")
def helsinki_dem(work):
    return dem_over(work / "helsinki_dem.tif", _load(MAP_DIR / "helsinki.graphml"))


@pytest.fixture(scope="module")
def helsinki_map(work, helsinki_dem):
    out = work / "helsinki_150.graphml"
    rc, _, err = run(["maps", "build", "--pbf", osm_build.pyrosm_extract("helsinki"),
                      "--center", _center_text("helsinki"), "--radius", 150, "--dem", helsinki_dem[0],
                      "--out", out])
    assert rc == 0, err
    return out


def check_raster_elevations(path: Path, west: float, north: float, offset: float) -> nx.MultiDiGraph:
    """Every node has the floored height of its raster cell, and grades follow the node elevations."""
    G = _load(path)
    assert G.graph["elevation_floor_m"] == str(osm_build.ELEVATION_FLOOR_M)
    raised = 0
    for n, d in G.nodes(data=True):
        raw = expected_elevation(d["x"], d["y"], west, north, offset)
        raised += raw < 0
        assert d["elevation"] == max(osm_build.ELEVATION_FLOOR_M, raw), n
    for u, v, d in G.edges(data=True):
        rise = G.nodes[v]["elevation"] - G.nodes[u]["elevation"]
        assert d["grade"] == pytest.approx(rise / d["length"], rel=1e-12, abs=1e-15)
        assert d["grade_abs"] == pytest.approx(abs(rise / d["length"]), rel=1e-12, abs=1e-15)
    return G


def check_plans(path: Path) -> dict:
    """``cred plan --map FILE --json`` reaches the goal of the built map."""
    rc, out, err = run(["plan", "--map", path, "--weights=-0.5,-0.3,-0.2", "--json"])
    assert rc == 0, err
    res = json.loads(out)
    assert res["reached_goal"] and len(res["states"]) >= 2
    return res


# -- the two pyrosm extracts -------------------------------------------------------------------------------
def test_karhula_pbf_with_dem_is_a_street_map_with_raster_heights(karhula_map, karhula_dem):
    path, stdout = karhula_map
    G = check_raster_elevations(path, *karhula_dem[1:])
    assert 10 <= G.number_of_nodes() and nx.is_strongly_connected(G)
    assert G.graph["source"] == "test.osm.pbf" and G.graph["network_type"] == osm_build.NETWORK_TYPE
    assert float(G.graph["network_radius_m"]) == 250.0
    assert G.graph["elevation_source"] == karhula_dem[0].name and "rasterio" in G.graph["created_with"]
    lat, lon = (float(x) for x in G.graph["center_point"].split(","))
    assert (lat, lon) == pytest.approx(_center_of("karhula"), abs=1e-7)
    center = int(G.graph["center_node"])
    dist = nx.single_source_dijkstra_path_length(G, center, weight="length")
    assert set(dist) == set(G.nodes) and max(dist.values()) <= 250.0 + 1e-6
    elev = [d["elevation"] for _, d in G.nodes(data=True)]
    assert min(elev) == 0.0 and max(elev) > 10.0  # the floor raised some, heights vary
    for _, _, d in G.edges(data=True):  # the bundled maps' speeds and travel times
        if d["highway"] in osm_build.WAY_SPEEDS_KPH:
            assert d["speed_kph"] == osm_build.WAY_SPEEDS_KPH[d["highway"]]
        assert d["travel_time"] == pytest.approx(d["length"] / (d["speed_kph"] / 3.6), rel=1e-9)
    m = StreetMap.load(path)
    assert f"start {m.start}, goal {m.goal}" in stdout and "OpenStreetMap contributors" in stdout
    assert float(m.to_mdp().features[..., 2].max()) > 0  # ascent is a live feature
    check_plans(path)


def test_helsinki_pbf_with_dem_is_a_street_map_with_raster_heights(helsinki_map, helsinki_dem):
    G = check_raster_elevations(helsinki_map, *helsinki_dem[1:])
    assert G.graph["source"] == "Helsinki.osm.pbf" and G.number_of_nodes() >= 20
    assert nx.is_strongly_connected(G)
    check_plans(helsinki_map)


@pytest.mark.parametrize("name", ["helsinki", "karhula"])
def test_pbf_at_the_bundled_center_rebuilds_the_bundled_map(name, tmp_path):
    """The same rules as the bundled maps: built at a bundled map's center node with its radius, the file
    holds the bundled map (the same nodes, edges and attributes; graph attributes plus center_point)."""
    out = tmp_path / f"{name}.graphml"
    rc, _, err = run(["maps", "build", "--pbf", osm_build.pyrosm_extract(name), "--center", _center_text(name),
                      "--radius", osm_build.DEFAULT_RADIUS_M, "--out", out])
    assert rc == 0, err
    built, bundled = _load(out), _load(MAP_DIR / f"{name}.graphml")
    assert list(built.nodes(data=True)) == list(bundled.nodes(data=True))
    assert [(u, v, k, str(d)) for u, v, k, d in built.edges(keys=True, data=True)] == \
           [(u, v, k, str(d)) for u, v, k, d in bundled.edges(keys=True, data=True)]
    extra = dict(built.graph)
    assert extra.pop("center_point")
    # the provenance names the versions of the tools that built each file; the map is the same either way
    unversioned = lambda g: {k: re.sub(r"\d+(\.\d+)+", "V", v) if k == "created_with" else v  # noqa: E731
                             for k, v in g.items()}
    assert unversioned(extra) == unversioned(bundled.graph)


def test_pbf_drive_and_walk_networks(tmp_path):
    pbf, center = osm_build.pyrosm_extract("helsinki"), _center_text("helsinki")
    maps = {}
    for network in ("drive", "walk"):
        out = tmp_path / f"{network}.graphml"
        rc, _, err = run(["maps", "build", "--pbf", pbf, "--center", center, "--radius", 300, "--network", network,
                          "--out", out])
        assert rc == 0, err
        maps[network] = G = _load(out)
        assert G.graph["network_type"] == osm_build.NETWORKS[network][0]
        check_plans(out)
    kinds = {d["highway"] for _, _, d in maps["drive"].edges(data=True)}
    assert kinds and not kinds & set(osm_build.WAY_SPEEDS_KPH)  # no foot ways, steps or cycleways
    walk = maps["walk"]
    assert all(walk.has_edge(v, u) for u, v in walk.edges())  # every way two-way on foot
    assert "footway" in {d["highway"] for _, _, d in walk.edges(data=True)}


def test_build_is_byte_identical_and_the_output_works_with_cred_run(karhula_map, karhula_dem, tmp_path):
    again = tmp_path / "again.graphml"
    rc, _, err = run(["maps", "build", "--pbf", osm_build.pyrosm_extract("karhula"), "--center",
                      _center_text("karhula"), "--radius", 250, "--dem", karhula_dem[0], "--out", again])
    assert rc == 0, err
    assert again.read_bytes() == karhula_map[0].read_bytes()
    rc, out, err = run(["run", "--map", karhula_map[0], "--method", "rr", "--true-weights=-0.5,-0.3,-0.2",
                        "--iterations", 1, "--test-map", karhula_map[0], "--out", tmp_path / "run", "--quiet"])
    assert rc == 0, err
    log = json.loads((tmp_path / "run" / "run.json").read_text())["log"]
    assert len(log) == 2 and log[1]["query"]["a"]["states"][0] == StreetMap.load(karhula_map[0]).start


def test_graphml_source_rebuilds_a_built_map(karhula_map, tmp_path):
    """A built map fed back as --graphml, same center and radius: the same map, its own lengths, street
    counts and elevations kept (and floored), its speeds recomputed by the same rules. A way with its own
    speed (a maxspeed tag, or a type of WAY_SPEEDS_KPH) keeps it; the others are imputed from the
    maxspeed tags of the data given, here the small map, so they may change."""
    first = _load(karhula_map[0])
    out = tmp_path / "again.graphml"
    rc, _, err = run(["maps", "build", "--graphml", karhula_map[0], "--center", first.graph["center_point"],
                      "--radius", 250, "--out", out])
    assert rc == 0, err
    G = _load(out)
    assert list(G.nodes(data=True)) == list(first.nodes(data=True))
    assert list(G.edges(keys=True)) == list(first.edges(keys=True))
    own = 0
    for u, v, k, d in first.edges(keys=True, data=True):
        e = G.edges[u, v, k]
        for attr in ("length", "grade", "highway", "osmid"):
            assert e[attr] == d[attr], (u, v, k, attr)
        if "maxspeed" in d or d["highway"] in osm_build.WAY_SPEEDS_KPH:
            assert e["speed_kph"] == d["speed_kph"], (u, v, k)
            own += 1
        assert e["travel_time"] == pytest.approx(e["length"] / (e["speed_kph"] / 3.6), rel=1e-9)
    assert own > 0
    assert G.graph["elevation_source"] == karhula_map[0].name


# -- OSM XML -----------------------------------------------------------------------------------------------
#: A 3 x 3 grid of residential streets (nodes 1-9, row r and column c at lat 50 + 0.001 r,
#: lon 10 + 0.0015 c), the street 2-5-8 one-way, a footway 1-5, a building (10-12) and a private service
#: road 9-13: what the networks must keep and drop.
GRID_XML_WAYS = [
    (101, [1, 2, 3], {"highway": "residential", "name": "Row 0"}),
    (102, [4, 5, 6], {"highway": "residential", "name": "Row 1"}),
    (103, [7, 8, 9], {"highway": "residential", "name": "Row 2"}),
    (104, [1, 4, 7], {"highway": "residential", "name": "Col 0"}),
    (105, [2, 5, 8], {"highway": "residential", "name": "Col 1", "oneway": "yes"}),
    (106, [3, 6, 9], {"highway": "residential", "name": "Col 2"}),
    (107, [1, 5], {"highway": "footway"}),
    (108, [10, 11, 12, 10], {"building": "yes"}),
    (109, [9, 13], {"highway": "service", "access": "private"}),
]


def grid_xy(n: int) -> tuple[float, float]:
    """``(lon, lat)`` of node ``n`` of the synthetic OSM XML."""
    if n <= 9:
        r, c = divmod(n - 1, 3)
        return 10.0 + 0.0015 * c, 50.0 + 0.001 * r
    return {10: (10.0005, 50.0005), 11: (10.001, 50.0005), 12: (10.001, 50.0008), 13: (10.004, 50.0025)}[n]


@pytest.fixture(scope="module")
def grid_xml(work) -> Path:
    lines = ["<?xml version='1.0' encoding='UTF-8'?>", '<osm version="0.6" generator="test">']
    for n in range(1, 14):
        lon, lat = grid_xy(n)
        lines.append(f'  <node id="{n}" lat="{lat:.7f}" lon="{lon:.7f}" version="1"/>')
    for wid, nds, tags in GRID_XML_WAYS:
        lines.append(f'  <way id="{wid}" version="1">')
        lines += [f'    <nd ref="{n}"/>' for n in nds]
        lines += [f'    <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
        lines.append("  </way>")
    lines.append("</osm>")
    path = work / "grid.osm"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def grid_dem(work) -> tuple[Path, float, float]:
    # the origin off the cell boundaries of the grid nodes (which lie on multiples of 0.0005 degrees)
    return write_dem(work / "grid_dem.tif", 9.99887, 50.00313, 40, 25, -20.0), 9.99887, 50.00313, -20.0


def _grid_build(work, grid_xml, network, dem=None):
    out = work / f"grid_{network}{'_dem' if dem else ''}.graphml"
    argv = ["maps", "build", "--osm", grid_xml, "--center", "50.001,10.0015", "--radius", 2000,
            "--network", network, "--out", out, "--force"]
    rc, _, err = run(argv + (["--dem", dem] if dem else []))
    assert rc == 0, err
    return _load(out), out


def test_osm_xml_all_network_keeps_public_streets_and_foot_ways(work, grid_xml, grid_dem):
    G, out = _grid_build(work, grid_xml, "all", grid_dem[0])
    assert set(G.nodes) <= set(range(1, 10))  # no building, no private road
    kinds = {d["highway"] for _, _, d in G.edges(data=True)}
    assert kinds == {"residential", "footway"}
    assert G.has_edge(2, 5) and not G.has_edge(5, 2)  # the one-way street stays one-way
    foot = [d for _, _, d in G.edges(data=True) if d["highway"] == "footway"]
    assert foot and all(d["speed_kph"] == osm_build.WAY_SPEEDS_KPH["footway"] for d in foot)
    check_raster_elevations(out, *grid_dem[1:])
    assert G.graph["network_type"] == "all_public" and G.graph["source"] == "grid.osm"
    check_plans(out)


def test_osm_xml_drive_and_walk_networks(work, grid_xml):
    drive, _ = _grid_build(work, grid_xml, "drive")
    assert {d["highway"] for _, _, d in drive.edges(data=True)} == {"residential"}
    assert drive.has_edge(2, 5) and not drive.has_edge(5, 2)
    assert not any("elevation" in d for _, d in drive.nodes(data=True))
    walk, _ = _grid_build(work, grid_xml, "walk")
    assert walk.has_edge(2, 5) and walk.has_edge(5, 2)  # every way two-way on foot
    assert "footway" in {d["highway"] for _, _, d in walk.edges(data=True)}
    # the same from a GraphML file holding the one-way street
    _, all_file = _grid_build(work, grid_xml, "all")
    out = work / "grid_walk_from_graphml.graphml"
    rc, _, err = run(["maps", "build", "--graphml", all_file, "--center", "50.001,10.0015", "--radius", 2000,
                      "--network", "walk", "--out", out])
    assert rc == 0, err
    again = _load(out)
    assert list(again.edges(keys=True)) == list(walk.edges(keys=True))
    for u, v, k, d in walk.edges(keys=True, data=True):
        e = again.edges[u, v, k]
        assert (e["length"], e["oneway"], e["reversed"]) == (d["length"], d["oneway"], d["reversed"])


def test_network_filter_rules():
    drive = osm_sources.network_filter("drive")
    assert ("highway", "", "") in drive
    assert osm_sources.way_passes({"highway": "residential"}, drive)
    assert not osm_sources.way_passes({"highway": "footway"}, drive)
    assert not osm_sources.way_passes({"highway": "residential", "access": "private"}, drive)
    assert not osm_sources.way_passes({"name": "no highway"}, drive)
    assert not osm_sources.way_passes({"highway": ["residential", "footway"]}, drive)  # every merged way
    walk = osm_sources.network_filter("walk")
    assert osm_sources.way_passes({"highway": "footway"}, walk)
    assert not osm_sources.way_passes({"highway": "motorway_link"}, walk)  # "motor" anywhere in the value
    assert osm_sources.way_passes({"highway": "residential", "foot": "yes"}, walk)
    assert not osm_sources.way_passes({"highway": "residential", "foot": "no"}, walk)
    with pytest.raises(CredError):
        osm_sources.network_filter("flying")


# -- the shared San Francisco data (skipped without /work/shared) ------------------------------------------
def _need(*paths):
    for p in paths:
        if not p.is_file():
            pytest.skip(f"shared data not present: {p}")


def test_sf_osm_xml_with_the_shared_raster(tmp_path):
    import osmnx as ox

    _need(SF_XML, SF_DEM, SF_GRAPHML)
    out = tmp_path / "sf.graphml"
    rc, stdout, err = run(["maps", "build", "--osm", SF_XML, "--center", SF_CENTER, "--radius", 600,
                           "--dem", SF_DEM, "--out", out])
    assert rc == 0, err
    G = _load(out)
    assert G.number_of_nodes() >= 20 and nx.is_strongly_connected(G)
    # the heights osmnx's own raster function gives these nodes, floored at 0 m
    ref = ox.elevation.add_node_elevations_raster(ox.graph_from_xml(SF_XML, simplify=False), SF_DEM, cpus=1)
    shared = ox.load_graphml(SF_GRAPHML)  # and those of the prepared graph, made from the same rasters
    for n, d in G.nodes(data=True):
        assert d["elevation"] == max(0.0, ref.nodes[n]["elevation"]), n
        if n in shared:
            assert d["elevation"] == max(0.0, shared.nodes[n]["elevation"]), n
    assert max(d["elevation"] for _, d in G.nodes(data=True)) > 30.0
    check_plans(out)
    # a larger map reaches past the raster: it stops, or drops the uncovered nodes when told
    big = tmp_path / "big.graphml"
    assert_one_line_error(*run(["maps", "build", "--osm", SF_XML, "--center", SF_CENTER, "--radius", 1500,
                                "--dem", SF_DEM, "--out", big]))
    assert not big.exists()
    rc, _, err = run(["maps", "build", "--osm", SF_XML, "--center", SF_CENTER, "--radius", 1500,
                      "--dem", SF_DEM, "--drop-uncovered", "--out", big])
    assert rc == 0, err
    H = _load(big)
    assert H.number_of_nodes() > G.number_of_nodes()
    assert all(n in ref and math.isfinite(ref.nodes[n]["elevation"]) for n in H.nodes)


def test_sf_graphml_keeps_its_elevations_floored(tmp_path):
    _need(SF_GRAPHML)
    import osmnx as ox

    out = tmp_path / "sf.graphml"
    rc, _, err = run(["maps", "build", "--graphml", SF_GRAPHML, "--center", SF_CENTER, "--radius", 500,
                      "--out", out])
    assert rc == 0, err
    G, src = _load(out), ox.load_graphml(SF_GRAPHML)
    assert G.graph["elevation_source"] == SF_GRAPHML.name
    for n, d in G.nodes(data=True):
        assert d["elevation"] == max(0.0, src.nodes[n]["elevation"])
    for u, v, k, d in G.edges(keys=True, data=True):
        assert d["length"] == src.edges[u, v, k]["length"]  # the file's own lengths
    check_plans(out)
    keep = tmp_path / "keep.graphml"
    rc, _, err = run(["maps", "build", "--graphml", SF_GRAPHML, "--center", "37.7905,-122.398", "--radius", 400,
                      "--elevation-floor", "none", "--out", keep])
    assert rc == 0, err
    K = _load(keep)
    assert "elevation_floor_m" not in K.graph
    assert all(d["elevation"] == src.nodes[n]["elevation"] for n, d in K.nodes(data=True))


# -- bad inputs: one line, exit status 2, nothing already saved lost --------------------------------------
def test_bad_inputs_are_one_line_and_status_2(tmp_path, karhula_dem, grid_xml):
    pbf = osm_build.pyrosm_extract("karhula")
    center = _center_text("karhula")
    out = tmp_path / "map.graphml"
    out.write_text("precious")
    garbage = {ext: tmp_path / f"bad.{ext}" for ext in ("osm.pbf", "osm", "graphml", "tif")}
    for p in garbage.values():
        p.write_text("this is not map data <\n")
    x0, y0, x1, y1 = osm_sources.data_bounds(_load(MAP_DIR / "karhula.graphml"))
    far_dem = write_dem(tmp_path / "far.tif", 20.0, 50.0, 10, 10, 5.0)
    half_dem = dem_over(tmp_path / "half.tif", _load(MAP_DIR / "karhula.graphml"), margin=0.0,
                        nodata_cols=int((_center_of("karhula")[1] - x0) / RES))[0]
    base = ["maps", "build", "--center", center, "--radius", "250", "--out", out, "--force"]
    cases = {
        "missing pbf": ["--pbf", tmp_path / "nope.osm.pbf"],
        "missing osm": ["--osm", tmp_path / "nope.osm"],
        "missing graphml": ["--graphml", tmp_path / "nope.graphml"],
        "unreadable pbf": ["--pbf", garbage["osm.pbf"]],
        "unreadable osm": ["--osm", garbage["osm"]],
        "unreadable graphml": ["--graphml", garbage["graphml"]],
        "missing dem": ["--pbf", pbf, "--dem", tmp_path / "nope.tif"],
        "unreadable dem": ["--pbf", pbf, "--dem", garbage["tif"]],
        "raster elsewhere": ["--pbf", pbf, "--dem", far_dem],
        "raster covers part": ["--pbf", pbf, "--dem", half_dem],
        "center outside": ["--pbf", pbf, "--center", "0,0"],
        # 55 m north of the northernmost node: near streets, yet outside the data
        "center outside xml": ["--osm", grid_xml, "--center", "50.0025,10.0015", "--radius", "2000"],
        "radius leaves one node": ["--pbf", pbf, "--radius", "0.001"],
        "no node within radius": ["--pbf", pbf, "--center", f"{(y0 + y1) / 2},{x0 + 1e-4}", "--radius", "1"],
        "bad center": ["--pbf", pbf, "--center", "north"],
        "one number": ["--pbf", pbf, "--center", "60.5"],
        "three numbers": ["--pbf", pbf, "--center", "60.5,26.9,3"],
        "latitude 91": ["--pbf", pbf, "--center", "91,26.9"],
        "zero radius": ["--pbf", pbf, "--radius", "0"],
        "negative radius": ["--pbf", pbf, "--radius=-5"],
        "nan radius": ["--pbf", pbf, "--radius", "nan"],
        "bad floor": ["--pbf", pbf, "--elevation-floor", "sea"],
        "drop without a raster": ["--pbf", pbf, "--drop-uncovered"],
        "raster elsewhere, dropping": ["--pbf", pbf, "--dem", far_dem, "--drop-uncovered"],
    }
    for what, extra in cases.items():
        assert_one_line_error(*run(base + extra), what)
        assert out.read_text() == "precious", what
    for what, argv in {
        "not graphml": ["--out", tmp_path / "map.png"],
        "no folder": ["--out", tmp_path / "missing" / "map.graphml"],
        "exists": ["--out", out],
        "no source": [],
        "two sources": ["--pbf", pbf, "--osm", grid_xml],
        "radius not a number": ["--radius", "far"],
    }.items():
        source = [] if what in ("no source", "two sources") else ["--pbf", pbf]
        radius = [] if what == "radius not a number" else ["--radius", "250"]
        assert_one_line_error(*run(["maps", "build", "--center", center, *radius, *source, *argv]
                                   + ([] if "--out" in argv else ["--out", out])), what)
        assert out.read_text() == "precious", what
    # the partly covered raster is fine once the uncovered nodes are dropped
    rc, _, err = run(base + ["--pbf", pbf, "--dem", half_dem, "--drop-uncovered"])
    assert rc == 0, err
    G = _load(out)
    assert all(d["x"] >= x0 + (int((_center_of("karhula")[1] - x0) / RES)) * RES for _, d in G.nodes(data=True))


def test_parse_center_and_out():
    assert maps_build.parse_center("60.17, 24.94") == (60.17, 24.94)
    assert maps_build.parse_center("-33.9,18.4") == (-33.9, 18.4)
    for bad in ("", "1", "a,b", "1,2,3", "-91,0", "0,181", "nan,0", "inf,0"):
        with pytest.raises(CredError):
            maps_build.parse_center(bad)
    assert maps_build.parse_floor("none") is None and maps_build.parse_floor("-3") == -3.0
    with pytest.raises(CredError):
        maps_build.parse_floor("inf")
    with pytest.raises(CredError):
        osm_build.check_radius(-1.0)
