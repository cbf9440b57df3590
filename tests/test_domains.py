"""The two domains: features as defined, bundled maps with real trade-offs, metrics on known cases."""

import numpy as np
import pytest
import torch

from credtorch.core.metrics import belief_entropy, policy_metrics
from credtorch.core.types import Query
from credtorch.core.users import SimulatedUser, ground_truth_weights
from credtorch.envs import BUNDLED, TERRAINS, GridWorld, StreetGrid, load_environment, load_mdp
from credtorch.planning import ValueIteration, rollout
from tests.conftest import ball_weights


def test_grid_features_count_entered_cells(tiny_grid):
    mdp = tiny_grid.to_mdp()
    # from (0, 0) moving right enters gravel (terrain 1), down enters grass (terrain 3)
    right, down = 3, 1
    assert mdp.features[0, right].tolist() == [0, 1, 0, 0]
    assert mdp.features[0, down].tolist() == [0, 0, 0, 1]
    assert not bool(mdp.valid[0, 0]) and not bool(mdp.valid[0, 2])  # no moves off the map
    # route-cost: no horizon (S - 1 moves at most), B = (kappa + 1) c_max e + 1 with c_max = 1, e = 4
    assert mdp.horizon == 8 and mdp.goal_bonus == pytest.approx((1.05 + 1) * 1 * 4 + 1)
    old = mdp.with_model("undiscounted")
    assert old.horizon == 2 * 4 and old.goal_bonus == 2 * old.horizon * 1 + 1


def test_grid_defaults_and_any_size():
    env = GridWorld.from_json({"rows": ["bbbbbbb", "ggggggg"]})
    assert env.start == (0, 0) and env.goal == (1, 6)
    ro = rollout(ValueIteration().plan(env.to_mdp(), torch.tensor([[-0.1, 0.0, 0.0, -0.9]])))
    assert bool(ro.reached_goal[0, 0])


@pytest.mark.parametrize("name", ["arid_highlands", "crossroads_pass", "coastal_village", "forest_desert"])
def test_bundled_grid_maps_have_real_trade_offs(name):
    env = load_environment(name)
    assert env.shape == (15, 15)
    counts = np.bincount(env.terrain.ravel(), minlength=4)
    assert (counts >= 15).all(), dict(zip(TERRAINS, counts))
    w = ball_weights(200, 4, seed=0, sign=-1.0)
    ro = rollout(ValueIteration().plan(env.to_mdp(), w))
    distinct = {tuple(f) for f in ro.features[0].round().long().tolist()}
    assert len(distinct) >= 6  # the optimal route changes as the weights change
    assert bool(ro.reached_goal.all())


def test_street_ascent_is_not_a_telescoping_sum():
    env = load_environment("san_francisco")
    mdp = env.to_mdp()
    assert mdp.feature_names == ("length", "travel_time", "ascent")
    scale = torch.tensor(mdp.meta["feature_scale"], dtype=torch.float64)
    ascent_m = mdp.features[..., 2] * scale[2]
    assert float(ascent_m.min()) >= 0.0 and float(ascent_m.max()) > 10.0
    # routes that differ in total ascent exist even though their net elevation change is the same
    w = ball_weights(200, 3, seed=1)
    ro = rollout(ValueIteration().plan(mdp, w))
    assert len({round(x, 3) for x in ro.features[0, :, 2].tolist()}) >= 2


def test_street_features_are_scaled_per_map():
    """Real maps in the training network's units (each feature's edge mean equals the training
    distribution's, about 3 for every feature); training networks in the paper's units with ascent in
    1/12 m."""
    from credtorch.envs.street import (MAX_GRADE, TRAINING_FEATURE_MEAN, TRAINING_FEATURE_SCALE,
                                       TRAINING_FEATURE_UNIT)

    assert TRAINING_FEATURE_UNIT == (3.0, 3.5, 3.0)
    mdp = load_mdp("helsinki")
    f = mdp.features[mdp.valid]
    assert torch.allclose(f[:, :2].mean(0), torch.tensor(TRAINING_FEATURE_UNIT[:2], dtype=torch.float64))
    for name in ("sf_north", "sf_south"):  # maps with elevation: all three features have edge mean 3-3.5
        g = load_mdp(name)
        fg = g.features[g.valid]
        assert torch.allclose(fg.mean(0), torch.tensor(TRAINING_FEATURE_UNIT, dtype=torch.float64))
    # the training network's ascent has edge mean 0.25 m in raw units, 3 in the scaled ones
    rng = np.random.default_rng(0)
    asc = torch.cat([StreetGrid.sample(rng).to_mdp().features[..., 2].flatten() for _ in range(400)])
    nz = load_mdp("street_3x3").valid.flatten().repeat(400)
    assert abs(float(asc[nz].mean()) - TRAINING_FEATURE_MEAN[2] / TRAINING_FEATURE_SCALE[2]) < 0.15
    assert float(f[:, 2].abs().max()) == 0.0 and mdp.meta["feature_scale"][2] == 1.0  # flat: no elevation
    grid = load_mdp("street_3x3")
    assert grid.meta["feature_scale"] == list(TRAINING_FEATURE_SCALE)
    # the grade cap: no edge rises by more than MAX_GRADE of its length
    sf = load_mdp("san_francisco")
    sc = sf.meta["feature_scale"]
    rise, length = sf.features[..., 2] * sc[2], sf.features[..., 0] * sc[0]
    assert bool((rise <= MAX_GRADE * length + 1e-9).all())


def test_street_grid_parameters():
    env = StreetGrid.sample(np.random.default_rng(0))
    lo, hi = StreetGrid.bounds()
    assert env.params.size == 36 and lo.size == 36
    assert ((env.params.ravel() >= lo) & (env.params.ravel() <= hi)).all()
    G = env.to_graph()
    assert G.number_of_nodes() == 9 and G.number_of_edges() == 24
    mdp = env.to_mdp()
    # ascent one way, the opposite sign the other way
    u, v = 0, 1
    a_uv = [d for _, x, d in G.out_edges(u, data=True) if x == v][0]["elevation_change"]
    a_vu = [d for _, x, d in G.out_edges(v, data=True) if x == u][0]["elevation_change"]
    assert a_uv == -a_vu
    assert mdp.start == 0 and mdp.goal == 8
    assert load_mdp("street_3x3").features.tolist() == mdp.features.tolist()  # seed 0 is the bundled one


def test_all_bundled_maps_load():
    for name in BUNDLED:
        mdp = load_mdp(name)
        assert mdp.num_states >= 9, name


def test_policy_metrics_of_the_truth_are_perfect():
    mdp = load_mdp("forest_desert")
    w = torch.tensor([-0.3, 0.2, -0.6, 0.1], dtype=torch.float64)
    m = policy_metrics(mdp, w, w.view(1, -1).repeat(5, 1))
    assert m.reward_difference_pct == pytest.approx(0.0, abs=1e-9)
    assert m.policy_accuracy == 1.0 and m.jaccard == 1.0
    # a very different belief scores worse on all three
    bad = policy_metrics(mdp, w, -w.view(1, -1))
    assert bad.reward_difference_pct < 0 and bad.policy_accuracy < 0.9 and bad.jaccard < 0.9


def test_policy_accuracy_counts_equally_good_actions_as_right():
    # on a uniform map every shortest route is optimal: a belief with other tie-breaking is still right
    env = GridWorld.from_json({"rows": ["bbbb"] * 4})
    mdp = env.to_mdp()
    m = policy_metrics(mdp, torch.tensor([-0.5, 0, 0, 0.0]), torch.tensor([[-0.9, 0.1, 0.2, 0.3]]))
    assert m.policy_accuracy == 1.0 and m.reward_difference_pct == 0.0


def test_belief_entropy_of_known_distributions():
    g = torch.Generator().manual_seed(0)
    # a 2-D Gaussian of std 0.1: H = log(2 pi e sigma^2)
    s = 0.1 * torch.randn(4000, 2, generator=g, dtype=torch.float64)
    exact = float(np.log(2 * np.pi * np.e * 0.01))
    assert belief_entropy(s, max_kde_samples=4000) == pytest.approx(exact, abs=0.1)
    # narrower beliefs have lower entropy
    assert belief_entropy(0.05 * s) < belief_entropy(s) < belief_entropy(3 * s)


def test_ground_truth_users_and_simulated_answers():
    gt = ground_truth_weights(4, seed=0)
    assert gt.shape == (10, 4) and bool((gt.norm(dim=1) <= 1).all())
    assert torch.equal(gt, ground_truth_weights(4, seed=0))
    mdp = load_mdp("arid_highlands")
    ro = rollout(ValueIteration().plan(mdp, gt[:2]))
    q = Query(ro.trajectory(0, 0), ro.trajectory(0, 1), mdp)
    user = SimulatedUser(gt[0], torch.Generator().manual_seed(1))
    answers = [user.answer(q).value for _ in range(2000)]
    p = torch.sigmoid(gt[0] @ q.psi)
    assert np.mean([a == 1 for a in answers]) == pytest.approx(float(p), abs=0.04)


def test_ground_truth_users_do_not_depend_on_the_thread_count():
    """The users (and so every run spec) are the same bits whatever torch's thread count; the value is the
    one every stored run of seed 0 on GridWorld has (to 1e-12: another CPU's BLAS kernels may sum in
    another order)."""
    before = torch.get_num_threads()
    try:
        out = []
        for t in (1, 2):
            torch.set_num_threads(t)
            out.append(ground_truth_weights(4, 10, seed=0))
    finally:
        torch.set_num_threads(before)
    assert torch.equal(out[0], out[1])
    assert abs(float(out[0][0, 0]) - -0.4503355854599572) < 1e-12
