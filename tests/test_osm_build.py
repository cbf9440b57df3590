"""The bundled OSM street maps and the offline builder that makes them (credtorch.envs.osm_build)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest

from credtorch.envs import osm_build
from credtorch.envs.maps import MAP_DIR
from credtorch.envs.street import StreetMap
from credtorch.errors import CredError

REPO = Path(__file__).resolve().parents[1]
STREET_MAPS = ("helsinki", "karhula", "san_francisco")
CUT_MAPS = ("helsinki", "karhula")


def _bundled(name: str) -> nx.MultiDiGraph:
    import osmnx as ox

    return ox.load_graphml(MAP_DIR / f"{name}.graphml")


@pytest.mark.parametrize("name", CUT_MAPS)
def test_rebuild_from_pyrosm_reproduces_bundled_map(name):
    built = osm_build.build_map(name)
    bundled = _bundled(name)
    assert list(built.nodes) == list(bundled.nodes)
    assert list(built.edges(keys=True)) == list(bundled.edges(keys=True))
    for n in built.nodes:
        for attr in ("x", "y", "street_count"):
            assert built.nodes[n][attr] == pytest.approx(bundled.nodes[n][attr], abs=1e-9), (n, attr)
    for u, v, k, d in built.edges(keys=True, data=True):
        b = bundled.edges[u, v, k]
        for attr in ("length", "travel_time", "speed_kph"):
            assert d[attr] == pytest.approx(b[attr], rel=1e-12), (u, v, k, attr)
        assert d["osmid"] == b["osmid"]
    assert str(built.graph["center_node"]) == bundled.graph["center_node"]


@pytest.mark.slow
def test_build_is_byte_identical_across_hash_seeds(tmp_path):
    """Merged ways' attribute lists come from sets in osmnx; the output must not depend on string hashing."""
    outs = []
    for seed in ("1", "4242"):
        out = tmp_path / seed
        env = dict(os.environ, PYTHONHASHSEED=seed)
        subprocess.run([sys.executable, str(REPO / "train" / "build_street_maps.py"), "--out-dir", str(out),
                        "--maps", *CUT_MAPS], check=True, env=env, cwd=REPO, capture_output=True)
        outs.append(out)
    for name in CUT_MAPS:
        assert (outs[0] / f"{name}.graphml").read_bytes() == (outs[1] / f"{name}.graphml").read_bytes()


@pytest.mark.parametrize("name", STREET_MAPS)
def test_bundled_graph_is_strongly_connected_with_weights(name):
    G = _bundled(name)
    assert isinstance(G, nx.MultiDiGraph) and G.number_of_nodes() >= 10
    assert nx.is_strongly_connected(G)
    assert G.graph["crs"] == "epsg:4326"
    for u, v, d in G.edges(data=True):
        for attr in ("length", "travel_time"):
            assert isinstance(d[attr], float) and math.isfinite(d[attr]) and d[attr] > 0, (u, v, attr)
    for _, d in G.nodes(data=True):
        assert math.isfinite(d["x"]) and math.isfinite(d["y"])


@pytest.mark.parametrize("name", CUT_MAPS)
def test_cut_maps_lie_within_network_radius_of_center(name):
    G = _bundled(name)
    center = int(G.graph["center_node"])
    radius = float(G.graph["network_radius_m"])
    assert radius == osm_build.DEFAULT_RADIUS_M
    assert center in G
    dist = nx.single_source_dijkstra_path_length(G, center, weight="length")
    assert set(dist) == set(G.nodes)
    assert max(dist.values()) <= radius + 1e-6
    assert max(dist.values()) > 0.5 * radius  # a real neighbourhood, not a stub


@pytest.mark.parametrize("name", STREET_MAPS)
def test_bundled_map_loads_as_mdp(name):
    m = StreetMap.load(MAP_DIR / f"{name}.graphml")
    mdp = m.to_mdp()
    assert mdp.valid.shape[0] == m.graph.number_of_nodes()
    assert int(mdp.valid.sum()) == m.graph.number_of_edges()
    assert m.start != m.goal


def test_san_francisco_is_the_shared_graph_whole():
    shared = osm_build.shared_osm_dir() / osm_build.SAN_FRANCISCO_SOURCE
    if not shared.is_file():
        pytest.skip(f"shared data not present: {shared}")
    G = osm_build.load_san_francisco()
    bundled = _bundled("san_francisco")
    assert list(G.nodes) == list(bundled.nodes)
    assert list(G.edges(keys=True)) == list(bundled.edges(keys=True))
    assert all("elevation" in d for _, d in bundled.nodes(data=True))


def test_center_node_is_nearest_centroid_smallest_id_on_ties():
    G = nx.MultiDiGraph()
    for n, (x, y) in {7: (0.0, 0.0), 3: (2.0, 0.0), 5: (1.0, 1.0), 2: (1.0, -1.0)}.items():
        G.add_node(n, x=x, y=y)
    assert osm_build.center_node(G) == 2  # all four are 1 from the centroid (1, 0)
    G.add_node(9, x=1.0, y=0.0)
    assert osm_build.center_node(G) == 9


def test_canonical_graph_orders_nodes_edges_and_lists():
    G = nx.MultiDiGraph()
    G.add_edge(5, 1, name=["b", "a", "b"], length=1.0)
    G.add_edge(1, 5, osmid=[9, 2], length=2.0)
    H = osm_build.canonical_graph(G, {"crs": "epsg:4326"})
    assert list(H.nodes) == [1, 5]
    assert list(H.edges(keys=True, data=True)) == [(1, 5, 0, {"length": 2.0, "osmid": [2, 9]}),
                                                   (5, 1, 0, {"length": 1.0, "name": ["a", "b"]})]


def test_bad_inputs_are_cred_errors(tmp_path):
    with pytest.raises(CredError):
        osm_build.build_map("atlantis")
    with pytest.raises(CredError):
        osm_build.pyrosm_extract("san_francisco")
    with pytest.raises(CredError):
        osm_build.load_san_francisco(tmp_path)
    with pytest.raises(CredError):
        osm_build.read_pbf_graph(tmp_path / "missing.osm.pbf")
    with pytest.raises(CredError):
        osm_build.build_pbf_graph(osm_build.pyrosm_extract("karhula"), radius_m=-1.0)
