"""The street graph VAE of environment design: data, network, decoding, design space, train script, checkpoint."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import torch

from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.envs.street import StreetMap
from credtorch.errors import CredError
from credtorch.nn.graph_vae import DEFAULT_CHECKPOINT, GraphVAE, GraphVAEConfig, load_graph_vae, pair_index, piece_to_data, save_graph_vae, street_from_outputs
from credtorch.nn.graph_vae_data import StreetPiece, canonical_piece, sample_pieces
from credtorch.queries.graph_design import StreetLatentDesignSpace, load_street_latent_space

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
SHIPPED = (DEFAULT_CHECKPOINT / "model.pt").is_file()
HAVE_SF = (REPO.parent / "shared" / "data" / "osm" / "san_francisco_downtown.graphml").is_file()


def _train_script():
    spec = importlib.util.spec_from_file_location("train_graph_vae", REPO / "train" / "train_graph_vae.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _tiny_vae(seed: int = 0) -> GraphVAE:
    cfg = GraphVAEConfig(max_nodes=6, min_nodes=3, latent_dim=3, hidden=8, layers=1, decoder_hidden=16)
    with torch.random.fork_rng():  # nn.Module initialisation draws from the global generator
        torch.manual_seed(seed)
        return GraphVAE(cfg).eval()


def _signed_changes(mdp: TabularMDP) -> dict[tuple[int, int], float]:
    """``ascent(u -> v) - ascent(v -> u)`` in metres for every street, from the MDP's features alone."""
    scale = float(mdp.meta["feature_scale"][2])
    k = mdp.feature_names.index("ascent")
    asc = {}
    for s in range(mdp.num_states):
        for a in range(mdp.next_state.shape[1]):
            if bool(mdp.valid[s, a]):
                asc[(s, int(mdp.next_state[s, a]))] = float(mdp.features[s, a, k]) * scale
    return {(u, v): asc[(u, v)] - asc[(v, u)] for (u, v) in asc}


# -- exact values on hand-built pieces -----------------------------------------------------------------------
def test_canonical_order_is_bfs_from_the_center():
    # a path a - b - c - d with the centre at c: order c, (b, d by route length: d is nearer), a
    G = nx.MultiDiGraph()
    for u, v, length in (("a", "b", 5.0), ("b", "c", 4.0), ("c", "d", 2.0)):
        G.add_edge(u, v, length=length, travel_time=length / 2)
        G.add_edge(v, u, length=length + 1.0, travel_time=9.0)  # the shorter direction wins
    xy = {n: np.array([float(i), 0.0]) for i, n in enumerate("abcd")}
    elev = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 5.0}
    p = canonical_piece(G, "c", elev, xy)
    assert p.node_ids == ("c", "d", "b", "a")
    np.testing.assert_array_equal(p.pairs, [[0, 1], [0, 2], [2, 3]])
    np.testing.assert_array_equal(p.length, [2.0, 4.0, 5.0])
    np.testing.assert_array_equal(p.travel_time, [1.0, 2.0, 2.5])
    np.testing.assert_array_equal(p.elevation, [0.0, 2.0, -1.0, -2.0])
    np.testing.assert_array_equal(p.xy[:, 0], [0.0, 1.0, -1.0, -2.0])


def test_elevation_changes_and_ascents_of_a_triangle_are_exact():
    piece = StreetPiece(xy=np.zeros((3, 2)), elevation=np.array([0.0, 1.0, 3.0]),
                        pairs=np.array([[0, 1], [0, 2], [1, 2]]), length=np.array([10.0, 20.0, 10.0]),
                        travel_time=np.array([2.0, 4.0, 2.0]))
    G = piece.to_graph()
    change = {(u, v): d["elevation_change"] for u, v, d in G.edges(data=True)}
    assert change == {(0, 1): 1.0, (1, 0): -1.0, (0, 2): 3.0, (2, 0): -3.0, (1, 2): 2.0, (2, 1): -2.0}
    assert change[(0, 1)] + change[(1, 2)] + change[(2, 0)] == 0.0
    mdp = StreetMap("triangle", G, start=0, goal=2).to_mdp(feature_scale=(1.0, 1.0, 1.0))
    asc = {(s, int(mdp.next_state[s, a])): float(mdp.features[s, a, 2])
           for s in range(3) for a in range(mdp.next_state.shape[1]) if mdp.valid[s, a]}
    assert asc == {(0, 1): 1.0, (1, 0): 0.0, (0, 2): 3.0, (2, 0): 0.0, (1, 2): 2.0, (2, 1): 0.0}


def test_decoding_keeps_probable_edges_repairs_and_picks_the_farthest_goal():
    cfg = GraphVAEConfig(max_nodes=5, min_nodes=3)
    r, c = (t.tolist() for t in pair_index(5))
    pid = {(i, j): p for p, (i, j) in enumerate(zip(r, c))}
    node_logit = np.array([-5.0, -5.0, -5.0, 0.5, -0.5])  # nodes 0-2 always; 3 kept; 4 dropped
    edge_logit = np.full(len(r), -3.0)
    edge_logit[pid[(0, 1)]] = 2.0
    edge_logit[pid[(1, 2)]] = 1e-9  # just above 0.5: kept
    edge_logit[pid[(0, 3)]] = -1.0  # 3 is cut off; (0, 3) is its most probable edge
    edge_logit[pid[(2, 3)]] = -2.0
    edge_logit[pid[(3, 4)]] = 5.0  # node 4 does not exist: never an edge
    out = {"node_logit": node_logit, "node_feat": np.zeros((5, 3)), "edge_logit": edge_logit,
           "edge_feat": np.zeros((len(r), 2))}
    s = street_from_outputs(out, cfg)
    np.testing.assert_array_equal(s.kept, [0, 1, 2, 3])
    np.testing.assert_array_equal(s.piece.pairs, [[0, 1], [0, 3], [1, 2]])
    assert not s.connected_as_decoded and s.added_edges == 1
    assert s.goal == 2  # two hops from the start; 1 and 3 are one hop
    np.testing.assert_allclose(s.piece.length, np.exp(cfg.log_length[0]))
    # steep decoded elevations are squashed by one factor, so that no edge exceeds the grade cap
    out["node_feat"][:4, 2] = [0.0, 100.0, 0.0, 0.0]
    s = street_from_outputs(out, cfg)
    grade = np.abs(np.diff(s.piece.elevation[s.piece.pairs], axis=1)[:, 0]) / s.piece.length
    assert s.grade_squash < 1 and grade.max() == pytest.approx(0.35)


# -- data ----------------------------------------------------------------------------------------------------
def test_helsinki_pieces_are_canonical_held_out_and_reproducible():
    from credtorch.envs import load_environment
    from credtorch.nn.graph_vae_data import _helsinki, _in_val_sector
    from credtorch.nn.meta_policy_data import HOLDOUT_M

    train = sample_pieces(12, np.random.default_rng(1), "train")
    val = sample_pieces(6, np.random.default_rng(2), "val")
    again = sample_pieces(12, np.random.default_rng(1), "train")
    assert [p.node_ids for p in train] == [p.node_ids for p in again]
    assert all(np.array_equal(a.elevation, b.elevation) for a, b in zip(train, again))
    _G, nodes, xy, row = _helsinki()
    test_nodes = set(load_environment("helsinki").graph.nodes)
    for pieces, in_val in ((train, False), (val, True)):
        for p in pieces:
            assert 6 <= p.num_nodes <= 12 and p.elevation[0] == 0.0 and not p.xy[0].any()
            pos = xy[[row[n] for n in p.node_ids]]
            assert (np.linalg.norm(pos, axis=1) >= HOLDOUT_M).all()
            assert (_in_val_sector(pos) == in_val).all()
            assert not test_nodes & set(p.node_ids)
            # BFS order: hops from node 0 never decrease along the canonical order
            U = nx.Graph([tuple(e) for e in p.pairs.tolist()])
            hops = nx.single_source_shortest_path_length(U, 0)
            assert [hops[i] for i in range(p.num_nodes)] == sorted(hops.values())
            assert (p.length > 0).all() and (p.travel_time > 0).all()
    d = piece_to_data(train[0], GraphVAEConfig())
    assert d.x.shape == (train[0].num_nodes, 15) and d.adj.shape == (1, 66)
    assert int(d.adj.sum()) == len(train[0].pairs) and bool((d.adj <= d.pair_mask).all())


@pytest.mark.skipif(not HAVE_SF, reason="needs ../shared/data/osm")
def test_san_francisco_pieces_have_real_elevations():
    from credtorch.nn.graph_vae_data import sf_pieces

    pieces = sf_pieces(8, np.random.default_rng(0))
    assert len(pieces) == 8 and max(p.elevation.max() - p.elevation.min() for p in pieces) > 1.0


# -- checkpoints ---------------------------------------------------------------------------------------------
def test_save_load_round_trip_reads_weights_only(tmp_path):
    vae = _tiny_vae()
    save_graph_vae(vae, tmp_path / "ok", extra={"note": "x"})
    meta = json.loads((tmp_path / "ok" / "config.json").read_text())
    assert meta["format"] == "credtorch.graph_vae/1" and meta["note"] == "x"
    again = load_graph_vae(tmp_path / "ok")
    assert again.config == vae.config and not again.training
    z = torch.randn(5, 3, generator=torch.Generator().manual_seed(0))
    for k, v in vae.decode(z).items():
        assert torch.equal(v, again.decode(z)[k])
    torch.load(tmp_path / "ok" / "model.pt", weights_only=True)  # a plain state dict


def test_bad_checkpoints_are_one_line_cred_errors(tmp_path):
    def refused(directory, match):
        with pytest.raises(CredError, match=match) as e:
            load_graph_vae(directory)
        assert "\n" not in str(e.value)

    refused(tmp_path / "nowhere", "no config.json")
    save_graph_vae(_tiny_vae(), tmp_path / "ok")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{not json")
    refused(bad, "not valid JSON")
    (bad / "config.json").write_text(json.dumps({"format": "credtorch.grid_vae/1", "model": {}}))
    refused(bad, "not a graph VAE checkpoint")
    (bad / "config.json").write_text((tmp_path / "ok" / "config.json").read_text())
    refused(bad, "no model.pt")
    # a pickled object instead of a state dict: weights_only refuses to run it
    torch.save({"evil": _Pickled()}, bad / "model.pt")
    refused(bad, "refused: the file holds pickled code")
    (bad / "model.pt").write_bytes((tmp_path / "ok" / "model.pt").read_bytes()[:100])  # truncated
    refused(bad, "cannot read the weights|refused: corrupt")
    save_graph_vae(GraphVAE(GraphVAEConfig(max_nodes=7, min_nodes=3, latent_dim=3, hidden=8, layers=1,
                                           decoder_hidden=16)), tmp_path / "other")
    (bad / "model.pt").write_bytes((tmp_path / "other" / "model.pt").read_bytes())  # another size
    refused(bad, "do not fit")
    meta = json.loads((tmp_path / "ok" / "config.json").read_text())
    meta["model"]["min_nodes"] = 99
    (bad / "config.json").write_text(json.dumps(meta))
    refused(bad, "bad model config")


class _Pickled:
    def __reduce__(self):
        return (print, ("this must never run",))


# -- the train script ----------------------------------------------------------------------------------------
def test_tiny_training_run_writes_a_loadable_checkpoint(tmp_path):
    script = _train_script()
    out = tmp_path / "gvae"
    result = script.main(["--n-train", "40", "--n-val", "12", "--n-prior", "16", "--n-sf", "0",
                          "--epochs", "1", "--batch-size", "16", "--hidden", "16", "--decoder-hidden", "32",
                          "--out-dir", str(out), "--quiet"])
    assert result["out_dir"] == out and len(result["history"]) == 1
    meta = json.loads((out / "config.json").read_text())
    held = meta["metrics"]["held_out"]
    for key in ("edge_acc", "edge_f1", "log_length_mae", "elevation_mae_m", "connected_as_decoded"):
        assert key in held
    assert held["start_reaches_goal"] == 1.0 and held["loop_ascent_max_abs"] < 1e-9
    assert "mean_degree" in meta["metrics"]["prior_samples"] and meta["training"]["n_train"] == 40
    vae = load_graph_vae(out)
    state = torch.load(out / "model.pt", weights_only=True)
    assert all(torch.equal(state[k], v) for k, v in vae.state_dict().items())
    space = load_street_latent_space(out)
    assert space.dim == 8 and len(space.environments(torch.zeros(2, 8, dtype=torch.float64))) == 2


# -- the shipped checkpoint and its design space --------------------------------------------------------------
@pytest.fixture(scope="module")
def space() -> StreetLatentDesignSpace:
    if not SHIPPED:
        pytest.skip("no shipped checkpoint")
    return load_street_latent_space()


@pytest.fixture(scope="module")
def theta(space) -> torch.Tensor:
    lo, hi = space.bounds
    u = torch.rand(64, space.dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    return lo + u * (hi - lo)  # [64, L]


def test_shipped_checkpoint_loads_and_is_small(space):
    assert (DEFAULT_CHECKPOINT / "model.pt").stat().st_size < 2_000_000
    meta = json.loads((DEFAULT_CHECKPOINT / "config.json").read_text())
    held = meta["metrics"]["held_out"]
    assert held["edge_f1"] > 0.5 and held["edge_acc"] > 0.8
    assert held["start_reaches_goal"] == 1.0 and held["loop_ascent_max_abs"] < 1e-9
    assert space.dim == space.vae.config.latent_dim and torch.equal(space.bounds[0], -space.bounds[1])


def test_designed_maps_are_valid_street_mdps_with_a_reachable_goal(space, theta):
    envs = space.environments(theta)
    assert len(envs) == 64
    cfg = space.vae.config
    sizes = set()
    for mdp in envs:
        assert mdp.meta["domain"] == "street" and mdp.feature_names == ("length", "travel_time", "ascent")
        assert mdp.meta["feature_scale"] == list(cfg.feature_scale)
        assert cfg.min_nodes <= mdp.num_states <= cfg.max_nodes and mdp.start == 0
        assert mdp.goal != mdp.start and int(mdp.hops_to_goal()[mdp.start]) >= 1
        f = mdp.features[mdp.valid]
        assert torch.isfinite(f).all() and (f >= 0).all() and (f[:, :2] > 0).all()
        # two-way streets: every move has its way back
        moves = {(s, int(mdp.next_state[s, a])) for s in range(mdp.num_states)
                 for a in range(mdp.next_state.shape[1]) if mdp.valid[s, a]}
        assert all((v, u) in moves for u, v in moves) and all(u != v for u, v in moves)
        sizes.add(mdp.num_states)
    assert len(sizes) > 1  # the box spans maps of different sizes
    MDPBatch.of(envs)  # they batch for the planner


def test_designed_ascent_is_loop_consistent(space, theta):
    streets = space.vae.decode_streets(theta)
    for mdp, street in zip(space.environments(theta), streets):
        signed = _signed_changes(mdp)
        elev = street.piece.elevation
        for (u, v), change in signed.items():  # the elevation change of a street is elev[v] - elev[u]
            assert change == pytest.approx(elev[v] - elev[u], abs=1e-9)
        U = nx.Graph(list(signed))
        for cycle in nx.cycle_basis(U):
            total = sum(signed[(u, v)] for u, v in zip(cycle, cycle[1:] + cycle[:1]))
            assert abs(total) < 1e-9
    assert any(nx.cycle_basis(nx.Graph(list(_signed_changes(m)))) for m in space.environments(theta))


def test_same_theta_gives_the_same_maps(space, theta):
    a = space.environments(theta[:16])
    b = load_street_latent_space().environments(theta[:16].clone())
    single = space.environments(theta[5:6])[0]
    for x, y in zip(a, b):
        assert torch.equal(x.next_state, y.next_state) and torch.equal(x.valid, y.valid)
        assert torch.equal(x.features, y.features) and (x.start, x.goal) == (y.start, y.goal)
    # a row decodes alone as in a batch (float64: the same structure, features to the last bits)
    assert torch.equal(single.next_state, a[5].next_state) and single.goal == a[5].goal
    assert torch.allclose(single.features, a[5].features, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="shape"):
        space.environments(theta[:, :3])


def test_environment_design_searches_the_latent_space(space):
    from credtorch.belief import Belief
    from credtorch.envs import load_mdp
    from credtorch.queries.counterfactual import Counterfactual
    from credtorch.queries.design import EnvironmentDesign, EnvironmentDesignConfig

    # seed 7: every one of the 5 designed networks has two different counterfactual routes (with seed 4,
    # none has: the design then returns no query rather than two equal routes)
    g = torch.Generator().manual_seed(7)
    belief = Belief.prior(3, g)
    ed = EnvironmentDesign(Counterfactual(), space, EnvironmentDesignConfig(num_initial=4, bo_iterations=1))
    q = ed.propose(belief, load_mdp("street_3x3"), g)
    assert len(ed.last_trace) == 5 and q.env.meta["design_space"] == "street_latent"
    z = torch.tensor(q.env.meta["latent"], dtype=torch.float64)
    assert bool(((z >= space.bounds[0]) & (z <= space.bounds[1])).all())
