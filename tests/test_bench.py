"""cred bench --scaling: rows, slopes, figure, refusals, time caps."""

from __future__ import annotations

import pytest

from credtorch.errors import CredError
from credtorch.learned.planners import LearnedPlanner

from tests.meta_policy_helpers import tiny_net


def test_scaling_benchmark_rows_slopes_and_figure(tmp_path):
    from credtorch.study.bench_scaling import run_scaling, scaling_figure

    planners = {"gridworld": LearnedPlanner(tiny_net("gridworld", ("brick", "gravel", "sand", "grass"))),
                "street": LearnedPlanner(tiny_net("street", ("length", "travel_time", "ascent")))}
    r = run_scaling(num_weights=3, repeats=1, sides=(8, 12), radii=(100.0, 160.0), planners=planners)
    assert [row["size"] for row in r["gridworld"]] == [8, 12]
    assert len(r["street"]) == 2 and r["street"][0]["nodes"] < r["street"][1]["nodes"]
    for row in r["gridworld"] + r["street"]:
        assert {"exact_s", "dijkstra_s", "learned_s", "checked_s", "agreement", "fallback_rate"} <= set(row)
        assert 0.0 <= row["agreement"] <= 1.0
    assert set(r["slopes"]["gridworld"]) == {"exact_s", "dijkstra_s", "learned_s", "checked_s"}
    assert set(r["crossover_vs_dijkstra"]) == {"gridworld", "street"}
    # the crossover: the smallest size where learned is faster than the baseline with agreement >= 0.98
    from credtorch.study.bench_scaling import summarize_scaling

    rows = [{"size": n, "exact_s": 1.0, "dijkstra_s": 0.1, "learned_s": t, "agreement": a}
            for n, t, a in ((8, 2.0, 0.99), (16, 0.5, 0.97), (32, 0.5, 0.99), (64, 0.05, 0.99))]
    s = summarize_scaling({"gridworld": rows, "street": []})
    assert s["crossover"]["gridworld"] == 32 and s["crossover_vs_dijkstra"]["gridworld"] == 64
    scaling_figure(r, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 1000
    # one domain measured again, the other's rows kept from before: slopes and crossover of the merged rows
    from credtorch.study.bench_scaling import merge_scaling

    grid_only = run_scaling(num_weights=3, repeats=1, sides=(8, 10, 12), radii=(), planners=planners)
    assert grid_only["street"] == [] and grid_only["slopes"]["street"] == {}
    merged = merge_scaling(grid_only, {**r, "measured": {"street": "before"}}, keep=["street"])
    assert merged["street"] == r["street"] and [row["size"] for row in merged["gridworld"]] == [8, 10, 12]
    assert merged["slopes"]["street"] == r["slopes"]["street"] and merged["measured"] == {"street": "before"}
    assert merged["slopes"]["gridworld"] == grid_only["slopes"]["gridworld"]
    with pytest.raises(CredError):
        merge_scaling(grid_only, {**r, "num_weights": 100}, keep=["street"])
    with pytest.raises(CredError):
        merge_scaling(grid_only, grid_only, keep=["street"])


def test_cred_bench_scaling_refuses_bad_weights(capsys):
    from credtorch.apps.cli import main

    assert main(["bench", "--scaling", "--weights", "0"]) == 2
    assert "--weights" in capsys.readouterr().err
    assert main(["bench", "--scaling", "--domains", "street", "--merge", "/nonexistent/scaling.json"]) == 2
    err = capsys.readouterr().err
    assert "--merge" in err and len(err.strip().splitlines()) == 1


def test_scaling_benchmark_stops_the_learned_planner_past_its_time_cap():
    """``max_learned_s``: after the first learned call slower than the cap, a domain's larger maps get exact
    times only (``learned_skipped``), and the slopes use the rows that were measured."""
    from credtorch.study.bench_scaling import run_scaling

    planners = {"gridworld": LearnedPlanner(tiny_net("gridworld", ("brick", "gravel", "sand", "grass")))}
    r = run_scaling(num_weights=2, repeats=1, sides=(8, 10, 12), radii=(), planners=planners, max_learned_s=0.0)
    rows = r["gridworld"]
    assert "learned_s" in rows[0] and "learned_skipped" not in rows[0]
    assert all(row.get("learned_skipped") and "learned_s" not in row and "exact_s" in row for row in rows[1:])
    assert r["slopes"]["gridworld"]["learned_s"] is None and r["slopes"]["gridworld"]["exact_s"] is not None
    full = run_scaling(num_weights=2, repeats=1, sides=(8, 10), radii=(), planners=planners, max_learned_s=None)
    assert all("learned_s" in row for row in full["gridworld"])
