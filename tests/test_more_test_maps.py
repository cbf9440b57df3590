"""evaluate/test_maps/more_maps.py: a map scored later from a run's final belief samples gets the numbers the
run's own evaluation gave it (its routes exactly)."""

from __future__ import annotations

import copy

import pytest

from credtorch.study.experiment import ExperimentSpec, run_experiment

SCRIPT = "evaluate/test_maps/more_maps.py"


def test_rescoring_a_runs_own_test_map_gives_its_logged_metrics(script):
    res = run_experiment(ExperimentSpec("street", users=1, iterations=2, methods=("rr", "cr"),
                                        test_maps=("sf_south",)), workers=1)
    for key in ("_timings", "_skipped", "_stale"):
        res.pop(key)
    logged = [copy.deepcopy(r["log"][-1]["metrics"]["sf_south"]) for r in res["runs"]]
    for r in res["runs"]:  # forget them, then score the map again from the stored samples
        del r["log"][-1]["metrics"]["sf_south"]
    scored = script(SCRIPT).with_maps(res, ["sf_south", "sf_central"])
    for r, want in zip(scored["runs"], logged):
        got = r["log"][-1]["metrics"]
        # the route choices are the same (accuracy and Jaccard to the bit); the reward differences agree to
        # float32's rounding of the street features, summed in another order on a fresh map object
        assert got["sf_south"]["policy_accuracy"] == want["policy_accuracy"]
        assert got["sf_south"]["jaccard"] == want["jaccard"]
        for k in ("reward_difference_pct", "paper_reward_difference_pct"):
            assert got["sf_south"][k] == pytest.approx(want[k], rel=1e-6, abs=1e-9)
        assert set(got["sf_central"]) == set(want)
        assert len(r["final_samples"]) == 100


def test_runs_without_final_samples_are_refused(script):
    res = {"config": {"model": "route-cost"}, "runs": [{"method": "rr", "user": 0, "true_weights": [0.1, 0.2, 0.3],
                                                        "log": [{"metrics": {}}]}]}
    with pytest.raises(SystemExit, match="no final_samples"):
        script(SCRIPT).with_maps(res, ["sf_south"])


def test_results_read_plain_or_gzip(tmp_path):
    import gzip
    import json

    from credtorch.errors import CredError
    from credtorch.study.pooling import read_results

    data = {"domain": "street", "runs": [{"x": 1.5}]}
    (tmp_path / "results.json").write_text(json.dumps(data))
    (tmp_path / "results.json.gz").write_bytes(gzip.compress(json.dumps(data).encode()))
    assert read_results(tmp_path / "results.json") == read_results(tmp_path / "results.json.gz") == data
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(CredError, match="not valid JSON"):
        read_results(tmp_path / "bad.json")
    with pytest.raises(CredError, match="no such results file"):
        read_results(tmp_path / "none.json")
