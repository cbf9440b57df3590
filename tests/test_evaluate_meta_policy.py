"""evaluate/learned_planner/quality.py and cost_to_go.py: the quality report's numbers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.envs.mdp import MDPBatch
from credtorch.learned.planners import LearnedPlanner
from credtorch.nn.meta_policy import build_meta_policy, save_meta_policy
from credtorch.nn.meta_policy_data import random_grid
from credtorch.planning import ValueIteration
from credtorch.planning.problem import Problem
from credtorch.study.meta_policy_maps import HOP_BANDS, maps_of

from tests.conftest import load_script
from tests.meta_policy_helpers import tiny_net, unit_weights


def test_the_quality_report_pools_routes_and_resamples_maps_only_where_they_are_a_sample():
    """``evaluate.learned_planner.quality.summarize``: the agreement is the mean over (map, weight) units, and its
    interval resamples the maps too only for a generated group (fixed maps: the weights alone vary)."""

    ev = load_script("evaluate/learned_planner/quality.py")

    def row(agreements):
        return {"agreement": float(np.mean(agreements)), "agreements": agreements, "gap_sum": 0.0, "wphi_sum": 1.0,
                "gaps_pct": [0.0] * len(agreements), "optimal": 1.0, "invalid": 0.0, "routes": len(agreements),
                "by_hops": [[1, 2], [0, 0], [3, 4], [0, 0], [0, 0]]}

    # every map's weights agree among themselves, the maps differ: only resampling maps gives an interval
    rows = [row([0.9] * 4), row([1.0] * 4), row([0.95] * 4)]
    fixed, sampled = ev.summarize(rows), ev.summarize(rows, sampled_maps=True)
    assert fixed["agreement"] == pytest.approx(0.95) and fixed["routes"] == 12
    assert fixed["agreement_ci"] == pytest.approx([0.95, 0.95])
    assert sampled["agreement_ci"][0] < 0.94 and sampled["agreement_ci"][1] > 0.96
    assert ev.SAMPLED_GROUPS == ("held_out", "larger")
    # the bands pool their (optimal, counted) pairs over the maps
    assert fixed["agreement_by_hops"] == {"1-16": 0.5, "17-32": None, "33-64": 0.75, "65-128": None, ">128": None}


def test_the_quality_reports_agreement_by_distance_counts_each_state_in_its_band():
    """``score``'s ``by_hops``: for every band of :data:`HOP_BANDS`, the optimal (weight, state) pairs and all
    pairs of the states in it, counted here state by state; the bands add up to the agreement."""

    from credtorch.study.bench_scaling import optimal_actions

    ev = load_script("evaluate/learned_planner/quality.py")
    mdp = random_grid(np.random.default_rng(9), 40)  # its farthest state: 73 moves
    w = unit_weights(mdp, n=3)
    planner = LearnedPlanner(tiny_net("gridworld", mdp.feature_names, seed=2), lookahead=3, repair=False)
    got = ev.score(planner, mdp, w)["by_hops"]
    ok, hops = optimal_actions(planner.plan(mdp, w), ValueIteration(torch.float64).plan(mdp, w))
    want = [[0, 0] for _ in HOP_BANDS]
    for s in range(mdp.num_states):
        h = int(hops[s])
        if h <= 0:
            continue
        j = max(i for i, lo in enumerate(HOP_BANDS) if h > lo)
        want[j][0] += int(ok[:, s].sum())
        want[j][1] += 3
    assert got == want and want[3][1] > 0 and want[4][1] == 0
    assert sum(g for g, _ in got) / sum(n for _, n in got) == pytest.approx(ev.score(planner, mdp, w)["agreement"])


def test_the_quality_report_scores_a_coarse_network_against_the_coarse_value_iteration_alone(tmp_path):
    """``python -m evaluate.learned_planner --part quality --checkpoint`` on a network with the coarse channel: the group ``larger``
    (generated grids beyond the training sides) and the baseline of the coarse value iteration alone, whose
    ``rho`` is :func:`coarse_ratio`'s."""
    from dataclasses import replace

    from credtorch.nn.grid_meta_policy import coarse_ratio

    ev = load_script("evaluate/learned_planner/quality.py")
    net = build_meta_policy(replace(tiny_net("gridworld", ("brick", "gravel", "sand", "grass")).config, coarse=4))
    save_meta_policy(net, tmp_path / "c", {"planner": {"lookahead": 2}})
    mdp = random_grid(np.random.default_rng(5), 13)
    prob = Problem.of(MDPBatch.of(mdp), unit_weights(mdp, n=3))
    assert torch.equal(ev.CoarseHeuristic(net.config, 4)(prob)[0], coarse_ratio(prob, 0, 4).flatten(1))
    maps = maps_of("gridworld", 2, larger=5)
    assert [m.meta["shape"][0] for m in maps["larger"]] == [80, 96, 112, 128, 80]
    assert [m.name for m in maps_of("gridworld", 2)["held_out"]] == [m.name for m in maps["held_out"]]
    res = ev.main(["--checkpoint", str(tmp_path / "c"), "--held-out", "1", "--weights", "1", "--test-weights", "1",
                   "--larger", "1", "--lookaheads", "0", "--threads", "1", "--out", str(tmp_path / "ev")])
    groups = res["gridworld"]["groups"]
    assert set(groups) == {"test", "held_out", "other_sizes", "larger"}
    assert all("coarse_by_lookahead" in g and "heuristic_by_lookahead" in g for g in groups.values())
    assert groups["larger"]["checked"]["all_optimal"]
    assert "the coarse value iteration the network reads" in (tmp_path / "ev" / "report.md").read_text()


def test_the_cost_to_go_error_by_distance_is_zero_for_the_exact_ratio_and_the_factor_for_a_scaled_one():
    """``evaluate.learned_planner.cost_to_go.errors_by_band``: a "network" that returns ``rho* = D* / (hops cbar)``
    has no error in any band; one that returns ``1.1 rho*`` has relative error 0.1 in every band and an
    absolute one of 0.1 ``D* / cbar``, which grows with the distance."""

    from credtorch.planning.shortest_path import dijkstra_cost_to_go

    mod = load_script("evaluate/learned_planner/cost_to_go.py")

    class Exact(torch.nn.Module):
        def __init__(self, factor):
            super().__init__()
            self.factor = factor

        def forward(self, problem, extra=0, per_map=True):
            return (self.factor * dijkstra_cost_to_go(problem) / problem.scale).float()

    mdp = random_grid(np.random.default_rng(9), 40)  # states up to 73 moves from the goal
    w = [unit_weights(mdp, n=3)]
    zero = mod.errors_by_band(Exact(1.0), [mdp], w)
    assert all(b["relative"] is None or b["relative"] < 1e-6 for b in zero.values())
    assert zero[">128"]["pairs"] == 0 and zero["65-128"]["pairs"] > 0
    scaled = mod.errors_by_band(Exact(1.1), [mdp], w)
    for name in ("1-16", "17-32", "33-64", "65-128"):
        assert scaled[name]["relative"] == pytest.approx(0.1, rel=1e-5)
    assert scaled["1-16"]["move_costs"] < scaled["33-64"]["move_costs"] < scaled["65-128"]["move_costs"]
