"""The planner surrogate of environment design (credtorch.nn.surrogate) and SurrogateDesign."""

import itertools
import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import torch

from credtorch.belief.belief import Belief
from credtorch.envs.street import StreetGrid
from credtorch.errors import CredError
from credtorch.nn.surrogate import (RouteFeatureSurrogate, SurrogateConfig, default_checkpoint, feature_errors,
                                    load_surrogate, route_feature_data, save_surrogate)
from credtorch.queries.counterfactual import Counterfactual
from credtorch.queries.design import SurrogateDesign, SurrogateDesignConfig
from credtorch.queries.information import information_gain
from credtorch.queries.methods import design_space, make_generator

ROOT = Path(__file__).resolve().parents[1]


def _brute_force_route_features(mdp, w: torch.Tensor) -> np.ndarray:
    """Features of the cheapest simple path from start to goal under the route-cost model's move costs
    ``1.05 ||f|| - w . f``, by enumerating every simple path of the 3 x 3 network."""
    G = nx.DiGraph()
    f = mdp.features.numpy()
    for s in range(mdp.num_states):
        for a in range(mdp.num_actions):
            if mdp.valid[s, a]:
                G.add_edge(s, int(mdp.next_state[s, a]), f=f[s, a])
    best, best_cost = None, np.inf
    for path in nx.all_simple_paths(G, mdp.start, mdp.goal):
        feats = sum(G.edges[u, v]["f"] for u, v in zip(path, path[1:]))
        cost = sum(1.05 * np.linalg.norm(G.edges[u, v]["f"]) - float(w @ torch.as_tensor(G.edges[u, v]["f"],
                                                                                           dtype=w.dtype))
                   for u, v in zip(path, path[1:]))
        if cost < best_cost - 1e-9:
            best, best_cost = feats, cost
    return best


@pytest.mark.numerics
def test_training_targets_are_the_exact_optimal_routes():
    space = design_space("street")
    data = route_feature_data(space, 6, 4, torch.Generator().manual_seed(3))
    lo, hi = space.bounds
    envs = space.environments(lo + data["u"] * (hi - lo))
    for e, mdp in enumerate(envs):
        for b in range(4):
            want = _brute_force_route_features(mdp.with_model("route-cost"), data["w"][e, b])
            np.testing.assert_allclose(data["phi"][e, b].numpy(), want, rtol=1e-5, atol=1e-5)


def _tiny_net(d: int, D: int, seed: int = 0) -> RouteFeatureSurrogate:
    with torch.random.fork_rng(devices=[]):  # a seeded throwaway network; the global state is restored
        torch.manual_seed(seed)
        net = RouteFeatureSurrogate(SurrogateConfig(d, D, hidden=16, layers=2, feature_names=("a", "b", "c")[:D]))
    with torch.no_grad():
        net.target_std.fill_(3.0)
        net.target_mean.fill_(5.0)
    return net.eval()


@pytest.mark.numerics
def test_surrogate_gain_is_the_best_pair_gain_of_the_predicted_features():
    net = _tiny_net(36, 3)
    space = design_space("street")
    sd = SurrogateDesign(Counterfactual(), space, net)
    g = torch.Generator().manual_seed(0)
    u = torch.rand(5, 36, generator=g, dtype=torch.float64)
    W = torch.randn(4, 3, generator=g, dtype=torch.float64) * 0.5
    samples = torch.randn(300, 3, generator=g, dtype=torch.float64) * 0.4
    like = Belief.prior(3, g).likelihood
    got = sd.surrogate_gain(u, W, samples, like)
    with torch.no_grad():
        phi = net.double()(u[:, None].expand(5, 4, 36), W[None].expand(5, 4, 3))
    for s in range(5):
        gains = [float(information_gain((phi[s, i] - phi[s, j])[None], samples, like))
                 for i, j in itertools.combinations(range(4), 2)]
        assert float(got[s]) == pytest.approx(max(gains), abs=1e-12)
    # differentiable in the design variables
    uu = u[:2].clone().requires_grad_(True)
    sd.surrogate_gain(uu, W, samples, like).sum().backward()
    assert uu.grad is not None and torch.isfinite(uu.grad).all() and uu.grad.abs().sum() > 0


@pytest.mark.numerics
def test_surrogate_design_returns_an_exact_query_and_is_reproducible():
    space = design_space("street")
    net = _tiny_net(36, 3)
    cfg = SurrogateDesignConfig(screen=64, starts=4, steps=3, exact_checks=4, info_samples=64, surrogate_weights=5)
    belief = Belief.prior(3, torch.Generator().manual_seed(1))
    qs = []
    for _ in range(2):
        sd = SurrogateDesign(Counterfactual(), space, net, cfg)
        qs.append(sd.design(belief, torch.Generator().manual_seed(7)))
        trace = sd.last_trace
    a, b = qs
    assert a.env.meta["street_params"] == b.env.meta["street_params"]
    assert a.info_gain == b.info_gain == pytest.approx(max(trace), abs=1e-10)
    assert len(trace) == cfg.exact_checks + cfg.exact_checks // 2
    # the reported gain is exact: recompute it from the two routes' features on the belief's samples
    from credtorch.core.metrics import evenly_spaced

    exact = information_gain((a.a.features - a.b.features)[None].to(torch.float64),
                             evenly_spaced(belief.samples, 5000), belief.likelihood)
    assert a.info_gain == pytest.approx(float(exact), abs=1e-9)
    # and the routes are optimal ones in that environment (CR's routes come from exact planning)
    env = StreetGrid("x", np.array(a.env.meta["street_params"])).to_mdp()
    assert a.a.states[0] == env.start and a.a.states[-1] == env.goal


def test_checkpoint_round_trip_and_refusals(tmp_path):
    space = design_space("street")
    net = _tiny_net(36, 3)
    save_surrogate(net, space, tmp_path / "ok")
    back, meta = load_surrogate(tmp_path / "ok", space)
    u, w = torch.rand(3, 36), torch.rand(3, 3)
    assert torch.equal(back(u, w), net(u, w))
    with pytest.raises(CredError, match="design space"):
        load_surrogate(tmp_path / "ok", design_space("gridworld"))
    # a pickled object instead of a state dict is refused with one line
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((tmp_path / "ok" / "config.json").read_text())
    torch.save({"x": Path("evil")}, bad / "model.pt")
    with pytest.raises(CredError) as e:
        load_surrogate(bad)
    assert "\n" not in str(e.value)
    cfg = json.loads((tmp_path / "ok" / "config.json").read_text())
    cfg["format"] = "something/1"
    (bad / "config.json").write_text(json.dumps(cfg))
    (bad / "model.pt").write_bytes((tmp_path / "ok" / "model.pt").read_bytes())
    with pytest.raises(CredError, match="not a surrogate checkpoint"):
        load_surrogate(bad)


@pytest.mark.slow  # a quality check of the shipped networks
@pytest.mark.parametrize("domain", ["street", "gridworld"])
def test_shipped_surrogate_loads_and_is_accurate_on_fresh_environments(domain):
    space = design_space(domain)
    net, meta = load_surrogate(default_checkpoint(space), space)
    data = route_feature_data(space, 48, 8, torch.Generator().manual_seed(12345))
    err = feature_errors(net, data)
    # rough bars well above the training's held-out numbers (config.json): a broken scaling, a wrong
    # input order or an untrained network is far worse (predicting the mean gives 0.4-0.8)
    assert err["relative_mae_mean"] < 0.25, err
    assert meta["metrics"]["gain_rank"]["spearman_mean"] > 0.3


def test_cred_uses_the_surrogate_design():
    gen = make_generator("cred", "street")
    assert isinstance(gen, SurrogateDesign) and gen.name == "cred"


@pytest.mark.slow
def test_training_script_tiny_budget(tmp_path):
    out = tmp_path / "sur"
    subprocess.run([sys.executable, str(ROOT / "train" / "train_surrogate.py"), "--space", "street_params",
                    "--n-train", "64", "--n-val", "16", "--epochs", "1", "--gain-beliefs", "1", "--gain-envs", "16",
                    "--threads", "1", "--quiet", "--out-dir", str(out)], check=True, capture_output=True)
    net, meta = load_surrogate(out, design_space("street"))
    assert meta["training"]["n_train"] == 64 and meta["metrics"]["epochs"] == 1
    assert set(meta["metrics"]["feature_error"]["relative_mae"]) == {"length", "travel_time", "ascent"}


@pytest.mark.slow
def test_training_script_for_a_candidate_grid_vae(tmp_path):
    """``--grid-vae`` trains the surrogate of another VAE's latent space: it loads with that space (its
    fingerprint is the decoder's) and is refused by the shipped one; without ``--out-dir`` it is refused."""
    from credtorch.nn.grid_vae import GridVAE, GridVAEConfig, save_grid_vae

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(3)
        vae = GridVAE(GridVAEConfig(latent_dim=3, channels=(8, 8, 8), hidden=16, decoder_channels=8,
                                    decoder_layers=2))
    save_grid_vae(vae.eval(), tmp_path / "vae")
    cmd = [sys.executable, str(ROOT / "train" / "train_surrogate.py"), "--space", "grid_vae_latent",
           "--grid-vae", str(tmp_path / "vae")]
    refused = subprocess.run(cmd, capture_output=True, text=True)
    assert refused.returncode == 2 and "--out-dir" in refused.stderr
    out = tmp_path / "sur"
    subprocess.run(cmd + ["--n-train", "32", "--n-val", "8", "--epochs", "1", "--gain-beliefs", "0",
                          "--threads", "1", "--quiet", "--out-dir", str(out)], check=True, capture_output=True)
    space = design_space("gridworld", grid_vae=tmp_path / "vae")
    assert space.dim == 3
    net, meta = load_surrogate(out, space)
    with pytest.raises(CredError, match="design space"):
        load_surrogate(out, design_space("gridworld"))


def test_design_search_refuses_a_candidate_vae_without_its_surrogate_and_folder(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("design_search", ROOT / "evaluate" / "design" / "search.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for extra in (["--domain", "gridworld"], ["--domain", "street", "--surrogate", "x", "--out", str(tmp_path)],
                  ["--domain", "gridworld", "--surrogate", "x"]):
        with pytest.raises(SystemExit) as e:
            mod.main(["--grid-vae", str(tmp_path)] + extra)
        assert e.value.code == 2
    assert not any(tmp_path.iterdir())
