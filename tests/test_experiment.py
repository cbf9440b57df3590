"""`cred run`, `cred evaluate`, `cred experiment` end to end on tiny budgets; the same seed gives the same
results.json."""

import json

import numpy as np
import pytest

from credtorch.apps.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_run_then_evaluate(capsys, tmp_path):
    out = tmp_path / "run"
    code, _, err = run(capsys, "run", "--map", "street_3x3", "--method", "cr", "--true-weights", "-0.2,-0.8,-0.5",
                       "--iterations", "3", "--seed", "1", "--out", str(out), "--test-map", "helsinki")
    assert code == 0, err
    data = json.loads((out / "run.json").read_text())
    assert [r["iteration"] for r in data["log"]] == [0, 1, 2, 3]
    assert set(data["log"][-1]["metrics"]) == {"street_3x3", "helsinki"}
    assert data["log"][1]["env"]["name"] == "street_3x3" and data["log"][1]["answer"] in (1, -1)
    samples = np.load(out / "belief_samples.npy")
    assert samples.shape[1] == 3 and (np.linalg.norm(samples, axis=1) <= 1 + 1e-12).all()
    code, text, err = run(capsys, "evaluate", "--run", str(out), "--map", "helsinki", "--map", "karhula", "--json")
    assert code == 0, err
    res = json.loads(text)["maps"]
    assert set(res) == {"helsinki", "karhula"}
    assert set(res["helsinki"]) == {"reward_difference_pct", "policy_accuracy", "jaccard", "paper_reward_difference_pct",
                                    "normalised_regret_pct", "paper_reward_difference_signed_pct"}
    # the run's last logged helsinki metrics are those of the final belief
    assert res["helsinki"]["policy_accuracy"] == pytest.approx(data["log"][-1]["metrics"]["helsinki"]["policy_accuracy"])


@pytest.mark.parametrize("argv, message", [
    (["run", "--map", "street_3x3", "--method", "magic", "--true-weights", "0,0,0", "--out", "x"], "unknown method"),
    (["run", "--map", "street_3x3", "--method", "cr", "--true-weights", "0,0", "--out", "x"], "need 3 components"),
    (["run", "--map", "street_3x3", "--method", "cr", "--true-weights", "0,0,0", "--out", "x", "--test-map",
      "arid_highlands"], "test map arid_highlands has 4 features"),
    (["evaluate", "--run", "/no/such/run", "--map", "helsinki"], "is not a run folder"),
    (["experiment", "--domain", "street", "--users", "11", "--out", "x"], "--users must lie in 1..10"),
    (["experiment", "--domain", "street", "--methods", "cred", "xx", "--out", "x"], "unknown method 'xx'"),
    (["experiment", "--domain", "street", "--iterations", "5", "--box-iterations", "0", "7", "--out", "x"],
     "--box-iterations must lie in 0..5"),
])
def test_bad_run_arguments(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv)
    assert code == 2 and message in err and err.count("\n") == 1


@pytest.mark.slow
def test_experiment_writes_everything_and_is_reproducible(capsys, tmp_path):
    """The same seed gives the same results.json, also when the methods run separately and are merged."""
    base = ["experiment", "--domain", "street", "--users", "1", "--iterations", "2", "--workers", "1", "--quiet"]
    together = tmp_path / "together"
    code, _, err = run(capsys, *base, "--methods", "rr", "cred", "--box-iterations", "0", "2", "--out", str(together))
    assert code == 0, err
    for name in ("results.json", "table.md", "report.md", "entropy.png", "info_gain.png", "metrics_boxplots.png"):
        assert (together / name).stat().st_size > 100, name
    parts = []
    for m in ("cred", "rr"):
        code, _, err = run(capsys, *base, "--methods", m, "--out", str(tmp_path / m))
        assert code == 0, err
        parts.append(str(tmp_path / m / "results.json"))
    merged = tmp_path / "merged"
    code, _, err = run(capsys, "report", "--results", *parts, "--out", str(merged))
    assert code == 0, err
    a = json.loads((together / "results.json").read_text())
    b = json.loads((merged / "results.json").read_text())
    assert a["runs"] == b["runs"] and a["methods"] == b["methods"] == ["rr", "cred"]
    assert (together / "table.md").read_text() == (merged / "table.md").read_text()
    assert "H1" in (together / "report.md").read_text()


@pytest.mark.slow
def test_process_pool_gives_the_same_results_as_one_process():
    """Runs go to the pool slowest-first and come back out of order; the results keep run order."""
    from credtorch.study.experiment import ExperimentSpec, run_experiment

    spec = ExperimentSpec("street", users=2, iterations=1, methods=("mbp", "cr"))
    one = run_experiment(spec, workers=1)
    two = run_experiment(spec, workers=2)
    one.pop("_timings"), two.pop("_timings")
    assert one == two
    assert [(r["method"], r["user"]) for r in two["runs"]] == [("mbp", 0), ("cr", 0), ("mbp", 1), ("cr", 1)]


def _children(pid: int) -> list[int]:
    from pathlib import Path

    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _running(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").path.isdir("/proc/self"), reason="needs Linux /proc")
def test_sigterm_to_experiment_stops_its_workers(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "credtorch.apps.cli", "experiment", "--domain", "street",
                             "--users", "2", "--iterations", "30", "--methods", "cred", "--workers", "2",
                             "--quiet", "--out", str(tmp_path / "x")], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    kids: list[int] = []
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(kids) < 2:
            time.sleep(0.5)
            kids = _children(proc.pid)
        assert len(kids) >= 2, "the workers never started"
        time.sleep(2)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) != 0
        time.sleep(1)
        alive = [k for k in kids if _running(k)]
        assert alive == [], f"workers still running after SIGTERM: {alive}"
    finally:
        for k in set(kids) | set(_children(proc.pid)):
            try:
                os.kill(k, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.kill()


def test_combine_results_pools_seeds_and_merges_parts():
    from credtorch.study.pooling import combine_results
    from credtorch.errors import CredError

    def part(seed, method, users, maps=("a", "b")):
        return {"domain": "street", "train_map": "street_3x3", "test_maps": list(maps), "methods": [method],
                "config": {"seed": seed, "users": len(users), "users_weights": []},
                "runs": [{"method": method, "user": u, "true_weights": [seed, u], "log": []} for u in users]}

    one = combine_results([part(0, "rr", [0, 1]), part(0, "cred", [0, 1])])  # one seed: a plain merge
    assert one["config"]["seed"] == 0 and len(one["runs"]) == 4 and one["methods"] == ["rr", "cred"]
    pooled = combine_results([part(3, "rr", [0, 1]), part(1, "rr", [0, 1]), part(1, "cred", [0, 1])])
    assert pooled["config"]["seeds"] == [1, 3] and pooled["config"]["users"] == 4
    assert sorted((r["method"], r["user"], r["seed"]) for r in pooled["runs"]) == [
        ("cred", 0, 1), ("cred", 1, 1), ("rr", 0, 1), ("rr", 1, 1), ("rr", 2, 3), ("rr", 3, 3)]
    assert next(r for r in pooled["runs"] if r["user"] == 3)["true_weights"] == [3, 1]
    with pytest.raises(CredError, match="different test_maps"):
        combine_results([part(0, "rr", [0]), part(1, "rr", [0], maps=("a",))])


def test_ed_budget_script_on_a_tiny_budget(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "evaluate" / "design" / "ed_budget.py"
    out = tmp_path / "b.json"
    proc = subprocess.run([sys.executable, str(script), "--domain", "street", "--users", "1", "--answers", "1",
                           "--seeds", "1", "--budgets", "4+1", "--out", str(out)],
                          capture_output=True, text=True, check=True)
    rows = json.loads(out.read_text())["rows"]
    assert [r["method"] for r in rows] == ["rr", "cr", "cred 4+1"]
    assert all(0.0 <= r["info_gain"] <= np.log(2) + 1e-6 for r in rows)
    assert "| cred 4+1 |" in proc.stdout
