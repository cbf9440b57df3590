"""--planner on the command line and in stored runs: the same routes, refusals, fingerprints."""

from __future__ import annotations

import json

import pytest

from credtorch.learned.planners import CHECKED_PLANNER_VERSION, LEARNED_PLANNER_VERSION
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS


@pytest.mark.numerics  # the learned planners' routes could turn on the CPU's kernels
@pytest.mark.parametrize("name,weights", [("arid_highlands", "-0.5,-0.2,-0.6,-0.3"), ("sf_north", "-0.2,-0.5,-0.8"),
                                          ("arid_highlands", "0.001,-0.001,0.002,0")])  # near zero: many ties
def test_cred_plan_planner_option_prints_the_same_json(name, weights, capsys):
    from credtorch.apps.cli import main

    domain = "gridworld" if name == "arid_highlands" else "street"
    assert (DEFAULT_CHECKPOINTS / domain / "config.json").is_file()
    assert main(["plan", "--map", name, "--weights", weights, "--json"]) == 0
    exact = json.loads(capsys.readouterr().out)
    for planner in ("learned", "checked", "dijkstra"):
        assert main(["plan", "--map", name, "--weights", weights, "--json", "--planner", planner]) == 0
        out = json.loads(capsys.readouterr().out)
        check = out.pop("planner_check")
        assert set(out) == set(exact)
        assert check["planner"] == planner and check["gap"] >= -1e-9
        if planner in ("checked", "dijkstra"):
            assert abs(out["return"] - exact["return"]) <= 1e-9 * exact["goal_bonus"] and abs(check["gap"]) < 1e-6
            assert out["states"] == exact["states"]  # among tied routes, the exact planner's
        else:
            assert isinstance(check["repaired"], bool) and out["reached_goal"]


def test_cred_plan_refuses_a_learned_planner_under_another_model(capsys):
    from credtorch.apps.cli import main

    for planner in ("learned", "dijkstra"):
        assert main(["plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3", "--planner", planner,
                     "--model", "undiscounted"]) == 2
        err = capsys.readouterr().err
        assert "route-cost" in err and len(err.strip().splitlines()) == 1


def test_stored_runs_from_before_the_planner_option_still_resume(tmp_path):
    from dataclasses import asdict

    from credtorch.study.experiment import RunSpec, load_finished_run, run_file

    run = RunSpec("rr", "arid_highlands", (0.1, 0.2, 0.3, 0.4), 2, 0, ("crossroads_pass",))
    old = {k: v for k, v in asdict(run).items() if k not in ("planner", "equal_band")}
    old["true_weights"], old["test_maps"] = list(old["true_weights"]), list(old["test_maps"])
    run_file(tmp_path, run).write_text(json.dumps({"spec": old, "log": []}))
    assert load_finished_run(tmp_path, run) is not None
    import dataclasses

    assert load_finished_run(tmp_path, dataclasses.replace(run, planner="checked")) is None


def test_a_stored_run_made_with_other_networks_is_stale(tmp_path):
    """Resume checks the networks a run was made with: a checked run stored under another meta-policy (or
    a CRED run under another surrogate), or one stored before fingerprints were recorded, runs again; the
    same networks resume, and a run of a method without networks resumes without any."""
    from credtorch.study.experiment import RunSpec, load_finished_run, run_file
    from credtorch.queries.methods import network_fingerprints

    run = RunSpec("cr", "street_3x3", (0.1, 0.2, 0.3), 2, 0, ("sf_north",), planner="checked")
    spec = json.loads(json.dumps(__import__("dataclasses").asdict(run)))
    now = network_fingerprints("cr", "street", "checked")
    assert set(now) == {"meta_policy", "checked_planner"} and len(now["meta_policy"]) == 2 * 64 + 1  # model + config
    assert now["checked_planner"] == CHECKED_PLANNER_VERSION
    assert network_fingerprints("cr", "street") == {} and network_fingerprints("rr", "street", "checked") == {}
    assert set(network_fingerprints("cred", "gridworld")) == {"surrogate", "grid_vae"}
    # a learned run also records the learned planner's version (loop repair changed its routes)
    learned = network_fingerprints("cr", "street", "learned")
    assert learned == {"meta_policy": now["meta_policy"], "learned_planner": LEARNED_PLANNER_VERSION}
    path = run_file(tmp_path, run)
    for networks, resumes in ((now, True), ({"meta_policy": "0" * 64}, False), ({}, False), (None, False)):
        stored = {"spec": spec, "domain": "street", "log": []}
        if networks is not None:
            stored["networks"] = networks
        path.write_text(json.dumps(stored))
        assert (load_finished_run(tmp_path, run) is not None) == resumes, networks
    exact = __import__("dataclasses").replace(run, planner="exact")
    stored = {"spec": json.loads(json.dumps(__import__("dataclasses").asdict(exact))), "domain": "street", "log": []}
    run_file(tmp_path, exact).write_text(json.dumps(stored))
    assert load_finished_run(tmp_path, exact) is not None
