"""evaluate/design/anatomy.py: the size and direction decomposition of a query's information gain (and the
other parts of evaluate/design/ and evaluate/learned_planner/ it leans on)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import numpy as np
import torch

from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.queries.information import information_gain


def _module(name: str = "design/anatomy"):
    """``evaluate/<name>.py`` as a module."""
    spec = importlib.util.spec_from_file_location(name.replace("/", "_"),
                                                  Path(__file__).resolve().parents[1] / "evaluate" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_direction_gain_is_the_gain_at_the_common_size():
    """With one user the common size is RR's own |psi|, so RR's direction gain is its gain; every
    method's values are recorded per user with a positive size."""
    res = _module().anatomy("street", users=1, seed=0, answers=(3,), methods=("rr", "cr"))
    v = res["values"]["3"]
    assert res["common_size"]["3"] == pytest.approx(v["rr"]["size"][0])
    assert v["rr"]["direction_gain"][0] == pytest.approx(v["rr"]["gain"][0], abs=1e-9)
    assert 0 <= v["cr"]["direction_gain"][0] <= 0.6932
    # CR's pair is far smaller than RR's here, so its direction gain (at RR's size) differs from its gain
    assert v["cr"]["size"][0] < 0.5 * v["rr"]["size"][0]
    assert v["cr"]["direction_gain"][0] > v["cr"]["gain"][0] + 0.01


def test_larger_feature_differences_make_answers_less_noisy():
    """The premise of the decomposition: for a direction through the belief's middle, scaling psi up
    raises the gain towards H(I) = log 2 (the answer noise E_w[H(I | w)] falls)."""
    g = torch.Generator().manual_seed(0)
    samples = torch.randn(4000, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor([0.0, -0.5, -0.5],
                                                                                        dtype=torch.float64)
    u = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    gains = [float(information_gain(s * u, samples, BoltzmannLikelihood())[0]) for s in (1.0, 5.0, 25.0, 125.0)]
    assert gains == sorted(gains) and gains[-1] > 0.6 and gains[0] < 0.05


@pytest.mark.parametrize("n0,L,dim", [(2, 4, 2), (3, 5, 3), (0, 3, 3), (4, 4, 4)])
def test_bound_candidates_are_exactly_the_route_differences(n0, L, dim):
    """Brute force: every a - b with a, b non-negative integer vectors of sums in [n0, L], up to sign and
    without 0, is a candidate, with m(psi) the least L' that still holds it; and nothing else is."""
    import itertools

    psi, m = _module("design/bound").candidates(n0, L, dim)
    got = {tuple(int(x) for x in p): int(k) for p, k in zip(psi, m)}
    vecs = [v for v in itertools.product(range(L + 1), repeat=dim) if n0 <= sum(v) <= L]
    want: dict[tuple, int] = {}
    for a in vecs:
        for b in vecs:
            d = tuple(x - y for x, y in zip(a, b))
            if not any(d):
                continue
            if next(x for x in d if x) < 0:
                d = tuple(-x for x in d)
            want[d] = min(want.get(d, L + 1), max(sum(a), sum(b)))
    assert got == want


def test_bound_is_above_every_real_query_of_short_routes():
    """G(L) at a belief is at least the gain of CR's query on the training map and of every pair of
    fewest-move routes of random terrains (each route has 28 moves, so G(28) bounds them); RR's walks are
    longer and may exceed it."""
    from credtorch.study.compare import random_answer_beliefs, training_map
    from credtorch.envs.gridworld import GridWorld
    from credtorch.planning import ValueIteration, rollout
    from credtorch.queries.base import InformationConfig
    from credtorch.core.metrics import evenly_spaced
    from credtorch.core.users import ground_truth_weights

    mod = _module("design/bound")
    env, train = training_map("gridworld")
    belief = random_answer_beliefs(train, ground_truth_weights(4, 10, seed=0)[0], 0, 0, (3,))[3]
    psi, m = mod.candidates(28, 28, 4)
    G = mod.bounds(belief, psi, m, [28], recheck=200)[28][0]
    rng = np.random.default_rng(0)
    full = evenly_spaced(belief.samples, InformationConfig().num_samples).to(torch.float64)
    w = belief.samples[::500][:8].to(torch.float64)
    best = 0.0
    for i in range(6):
        t = rng.integers(0, 4, env.shape)
        mdp = GridWorld(f"r{i}", t, env.start, env.goal).to_mdp().with_model(train.model.name)
        ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
        short = ro.length[0] == 28
        f = ro.features[0][short].to(torch.float64)
        if len(f) > 1:
            d = (f[:, None] - f[None]).reshape(-1, 4)
            best = max(best, float(information_gain(d, full, belief.likelihood).max()))
    assert 0.3 < best <= G + 1e-9


def test_design_search_asks_rr_afresh_for_every_user():
    """RR keeps the pool of routes it drew at its first query; the design study must not reuse user 0's
    pool for user 1: each user's RR value is the query ``cred compare-queries`` asks (compare.ask)."""
    from credtorch.study.compare import ask, compare_seeds, query_seed, random_answer_beliefs, training_map
    from credtorch.core.users import ground_truth_weights

    res = _module("design/search").run("street", users=2, seed=7, variants=["rr"], answers=(3,))
    env, train = training_map("street")
    w = ground_truth_weights(train.feature_dim, 10, seed=7)
    for u in range(2):
        belief = random_answer_beliefs(train, w[u], 7, u, (3,))[3]
        q, _ = ask("rr", "street", env, train, belief, query_seed(compare_seeds(7, u)[2], 3))
        assert res["gains"]["3"]["rr"][u] == pytest.approx(float(q.info_gain), abs=1e-12)


def test_design_search_rerun_of_one_variant_keeps_the_others(tmp_path):
    mod = _module("design/search")
    old = {"domain": "street", "seed": 7, "users": 2, "answers": [3], "variants": ["rr", "cr", "bo"],
           "gains": {"3": {"rr": [0.1, 0.2], "cr": [0.3, 0.4], "bo": [0.5, 0.6]}},
           "seconds": {"3": {"rr": [1, 1], "cr": [2, 2], "bo": [3, 3]}}}
    path = tmp_path / "street.json"
    path.write_text(json.dumps(old))
    new = {**old, "variants": ["rr"], "gains": {"3": {"rr": [0.7, 0.8]}}, "seconds": {"3": {"rr": [9, 9]}}}
    merged = mod.merge_previous(path, new)
    assert merged["variants"] == ["rr", "cr", "bo"]
    assert merged["gains"]["3"] == {"rr": [0.7, 0.8], "cr": [0.3, 0.4], "bo": [0.5, 0.6]}
    assert merged["seconds"]["3"]["rr"] == [9, 9] and merged["seconds"]["3"]["bo"] == [3, 3]
    other_seed = {**new, "seed": 8}  # other beliefs: nothing of the old run may be mixed in
    assert mod.merge_previous(path, other_seed) == other_seed
    assert mod.merge_previous(tmp_path / "absent.json", new) == new


def test_meta_policy_evaluation_refuses_a_negative_lookahead(tmp_path):
    with pytest.raises(SystemExit) as e:
        _module("learned_planner/quality").main(["--lookaheads", "-1", "--out", str(tmp_path)])
    assert e.value.code == 2


def test_exact_search_starts_from_the_default_design_and_only_climbs():
    """The exact-search diagnostic evaluates the default design's candidates first (the same draws of the
    query's generator), so its query is at least the default's; every evaluated gain is exact CR's, and
    its query is the best of them."""
    from credtorch.belief.belief import Belief
    from credtorch.queries.methods import design_space
    from credtorch.nn.surrogate import RouteFeatureSurrogate, SurrogateConfig
    from credtorch.queries.counterfactual import Counterfactual
    from credtorch.queries.design import SurrogateDesign, SurrogateDesignConfig

    mod = _module("design/search")
    space = design_space("street")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = RouteFeatureSurrogate(SurrogateConfig(36, 3, hidden=16, layers=2, feature_names=("a", "b", "c")))
    cfg = SurrogateDesignConfig(screen=64, starts=4, steps=3, exact_checks=4, info_samples=64, surrogate_weights=5)
    belief = Belief.prior(3, torch.Generator().manual_seed(1))
    base = SurrogateDesign(Counterfactual(), space, net.eval(), cfg)
    q0 = base.design(belief, torch.Generator().manual_seed(7))
    es = mod.ExactSearch(Counterfactual(), space, net.eval(), cfg, generations=3, elite=2, children=3)
    q = es.design(belief, torch.Generator().manual_seed(7))
    n0 = cfg.exact_checks + cfg.exact_checks // 2
    assert len(es.last_trace) == n0 + 3 * 2 * 3
    assert es.last_trace[:n0] == base.last_trace  # the default design's candidates, evaluated the same
    assert q.info_gain >= q0.info_gain and q.info_gain == max(es.last_trace)


def test_grid_vae_reconstruction_scores_recall_and_precision_per_terrain():
    mod = _module("design/grid_vae")

    class Stub:  # "reconstructs" every brick cell as gravel and everything else as it is
        def one_hot(self, t):
            return t

        def encode(self, x):
            return x, None

        def decode_terrain(self, z):
            return torch.where(z == 0, 1, z)

    maps = torch.tensor([[[0, 1], [2, 3]], [[0, 0], [1, 3]]])
    r = mod.reconstruction(Stub(), maps)
    assert r["accuracy"] == pytest.approx(5 / 8)
    assert r["recall"]["brick"] == 0.0 and r["recall"]["gravel"] == 1.0 and r["recall"]["grass"] == 1.0
    assert r["precision"]["gravel"] == pytest.approx(2 / 5) and r["precision"]["brick"] == 0.0


def test_grid_vae_candidate_refuses_a_missing_checkpoint(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _module("design/grid_vae").main(["--candidate", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no config.json" in err[0] and not (tmp_path / "o").exists()


def test_grid_bound_reads_cred_by_unit_and_only_under_its_horizon(tmp_path):
    """CRED's gains come from a pooled same-belief comparison by [seed, user], and only when that file's
    trajectory horizon and belief horizon are the run's (the old S-1 file must not be paired with 2e RR)."""
    from credtorch.study.compare import BELIEF_HORIZON

    mod = _module("design/bound")
    cfg = {"horizon": {"rule": "2e", "moves": {"m": 56}}, "belief_horizon": BELIEF_HORIZON, "users": 2,
           "units": [[0, 0], [0, 1], [1, 0], [1, 1]]}
    res = {"config": cfg, "users": {"3": {"cred": [1, 2, 3, 4], "rr": [5, 6, 7, 8]}, "10": {"cred": [9, 10, 11, 12]}}}
    path = tmp_path / "c.json"
    path.write_text(json.dumps(res))
    got = mod.stored_gains(path, seed=1, users=2, horizon="2e", answers=(3, 10))
    assert got == {"3": {"cred": [3, 4], "rr": [7, 8]}, "10": {"cred": [11, 12]}}
    assert mod.stored_gains(path, seed=1, users=3, horizon="2e", answers=(3,)) is None  # no user 2 of seed 1
    assert mod.stored_gains(path, seed=0, users=2, horizon="S-1", answers=(3,)) is None
    old = {"config": {"seed": 0, "users": 2}, "users": res["users"]}  # before the horizon was a setting
    path.write_text(json.dumps(old))
    assert mod.stored_gains(path, seed=0, users=2, horizon="2e", answers=(3,)) is None
    assert mod.stored_gains(tmp_path / "absent.json", seed=0, users=2, horizon="2e", answers=(3,)) is None


def test_design_search_merges_only_runs_of_the_same_horizon(tmp_path):
    mod = _module("design/search")
    h = {"rule": "2e", "moves": {"street_3x3": 8}}
    old = {"domain": "street", "seed": 7, "users": 1, "answers": [3], "variants": ["rr", "bo"], "horizon": h,
           "belief_horizon": "2e", "gains": {"3": {"rr": [0.1], "bo": [0.2]}}, "seconds": {"3": {"rr": [1], "bo": [2]}}}
    path = tmp_path / "street.json"
    path.write_text(json.dumps(old))
    new = {**old, "variants": ["rr"], "gains": {"3": {"rr": [0.3]}}, "seconds": {"3": {"rr": [3]}}}
    assert mod.merge_previous(path, new)["variants"] == ["rr", "bo"]
    other = {**new, "horizon": {"rule": "S-1", "moves": {"street_3x3": 8}}}
    assert mod.merge_previous(path, other) == other
