"""train/train_meta_policy.py, the LightningModule's loss terms and the training data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.learned.planners import LearnedPlanner
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import MetaPolicyConfig, build_meta_policy, load_meta_policy, save_meta_policy
from credtorch.nn.meta_policy_data import exact_targets, random_grid, random_street
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns
from credtorch.planning.problem import Problem

from tests.conftest import load_script
from tests.meta_policy_helpers import optimal_counts, tiny_net, unit_weights


def test_training_script_tiny_budget_exports_a_loadable_checkpoint(tmp_path):

    mod = load_script("train/train_meta_policy.py")
    out = mod.main(["--domain", "gridworld", "--n-train", "6", "--n-val", "2", "--epochs", "2",
                    "--hidden", "4", "--out-dir", str(tmp_path / "g"), "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["data"]["maps"] == 6 and "val/agreement" in meta["metrics"]["held_out"]
    assert len(out["history"]) == 2
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = unit_weights(mdp, n=4)
    ro = rollout(planner.plan(mdp, w))
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]))


def test_street_training_with_extra_steps_is_seeded_and_exports_its_step_rule(tmp_path):
    """The street path of the training script: extra steps drawn from the run's seed (same seed, same
    network), ``hop_margin`` exported in config.json and used by the loaded planner."""

    mod = load_script("train/train_meta_policy.py")
    args = ["--domain", "street", "--n-train", "8", "--n-val", "2", "--epochs", "1", "--hidden", "4",
            "--iterations", "2", "--hop-margin", "1", "--extra-iterations", "3", "--quiet", "--threads", "1"]
    for d in ("a", "b"):
        mod.main(args + ["--out-dir", str(tmp_path / d)])
    mod.main(args[:-5] + ["--extra-iterations", "0", "--quiet", "--threads", "1", "--out-dir", str(tmp_path / "c")])
    meta = json.loads((tmp_path / "a" / "config.json").read_text())
    assert meta["model"]["hop_margin"] == 1 and meta["training"]["extra_iterations"] == 3
    sa, sb, sc = (torch.load(tmp_path / d / "model.pt", weights_only=True) for d in "abc")
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa), "the extra steps change what is learned"
    with pytest.raises(SystemExit) as e:  # street options are refused for the grid network
        mod.main(["--domain", "gridworld", "--extra-iterations", "2", "--out-dir", str(tmp_path / "g")])
    assert e.value.code == 2
    planner = load_planner(tmp_path / "a", checked=True)
    assert planner.learned.net.config.hop_margin == 1
    mdp = load_mdp("sf_north")
    w = unit_weights(mdp, n=3)
    ro = rollout(planner.plan(mdp, w))
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(ro, w[None]), route_returns(exact, w[None]), atol=1e-9 * mdp.goal_bonus)


def test_street_training_data_keeps_away_from_the_helsinki_test_map():
    from credtorch.envs import load_environment
    from credtorch.nn.meta_policy_data import HOLDOUT_M, _test_center, _xy, extract_graph

    G = extract_graph("helsinki")
    center = _test_center(G)
    test_nodes = set(load_environment("helsinki").graph.nodes)
    rng = np.random.default_rng(3)
    for _ in range(4):
        mdp = random_street(rng)
        if mdp.num_states > 9 and set(mdp.state_labels) <= set(G.nodes):
            assert not (set(mdp.state_labels) & test_nodes)
            assert min(np.linalg.norm(_xy(G, n) - center) for n in mdp.state_labels) >= HOLDOUT_M


def test_grid_bellman_training_tiny_budget_exports_its_architecture(tmp_path):

    mod = load_script("train/train_meta_policy.py")
    mod.main(["--domain", "gridworld", "--arch", "bellman", "--n-train", "4", "--n-val", "2", "--epochs", "1",
              "--hidden", "4", "--iterations", "2", "--hop-margin", "1", "--extra-iterations", "2",
              "--grid-sides", "5", "6", "--out-dir", str(tmp_path / "g"), "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["model"]["arch"] == "bellman" and meta["data"]["grid_sides"] == [5, 6]
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = unit_weights(mdp, n=3)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(rollout(planner.plan(mdp, w)), w[None]), route_returns(exact, w[None]))
    for bad in (["--arch", "unet", "--hop-margin", "2"], ["--grid-sides", "4"]):
        with pytest.raises(SystemExit) as e:
            mod.main(["--domain", "gridworld", *bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        mod.main(["--domain", "street", "--arch", "unet", "--out-dir", str(tmp_path / "x")])
    assert e.value.code == 2


def test_envelope_training_tiny_budget_exports_its_architecture(tmp_path):

    mod = load_script("train/train_meta_policy.py")
    mod.main(["--domain", "gridworld", "--arch", "envelope", "--components", "3", "--route-weight", "0.5",
              "--n-train", "4", "--n-val", "2",
              "--epochs", "1", "--hidden", "4", "--grid-sides", "5", "6", "--out-dir", str(tmp_path / "g"),
              "--quiet", "--threads", "1"])
    meta = json.loads((tmp_path / "g" / "config.json").read_text())
    assert meta["model"]["arch"] == "envelope" and meta["model"]["components"] == 3
    assert meta["data"]["weights_per_map"] == 16 and meta["training"]["route_weight"] == 0.5
    assert "val/route" in meta["metrics"]["held_out"]
    planner = load_planner(tmp_path / "g", checked=True)
    mdp = load_mdp("crossroads_pass")
    w = unit_weights(mdp, n=3)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, w))
    assert torch.allclose(route_returns(rollout(planner.plan(mdp, w)), w[None]), route_returns(exact, w[None]))
    for bad in (["--domain", "gridworld", "--components", "4"], ["--domain", "gridworld", "--route-weight", "1"],
                ["--domain", "street", "--arch", "envelope"]):
        with pytest.raises(SystemExit) as e:
            mod.main([*bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_route_features_are_the_optimal_routes_counts_and_cost_d_star():
    """The training target of the envelope's route term: pointer doubling's sums equal a walk along value
    iteration's route from every state, and their cost under ``w`` is ``D*``."""
    from credtorch.nn.meta_policy_data import collate

    mdp = random_grid(np.random.default_rng(6), 7)
    w = unit_weights(mdp, n=6, seed=3)
    ex = exact_targets(mdp, w)
    walk = optimal_counts(mdp, w)
    assert torch.allclose(ex.route_features.double(), walk)
    kappa = float(mdp.move_cost[mdp.valid].max())
    assert torch.allclose(torch.einsum("ksd,kd->ks", walk, kappa - w), ex.cost_to_go, rtol=1e-9, atol=1e-9)
    small = exact_targets(random_grid(np.random.default_rng(7), 5), w)
    *_, psi = collate([ex, small])
    assert psi.shape == (2, 6, 49, 4) and bool((psi[1, :, 25:] == 0).all())


def test_the_training_lookahead_is_the_planners_and_reaches_the_network_at_the_path_ends():
    """``lookahead_cost_to_go`` is ``L`` of the planner's Bellman updates (float64: the same numbers), on
    maps of mixed sizes (padding); its gradient reaches only the values the ``L``-move minimising paths end
    at; and with enough steps any cost-to-go gives the optimal actions (agreement 1, loss near 0)."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms, lookahead_cost_to_go
    from credtorch.nn.meta_policy_data import collate

    rng = np.random.default_rng(8)
    mdps = [random_grid(rng, 7), random_grid(rng, 5)]
    w = unit_weights(mdps[0], n=3, seed=2)
    problem = Problem.of(MDPBatch.of(mdps), w)
    E, K, S, A = problem.cost.shape
    valid = problem.batch.valid.unsqueeze(1).expand(E, K, S, A)
    D0 = torch.rand(E, K, S, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 20
    D0 = torch.where(problem.hops.unsqueeze(1) > 0, D0, 0.0)
    ref = D0.clone()
    for L in range(4):
        got = lookahead_cost_to_go(problem, D0, valid, L)
        assert torch.allclose(got[0], ref[0], rtol=1e-12, atol=1e-12)
        assert torch.allclose(got[1, :, :25], ref[1, :, :25], rtol=1e-12, atol=1e-12)
        ref = problem.bellman(ref)
    # one step: d D_1(s) / d D_0 is 1 at the argmin successor of s and 0 elsewhere
    D = D0.clone().requires_grad_(True)
    s = 10
    lookahead_cost_to_go(problem, D, valid, 1)[0, 0, s].backward()
    q = problem.cost[0, 0, s] + D0[0, 0][problem.batch.next_state[0, s]]
    best = int(problem.batch.next_state[0, s, int(q.argmin())])
    expect = torch.zeros(S, dtype=torch.float64)
    if s != int(problem.batch.goal[0]):
        expect[best] = 1.0
    assert torch.equal(D.grad[0, 0], expect) and float(D.grad[1].abs().sum()) == 0.0

    class Flat(torch.nn.Module):  # rho = 1: the hop heuristic, far from optimal on terrain
        def forward(self, problem, extra=0, per_map=True):  # the Bellman network's signature
            return torch.ones(problem.cost.shape[:3]) + 0 * self.p

        def __init__(self):
            super().__init__()
            self.p = torch.nn.Parameter(torch.zeros(()))

    batch = collate([exact_targets(m, w) for m in mdps])
    far = distillation_terms(Flat(), batch, 0.05, lookahead=2 * S)
    near = distillation_terms(Flat(), batch, 0.05, lookahead=0)
    assert float(far["agreement"]) == 1.0 and float(far["agreement0"]) == float(near["agreement"]) < 1.0
    assert float(far["action"].detach()) < 0.05 < float(near["action"].detach())


def test_a_second_training_stage_starts_from_the_checkpoint_and_records_the_first(tmp_path):

    mod = load_script("train/train_meta_policy.py")
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "5", "6",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--out-dir", str(tmp_path / "one")])
    first, _ = load_meta_policy(tmp_path / "one")
    out = mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--train-lookahead", "3",
                    "--seed", "1", "--out-dir", str(tmp_path / "two")])
    second, meta = load_meta_policy(tmp_path / "two")
    assert out["history"] == []  # no epoch: the exported network is the first stage's
    assert all(torch.equal(a, b) for a, b in zip(first.state_dict().values(), second.state_dict().values()))
    assert meta["training"]["train_lookahead"] == 3 and meta["training"]["init"]["path"] == str(tmp_path / "one")
    assert meta["training"]["init"]["training"]["seed"] == 0
    assert "val/agreement0" in meta["metrics"]["init_held_out"]
    # the starting network on the new stage's split: with the first stage's seed and loss, that is the first
    # stage's own validation at its exported epoch
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--out-dir", str(tmp_path / "four")])
    _, one = load_meta_policy(tmp_path / "one")
    _, four = load_meta_policy(tmp_path / "four")
    for k, v in one["metrics"]["held_out"].items():
        assert four["metrics"]["init_held_out"][k] == pytest.approx(v, rel=1e-5), k
    mod.main([*common, "--epochs", "1", "--init", str(tmp_path / "one"), "--train-lookahead", "2",
              "--out-dir", str(tmp_path / "three")])
    third, meta = load_meta_policy(tmp_path / "three")
    assert "val/agreement0" in meta["metrics"]["held_out"]
    assert not all(torch.equal(a, b) for a, b in zip(first.state_dict().values(), third.state_dict().values()))
    for bad in (["--train-lookahead", "-1"], ["--init", str(tmp_path / "nothing")],
                ["--arch", "envelope", "--init", str(tmp_path / "one")]):
        with pytest.raises(SystemExit) as e:
            mod.main(["--domain", "gridworld", *bad, "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_a_coarse_channel_widened_from_a_network_gives_its_outputs_and_round_trips(tmp_path):
    """``train_meta_policy --coarse`` from a network without the channel starts from that network's own
    outputs (zero first-layer weights for the new channel); the config keeps the block, a checkpoint loads
    it back, and the planners run the widened network on maps of any size."""
    from dataclasses import replace

    from credtorch.nn.grid_meta_policy import GridMetaPolicy

    mod = load_script("train/train_meta_policy.py")
    net = tiny_net("gridworld", ("brick", "gravel", "sand", "grass"))
    wide = build_meta_policy(replace(net.config, coarse=4))
    wide.load_state_dict(mod.widened_for_coarse(net.state_dict()))
    assert wide.enc[0][0].in_channels == GridMetaPolicy.in_channels(4) + 1
    for side in (9, 37):
        mdp = random_grid(np.random.default_rng(side), side)
        prob = Problem.of(MDPBatch.of(mdp), unit_weights(mdp, n=3))
        with torch.no_grad():
            assert torch.equal(net.eval()(prob), wide.eval()(prob))
        # the new channel is read: other first-layer weights for it give other outputs
        other = build_meta_policy(wide.config)
        other.load_state_dict(wide.state_dict())
        with torch.no_grad():
            other.enc[0][0].weight[:, -1] = 1.0
            assert not torch.equal(other(prob), wide(prob))
    save_meta_policy(wide, tmp_path / "c")
    back, _ = load_meta_policy(tmp_path / "c")
    assert back.config.coarse == 4
    assert LearnedPlanner(back, lookahead=2).plan(mdp, unit_weights(mdp, n=2)).actions().shape == (1, 2, 37 * 37)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), arch="envelope", coarse=4)
    with pytest.raises(ValueError):
        MetaPolicyConfig("gridworld", ("a",), coarse=-1)
    # the training script: a tiny stage widened from a checkpoint, and the refusals
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "6", "9",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--out-dir", str(tmp_path / "one")])
    first, _ = load_meta_policy(tmp_path / "one")
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "one"), "--coarse", "3",
              "--out-dir", str(tmp_path / "two")])
    second, meta = load_meta_policy(tmp_path / "two")
    assert second.config.coarse == 3 and meta["training"]["coarse"] == 3
    w1, w2 = first.state_dict()["enc.0.0.weight"], second.state_dict()["enc.0.0.weight"]
    assert torch.equal(w2[:, :-1], w1) and not bool(w2[:, -1].any())
    assert "val/loss" in meta["metrics"]["init_held_out"]
    for bad in (["--coarse", "0"], ["--arch", "envelope", "--coarse", "2"],
                ["--init", str(tmp_path / "two"), "--coarse", "2"]):
        with pytest.raises(SystemExit) as e:
            mod.main([*common, *bad, "--epochs", "0", "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_train_meta_policy_trains_a_residual_network_from_scratch_and_refuses_bad_options(tmp_path):

    mod = load_script("train/train_meta_policy.py")
    common = ["--domain", "gridworld", "--n-train", "4", "--n-val", "2", "--hidden", "4", "--grid-sides", "6", "9",
              "--quiet", "--threads", "1"]
    mod.main([*common, "--epochs", "1", "--coarse", "3", "--residual", "--out-dir", str(tmp_path / "r")])
    net, meta = load_meta_policy(tmp_path / "r")
    assert net.config.residual and net.config.coarse == 3 and meta["training"]["residual"]
    mdp = random_grid(np.random.default_rng(2), 21)
    assert LearnedPlanner(net, lookahead=2).plan(mdp, unit_weights(mdp, n=2)).actions().shape == (1, 2, 21 * 21)
    # a later stage reads residual from its --init checkpoint
    mod.main([*common, "--epochs", "0", "--init", str(tmp_path / "r"), "--out-dir", str(tmp_path / "r2")])
    assert load_meta_policy(tmp_path / "r2")[0].config.residual
    for bad in (["--residual"], ["--residual", "--coarse", "3", "--init", str(tmp_path / "r")]):
        with pytest.raises(SystemExit) as e:
            mod.main([*common, *bad, "--epochs", "0", "--out-dir", str(tmp_path / "x")])
        assert e.value.code == 2


def test_the_far_weight_weighs_each_states_loss_by_its_hops():
    """``far_weight = p``: the value term is the mean of each state's squared log error times
    ``hops^p / mean(hops^p)`` over the counted states (here recomputed state by state from ``p = 0``'s
    per-state errors); the agreements do not change."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms
    from credtorch.nn.meta_policy_data import collate

    class Const(torch.nn.Module):  # rho = 1.3 everywhere: every state's log error is known
        def forward(self, problem, extra=0, per_map=True):
            return torch.full(problem.cost.shape[:3], 1.3)

    rng = np.random.default_rng(5)
    mdps = [random_grid(rng, 9), random_grid(rng, 6)]
    w = unit_weights(mdps[0], n=2, seed=4)
    batch = collate([exact_targets(m, w) for m in mdps])
    _, _, D_star, _, _ = batch
    problem = Problem.of(batch[0], batch[1])
    hops = problem.hops.unsqueeze(1).expand_as(D_star)
    states = (hops > 0) & torch.isfinite(D_star)
    err = (np.log(1.3) - (D_star / problem.scale).clamp_min(1e-6).log()).pow(2)[states]
    h = hops[states].double()
    plain = distillation_terms(Const(), batch, 0.05)
    for p in (1.0, 2.0):
        got = distillation_terms(Const(), batch, 0.05, far_weight=p)
        want = float((err * h ** p).sum() / (h ** p).sum())
        assert float(got["value"]) == pytest.approx(want, rel=1e-5)
        assert float(got["agreement"]) == float(plain["agreement"])
    assert float(plain["value"]) == pytest.approx(float(err.mean()), rel=1e-5)
    assert float(distillation_terms(Const(), batch, 0.05, far_weight=2.0)["value"]) != pytest.approx(float(err.mean()), rel=1e-3)


def test_far_weighted_training_keeps_finite_gradients_on_maps_with_padding():
    """A batch of two map sizes (padding states, whose targets are nan): the far-weighted loss and its
    gradients stay finite (they were nan when the weights multiplied before the states were picked)."""
    from credtorch.nn.lightning.meta_policy_module import distillation_terms
    from credtorch.nn.meta_policy_data import collate

    rng = np.random.default_rng(6)
    mdps = [random_grid(rng, 9), random_grid(rng, 6)]
    w = unit_weights(mdps[0], n=2, seed=1)
    batch = collate([exact_targets(m, w) for m in mdps])
    net = build_meta_policy(MetaPolicyConfig("gridworld", ("brick", "gravel", "sand", "grass"), hidden=4))
    t = distillation_terms(net, batch, 0.05, lookahead=2, far_weight=1.0)
    (t["value"] + t["action"]).backward()
    assert torch.isfinite(t["value"]) and torch.isfinite(t["action"])
    assert all(bool(torch.isfinite(p.grad).all()) for p in net.parameters() if p.grad is not None)
