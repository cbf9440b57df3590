"""Where runs execute (credtorch.study.sweep): the process pool and Ray give the same results.json; finished runs
are kept on disk and a rerun resumes; --seeds runs and pools several seeds."""

import json
import os
import sys
from pathlib import Path

import pytest

from credtorch.apps.cli import main

# a tiny experiment: one cheap pair of methods, 2 queries, on the grid (a few seconds a run)
TINY = ["experiment", "--domain", "gridworld", "--iterations", "2", "--methods", "rr", "cr", "--quiet"]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def has_ray() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


needs_ray = pytest.mark.skipif(not has_ray(), reason="ray is not installed (pip install -e '.[dev]')")


@pytest.fixture
def ray_env(monkeypatch):
    """No usage reports, and a local cluster shut down after the test whatever happened."""
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    yield
    import ray

    if ray.is_initialized():
        ray.shutdown()


@pytest.mark.slow
@needs_ray
def test_process_and_ray_backends_give_identical_results(capsys, tmp_path, ray_env):
    code, _, err = run(capsys, *TINY, "--users", "2", "--workers", "2", "--out", str(tmp_path / "p"))
    assert code == 0, err
    code, _, err = run(capsys, *TINY, "--users", "2", "--workers", "2", "--backend", "ray",
                       "--out", str(tmp_path / "r"))
    assert code == 0, err
    import ray

    assert not ray.is_initialized()  # the local cluster it started is gone
    p, r = (tmp_path / "p" / "results.json").read_bytes(), (tmp_path / "r" / "results.json").read_bytes()
    assert p == r
    runs = json.loads(p)["runs"]
    assert [(x["method"], x["user"]) for x in runs] == [("rr", 0), ("cr", 0), ("rr", 1), ("cr", 1)]
    assert sorted(f.name for f in (tmp_path / "r" / "runs").iterdir()) == [
        "user0_cr.json", "user0_rr.json", "user1_cr.json", "user1_rr.json"]


@pytest.mark.slow
def test_rerun_skips_finished_runs_and_gives_the_same_results(capsys, tmp_path):
    out = tmp_path / "x"
    argv = [*TINY, "--users", "2", "--workers", "1", "--out", str(out)]
    code, text, err = run(capsys, *argv)
    assert code == 0, err and "skipped" not in text
    first = (out / "results.json").read_bytes()
    runs = out / "runs"
    assert len(list(runs.glob("*.json"))) == 4 and not list(runs.glob("*.tmp"))
    # as if the first go had been killed before two runs finished
    (runs / "user1_cr.json").unlink()
    (runs / "user0_rr.json").unlink()
    (out / "results.json").unlink()
    code, text, err = run(capsys, *argv)
    assert code == 0, err
    assert f"skipped 2 of 4 runs already finished in {runs}" in text
    assert (out / "results.json").read_bytes() == first
    # a stored run of other settings is not reused: it runs again and is replaced
    stored = json.loads((runs / "user1_rr.json").read_text())
    stored["spec"]["iterations"] = 7
    stored["log"] = []
    (runs / "user1_rr.json").write_text(json.dumps(stored))
    code, text, err = run(capsys, *argv)
    assert code == 0, err
    assert "skipped 3 of 4 runs" in text and "1 stored runs of other settings ran again" in text
    assert (out / "results.json").read_bytes() == first
    # everything there: nothing runs
    code, text, err = run(capsys, *argv)
    assert code == 0 and "skipped 4 of 4 runs" in text
    assert (out / "results.json").read_bytes() == first


@pytest.mark.slow
def test_seeds_run_each_seed_in_its_folder_and_pool_them(capsys, tmp_path):
    out = tmp_path / "s"
    code, text, err = run(capsys, *TINY[:-4], "--methods", "rr", "--users", "1", "--workers", "2",
                          "--seeds", "3", "1", "--quiet", "--out", str(out))
    assert code == 0, err
    for s in (1, 3):
        res = json.loads((out / f"seed{s}" / "results.json").read_text())
        assert res["config"]["seed"] == s and len(res["runs"]) == 1
        assert (out / f"seed{s}" / "runs" / "user0_rr.json").exists()
        assert (out / f"seed{s}" / "table.md").exists()
    pooled = json.loads((out / "results.json").read_text())
    assert pooled["config"]["seeds"] == [1, 3] and pooled["config"]["users"] == 2
    assert [(r["user"], r["seed"]) for r in pooled["runs"]] == [(0, 1), (1, 3)]
    for name in ("table.md", "report.md", "entropy.png"):
        assert (out / name).exists(), name
    assert "seeds 1 3 pooled" in text
    # the very pool that cred report makes of the seeds' results
    code, _, err = run(capsys, "report", "--results", str(out / "seed1" / "results.json"),
                       str(out / "seed3" / "results.json"), "--out", str(tmp_path / "rep"))
    assert code == 0, err
    assert (tmp_path / "rep" / "results.json").read_bytes() == (out / "results.json").read_bytes()
    assert (tmp_path / "rep" / "table.md").read_text() == (out / "table.md").read_text()
    # one seed by --seed still writes straight into --out, as before
    code, _, err = run(capsys, *TINY[:-4], "--methods", "rr", "--users", "1", "--workers", "1", "--seed", "3",
                       "--quiet", "--out", str(tmp_path / "one"))
    assert code == 0, err
    one = json.loads((tmp_path / "one" / "results.json").read_text())
    assert one == json.loads((out / "seed3" / "results.json").read_text())


@pytest.mark.parametrize("extra, message", [
    (["--seeds", "0", "-1"], "--seed must lie in 0..2,147,483,647, got -1"),
    (["--seed", "-2"], "--seed must lie in 0..2,147,483,647, got -2"),
    (["--seeds", "1", "2", "1"], "--seeds lists seed 1 more than once"),
    (["--seed", "1", "--seeds", "2"], "give --seed or --seeds, not both"),
    (["--ray-address", "127.0.0.1:6379"], "--ray-address needs --backend ray"),
    (["--workers", "0"], "--workers must lie in 1..1,024, got 0"),
])
def test_bad_sweep_arguments(capsys, tmp_path, extra, message):
    code, _, err = run(capsys, *TINY, "--out", str(tmp_path / "x"), *extra)
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_ray_backend_without_ray_is_one_clear_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    code, _, err = run(capsys, *TINY, "--backend", "ray", "--out", str(tmp_path / "x"))
    assert code == 2 and err.count("\n") == 1 and "needs Ray, which is not installed" in err


def test_ray_is_imported_only_by_the_ray_backend():
    import subprocess

    code = ("import sys, credtorch.apps.cli, credtorch.study.experiment, credtorch.study.sweep; "
            "credtorch.study.sweep.make_backend('process', 2); print('ray' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "False"


# -- workers that die ------------------------------------------------------------------------------
def _die_once(arg):
    """Kills its worker process the first time it sees ``arg``'s marker missing; else ``arg``'s value."""
    marker, value = arg
    if value == 1 and not os.path.exists(marker):
        Path(marker).write_text("died")
        os._exit(1)
    return value * 10


@pytest.mark.slow
def test_process_pool_restarts_after_a_worker_dies(tmp_path):
    from credtorch.study.sweep import ProcessBackend

    got = {}
    jobs = [(i, (str(tmp_path / "marker"), i)) for i in range(4)]
    ProcessBackend(2).run(_die_once, jobs, lambda i, r: got.__setitem__(i, r))
    assert got == {0: 0, 1: 10, 2: 20, 3: 30}
    assert (tmp_path / "marker").exists()


@pytest.mark.slow
def test_process_pool_gives_up_after_max_retries(tmp_path):
    from credtorch.errors import CredError
    from credtorch.study.sweep import ProcessBackend

    got = {}
    with pytest.raises(CredError, match="died 1 times.*run the same command again to resume"):
        ProcessBackend(2, max_retries=0).run(_die_once, [(i, (str(tmp_path / "m"), i)) for i in range(3)],
                                             lambda i, r: got.__setitem__(i, r))
    assert 1 not in got


@pytest.mark.slow
@needs_ray
def test_ray_retries_a_task_whose_worker_died(tmp_path, ray_env):
    from credtorch.study.sweep import RayBackend

    marker = str(tmp_path / "marker")

    def die_once(value):  # a closure: Ray ships it by value, no test module to import on the workers
        import os as _os

        if value == 1 and not _os.path.exists(marker):
            open(marker, "w").write("died")
            _os._exit(1)
        return value * 10

    got = {}
    RayBackend(2).run(die_once, [(i, i) for i in range(3)], lambda i, r: got.__setitem__(i, r))
    assert got == {0: 0, 1: 10, 2: 20}
    assert Path(marker).exists()
