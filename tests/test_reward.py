"""credtorch.apps.reward: the learned reward for downstream planners, ``cred export`` and ``load_reward``."""

import builtins
import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from credtorch.apps.cli import main
from credtorch.apps.reward import RewardModel, load_reward
from credtorch.envs import load_mdp
from credtorch.errors import CredError
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import Planner

MAP_DIR = Path(__file__).resolve().parents[1] / "credtorch" / "envs" / "maps"


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A real ``cred run`` folder: MBP, 2 answers on the training grid (about 2 s)."""
    out = tmp_path_factory.mktemp("reward") / "run"
    code = main(["run", "--map", "arid_highlands", "--method", "mbp", "--true-weights", "-0.45,0.21,-0.45,0.03",
                 "--iterations", "2", "--seed", "3", "--test-map", "crossroads_pass", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def copy_run(src: Path, dest: Path) -> Path:
    dest.mkdir()
    for name in ("run.json", "belief_samples.npy"):
        (dest / name).write_bytes((src / name).read_bytes())
    return dest


def test_run_folder_export_load_round_trip(capsys, run_dir, tmp_path):
    samples = np.load(run_dir / "belief_samples.npy", allow_pickle=False)
    from_run = load_reward(run_dir)
    assert from_run.feature_names == ("brick", "gravel", "sand", "grass")
    assert from_run.num_answers == 2 and from_run.train_map == "arid_highlands"
    assert from_run.model == "route-cost" and from_run.method == "mbp"
    assert torch.equal(from_run.samples, torch.from_numpy(samples))
    # the run's own record of its final belief mean
    last = json.loads((run_dir / "run.json").read_text())["log"][-1]["belief_mean"]
    assert from_run.mean.tolist() == pytest.approx(last, abs=1e-12)

    out = tmp_path / "sub" / "reward.json"  # missing parent folders are created
    code, text, err = run(capsys, "export", "--run", str(run_dir), "--out", str(out))
    assert code == 0, err
    assert "brick" in text and "reward.samples.npz" in text
    record = json.loads(out.read_text())
    assert record["format"] == "credtorch.reward/1"
    assert record["feature_names"] == ["brick", "gravel", "sand", "grass"]
    assert record["num_answers"] == 2 and record["num_samples"] == samples.shape[0]
    assert record["train_map"] == "arid_highlands" and record["model"] == "route-cost"
    assert record["mean"] == pytest.approx(samples.mean(0).tolist(), abs=1e-12)
    assert record["std"] == pytest.approx(samples.std(0, ddof=1).tolist(), abs=1e-12)
    assert np.allclose(record["covariance"], np.cov(samples.T), atol=1e-12)
    assert record["quantiles"]["levels"] == [0.05, 0.5, 0.95]
    assert np.allclose(record["quantiles"]["values"], np.quantile(samples, [0.05, 0.5, 0.95], axis=0), atol=1e-12)
    npz = out.parent / "reward.samples.npz"
    assert record["samples_file"] == "reward.samples.npz"
    assert record["samples_sha256"] == hashlib.sha256(npz.read_bytes()).hexdigest()
    with np.load(npz, allow_pickle=False) as z:
        assert set(z.files) == {"samples"} and np.array_equal(z["samples"], samples)
    assert not list(out.parent.glob(".*.tmp"))  # the atomic writes left no temporary files

    for where in (out, out.parent):  # the file, or the folder holding it
        loaded = load_reward(where)
        assert loaded.feature_names == from_run.feature_names and loaded.num_answers == 2
        assert torch.equal(loaded.samples, from_run.samples) and torch.equal(loaded.mean, from_run.mean)
        assert loaded.train_map == "arid_highlands" and loaded.model == "route-cost" and loaded.method == "mbp"
    assert torch.equal(load_reward(run_dir / "run.json").samples, from_run.samples)

    # an export of an export is the same file
    again = tmp_path / "again.json"
    assert run(capsys, "export", "--run", str(out), "--out", str(again))[0] == 0
    rec2 = json.loads(again.read_text())
    assert rec2.pop("samples_file") == "again.samples.npz"
    assert rec2 == {k: v for k, v in record.items() if k != "samples_file"}


def test_export_refuses_to_overwrite_without_force(capsys, run_dir, tmp_path):
    out = tmp_path / "reward.json"
    assert run(capsys, "export", "--run", str(run_dir), "--out", str(out))[0] == 0
    out.write_text('{"kept": true}')
    code, _, err = run(capsys, "export", "--run", str(run_dir), "--out", str(out))
    assert code == 2 and "--force" in err and err.count("\n") == 1
    assert out.read_text() == '{"kept": true}'
    out.unlink()  # only the samples file is there: still refused, nothing written
    code, _, err = run(capsys, "export", "--run", str(run_dir), "--out", str(out))
    assert code == 2 and "reward.samples.npz exists" in err and not out.exists()
    code, _, err = run(capsys, "export", "--run", str(run_dir), "--out", str(out), "--force",
                       "--quantiles", "0.25", "0.75")
    assert code == 0, err
    assert json.loads(out.read_text())["quantiles"]["levels"] == [0.25, 0.75]
    assert torch.equal(load_reward(out).samples, load_reward(run_dir).samples)


def test_reward_scores_features_by_the_mean_weights():
    g = torch.Generator().manual_seed(0)
    samples = torch.rand(50, 3, generator=g, dtype=torch.float64) * 0.5 - 0.25
    r = RewardModel(("length", "travel_time", "ascent"), samples, 4, "street_3x3")
    feats = torch.rand(2, 5, 3, generator=g, dtype=torch.float64)
    out = r.reward(feats)
    assert out.shape == (2, 5)
    by_hand = sum(feats[..., k] * samples[:, k].mean() for k in range(3))
    assert torch.allclose(out, by_hand, atol=1e-14)
    per_sample = r.sample_rewards(feats)
    assert per_sample.shape == (2, 5, 50)
    assert torch.allclose(per_sample.mean(-1), out, atol=1e-14)
    assert float(r.reward([1.0, 0.0, 0.0])) == pytest.approx(float(samples[:, 0].mean()))
    with pytest.raises(CredError, match=r"shape \[\.\.\., 3\]"):
        r.reward(torch.zeros(4, 2))
    assert torch.allclose(r.covariance, torch.from_numpy(np.cov(samples.numpy().T)), atol=1e-14)
    assert torch.allclose(r.quantiles((0.5,))[0], samples.median(0).values, atol=0.02)


def test_plan_matches_cred_plan_under_the_mean_weights(capsys, run_dir):
    reward = load_reward(run_dir)
    w = ",".join(repr(x) for x in reward.mean.tolist())  # repr: the CLI reads back the same floats
    code, text, err = run(capsys, "plan", "--map", "crossroads_pass", "--weights", w, "--json")
    assert code == 0, err
    expected = json.loads(text)
    route = reward.plan("crossroads_pass")
    assert route.labels() == expected["states"] and route.reached_goal
    assert route.features.tolist() == expected["features"]
    assert float(reward.reward(route.features)) == pytest.approx(expected["reward"], abs=1e-12)
    # a map file path, a TabularMDP and an environment give the same route
    assert reward.plan(MAP_DIR / "crossroads_pass.json").states == route.states
    assert reward.plan(load_mdp("crossroads_pass")).states == route.states
    from credtorch.envs import load_environment

    assert reward.plan(load_environment("crossroads_pass")).states == route.states


def test_plan_is_optimal_on_a_street_map_and_takes_any_planner():
    g = torch.Generator().manual_seed(1)
    samples = -torch.rand(200, 3, generator=g, dtype=torch.float64) * 0.5
    reward = RewardModel(("length", "travel_time", "ascent"), samples, 7, "street_3x3")
    mdp = load_mdp("sf_north")
    route = reward.plan(mdp)
    exact = rollout(ValueIteration(torch.float64).plan(mdp, reward.mean.view(1, -1))).trajectory(0, 0)
    assert route.states == exact.states and route.reached_goal

    class Recording(Planner):
        """Exact value iteration, recording the weights it was asked for."""

        def __init__(self):
            self.calls = []

        def plan(self, mdps, weights):
            self.calls.append(weights.clone())
            return ValueIteration(torch.float64).plan(mdps, weights)

    planner = Recording()
    assert reward.plan(mdp, planner=planner).states == route.states
    assert len(planner.calls) == 1 and torch.equal(planner.calls[0], reward.mean.view(1, -1))
    with pytest.raises(TypeError, match="Planner"):
        reward.plan(mdp, planner=object())


def test_plan_uses_the_reward_planning_model_unless_told():
    samples = torch.full((10, 4), -0.2, dtype=torch.float64)
    r = RewardModel(("brick", "gravel", "sand", "grass"), samples, 0, "arid_highlands", model="undiscounted")
    mdp = load_mdp("crossroads_pass")  # compiled under route-cost
    assert r.as_mdp(mdp).model.name == "undiscounted"
    assert r.as_mdp(mdp, model="discounted").model.name == "discounted"
    expected = rollout(ValueIteration(torch.float64).plan(mdp.with_model("undiscounted"),
                                                          r.mean.view(1, -1))).trajectory(0, 0)
    assert r.plan(mdp).states == expected.states


def test_feature_name_mismatch_is_refused(run_dir):
    reward = load_reward(run_dir)
    with pytest.raises(CredError, match=r"map street_3x3 has features \(length, travel_time, ascent\)"):
        reward.plan("street_3x3")
    grid = load_mdp("crossroads_pass")  # same number of features, another order
    swapped = dataclasses.replace(grid, feature_names=("gravel", "brick", "sand", "grass"))
    with pytest.raises(CredError, match="learned on arid_highlands over"):
        reward.plan(swapped)
    with pytest.raises(CredError, match="features"):
        reward.weights_for(swapped)


def write_session(folder: Path, samples: np.ndarray, answers=(1, -1, 1), **config) -> Path:
    """A person's session folder as ``cred ask`` writes it: run.json with true weights null."""
    folder.mkdir()
    cfg = {"method": "rr", "train_map": "street_3x3", "true_weights": None, "model": "route-cost", **config}
    log = [{"iteration": 0, "answer": None}] + [{"iteration": i + 1, "answer": a} for i, a in enumerate(answers)]
    (folder / "run.json").write_text(json.dumps({"config": cfg, "log": log}))
    np.save(folder / "belief_samples.npy", samples)
    return folder


def test_session_folder_loads_and_exports(capsys, tmp_path):
    samples = np.random.default_rng(0).uniform(-0.5, 0.5, size=(300, 3))
    session = write_session(tmp_path / "session", samples)
    r = load_reward(session)
    assert r.feature_names == ("length", "travel_time", "ascent")  # from the training map
    assert r.num_answers == 3 and r.train_map == "street_3x3" and r.method == "rr"
    assert np.array_equal(r.samples.numpy(), samples)
    code, _, err = run(capsys, "export", "--run", str(session), "--out", str(tmp_path / "r.json"))
    assert code == 0, err
    assert np.array_equal(load_reward(tmp_path / "r.json").samples.numpy(), samples)
    # a config naming its features is believed; one naming a planning model of old runs, too
    named = write_session(tmp_path / "named", samples, (), feature_names=["a", "b", "c"], train_map=None)
    r = load_reward(named)
    assert r.feature_names == ("a", "b", "c") and r.num_answers == 0 and r.train_map is None
    legacy = tmp_path / "legacy"
    write_session(legacy, samples)
    data = json.loads((legacy / "run.json").read_text())
    del data["config"]["model"]
    (legacy / "run.json").write_text(json.dumps(data))
    assert load_reward(legacy).model == "undiscounted"


class Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def test_pickled_samples_are_refused_through_the_cli(capsys, run_dir, tmp_path):
    marker = tmp_path / "pwned"
    bad = copy_run(run_dir, tmp_path / "bad")
    np.save(bad / "belief_samples.npy", np.array([[Payload(marker), 0.0, 0.0, 0.0]], dtype=object))
    code, _, err = run(capsys, "export", "--run", str(bad), "--out", str(tmp_path / "r.json"))
    assert code == 2 and "pickled" in err and err.count("\n") == 1 and "Traceback" not in err
    assert not marker.exists() and not (tmp_path / "r.json").exists()
    # an exported reward whose samples file is a pickle (no hash to catch it first)
    out = tmp_path / "ok.json"
    assert run(capsys, "export", "--run", str(run_dir), "--out", str(out))[0] == 0
    rec = json.loads(out.read_text())
    del rec["samples_sha256"]
    out.write_text(json.dumps(rec))
    np.savez(tmp_path / "ok.samples.npz", samples=np.array([Payload(marker)], dtype=object))
    code, _, err = run(capsys, "export", "--run", str(out), "--out", str(tmp_path / "r2.json"))
    assert code == 2 and "pickled" in err and err.count("\n") == 1
    assert not marker.exists()


def _tamper(path: Path, **changes):
    rec = json.loads(path.read_text())
    rec.update(changes)
    path.write_text(json.dumps(rec))


@pytest.mark.parametrize("case, message", [
    ("missing", "no such run folder or reward file"),
    ("empty folder", "not a run folder"),
    ("no samples", "belief_samples.npy is missing"),
    ("bad json", "not valid JSON"),
    ("not a run", "neither an exported reward"),
    ("no log", "not a run record"),
    ("wrong width", "shape [N, 4]"),
    ("outside the ball", "unit ball"),
    ("not finite", "finite"),
    ("unknown model", "unknown planning model"),
    ("unknown map", "cannot tell the feature names"),
    ("swapped samples", "SHA-256 differs"),
    ("edited mean", "not the mean of the samples"),
    ("samples elsewhere", "must name a file beside it"),
    ("samples missing", "samples file reward.samples.npz is missing"),
    ("bad answers", "non-negative integer"),
])
def test_bad_runs_and_exports_exit_2_with_one_line(capsys, run_dir, tmp_path, case, message):
    target = tmp_path / "target"
    if case == "missing":
        pass
    elif case == "empty folder":
        target.mkdir()
    elif case in ("swapped samples", "edited mean", "samples elsewhere", "samples missing", "bad answers"):
        target = tmp_path / "reward.json"
        assert main(["export", "--run", str(run_dir), "--out", str(target)]) == 0
        npz = tmp_path / "reward.samples.npz"
        if case == "swapped samples":
            np.savez(npz, samples=np.zeros((3, 4)))
        elif case == "edited mean":
            _tamper(target, mean=[0.1, 0.1, 0.1, 0.1])
        elif case == "samples elsewhere":
            _tamper(target, samples_file="../reward.samples.npz")
        elif case == "samples missing":
            npz.unlink()
        else:
            _tamper(target, num_answers=-1)
    else:
        copy_run(run_dir, target)
        samples = np.load(target / "belief_samples.npy")
        if case == "no samples":
            (target / "belief_samples.npy").unlink()
        elif case == "bad json":
            (target / "run.json").write_text('{"config": ')
        elif case == "not a run":
            (target / "run.json").write_text('{"something": 1}')
            target = target / "run.json"
        elif case == "no log":
            (target / "run.json").write_text('{"config": {"train_map": "arid_highlands"}, "log": 3}')
        elif case == "wrong width":
            np.save(target / "belief_samples.npy", samples[:, :3])
        elif case == "outside the ball":
            np.save(target / "belief_samples.npy", samples * 3)
        elif case == "not finite":
            samples[0, 0] = np.nan
            np.save(target / "belief_samples.npy", samples)
        elif case == "unknown model":
            data = json.loads((target / "run.json").read_text())
            data["config"]["model"] = "telepathy"
            (target / "run.json").write_text(json.dumps(data))
        elif case == "unknown map":
            data = json.loads((target / "run.json").read_text())
            data["config"]["train_map"] = str(tmp_path / "gone.json")
            (target / "run.json").write_text(json.dumps(data))
    out = tmp_path / "out" / "exported.json"
    code, _, err = run(capsys, "export", "--run", str(target), "--out", str(out))
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists() and not (tmp_path / "out").exists()
    with pytest.raises(CredError, match=r"\A[^\n]+\Z"):
        load_reward(target)


@pytest.mark.parametrize("argv, message", [
    (["--out", "reward.txt"], "must end in .json"),
    (["--out", "r.json", "--quantiles", "1.5"], "must lie in [0, 1]"),
])
def test_bad_export_arguments(capsys, run_dir, tmp_path, argv, message):
    argv = [a if not a.endswith((".txt", ".json")) else str(tmp_path / a) for a in argv]
    code, _, err = run(capsys, "export", "--run", str(run_dir), *argv)
    assert code == 2 and message in err and err.count("\n") == 1


def test_reward_model_checks_its_samples():
    with pytest.raises(CredError, match="distinct"):
        RewardModel(("a", "a"), torch.zeros(3, 2))
    with pytest.raises(CredError, match=r"shape \[N, 2\]"):
        RewardModel(("a", "b"), torch.zeros(3, 3))
    with pytest.raises(CredError, match="unit ball"):
        RewardModel(("a", "b"), torch.ones(3, 2))
    with pytest.raises(CredError, match="real"):
        RewardModel(("a", "b"), np.array([["x", "y"]]))
    one = RewardModel(("a", "b"), torch.tensor([[0.1, -0.2]]))  # one sample: zero spread, no nan
    assert torch.equal(one.covariance, torch.zeros(2, 2)) and one.describe()[0].strip().startswith("a: +0.100")


def _plan_takes_reward() -> bool:
    from credtorch.apps.cli import build_parser

    plan = build_parser()._subparsers._group_actions[0].choices["plan"]
    return any("--reward" in a.option_strings for a in plan._actions)


@pytest.mark.skipif(not _plan_takes_reward(), reason="cred plan --reward is not wired into credtorch/apps/cli.py yet")
def test_cred_plan_with_a_learned_reward(capsys, run_dir, tmp_path):
    reward = load_reward(run_dir)
    w = ",".join(repr(x) for x in reward.mean.tolist())
    code, text, err = run(capsys, "plan", "--map", "crossroads_pass", "--weights", w, "--json")
    assert code == 0, err
    out = tmp_path / "reward.json"
    assert run(capsys, "export", "--run", str(run_dir), "--out", str(out))[0] == 0
    for source in (run_dir, out):
        code, learned, err = run(capsys, "plan", "--map", "crossroads_pass", "--reward", str(source), "--json")
        assert code == 0, err
        assert json.loads(learned) == json.loads(text)
    code, _, err = run(capsys, "plan", "--map", "street_3x3", "--reward", str(out))
    assert code == 2 and "has features (length, travel_time, ascent)" in err and err.count("\n") == 1
    code, _, err = run(capsys, "plan", "--map", "crossroads_pass", "--reward", str(tmp_path / "nope"))
    assert code == 2 and "no such run folder or reward file" in err
