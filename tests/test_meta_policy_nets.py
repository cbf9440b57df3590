"""The meta-policy networks (credtorch.nn): sizes, checkpoints, the Bellman network's two paths, the U-Net's coarse channel and residual form, the envelope."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.errors import CredError
from credtorch.learned.planners import LearnedPlanner
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import MetaPolicyConfig, build_meta_policy, load_meta_policy, save_meta_policy
from credtorch.nn.meta_policy_data import exact_targets, random_grid
from credtorch.planning.problem import Problem

from tests.meta_policy_helpers import grid_mdp, optimal_counts, tiny_net, unit_weights


def test_grid_network_takes_any_map_size():
    rng = np.random.default_rng(0)
    net = tiny_net("gridworld", load_mdp("arid_highlands").feature_names)
    for size in (5, 9, 33):
        mdp = random_grid(rng, size)
        pol = LearnedPlanner(net).plan(mdp, unit_weights(mdp, n=3))
        assert pol.D.shape == (1, 3, size * size) and bool(torch.isfinite(pol.D).all())


def test_checkpoint_round_trip_and_refused_pickle(tmp_path):
    mdp = load_mdp("sf_north")
    net = tiny_net("street", mdp.feature_names)
    keys = set(net.state_dict())
    LearnedPlanner(net).plan(mdp, unit_weights(mdp, n=2))  # a forward pass must not add parameters
    assert set(net.state_dict()) == keys
    save_meta_policy(net, tmp_path / "ck", extra={"planner": {"lookahead": 2}})
    planner = load_planner(tmp_path / "ck")
    assert planner.lookahead == 2
    w = unit_weights(mdp, n=4)
    assert torch.equal(planner.plan(mdp, w).D, LearnedPlanner(net, lookahead=2).plan(mdp, w).D)

    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"x": Evil()}, tmp_path / "ck" / "model.pt")
    with pytest.raises(CredError, match="refused"):
        load_meta_policy(tmp_path / "ck")
    assert not marker.exists()
    (tmp_path / "ck" / "config.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(CredError, match="not a meta-policy checkpoint"):
        load_meta_policy(tmp_path / "ck")


def test_street_steps_cover_the_longest_route_when_asked():
    """With ``hop_margin >= 0`` the street network runs max(iterations, most hops + margin) steps, so the
    goal's message reaches every state; without it, a fixed number (the checkpoints before it)."""
    mdp = load_mdp("sf_north")
    problem = Problem.of(MDPBatch.of(mdp), unit_weights(mdp, n=2))
    H = int(problem.hops.max())
    assert H > 3
    assert tiny_net("street", mdp.feature_names).steps(problem).tolist() == [3]
    assert tiny_net("street", mdp.feature_names, hop_margin=2).steps(problem).tolist() == [H + 2]
    net = tiny_net("street", mdp.feature_names, hop_margin=0)
    calls = []
    net.step.register_forward_hook(lambda *a: calls.append(1))
    net(problem, extra=5)
    assert len(calls) == H + 5
    assert MetaPolicyConfig.from_dict({"domain": "street", "feature_names": ["a"], "hidden": 4,
                                       "levels": 0, "iterations": 20}).hop_margin == -1


def test_a_maps_learned_values_do_not_depend_on_the_other_maps_of_its_batch():
    """Each map stops at its own step count: sf_north's values alone and batched with the larger helsinki
    map agree (to float32 matmul rounding); with the batch's largest count for all (training) they differ."""
    small, big = load_mdp("sf_north"), load_mdp("helsinki")
    w = unit_weights(small, n=2)
    net = build_meta_policy(MetaPolicyConfig.from_dict(load_planner(domain="street").net.config.to_dict()))
    net.load_state_dict(load_planner(domain="street").net.state_dict())
    net.eval()
    with torch.no_grad():
        alone = net(Problem.of(MDPBatch.of(small), w))[0]
        both = Problem.of(MDPBatch.of([small, big]), torch.stack([w, w]))
        assert int(net.steps(both)[0]) < int(net.steps(both)[1])
        batched = net(both)[0, :, : small.num_states]
        shared = net(both, per_map=False)[0, :, : small.num_states]
    assert torch.allclose(alone, batched, rtol=1e-4, atol=1e-5)
    assert not torch.allclose(alone, shared, rtol=1e-4, atol=1e-5)


def _both_paths(net, problem, **kw):
    """The Bellman network's values on its dense path and on PyG's, with the gradients of their sums."""
    out = {}
    for dense in (True, False):
        net.runs_dense = (lambda d=dense: d)
        net.zero_grad()
        r = net(problem, **kw)
        r.sum().backward()
        out[dense] = (r.detach(), {k: p.grad.clone() for k, p in net.named_parameters()})
    del net.runs_dense
    return out[True], out[False]


@pytest.mark.parametrize("domain", ["gridworld", "street"])
def test_the_dense_bellman_step_is_the_pyg_step(domain, monkeypatch):
    """The dense path (grids: the ``[S, A]`` action table, the first layer split into ``W_h h + (W_e e + b)``,
    checkpointed while training) gives PyG's values and gradients, on a batch of maps of different sizes
    whose step counts differ (each map its own) and with the batch's largest count."""
    rng = np.random.default_rng(3)
    mdps = ([random_grid(rng, 5), random_grid(rng, 7)] if domain == "gridworld"
            else [load_mdp("street_3x3"), load_mdp("sf_north")])
    w = torch.stack([unit_weights(mdps[0], n=3, seed=s) for s in (0, 1)])
    problem = Problem.of(MDPBatch.of(mdps), w)
    net = tiny_net(domain, mdps[0].feature_names, hop_margin=1, **({"arch": "bellman"} if domain == "gridworld" else {}))
    net.train()
    assert int(net.steps(problem)[0]) != int(net.steps(problem)[1])
    S, A = problem.cost.shape[2:]
    for chunk_edges, kw in ((1 << 21, {}), (1 << 21, {"per_map": False, "extra": 2}), (2 * S * A, {})):
        monkeypatch.setattr(type(net), "CHUNK_EDGES", chunk_edges)  # the last: 2 weights per chunk (3 weights)
        (vd, gd), (vp, gp) = _both_paths(net, problem, **kw)
        assert torch.allclose(vd, vp, rtol=1e-4, atol=1e-6), kw
        for k in gp:
            assert torch.allclose(gd[k], gp[k], rtol=1e-3, atol=1e-5), (k, kw, chunk_edges)
    assert net.runs_dense() == (domain == "gridworld")


def test_the_grid_architecture_is_named_in_the_config():
    """``arch``: checkpoints written before it load as the U-Net (grids) or the Bellman network (streets);
    the U-Net is refused on street graphs."""
    from credtorch.nn.bellman_meta_policy import BellmanMetaPolicy
    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    old = {"domain": "gridworld", "feature_names": ["a", "b"], "hidden": 4, "levels": 1, "iterations": 1}
    assert MetaPolicyConfig.from_dict(old).arch == "unet"
    assert isinstance(build_meta_policy(MetaPolicyConfig.from_dict(old)), GridMetaPolicy)
    assert isinstance(build_meta_policy(MetaPolicyConfig.from_dict({**old, "arch": "bellman"})), BellmanMetaPolicy)
    assert MetaPolicyConfig.from_dict({**old, "domain": "street"}).arch == "bellman"
    with pytest.raises(ValueError, match="arch"):
        MetaPolicyConfig("street", ("a",), arch="unet")
    with pytest.raises(ValueError, match="arch"):
        MetaPolicyConfig("gridworld", ("a",), arch="vin")


def test_the_envelope_of_the_optimal_routes_counts_is_the_exact_cost_to_go():
    """``D*(s; w) = min over routes of n . (kappa - w)``: with one component per weight, set to that
    weight's optimal route (its terrain counts as length ratio and mix), the envelope gives ``D*`` for every
    weight and state (each component is a real route, so none is below ``D*``; its own is ``D*``)."""
    from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy
    from credtorch.planning.problem import hops_to_goal

    mdp = random_grid(np.random.default_rng(3), 6)
    w = unit_weights(mdp, n=7, seed=2)
    counts = optimal_counts(mdp, w)  # [B, S, D]
    hops = hops_to_goal(mdp).double()
    n = counts.sum(-1)  # route lengths
    keep = hops > 0
    length = torch.ones(w.shape[0], mdp.num_states, dtype=torch.float64)
    length[:, keep] = n[:, keep] / hops[keep]
    mix = torch.where(n.unsqueeze(-1) > 0, counts / n.clamp_min(1).unsqueeze(-1), 0.25)
    problem = Problem.of(MDPBatch.of(mdp), w)
    c = EnvelopeMetaPolicy.terrain_costs(problem, 0)  # [B, D]
    terrain = torch.as_tensor(mdp.meta["terrain"]).reshape(-1)
    entered = terrain[mdp.next_state]  # [S, A]
    assert torch.allclose(problem.cost[0][:, mdp.valid], c[:, entered[mdp.valid]])  # the MDP's own move costs
    rho = EnvelopeMetaPolicy.envelope(length, mix, c, problem.cbar[0].view(-1, 1, 1))
    D = rho * hops * problem.cbar[0].view(-1, 1)
    D_star = exact_targets(mdp, w).cost_to_go
    assert torch.allclose(D[:, keep], D_star[:, keep], rtol=1e-9, atol=1e-9)
    assert bool((length[:, keep] >= 1 - 1e-12).all())  # a route has at least hops moves


def test_the_envelope_network_runs_its_u_net_once_per_map_for_any_weights():
    """The trunk sees no ``w``: one call per map whatever ``B``, and a weight's values do not depend on the
    other weights planned with it; any map size."""
    from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy

    net = tiny_net("gridworld", ("brick", "gravel", "sand", "grass"), arch="envelope", components=3)
    assert isinstance(net, EnvelopeMetaPolicy)
    calls = []
    net.head.register_forward_hook(lambda *a: calls.append(1))
    rng = np.random.default_rng(1)
    mdps = [random_grid(rng, 7), random_grid(rng, 12)]
    w = unit_weights(mdps[0], n=5)
    with torch.no_grad():
        rho = net(Problem.of(MDPBatch.of(mdps), w))
        assert len(calls) == 2 and rho.shape == (2, 5, 144) and bool((rho > 0).all())
        one = net(Problem.of(MDPBatch.of(mdps[1]), w[2:3]))
    assert torch.allclose(one[0, 0], rho[1, 2], rtol=1e-5)
    pol = LearnedPlanner(net).plan(mdps[1], w)
    assert bool(torch.isfinite(pol.D).all())


def test_the_coarse_cost_to_go_is_dijkstra_on_the_block_graph():
    """:func:`coarse_cost_to_go` against networkx's Dijkstra on the block graph its docstring defines, on
    a map whose blocks are partial at two edges and whose goal is inside."""
    import networkx as nx

    from credtorch.nn.grid_meta_policy import coarse_cost_to_go

    rng = np.random.default_rng(3)
    H, W, f = 11, 8, 3
    terrain = rng.integers(0, 4, (H, W))
    mdp = grid_mdp(terrain, goal=(7, 4))
    w = unit_weights(mdp, n=5, seed=2)
    prob = Problem.of(MDPBatch.of(mdp), w)
    Dc, mb = coarse_cost_to_go(prob, 0, f)
    Hc, Wc = 4, 3
    assert Dc.shape == mb.shape == (5, Hc, Wc)
    kappa = float(mdp.move_cost[mdp.valid].max())
    for b in range(5):
        entry = kappa - w[b].double().numpy()[terrain]
        means = {(i, j): entry[i * f:(i + 1) * f, j * f:(j + 1) * f].mean() for i in range(Hc) for j in range(Wc)}
        G = nx.DiGraph()
        for (i, j), m in means.items():
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                if (i + di, j + dj) in means:
                    G.add_edge((i, j), (i + di, j + dj), weight=f * (m + means[i + di, j + dj]) / 2)
        dist = nx.single_source_dijkstra_path_length(G.reverse(), (7 // f, 4 // f))
        for (i, j), m in means.items():
            assert mb[b, i, j].item() == pytest.approx(m, rel=1e-12)
            assert Dc[b, i, j].item() == pytest.approx(dist[i, j], rel=1e-12)


def test_the_coarse_ratio_is_one_on_a_map_of_one_terrain_and_follows_the_terrain_elsewhere():
    from credtorch.nn.grid_meta_policy import coarse_ratio

    mdp = grid_mdp(np.full((20, 13), 2), goal=(15, 3))
    w = unit_weights(mdp, n=4)
    rho = coarse_ratio(Problem.of(MDPBatch.of(mdp), w), 0, 4)
    assert rho.shape == (4, 20, 13)
    assert torch.allclose(rho, torch.ones_like(rho), rtol=1e-12)
    # two terrains: the cheap half's ratio lies below the costly half's, for a weight that prefers the cheap one
    terrain = np.zeros((16, 16), dtype=int)
    terrain[:, 8:] = 3
    mdp = grid_mdp(terrain, goal=(8, 8))
    w = torch.tensor([[0.9, 0.0, 0.0, -0.4]])
    rho = coarse_ratio(Problem.of(MDPBatch.of(mdp), w), 0, 4)[0]
    assert rho[:, :4].mean() < 1 < rho[:, 12:].mean()


def test_a_residual_network_starts_at_the_coarse_ratio_and_corrects_it():
    """``residual``: an untrained network is the coarse value iteration itself (``rho = rho_c``, to float32's
    rounding of ``log rho_c``), and its output moves ``rho`` by the factor ``exp(4 tanh(out / 4))``."""
    from credtorch.nn.grid_meta_policy import GridMetaPolicy, coarse_ratio

    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=4,
                                             coarse=4, residual=True)).eval()
    assert net.enc[0][0].in_channels == GridMetaPolicy.in_channels(4)  # 2 D + 5 goal and cost channels + log rho_c
    for side in (9, 40):
        mdp = random_grid(np.random.default_rng(side), side)
        prob = Problem.of(MDPBatch.of(mdp), unit_weights(mdp, n=3))
        rho_c = coarse_ratio(prob, 0, 4).flatten(1)
        with torch.no_grad():
            rho = net(prob)[0]
        assert torch.allclose(rho.double(), rho_c, rtol=1e-6)
        with torch.no_grad():
            net.head.bias.fill_(1.0)
            moved = net(prob)[0]
            net.head.bias.zero_()
        assert torch.allclose(moved.double(), rho_c * np.exp(4 * np.tanh(0.25)), rtol=1e-5)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), residual=True)


def test_the_residual_network_reads_no_input_that_grows_with_the_map():
    """The goal channels of a cell depend on its offset to the goal, not on the map's size: the same cell of
    a 12 x 12 map and of a 60 x 60 map (the same goal offset) gets the same channels; every channel is within
    [-1, 1]. The absolute ones (:meth:`GridMetaPolicy.map_channels`) differ between the two."""
    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    def channels(side, absolute=False):
        mdp = grid_mdp(np.zeros((side, side), dtype=int), goal=(3, 4))
        prob = Problem.of(MDPBatch.of(mdp), unit_weights(mdp, n=1))
        return (GridMetaPolicy.map_channels if absolute else GridMetaPolicy.residual_channels)(prob, 0)[1]

    small, large = channels(12), channels(60)
    assert small.shape == (4, 12, 12) and large.shape == (4, 60, 60)
    assert torch.equal(small, large[:, :12, :12])
    assert float(large.abs().max()) <= 1.0 and torch.equal(large[3, 59, 59], torch.tensor(1.0, dtype=torch.float64))
    assert not torch.equal(channels(12, True), channels(60, True)[:, :12, :12])
