"""The design space is part of a run: ``--design-space`` on ``cred run`` and ``cred experiment``, recorded in
the run spec of the methods that design (MBP+ED, CRED), with the fingerprints of that space's networks, so a
resume never takes a run made in one design space for a run in another."""

from __future__ import annotations

import dataclasses
import json

import pytest

from credtorch.apps.cli import main
from credtorch.errors import CredError
from credtorch.queries.methods import DESIGN_SPACES, make_generator, network_files, network_fingerprints
from credtorch.study.experiment import ExperimentSpec, RunSpec, load_finished_run, plan_runs, run_file

GRAPH = "street_graph_vae_latent"


def test_only_the_designing_methods_carry_the_design_space():
    _, runs = plan_runs(ExperimentSpec("street", users=1, design_space=GRAPH).resolved())
    assert {r.method: r.design_space for r in runs} == {"rr": "", "mbp": "", "mbp-ed": GRAPH, "cr": "",
                                                        "cred": GRAPH}
    _, default = plan_runs(ExperimentSpec("street", users=1).resolved())
    assert all(r.design_space == "" for r in default)
    # the runs that design nothing are the same runs in every design space (shared by resume)
    assert [r for r in runs if r.method in ("rr", "mbp", "cr")] == [r for r in default if r.method in ("rr", "mbp", "cr")]


def test_naming_the_default_space_is_the_default_run():
    """``--design-space street_params`` (the street default, by name) changes no run spec, so it resumes the
    runs made without the option."""
    named = plan_runs(ExperimentSpec("street", users=1, design_space="street_params").resolved())[1]
    assert named == plan_runs(ExperimentSpec("street", users=1).resolved())[1]
    assert ExperimentSpec("gridworld", design_space="grid_vae_latent").resolved().design_space == ""


def test_a_design_space_of_the_other_domain_is_refused():
    with pytest.raises(CredError, match="unknown design space 'street_params' for gridworld"):
        ExperimentSpec("gridworld", design_space="street_params").resolved()
    with pytest.raises(CredError, match="choose from grid_vae_latent"):
        make_generator("cred", "gridworld", design_space="nowhere")


def test_fingerprints_follow_the_design_space():
    assert set(network_files("cred", "street")) == {"surrogate"}
    files = network_files("cred", "street", design_space=GRAPH)
    assert set(files) == {"surrogate", "graph_vae"} and files["surrogate"].parent.name == GRAPH
    assert set(network_files("mbp-ed", "street", design_space=GRAPH)) == {"graph_vae"}
    assert network_files("mbp-ed", "street") == {}
    assert network_fingerprints("cred", "street", design_space="street_params") == network_fingerprints("cred", "street")
    assert network_fingerprints("cred", "street", design_space=GRAPH) != network_fingerprints("cred", "street")


def test_a_run_stored_in_another_design_space_is_not_resumed(tmp_path):
    run = RunSpec("cred", "street_3x3", (0.1, 0.2, 0.3), 2, 0, ("sf_north",), design_space=GRAPH)
    spec = json.loads(json.dumps(dataclasses.asdict(run)))
    path = run_file(tmp_path, run)
    path.write_text(json.dumps({"spec": spec, "domain": "street", "log": [],
                                "networks": network_fingerprints("cred", "street", "exact", GRAPH)}))
    assert load_finished_run(tmp_path, run) is not None
    # the default space's run of the same user (what the script stored before the field existed)
    assert load_finished_run(tmp_path, dataclasses.replace(run, design_space="")) is None
    # the right space, but its fingerprints from the default space's surrogate
    path.write_text(json.dumps({"spec": spec, "domain": "street", "log": [],
                                "networks": network_fingerprints("cred", "street")}))
    assert load_finished_run(tmp_path, run) is None
    # a stored run from before the field: the default space
    old = {k: v for k, v in spec.items() if k != "design_space"}
    default = dataclasses.replace(run, design_space="")
    run_file(tmp_path, default).write_text(json.dumps({"spec": old, "domain": "street", "log": [],
                                                       "networks": network_fingerprints("cred", "street")}))
    assert load_finished_run(tmp_path, default) is not None


def test_the_generator_searches_the_named_space():
    gen = make_generator("cred", "street", design_space=GRAPH)
    assert type(gen.space).__name__ == "StreetLatentDesignSpace"
    assert type(make_generator("cred", "street").space).__name__ == "StreetDesignSpace"


@pytest.mark.parametrize("argv, message", [
    (["experiment", "--domain", "both", "--design-space", GRAPH], "belongs to one domain: give --domain street"),
    (["experiment", "--domain", "both", "--design-space", "nowhere"], "unknown design space 'nowhere' (choose"),
    (["experiment", "--domain", "gridworld", "--design-space", GRAPH], "unknown design space"),
    (["run", "--map", "street_3x3", "--method", "cred", "--true-weights", "0.1,0.2,0.3", "--design-space",
      "grid_vae_latent"], "unknown design space 'grid_vae_latent' for street"),
])
def test_bad_design_space_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    code = main(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_every_design_space_names_a_domain():
    assert set(DESIGN_SPACES.values()) == {"gridworld", "street"}


def test_results_of_different_design_spaces_are_not_merged_or_pooled():
    from credtorch.study.pooling import combine_results

    def part(seed, space, method):
        config = {"seed": seed, **({"design_space": space} if space is not None else {})}
        return {"domain": "street", "train_map": "street_3x3", "test_maps": ["sf_north"], "config": config,
                "runs": [{"method": method, "user": 0, "log": []}]}

    assert combine_results([part(0, None, "rr"), part(0, "", "cr")])["methods"] == ["rr", "cr"]
    assert combine_results([part(0, None, "rr"), part(1, "street_params", "rr")])["config"]["seeds"] == [0, 1]
    with pytest.raises(CredError, match="cannot merge results with different design spaces"):
        combine_results([part(0, None, "rr"), part(0, GRAPH, "cred")])
    with pytest.raises(CredError, match="cannot pool results with different design spaces"):
        combine_results([part(0, GRAPH, "cred"), part(1, "street_params", "cred")])
