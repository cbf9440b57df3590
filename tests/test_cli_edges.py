"""The rough edges a new user hits: one line and exit status 2 instead of a traceback,
run folders without true weights, learned weights printed with their names, --out and --force, --version,
"did you mean", .gitignore, progress from the start, and the figures' scales, bands, units and legends."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from credtorch.apps.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code, err, message):
    assert code == 2, err
    assert message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err


def run_folder(path: Path, true_weights="absent", n: int = 400, seed: int = 0) -> Path:
    """A run folder as ``cred run`` (true weights given) or ``cred ask`` (``None``) writes it, made by hand:
    belief samples ``[n, 3]`` in the unit ball around ``(-0.3, -0.6, -0.2)`` for the street maps."""
    from credtorch.belief import sample_unit_ball

    path.mkdir(parents=True)
    g = torch.Generator().manual_seed(seed)
    centre = torch.tensor([-0.3, -0.6, -0.2], dtype=torch.float64)
    samples = centre + 0.1 * sample_unit_ball(n, 3, g)
    config = {"method": "rr", "train_map": "street_3x3", "iterations": 1, "seed": 0, "test_maps": [],
              "model": "route-cost"}
    if true_weights != "absent":
        config["true_weights"] = true_weights
    (path / "run.json").write_text(json.dumps({"config": config, "log": []}))
    np.save(path / "belief_samples.npy", samples.numpy())
    return path


# -- one line and exit 2 -----------------------------------------------------------------------------
@pytest.mark.parametrize("weights, message", [
    ("-0.3,-0.6,-0.2", "run.json's settings: the weights must be numbers"),
    ([0.1, 0.2], "run.json's true weights have 2 components, the belief samples 3"),
    ([0.1, 0.2, 0.3, 0.4], "true weights have 4 components"),
    ([0.9, 0.9, 0.9], "norm <= 1"),
    ([True, 0.0, 0.0], "the weights must be numbers"),
    ({"a": 1}, "the weights must be numbers"),
])
def test_bad_true_weights_are_one_line(capsys, tmp_path, weights, message):
    folder = run_folder(tmp_path / "r", weights)
    before = (folder / "run.json").read_bytes()
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3")
    one_line_error(code, err, message)
    assert out == "" and (folder / "run.json").read_bytes() == before  # nothing lost


def test_broken_run_folders_are_one_line(capsys, tmp_path):
    folder = run_folder(tmp_path / "r", None)
    (folder / "run.json").write_text("[1, 2]")
    one_line_error(*run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3")[::2], "no 'config' object")
    folder = run_folder(tmp_path / "s", None)
    np.save(folder / "belief_samples.npy", np.zeros(3))
    one_line_error(*run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3")[::2], "[N, D] array")


@pytest.mark.parametrize("samples", ["-5", "0"])
def test_evaluate_samples_must_be_positive(capsys, tmp_path, samples):
    folder = run_folder(tmp_path / "r", [-0.3, -0.6, -0.2])
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3", "--samples", samples)
    one_line_error(code, err, f"--samples must lie in 1..100,000, got {samples}")
    assert "nan" not in out


@pytest.mark.parametrize("extra, message", [
    (["--seed", "-1"], "--seed must lie in 0..2,147,483,647, got -1"),
    (["--seeds", "0", "-1"], "--seed must lie in 0..2,147,483,647, got -1"),
    (["--workers", "0"], "--workers must lie in 1..1,024, got 0"),
])
def test_bad_experiment_arguments_are_one_line(capsys, tmp_path, extra, message):
    out = tmp_path / "x"
    code, _, err = run(capsys, "experiment", "--domain", "street", "--users", "1", "--iterations", "1",
                       "--quiet", "--out", str(out), *extra)
    one_line_error(code, err, message)
    assert not out.exists()


def test_make_backend_refuses_zero_workers():
    from credtorch.errors import CredError
    from credtorch.study.sweep import make_backend

    with pytest.raises(CredError, match="--workers must be at least 1, got 0"):
        make_backend("process", 0)


# -- cred run: --seed, --out, --force, learned weights --------------------------------------------------
RUN = ["run", "--map", "street_3x3", "--method", "rr", "--true-weights", "-0.2,-0.8,-0.5", "--iterations", "1",
       "--test-map", "street_3x3", "--quiet"]


def test_run_seed_must_be_non_negative(capsys, tmp_path):
    code, _, err = run(capsys, *RUN, "--seed", "-1", "--out", str(tmp_path / "u0"))
    one_line_error(code, err, "--seed must lie in 0..2,147,483,647, got -1")
    assert not (tmp_path / "u0").exists()


def test_run_makes_parents_refuses_to_overwrite_and_prints_learned_weights(capsys, tmp_path):
    out = tmp_path / "runs" / "deep" / "u0"
    code, text, err = run(capsys, *RUN, "--out", str(out))
    assert code == 0, err
    first = (out / "run.json").read_bytes()
    samples = np.load(out / "belief_samples.npy")
    # the learned weights: belief mean ± std, named, next to the true weights
    assert "learned weights (belief mean ± std over" in text
    for name, mean, sd, true in zip(("length", "travel_time", "ascent"), samples.mean(0), samples.std(0),
                                    (-0.2, -0.8, -0.5)):
        assert f"{name} {mean:+.3f} ± {sd:.3f}   (true {true:+.3f})" in text
    # a second run into the same folder is refused, and nothing is touched
    code, text, err = run(capsys, *RUN, "--seed", "1", "--out", str(out))
    one_line_error(code, err, "already holds a run (run.json)")
    assert "--force" in err and (out / "run.json").read_bytes() == first
    code, _, err = run(capsys, *RUN, "--seed", "1", "--force", "--out", str(out))
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["config"]["seed"] == 1
    # a person's session is never overwritten, not even with --force
    (out / "answers.jsonl").write_text("")
    code, _, err = run(capsys, *RUN, "--force", "--out", str(out))
    one_line_error(code, err, "holds a person's session")
    assert json.loads((out / "run.json").read_text())["config"]["seed"] == 1


def test_out_under_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "f").write_text("x")
    one_line_error(*run(capsys, *RUN, "--out", str(tmp_path / "f" / "u0"))[::2], "exists and is not a folder")


# -- cred evaluate with and without true weights --------------------------------------------------------
@pytest.mark.parametrize("weights", [None, "absent"])
def test_evaluate_a_session_without_true_weights(capsys, tmp_path, weights):
    from credtorch.envs import load_mdp
    from credtorch.planning import ValueIteration, rollout

    folder = run_folder(tmp_path / "session", weights)
    samples = np.load(folder / "belief_samples.npy")
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3", "--map", "helsinki",
                         "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["metrics_available"] is False and res["maps"] == {} and res["true_weights"] is None
    assert "not available" in res["note"]
    assert res["learned"]["feature_names"] == ["length", "travel_time", "ascent"]
    np.testing.assert_allclose(res["learned"]["mean"], samples.mean(0))
    np.testing.assert_allclose(res["learned"]["std"], samples.std(0))
    # the learned reward's route is the optimal route of the belief mean, found here independently
    mdp = load_mdp("street_3x3")
    w = torch.tensor(samples.mean(0)).view(1, -1)
    traj = rollout(ValueIteration(torch.float64).plan(mdp, w)).trajectory(0, 0)
    route = res["routes"]["street_3x3"]
    assert route["states"] == traj.labels() and route["reached_goal"]
    assert route["moves"] == len(route["states"]) - 1
    np.testing.assert_allclose(list(route["features"].values()), traj.features.numpy())
    assert set(route["features"]) == {"length", "travel_time", "ascent"}
    assert set(res["routes"]) == {"street_3x3", "helsinki"}
    # the text says the same, by name
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3", "--pictures",
                         str(tmp_path / "pics" / "a"))
    assert code == 0, err
    assert "metrics: the run has no true weights" in out and "not available" in out
    assert f"street_3x3: {route['moves']} moves from 0 to 8 (reaches the goal)" in out
    assert "travel_time:" in out and f"length {samples.mean(0)[0]:+.3f}" in out
    png = tmp_path / "pics" / "a" / "street_3x3_learned_route.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and f"wrote {png}" in out


def test_evaluate_with_true_weights_works_as_before(capsys, tmp_path):
    from credtorch.belief import Belief
    from credtorch.envs import load_mdp
    from credtorch.core.loop import evaluate_belief

    folder = run_folder(tmp_path / "run", [-0.3, -0.6, -0.2])
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3", "--json")
    assert code == 0, err
    res = json.loads(out)
    samples = torch.from_numpy(np.load(folder / "belief_samples.npy"))
    expected = evaluate_belief(Belief(samples, torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0)),
                               torch.tensor([-0.3, -0.6, -0.2], dtype=torch.float64),
                               {"street_3x3": load_mdp("street_3x3")}, 100)
    assert res["metrics_available"] and res["maps"] == expected and res["true_weights"] == [-0.3, -0.6, -0.2]
    code, out, err = run(capsys, "evaluate", "--run", str(folder), "--map", "street_3x3")
    assert "street_3x3: reward difference" in out and "(true -0.300)" in out and "not available" not in out


# -- --version, did you mean, .gitignore ---------------------------------------------------------------
def test_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"cred {version('credtorch')}"


@pytest.mark.parametrize("argv, suggestion", [
    (["rn"], "did you mean 'run'?"),
    (["evalute", "--run", "x"], "did you mean 'evaluate'?"),
    (["maps", "shw", "x"], "did you mean 'show'?"),
    (["experiment", "--domain", "grid", "--out", "x"], "did you mean 'gridworld'?"),
    (["xyzzy"], None),
])
def test_mistyped_subcommand_suggests_the_closest(capsys, argv, suggestion):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and "invalid choice" in err
    if suggestion is None:
        assert "did you mean" not in err
    else:
        assert suggestion in err


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")
@pytest.mark.parametrize("path", ["redrawn/table.md", "results_quick/gridworld/results.json", "runs/u0/run.json",
                                  "runs/street/results.json", "pooled/results.json", "r/results.json", "map.png",
                                  "results/grid/results.json", "karhula_250.graphml", "scaling.png"])
def test_example_outputs_are_ignored(path):
    proc = subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=ROOT)
    assert proc.returncode == 0, f"{path} is not in .gitignore"


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")
def test_committed_results_are_not_ignored():
    proc = subprocess.run(["git", "check-ignore", "-q", "--no-index", "results/fair/gridworld/table.md"], cwd=ROOT)
    assert proc.returncode == 1


# -- progress ------------------------------------------------------------------------------------------
def test_experiment_progress_starts_at_once_and_counts_iterations():
    from credtorch.study.experiment import ExperimentSpec, run_experiment

    calls = []
    spec = ExperimentSpec("street", users=1, iterations=3, methods=("mbp",), test_maps=("street_3x3",))
    res = run_experiment(spec, workers=1, progress=lambda *a: calls.append(a))
    assert calls[0] == (0, 3, 0, 1)  # before any work
    assert calls == [(0, 3, 0, 1), (1, 3, 0, 1), (2, 3, 0, 1), (3, 3, 0, 1), (3, 3, 1, 1)]
    assert len(res["runs"]) == 1


def test_experiment_progress_counts_runs_found_on_disk(tmp_path):
    from credtorch.study.experiment import ExperimentSpec, run_experiment

    spec = ExperimentSpec("street", users=1, iterations=2, methods=("mbp", "cr"), test_maps=("street_3x3",))
    run_experiment(spec, workers=1, runs_dir=tmp_path)
    (tmp_path / "user0_cr.json").unlink()
    calls = []
    run_experiment(spec, workers=1, runs_dir=tmp_path, progress=lambda *a: calls.append(a))
    assert calls[0] == (2, 4, 1, 2) and calls[-1] == (4, 4, 2, 2)


def test_cli_experiment_shows_the_bar_before_the_first_run_ends(capsys, tmp_path):
    code, _, err = run(capsys, "experiment", "--domain", "street", "--users", "1", "--iterations", "2",
                       "--methods", "mbp", "--workers", "1", "--out", str(tmp_path / "x"))
    assert code == 0, err
    frames = err.replace("\r", "\n").splitlines()
    assert any("0/2" in f and "runs 0/1" in f for f in frames), err  # at once, before any answer
    assert any("1/2" in f and "runs 0/1" in f for f in frames), err  # mid-run
    assert any("2/2" in f and "runs 1/1" in f for f in frames), err
    code, _, err = run(capsys, "experiment", "--domain", "street", "--users", "1", "--iterations", "2",
                       "--methods", "mbp", "--workers", "1", "--quiet", "--out", str(tmp_path / "x"))
    assert code == 0 and err == ""


def _progress_job(n: int) -> int:
    """Reports 1..n, then returns n (a module-level function: the spawn workers import it)."""
    from credtorch.study.sweep import report_progress

    for i in range(1, n + 1):
        report_progress(i)
        time.sleep(0.01)
    time.sleep(0.6)  # longer than the backend's polling interval
    return n


@pytest.mark.parametrize("processes", [1, 2])
def test_process_backend_reports_progress_from_its_workers(processes):
    from credtorch.study.sweep import ProcessBackend

    results, messages, events = {}, [], []

    def on_result(i, r):
        results[i] = r
        events.append(("result", i))

    def on_progress(i, v):
        messages.append((i, v))
        events.append(("progress", i))

    jobs = [(k, 3 + k) for k in range(3)]
    ProcessBackend(processes).run(_progress_job, jobs, on_result, on_progress=on_progress)
    assert results == {0: 3, 1: 4, 2: 5}
    # progress comes while the jobs run (each ends 0.6 s after its last report), not only at the end
    for k, _ in jobs:
        assert events.index(("progress", k)) < events.index(("result", k)), events
    # every message arrives (a clean pool flushes its queue at shutdown), each job's in order
    assert sorted(messages) == sorted((k, v) for k, n in jobs for v in range(1, n + 1))
    for k, _ in jobs:
        assert [v for i, v in messages if i == k] == list(range(1, 4 + k))
    # without a listener report_progress is a no-op
    ProcessBackend(processes).run(_progress_job, jobs[:1], on_result)


def _has_ray() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.skipif(not _has_ray(), reason="ray is not installed (pip install -e '.[dev]')")
def test_ray_backend_reports_progress(monkeypatch):
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    from credtorch.study.sweep import RayBackend

    def job(n):  # a closure: Ray ships it by value
        from credtorch.study.sweep import report_progress

        for i in range(1, n + 1):
            report_progress(i)
        return n

    results, messages = {}, []
    try:
        RayBackend(2).run(job, [(0, 2), (1, 3)], results.__setitem__,
                          on_progress=lambda i, v: messages.append((i, v)))
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert results == {0: 2, 1: 3}
    assert sorted(messages) == [(0, 1), (0, 2), (1, 1), (1, 2), (1, 3)]


def test_bench_progress_on_stderr_and_quiet(capsys):
    code, out, err = run(capsys, "bench", "--json", "--quick", "--core-only")
    assert code == 0
    json.loads(out)  # stdout stays pure JSON
    assert "bench" in err and "information gain" in err and "3/3" in err
    code, out, err = run(capsys, "bench", "--json", "--quick", "--core-only", "--quiet")
    assert code == 0 and err == ""


def test_bench_steps_cover_every_query_benchmark():
    from credtorch.study.bench import CORE_STEPS, query_steps
    from credtorch.queries.methods import METHODS

    assert len(query_steps()) == 2 * len(METHODS) and len(CORE_STEPS) == 3


def test_ed_budget_shows_progress_unless_quiet(tmp_path):
    script = ROOT / "evaluate" / "design" / "ed_budget.py"
    argv = [sys.executable, str(script), "--domain", "street", "--users", "1", "--answers", "1", "--seeds", "1",
            "--budgets", "3+0"]
    proc = subprocess.run(argv, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "ed_budget street" in proc.stderr and "4/4" in proc.stderr
    assert "| cred 3+0 |" in proc.stdout
    proc = subprocess.run(argv + ["--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0 and "ed_budget street" not in proc.stderr


# -- figures -------------------------------------------------------------------------------------------
MAPS = ["m1", "m2"]


def prior_dominated_results(n_users: int = 4, last: int = 10) -> dict:
    """Iteration 0 down to -650 %, later iterations within -2 % but for one outlier (-300 % at iteration 5):
    the case that flattened the box plots."""
    rng = np.random.default_rng(0)
    runs = []
    for m in ("rr", "cred"):
        for u in range(n_users):
            log = []
            for it in range(last + 1):
                mets = {}
                for mp in MAPS:
                    rd = -650 * rng.random() if it == 0 else -2 * rng.random() / it
                    if (m, u, it, mp) == ("rr", 0, 5, "m1"):
                        rd = -300.0
                    acc = min(1.0, 0.6 + 0.04 * it + 0.05 * rng.random())
                    mets[mp] = {"reward_difference_pct": rd, "policy_accuracy": acc,
                                "jaccard": min(1.0, 0.5 + 0.05 * it)}
                log.append({"iteration": it, "entropy": 2.0 - 0.3 * it,
                            "info_gain": None if it == 0 else 0.6 / it + 0.1 * rng.random(),
                            "metrics": mets})
            runs.append({"method": m, "user": u, "true_weights": [0.5, -0.5], "log": log})
    return {"domain": "gridworld", "train_map": "t", "test_maps": MAPS, "methods": ["rr", "cred"],
            "config": {"seed": 0}, "runs": runs}


def legend_texts(fig) -> list[str]:
    legends = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    for ax in fig.axes:
        legends += [c for c in ax.get_children() if isinstance(c, matplotlib.legend.Legend)]
    return [t.get_text() for lg in legends for t in lg.get_texts()]


def test_boxplots_zoom_the_later_iterations():
    from credtorch.study import report

    results = prior_dominated_results()
    fig = report.metric_boxplots(results, [0, 5, 10])
    assert len(fig.axes) == 6  # top: all iterations; bottom: the later ones zoomed
    top, zoom = fig.axes[0], fig.axes[3]
    assert [t.get_text() for t in top.get_xticklabels()] == ["0", "5", "10"]
    assert [t.get_text() for t in zoom.get_xticklabels()] == ["5", "10"]
    assert top.get_ylim()[0] < -600  # iteration 0 sets the full scale
    lo, hi = zoom.get_ylim()
    later = np.concatenate([report.metric_values(results, m, "reward_difference_pct", it) for m in ("rr", "cred")
                            for it in (5, 10)])
    typical = later[later > -100]  # all but the one outlier
    means = [report.metric_values(results, m, "reward_difference_pct", it).mean() for m in ("rr", "cred")
             for it in (5, 10)]  # the outlier drags one box's mean to about -300 / 8
    low = min(typical.min(), min(means))
    # the zoom shows the later values' whiskers and means, neither the prior's scale nor the outlier
    assert low * 1.5 <= lo <= low and -100 < lo and hi <= 0.5
    assert "1 outlier off the scale" in zoom.get_title()
    assert zoom.get_yscale() == "symlog"
    acc = fig.axes[4]
    assert acc.get_ylim()[1] <= 1.0 + 0.05 and acc.get_ylim()[0] > 0.7  # later accuracies only, clipped near 1
    caption = fig._suptitle.get_text()
    assert "zoomed" in caption and "symlog" in caption and "set by iteration 0" in caption
    assert "Difference in rewards (%)" in top.get_ylabel()
    plt.close(fig)
    fig = report.metric_boxplots(results, [10])  # one iteration: nothing to zoom
    assert len(fig.axes) == 3
    plt.close(fig)


def test_zoom_limits_by_hand():
    from credtorch.study.report import zoom_limits

    assert zoom_limits([], "jaccard") is None
    lo, hi = zoom_limits([(0.8, 0.9), (0.85, 1.0)], "jaccard")
    assert lo == pytest.approx(0.8 - 0.016) and hi == pytest.approx(1.0 + 0.016)
    lo, hi = zoom_limits([(-3.0, -1.0), (-2.0, 0.0)], "reward_difference_pct")
    assert lo == pytest.approx(-3.24) and hi == pytest.approx(0.24)


def test_learning_curves_show_all_three_metrics_clipped():
    from credtorch.study import report

    results = prior_dominated_results()
    fig = report.learning_curve_figure(results)
    axes = fig.axes
    assert [a.get_title() for a in axes] == [report.METRIC_NAMES[m] for m in report.METRICS]
    for ax, metric in zip(axes, report.METRICS):
        lo, hi = report.METRIC_RANGES[metric]
        for coll in ax.collections:  # the shaded bands
            for path in coll.get_paths():
                y = path.vertices[:, 1]
                assert (y <= hi + 1e-12).all() and (y >= lo - 1e-12).all(), metric
        for line in ax.get_lines():
            assert (np.asarray(line.get_ydata()) <= hi + 1e-12).all()
        assert ax.get_ylim()[1] <= hi + 0.15  # a little room above the range, no more
    assert axes[0].get_yscale() == "symlog" and "symlog" in axes[0].get_ylabel()
    assert "band" in fig._suptitle.get_text() and "std" in fig._suptitle.get_text()
    assert "± 1 std over users" in legend_texts(fig)
    plt.close(fig)


def test_curves_have_units_the_ln2_ceiling_and_say_what_the_bands_are():
    from credtorch.study import report

    results = prior_dominated_results()
    fig = report.info_gain_figure(results)
    ax = fig.axes[0]
    assert "nats" in ax.get_ylabel()
    ceiling = [ln for ln in ax.get_lines() if list(ln.get_ydata()) == [math.log(2)] * 2]
    assert ceiling and "ln 2" in ceiling[0].get_label()
    assert ax.get_ylim()[1] >= math.log(2)
    for coll in ax.collections:
        assert (coll.get_paths()[0].vertices[:, 1] <= math.log(2) + 1e-12).all()
    assert "shaded band: ± 1 std over users" in ax.get_title()
    assert any("std over users" in t for t in legend_texts(fig))
    plt.close(fig)
    fig = report.entropy_figure(results)
    assert fig.axes[0].get_ylabel() == "Belief entropy (nats)" and "band" in fig.axes[0].get_title()
    plt.close(fig)
    fig = report.entropy_info_gain_figure(results)
    assert "nats" in fig.axes[1].get_ylabel() and "std over users" in fig._suptitle.get_text()
    plt.close(fig)


def test_report_md_says_what_the_figures_show():
    from credtorch.study import report

    text = report.hypotheses_report(prior_dominated_results(), n_resamples=200)
    section = text[text.index("## Figures"):]
    for needle in ("shaded band: ± 1 standard deviation over users", "nats", "ln 2", "symlog", "zoomed",
                   "`learning_curves.png`", "`metrics_boxplots.png`"):
        assert needle in section, needle


def _display_point(ax, x, y):
    return ax.transData.transform((x, y))


def test_map_legend_names_start_goal_and_features_and_covers_nothing():
    from credtorch.envs import load_environment
    from credtorch.study.run_folder import optimal_route
    from credtorch.apps.viz import map_figure, route_label

    for name, w in (("street_3x3", [-0.5, -0.5, -0.5]), ("coastal_village", [-0.4, 0.1, -0.8, 0.2])):
        env = load_environment(name)
        mdp = env.to_mdp()
        weights, traj = optimal_route(mdp, torch.tensor(w, dtype=torch.float64))
        label = route_label("optimal route", mdp, weights, traj)
        for feature in mdp.feature_names:
            assert feature in label
        fig = map_figure(env, mdp, [traj.states], [label])
        texts = legend_texts(fig)
        assert any(t.startswith("start") for t in texts) and any(t.startswith("goal") for t in texts)
        assert label in texts
        ax = fig.axes[0]
        fig.canvas.draw()
        box = ax.get_window_extent()
        if name == "street_3x3":
            G = env.to_graph()
            gx, gy = float(G.nodes[env.goal]["x"]), float(G.nodes[env.goal]["y"])
        else:
            gy, gx = env.goal
        goal = _display_point(ax, gx, gy)
        legends = [c for c in ax.get_children() if isinstance(c, matplotlib.legend.Legend)] + list(fig.legends)
        for lg in legends:
            ext = lg.get_window_extent()
            assert ext.y1 <= box.y0 + 1, f"{name}: a legend reaches into the map"
            assert not ext.contains(*goal), f"{name}: the legend covers the goal"
        plt.close(fig)


# -- weights and states given on the command line --------------------------------------------------------
@pytest.mark.parametrize("weights", ["-0.5,-0.2,-0.6,-0.3,", ",-0.5,-0.2,-0.6,-0.3", "-0.5,,-0.2,-0.6,-0.3",
                                     "-0.5,-0.2,-0.6, ,-0.3"])
def test_weights_with_an_empty_component_are_one_line(capsys, weights):
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", f"--weights={weights}")
    one_line_error(code, err, "none left out")
    assert out == ""


def test_true_weights_with_a_trailing_comma_are_one_line(capsys, tmp_path):
    code, _, err = run(capsys, "run", "--map", "street_3x3", "--method", "rr", "--true-weights", "-0.2,-0.8,",
                       "--iterations", "1", "--out", str(tmp_path / "r"))
    one_line_error(code, err, "none left out")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("option, value, message", [
    ("--start", "-1,0", "[-1, 0] is off the 15 x 15 map"),
    ("--goal", "-1,-1", "[-1, -1] is off the 15 x 15 map"),
    ("--start", "0,-2", "[0, -2] is off the 15 x 15 map"),
])
def test_negative_states_reach_the_command(capsys, option, value, message):
    """``--start -1,0`` (a separate argument starting with '-') is the option's value, not argparse's
    "expected one argument": the command rejects the cell for lying off the map."""
    code, _, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3",
                       option, value)
    one_line_error(code, err, message)
    assert "expected one argument" not in err


def test_negative_weights_and_states_as_separate_arguments(capsys, tmp_path):
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3",
                         "--start", "0,1", "--json")
    assert code == 0, err
    assert json.loads(out)["states"][0] == [0, 1]
    code, _, err = run(capsys, "maps", "show", "arid_highlands", "--start", "-1,0", "--out", str(tmp_path / "x.png"))
    one_line_error(code, err, "off the 15 x 15 map")


# -- JSON on a terminal rounded, files and pipes every digit ---------------------------------------------
def _floats(data):
    if isinstance(data, float):
        yield data
    elif isinstance(data, dict):
        for v in data.values():
            yield from _floats(v)
    elif isinstance(data, list):
        for v in data:
            yield from _floats(v)


def _short(x: float) -> bool:
    return math.isnan(x) or float(f"{x:.6g}") == x


@pytest.fixture
def terminal(monkeypatch):
    """stdout is a terminal (capsys's is not)."""
    import credtorch.apps.output as output

    monkeypatch.setattr(output, "_stdout_is_terminal", lambda: True)


def test_plan_json_on_a_terminal_is_rounded(capsys, terminal):
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["return"] == 21.0 and res["goal_bonus"] == 58.4 and "99999" not in out
    code, out, err = run(capsys, "plan", "--map", "helsinki", "--weights", "-0.2,-0.5,-0.8", "--json")
    assert code == 0, err
    assert all(_short(x) for x in _floats(json.loads(out)))


def test_json_into_a_pipe_keeps_every_digit(capsys):
    from credtorch.apps.output import _stdout_is_terminal

    assert not _stdout_is_terminal()
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3", "--json")
    assert code == 0, err
    full = json.loads(out)["return"]
    assert full != 21.0 and float(f"{full:.6g}") == 21.0


def test_written_files_keep_every_digit_while_the_terminal_gets_six(capsys, tmp_path, monkeypatch):
    import credtorch.apps.output as output

    out = tmp_path / "u0"
    monkeypatch.setattr(output, "_stdout_is_terminal", lambda: True)
    code, _, err = run(capsys, *RUN, "--out", str(out))
    assert code == 0, err
    stored = json.loads((out / "run.json").read_text())
    assert not all(_short(x) for x in _floats(stored))  # entropies, metrics: every digit
    argv = ("evaluate", "--run", str(out), "--map", "street_3x3", "--json")
    code, text, err = run(capsys, *argv)
    assert code == 0, err
    printed = json.loads(text)
    monkeypatch.setattr(output, "_stdout_is_terminal", lambda: False)
    code, text, err = run(capsys, *argv)
    assert code == 0, err
    full = json.loads(text)
    assert not all(_short(x) for x in _floats(full))
    assert printed == output._rounded(full) and all(_short(x) for x in _floats(printed))


# -- cred maps list: the roles the commands use --------------------------------------------------------
def test_maps_list_roles_are_the_default_maps(capsys):
    """'test map' only for the default test maps (what cred run and cred experiment evaluate on); a map
    bundled besides them is an 'extra test map', never listed as one of the experiment's test maps."""
    from credtorch.envs.maps import BUNDLED
    from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP

    code, out, err = run(capsys, "maps", "list")
    assert code == 0, err
    roles = {}
    for line in out.splitlines():
        name, domain, rest = line.split(None, 2)
        role = next(r for r in ("extra test map", "training map", "test map") if rest.startswith(r))
        if name in BUNDLED:
            roles[name] = (domain, role)
        else:  # a registered domain's map (mo:...), listed after the bundled ones
            assert ":" in name or domain not in ("gridworld", "street"), line
    assert set(roles) == set(BUNDLED)
    for domain in ("gridworld", "street"):
        assert roles[DEFAULT_TRAIN_MAP[domain]] == (domain, "training map")
        assert {n for n, (d, r) in roles.items() if d == domain and r == "test map"} == set(DEFAULT_TEST_MAPS[domain])
    for name in ("karhula", "san_francisco", "sf_central"):
        assert roles[name][1] == "extra test map", name
    for name in ("mill_creek", "water_meadows", "helsinki_long", "sf_central_long"):
        assert roles[name][1] == "test map", name


# -- default outputs go to the current folder, never into the repository ---------------------------------
def test_bench_scaling_figure_defaults_to_the_current_folder(capsys, tmp_path, monkeypatch):
    import credtorch.study.bench_scaling as bs

    written = []
    fake = {"gridworld": [], "street": [], "num_weights": 1}
    monkeypatch.setattr(bs, "run_scaling", lambda **kwargs: dict(fake))
    monkeypatch.setattr(bs, "scaling_figure", lambda result, path: (written.append(Path(path).resolve()),
                                                                    Path(path).write_bytes(b"png")))
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "bench", "--scaling", "--quick", "--quiet", "--json", "--domains", "gridworld")
    assert code == 0, err
    assert written == [tmp_path / "scaling.png"] and (tmp_path / "scaling.png").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scaling.png"]  # no results/meta_policy/ made
    assert json.loads(out)["figure"] == "scaling.png"
    assert not written[0].is_relative_to(ROOT / "results")


def test_maps_build_needs_out_and_writes_where_it_says(capsys, tmp_path, monkeypatch):
    """cred maps build has no default output: without --out it is a one-line usage error; a relative --out
    is in the current folder."""
    from credtorch.apps.maps_build import check_out

    with pytest.raises(SystemExit) as e:
        main(["maps", "build", "--pbf", "x.pbf", "--center", "60.5,26.9", "--radius", "100"])
    one_line_error(e.value.code, capsys.readouterr().err, "the following arguments are required: --out")
    monkeypatch.chdir(tmp_path)
    assert check_out("karhula_250.graphml").resolve() == tmp_path / "karhula_250.graphml"
