"""The trajectory horizon ``T`` (credtorch.planning.horizon): one rule for every method's trajectories.

The rules are checked against hand counts on small maps, every method's queries (in the training map and
in designed environments) against ``T``, and RR in particular: its random walks must stop at ``T``, not at
the planner's own bound ``S - 1``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from credtorch.apps.cli import main
from credtorch.belief import Belief
from credtorch.envs import GridWorld, load_environment
from credtorch.errors import CredError
from credtorch.planning import RandomPolicy, ValueIteration, rollout
from credtorch.planning.horizon import Horizon, parse_horizon
from credtorch.queries.methods import METHODS, make_generator


def line_map(n: int) -> GridWorld:
    """A 1 x n corridor, start at the left end, goal at the right: fewest moves n - 1, eccentricity n - 1."""
    return GridWorld("line", np.zeros((1, n), dtype=int), (0, 0), (0, n - 1))


def test_rules_by_hand(tiny_grid):
    mdp = tiny_grid.to_mdp()  # 3 x 3, goal in a corner: eccentricity 4, fewest moves from the start 4
    assert Horizon("2e").moves(mdp) == 8
    assert Horizon("shortest").moves(mdp) == 4
    assert Horizon("S-1").moves(mdp) == 8
    assert Horizon("6").moves(mdp) == 6
    # a goal in the middle of the corridor: e = 3 (from the right end), fewest moves from the start 2
    mid = GridWorld("mid", np.zeros((1, 6), dtype=int), (0, 0), (0, 2)).to_mdp()
    assert (Horizon("2e").moves(mid), Horizon("shortest").moves(mid), Horizon("S-1").moves(mid)) == (6, 2, 5)
    big = load_environment("arid_highlands").to_mdp()
    assert (Horizon("2e").moves(big), Horizon("shortest").moves(big), Horizon("S-1").moves(big)) == (56, 28, 224)


def test_finite_horizon_models_cap_at_the_planners_horizon():
    mdp = line_map(5).to_mdp().with_model("undiscounted")  # its planner looks 2 e = 8 moves ahead
    assert mdp.horizon == 8
    assert Horizon("30").moves(mdp) == 8
    assert Horizon("6").moves(mdp) == 6


@pytest.mark.parametrize("text", ["0", "-3", "2x", "", "longest"])
def test_bad_rules_are_credErrors(text):
    with pytest.raises(CredError, match="unknown horizon"):
        parse_horizon(text)


def test_parse_normalises():
    assert parse_horizon(None).rule == "2e"
    assert parse_horizon("030").rule == "30"
    assert parse_horizon("s-1").rule == "S-1"
    assert parse_horizon(7).rule == "7"


def test_a_horizon_shorter_than_the_goal_is_refused():
    with pytest.raises(CredError, match="horizon 3 is shorter than the 4 moves the goal needs"):
        Horizon("3").moves(line_map(5).to_mdp())


def test_rollout_caps_at_T_and_still_stops_at_the_goal():
    mdp = load_environment("arid_highlands").to_mdp()
    g = torch.Generator().manual_seed(0)
    walks = rollout(RandomPolicy(mdp_batch(mdp), 50, g), Horizon("30"))
    assert int(walks.length.max()) == 30 and walks.states.shape[-1] == 31
    route = rollout(ValueIteration(torch.float64).plan(mdp, torch.zeros(1, 4, dtype=torch.float64)), Horizon("2e"))
    assert bool(route.reached_goal.all()) and int(route.length[0, 0]) == 28  # the goal comes first
    brick = torch.tensor([[0.99, 0.0, 0.0, 0.0]], dtype=torch.float64)  # its optimal route detours: 38 moves
    full = rollout(ValueIteration(torch.float64).plan(mdp, brick))
    cut = rollout(ValueIteration(torch.float64).plan(mdp, brick), Horizon("shortest"))
    assert int(full.length[0, 0]) == 38 and bool(full.reached_goal[0, 0])
    assert int(cut.length[0, 0]) == 28 and not bool(cut.reached_goal[0, 0])
    # the cut route is the full one's first 28 moves, and its features are theirs (one entered cell a move)
    assert torch.equal(cut.states[0, 0], full.states[0, 0, :29])
    assert float(cut.features[0, 0].sum()) == 28.0


def mdp_batch(mdp):
    from credtorch.envs.mdp import MDPBatch

    return MDPBatch.of(mdp)


def test_rr_walks_run_to_T_not_to_the_planners_bound():
    """RR's pool on the 15 x 15 training map: random walks almost never reach the goal, so most run the whole
    horizon; under ``2e`` that is 56 moves, the planner's bound would give 224."""
    mdp = load_environment("arid_highlands").to_mdp()
    belief = Belief.prior(4, torch.Generator().manual_seed(1))
    for rule, T in (("2e", 56), ("shortest", 28), ("S-1", 224)):
        rr = make_generator("rr", "gridworld", horizon=rule)
        q = rr.propose(belief, mdp, torch.Generator().manual_seed(2))
        pool = next(iter(rr._pools.values()))[1]
        assert int(pool.length.max()) == T, rule
        assert max(len(q.a.actions), len(q.b.actions)) <= T


@pytest.mark.parametrize("domain, train", [("gridworld", "arid_highlands"), ("street", "street_3x3")])
@pytest.mark.parametrize("rule", ["shortest", "2e"])
def test_no_method_shows_a_trajectory_longer_than_T(domain, train, rule):
    """Every method's query, in the training map or in the environment it designed, is at most ``T`` moves
    of the map it is shown in."""
    env = load_environment(train)
    mdp = env.to_mdp()
    belief = Belief.prior(mdp.feature_dim, torch.Generator().manual_seed(3))
    for method in METHODS:
        gen = make_generator(method, domain, env, horizon=rule)
        assert gen.horizon.rule == rule
        q = gen.propose(belief, mdp, torch.Generator().manual_seed(4))
        T = Horizon(rule).moves(q.env)
        assert max(len(q.a.actions), len(q.b.actions)) <= T, (method, rule)
        assert len(q.a.states) == len(q.a.actions) + 1


def test_designers_pass_the_horizon_to_the_generator_inside():
    gen = make_generator("cred", "gridworld", horizon="shortest")
    assert gen.inner.horizon.rule == "shortest"
    gen.with_horizon("17")
    assert gen.inner.horizon.rule == "17" and gen.horizon.rule == "17"


def test_candidate_budgets():
    b = {m: make_generator(m, "gridworld").budget() for m in METHODS}
    assert b["rr"] == {"trajectories": 100, "pairs": 4950, "environments": 1}
    assert b["mbp"] == b["cr"] == {"trajectories": 20, "pairs": 190, "environments": 1}
    assert b["mbp-ed"] == {"trajectories": 400, "pairs": 3800, "environments": 20}  # 16 Sobol + 4 BO steps
    assert b["cred"]["environments"] == 18 and b["cred"]["pairs"] == 18 * 190


def test_stored_runs_without_a_horizon_are_legacy_runs():
    """A run stored before the horizon was a setting rolled RR out to ``S - 1``: it resumes as ``S-1``."""
    from dataclasses import asdict

    from credtorch.study.experiment import SPEC_DEFAULTS, RunSpec

    spec = RunSpec("rr", "arid_highlands", (0.1, 0.2, 0.3, 0.1), 2, 0)
    assert spec.horizon == "2e"
    old = {k: v for k, v in asdict(spec).items() if k != "horizon"}
    assert {**SPEC_DEFAULTS, **old}["horizon"] == "S-1"


def test_cli_records_the_horizon(capsys, tmp_path):
    out = tmp_path / "u0"
    code = main(["run", "--map", "arid_highlands", "--method", "rr", "--true-weights", "-0.4,0.2,-0.4,0.1",
                 "--iterations", "2", "--test-map", "crossroads_pass", "--quiet", "--horizon", "40",
                 "--out", str(out)])
    capsys.readouterr()
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["horizon"] == "40"
    assert run["horizon"] == {"rule": "40", "moves": {"arid_highlands": 40}, "longest": 40}
    assert run["budget"]["pairs"] == 4950


@pytest.mark.parametrize("value, message", [("5", "horizon 5 is shorter than the 28 moves the goal needs"),
                                            ("many", "unknown horizon 'many'")])
def test_cli_bad_horizon_is_one_line(capsys, tmp_path, value, message):
    out = tmp_path / "u0"
    code = main(["run", "--map", "arid_highlands", "--method", "cr", "--true-weights", "-0.4,0.2,-0.4,0.1",
                 "--iterations", "1", "--quiet", "--horizon", value, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (out / "run.json").exists()


def test_sessions_record_the_horizon_and_old_ones_read_as_legacy(tmp_path):
    from credtorch.apps.session import CONFIG_FILE, SessionConfig, read_config

    assert SessionConfig("arid_highlands", "cr").horizon == "2e"
    assert SessionConfig("arid_highlands", "cr", horizon="s-1").horizon == "S-1"
    (tmp_path / CONFIG_FILE).write_text(json.dumps({"format": _format(), "config": {
        "train_map": "arid_highlands", "method": "cr", "seed": 0, "rounds": 3}}))
    assert read_config(tmp_path).horizon == "S-1"


def _format():
    from credtorch.apps.session import FORMAT

    return FORMAT


# -- CR's counterfactual weights by the diversity of their routes -------------------------------------------
def test_route_diverse_by_hand():
    """Six weights, their routes' features: rows 0, 2 and 4 share one route, 1 and 5 another, 3 a third. One
    weight per distinct route first (the first drawn of each: 0, 1, 3), in farthest-point order of the routes'
    features from weight 0's route: route of 3 is farther (distance 5) than 1's (1); then the cosine rule fills up."""
    from credtorch.queries.counterfactual import route_diverse

    w = torch.tensor([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.5, 0.5], [-1.0, 0.0], [0.8, 0.2]], dtype=torch.float64)
    phi = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, 0.0], [1.0, 0.0]], dtype=torch.float64)
    assert route_diverse(w, phi, 2).tolist() == [0, 3]
    assert route_diverse(w, phi, 3).tolist() == [0, 3, 1]
    # a fourth: the weight least cosine-similar to 0, 3 and 1: weight 4 (-1, 0)
    assert route_diverse(w, phi, 4).tolist() == [0, 3, 1, 4]
    assert sorted(route_diverse(w, phi, 10).tolist()) == list(range(6))


def test_routes_rule_gives_cr_distinct_routes_first():
    from credtorch.belief import Belief

    mdp = load_environment("arid_highlands").to_mdp()
    belief = Belief.prior(4, torch.Generator().manual_seed(5))
    cos = make_generator("cr", "gridworld")
    rts = make_generator("cr", "gridworld", diversity="routes")
    W_cos = cos.counterfactual_weights(belief, torch.Generator().manual_seed(6), mdp)
    W_rts = rts.counterfactual_weights(belief, torch.Generator().manual_seed(6), mdp)
    def distinct(W):
        ro = rollout(ValueIteration(torch.float64).plan(mdp, W), Horizon("2e"))
        return len({tuple(f) for f in torch.round(ro.features[0] * 1e6).tolist()})
    assert W_rts.shape == W_cos.shape == (20, 4)
    assert distinct(W_rts) >= distinct(W_cos)
    # its query is the best pair over at least the cosine rule's routes of the same draw
    q_c = cos.propose(belief, mdp, torch.Generator().manual_seed(6))
    q_r = rts.propose(belief, mdp, torch.Generator().manual_seed(6))
    assert q_r.info_gain >= q_c.info_gain - 1e-12


def test_matched_candidate_budgets():
    for n, pairs in ((20, 190), (100, 4950)):
        for m in ("rr", "mbp", "cr"):
            assert make_generator(m, "gridworld", candidates=n).budget()["pairs"] == pairs
        assert make_generator("cred", "gridworld", candidates=n).inner.config.num_diverse == n
    assert make_generator("cr", "gridworld", candidates=100).config.num_samples == 100  # N >= M
    with pytest.raises(CredError, match="at least 2"):
        make_generator("rr", "gridworld", candidates=1)
    with pytest.raises(CredError, match="unknown diversity rule"):
        make_generator("cr", "gridworld", diversity="euclid")


def test_cr_with_walks_scores_routes_and_walks_together():
    """Same draw of counterfactual weights as CR (the walks' seed is drawn after them), so its best pair is
    at least CR's; every trajectory within T; the candidates are the 20 routes and 100 walks."""
    from credtorch.queries.methods import EXTRA_METHODS

    mdp = load_environment("arid_highlands").to_mdp()
    belief = Belief.prior(4, torch.Generator().manual_seed(7))
    cr = make_generator("cr", "gridworld").propose(belief, mdp, torch.Generator().manual_seed(8))
    gen = make_generator("cr-walks", "gridworld")
    both = gen.propose(belief, mdp, torch.Generator().manual_seed(8))
    assert both.info_gain >= cr.info_gain - 1e-12
    assert gen.budget() == {"trajectories": 120, "pairs": 7140, "environments": 1}
    for method in EXTRA_METHODS:
        q = make_generator(method, "gridworld", horizon="shortest").propose(belief, mdp, torch.Generator().manual_seed(9))
        assert max(len(q.a.actions), len(q.b.actions)) <= Horizon("shortest").moves(q.env)


def test_matched_walks_score_crs_pair_budget():
    """``cr-walks-matched`` scores 10 counterfactual routes and 10 walks, 190 pairs as CR's 20 routes, and
    ``cred-walks-matched`` CRED's budget: its 18 checked environments x 190 pairs; its candidates hold walks
    (more trajectories than distinct optimal routes) and routes, all within T."""
    from credtorch.queries.methods import MATCHED_ROUTES, MATCHED_WALKS

    assert MATCHED_ROUTES + MATCHED_WALKS == 20
    cr, matched = make_generator("cr", "gridworld"), make_generator("cr-walks-matched", "gridworld")
    assert matched.budget() == cr.budget() == {"trajectories": 20, "pairs": 190, "environments": 1}
    assert make_generator("cred-walks-matched", "gridworld").budget() == make_generator("cred", "gridworld").budget()
    mdp = load_environment("arid_highlands").to_mdp()
    belief = Belief.prior(4, torch.Generator().manual_seed(7))
    from credtorch.envs.mdp import MDPBatch

    ro = matched.candidate_rollouts(belief, MDPBatch.of(mdp), torch.Generator().manual_seed(8))
    assert ro.states.shape[1] == 20 and int(ro.length.max()) <= Horizon("2e").moves(mdp)
    routes = {tuple(ro.states[0, i, : int(ro.length[0, i]) + 1].tolist()) for i in range(MATCHED_ROUTES)}
    walks = [tuple(ro.states[0, i, : int(ro.length[0, i]) + 1].tolist()) for i in range(MATCHED_ROUTES, 20)]
    assert len(routes) <= MATCHED_ROUTES and not any(w in routes for w in walks)  # the walks are not CR's routes
