"""Environment design on the user's own map: designed grids take the map's size, start and goal; where the
shipped surrogate does not cover them, CRED designs by the paper's BO on exact planning and says so."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from credtorch.envs import GridWorld
from credtorch.study.experiment import RunSpec, execute_run
from credtorch.queries.methods import design_space, make_generator
from credtorch.queries.design import EnvironmentDesign, SurrogateDesign


def _map_file(tmp_path, shape=(6, 6), start=(0, 0), goal=None) -> str:
    rng = np.random.default_rng(1)
    rows = ["".join("bvsg"[i] for i in r) for r in rng.integers(0, 4, shape)]
    goal = goal or (shape[0] - 1, shape[1] - 1)
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "legend": {"b": "brick", "v": "gravel", "s": "sand", "g": "grass"},
                                "rows": rows, "start": list(start), "goal": list(goal)}))
    return str(path)


def test_decoding_at_the_training_size_is_the_default_decoding():
    from credtorch.nn.grid_vae import load_grid_vae

    vae = load_grid_vae().double()
    z = torch.randn(3, vae.config.latent_dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(vae.decode(z, (15, 15)), vae.decode(z))
    assert vae.decode_terrain(z, (6, 9)).shape == (3, 6, 9)


@pytest.mark.parametrize("shape,start,goal", [((6, 6), (0, 0), (5, 5)), ((15, 15), (0, 0), (7, 7)),
                                              ((9, 12), (8, 0), (0, 11))])
def test_designed_grids_have_the_maps_size_start_and_goal(tmp_path, shape, start, goal):
    from credtorch.envs import load_environment

    env = load_environment(_map_file(tmp_path, shape, start, goal))
    space = design_space("gridworld", env)
    for mdp in space.environments(torch.zeros(2, space.dim, dtype=torch.float64)):
        assert mdp.meta["shape"] == shape
        assert mdp.state_labels[mdp.start] == start and mdp.state_labels[mdp.goal] == goal


def test_cred_on_the_bundled_map_uses_the_surrogate():
    from credtorch.envs import load_environment

    gen = make_generator("cred", "gridworld", load_environment("arid_highlands"))
    assert isinstance(gen, SurrogateDesign) and gen.design_record()["upper_level"] == "surrogate"


def test_cred_on_a_map_the_surrogate_does_not_cover_falls_back_to_bo_and_records_it(tmp_path):
    notes = []
    spec = RunSpec("cred", _map_file(tmp_path), (-0.5, -0.2, -0.6, -0.3), 2, 0, (), metric_samples=20)
    result, _ = execute_run(spec, notify=notes.append)
    assert result["design"]["upper_level"] == "bo" and "Bayesian optimisation" in result["design"]["note"]
    assert notes == [result["design"]["note"]]
    assert "surrogate" not in result["networks"] and "grid_vae" in result["networks"]
    asked = [r for r in result["log"][1:] if r["query"]]
    assert asked and all(len(r["env"]["rows"]) == 6 for r in asked)


def test_cred_run_on_a_small_map_from_the_command_line(tmp_path, capsys):
    from credtorch.apps.cli import main

    out = tmp_path / "run"
    assert main(["run", "--map", _map_file(tmp_path), "--method", "cred", "--true-weights", "-0.5,-0.2,-0.6,-0.3",
                 "--iterations", "1", "--quiet", "--out", str(out), "--test-map", _map_file(tmp_path)]) == 0
    assert "Bayesian optimisation on exact planning" in capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["design"]["upper_level"] == "bo"
