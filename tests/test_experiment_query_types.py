"""``cred experiment --query-type --k``: every run asks the query form, results record it, the report says so
and draws the ceiling of one answer; bad forms are one line before anything is written; results of
different forms are not merged."""

from __future__ import annotations

import json
import math

import pytest

from credtorch.apps import cli
from credtorch.errors import CredError


def test_the_spec_carries_the_query_form_to_every_run():
    from credtorch.study.experiment import ExperimentSpec, plan_runs

    spec = ExperimentSpec("gridworld", users=2, iterations=2, methods=("rr", "cr"), query_type="choice",
                          k=4).resolved()
    assert (spec.query_type, spec.k) == ("choice", 4)
    _, runs = plan_runs(spec)
    assert {(r.query_type, r.k) for r in runs} == {("choice", 4)}
    for bad in (dict(query_type="pair", k=3), dict(query_type="ranking", k=1), dict(query_type="ranking", k=3,
                                                                                       batch=2)):
        with pytest.raises(CredError):
            ExperimentSpec("gridworld", users=1, iterations=1, methods=("rr",), **bad).resolved()


@pytest.mark.parametrize("options, why", [
    (["--query-type", "pair", "--k", "3"], "pair query shows 2"),
    (["--query-type", "ranking", "--k", "3", "--batch", "2"], "--batch asks pairs"),
    (["--query-type", "choice", "--k", "4", "--candidates", "3"], "more than the 3 candidate"),
    (["--query-type", "ranking", "--k", "3", "--acquisition", "max_regret"], "max_regret"),
])
def test_bad_query_forms_are_one_line_and_write_nothing(tmp_path, capsys, options, why):
    out = tmp_path / "x"
    rc = cli.main(["experiment", "--domain", "gridworld", "--methods", "rr", "--users", "1", "--iterations", "1",
                   "--out", str(out), *options])
    err = capsys.readouterr().err
    assert rc == 2 and why in err and err.count("\n") == 1, err
    assert not out.exists()


def test_experiment_of_rankings_records_them_and_reports(tmp_path, capsys):
    out = tmp_path / "x"
    rc = cli.main(["experiment", "--domain", "gridworld", "--methods", "rr", "--users", "2", "--iterations", "2",
                   "--query-type", "ranking", "--k", "3", "--workers", "1", "--quiet", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["query_type"] == "ranking" and results["config"]["k"] == 3
    assert len(results["runs"]) == 2
    for run in results["runs"]:
        assert len(run["log"]) == 3  # the prior and 2 answers
        for rec in run["log"][1:]:
            assert rec["query"]["type"] == "ranking" and len(rec["query"]["routes"]) == 3
            assert sorted(rec["answer"]) == [0, 1, 2]
            assert 0 < rec["info_gain"] <= math.log(6) + 1e-9
    stored = json.loads(next((out / "runs").glob("user0_rr.json")).read_text())
    assert stored["spec"]["query_type"] == "ranking" and stored["spec"]["k"] == 3
    report = (out / "report.md").read_text()
    assert "ranking of 3 trajectories" in report and "ln 3! = 1.792 nats" in report
    # the same command again resumes every run from disk
    rc = cli.main(["experiment", "--domain", "gridworld", "--methods", "rr", "--users", "2", "--iterations", "2",
                   "--query-type", "ranking", "--k", "3", "--workers", "1", "--quiet", "--out", str(out)])
    assert rc == 0 and "skipped 2 of 2 runs" in capsys.readouterr().out
    assert json.loads((out / "results.json").read_text()) == results
    # cred report keeps working; results of pairs are not merged with them
    assert cli.main(["report", "--results", str(out / "results.json"), "--out", str(tmp_path / "rep")]) == 0
    pairs = {**results, "config": {**results["config"], "query_type": "pair", "k": 2}}
    (tmp_path / "pairs.json").write_text(json.dumps(pairs))
    capsys.readouterr()
    assert cli.main(["report", "--results", str(out / "results.json"), str(tmp_path / "pairs.json"),
                     "--out", str(tmp_path / "rep2")]) == 2
    assert "different query types" in capsys.readouterr().err


def test_the_ceiling_of_one_answer():
    from credtorch.study.report import info_gain_ceiling

    assert info_gain_ceiling({"config": {}}) == (math.log(2), "ln 2")
    assert info_gain_ceiling({"config": {"query_type": "choice", "k": 4}}) == (math.log(4), "ln 4")
    top, text = info_gain_ceiling({"config": {"query_type": "ranking", "k": 3}})
    assert text == "ln 3!" and abs(top - math.log(6)) < 1e-12
