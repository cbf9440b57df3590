"""``--demonstrations FILE`` on ``cred ask``, ``cred serve`` and ``cred run``: routes given by their states
start the belief as demonstrations; a resumed session, or one after an undo, has the live belief; bad
files are one line, exit status 2 and nothing written; the exp-space normaliser equals the log-space one."""

from __future__ import annotations

import io
import json
import sys

import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.session import Session, SessionConfig
from credtorch.core.demonstrations import demonstration_evidence, demonstration_trajectories, read_demonstrations
from credtorch.envs import load_environment
from credtorch.errors import CredError

MAP = "street_3x3"  # 9 nodes, start 0, goal 8, 8 moves under the 2e horizon
ROUTE = [0, 3, 4, 7, 8]
OTHER = [0, 1, 2, 5, 8]


def mdp():
    return load_environment(MAP).to_mdp()


def write(tmp_path, data, name="demos.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_routes_become_trajectories_of_the_map():
    m = mdp()
    trajs = demonstration_trajectories([ROUTE, OTHER], m, 8)
    assert [t.states for t in trajs] == [tuple(ROUTE), tuple(OTHER)]
    for t in trajs:
        assert [int(m.next_state[s, a]) for s, a in zip(t.states, t.actions)] == list(t.states[1:])
    items = demonstration_evidence([ROUTE], m, 8)
    assert torch.allclose(items[0].phi, trajs[0].features.to(torch.float64))
    grid = load_environment("arid_highlands").to_mdp()
    down = [[r, 0] for r in range(15)] + [[14, c] for c in range(1, 15)]  # down the left edge, then along the bottom
    t = demonstration_trajectories(read_demonstrations_of([{"states": down}]), grid, 56)[0]
    assert t.states[0] == grid.start and t.states[-1] == grid.goal and len(t.actions) == 28


def read_demonstrations_of(data):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "x.json"
        path.write_text(json.dumps(data))
        return read_demonstrations(path)


def test_the_file_forms(tmp_path):
    assert read_demonstrations(write(tmp_path, [ROUTE, OTHER])) == (tuple(ROUTE), tuple(OTHER))
    assert read_demonstrations(write(tmp_path, {"states": ROUTE, "features": [1, 2, 3]})) == (tuple(ROUTE),)
    assert read_demonstrations(write(tmp_path, [{"states": [[0, 0], [1, 0]]}])) == (((0, 0), (1, 0)),)


BAD = [
    ("not json [", "not JSON"),
    ([], "is empty"),
    ({"routes": []}, "a JSON list of routes"),
    ([[0]], "is not a route"),
    ([[1, 4, 7, 8]], "not at street_3x3's start 0"),
    ([[0, 4, 7, 8]], "move 1, from 0 to 4, is not a valid move"),
    ([[0, 3, 4]], "ends at 4, not at the goal 8"),
    ([ROUTE + [7]], "enters the goal 8 after 4 moves and goes on"),
    ([[0, 1, 0, 1, 0, 3, 4, 5, 8]], "takes 8 moves to the goal, more than the horizon's 4"),
    ([[0, 99, 8]], "99 is not a state of street_3x3"),
]


@pytest.mark.parametrize("data, why", BAD, ids=[b[1][:20] for b in BAD])
def test_bad_demonstrations_are_one_line_and_write_nothing(tmp_path, capsys, data, why):
    path = write(tmp_path, data)
    horizon = ["--horizon", "shortest"] if "horizon's" in why else []
    d = tmp_path / "s"
    for command in (["ask", "--session", str(d), "--map", MAP, "--method", "rr"],
                    ["serve", "--session", str(d), "--map", MAP, "--method", "rr", "--port", "0"],
                    ["run", "--map", MAP, "--method", "rr", "--true-weights=-0.5,-0.2,-0.3", "--iterations", "1",
                     "--out", str(d)]):
        rc = cli.main(command + horizon + ["--demonstrations", str(path)])
        err = capsys.readouterr().err
        assert rc == 2 and why in err and err.count("\n") == 1, (command[0], err)
        assert not d.exists(), command[0]


def test_a_missing_file_is_one_line(tmp_path, capsys):
    rc = cli.main(["ask", "--session", str(tmp_path / "s"), "--map", MAP, "--method", "rr", "--demonstrations",
                   str(tmp_path / "none.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "no such file" in err and err.count("\n") == 1 and not (tmp_path / "s").exists()


CONFIG = SessionConfig(MAP, "rr", seed=3, rounds=4, demonstrations=[ROUTE, OTHER])


def samples(session):
    return session.belief.samples.clone()


def test_demonstrations_start_the_session_and_a_resume_rebuilds_it(tmp_path):
    plain = Session.open(tmp_path / "plain", SessionConfig(MAP, "rr", seed=3, rounds=4))
    with plain:
        prior = samples(plain)
    with Session.open(tmp_path / "s", CONFIG) as s:
        started = samples(s)
        assert not torch.equal(started, prior)  # the demonstrations moved the belief
        assert s.num_answers == 0 and not s.undo()  # demonstrations are not answers
        q1 = s.current_query().description
        s.submit("a")
        s.submit("b")
        live, live_q = samples(s), s.current_query().description
    stored = json.loads((tmp_path / "s" / "session.json").read_text())["config"]["demonstrations"]
    assert stored == [ROUTE, OTHER]
    run = json.loads((tmp_path / "s" / "run.json").read_text())
    assert run["config"]["demonstrations"] == [ROUTE, OTHER]
    with Session.open(tmp_path / "s") as s:  # resumed: the same belief, the same next question
        assert torch.equal(samples(s), live) and s.current_query().description == live_q
        assert s.undo() and s.undo()
        assert torch.equal(samples(s), started) and s.current_query().description == q1
        s.submit("a")
        s.submit("b")
        assert torch.equal(samples(s), live)  # undo then re-answer equals answering directly
    # a fresh session of the same settings is the same, belief for belief
    with Session.open(tmp_path / "again", CONFIG) as s:
        assert torch.equal(samples(s), started)


def test_cred_ask_resume_keeps_the_demonstrations(tmp_path, monkeypatch, capsys):
    path = write(tmp_path, [ROUTE])
    d = tmp_path / "s"
    monkeypatch.setattr(sys, "stdin", io.StringIO("a\nq\n"))
    assert cli.main(["ask", "--session", str(d), "--map", MAP, "--method", "rr", "--rounds", "3",
                     "--demonstrations", str(path)]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "1 demonstration" in out
    monkeypatch.setattr(sys, "stdin", io.StringIO("q\n"))
    assert cli.main(["ask", "--session", str(d), "--demonstrations", str(path)]) == 0  # the same: resumes
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdin", io.StringIO("q\n"))
    rc = cli.main(["ask", "--session", str(d), "--demonstrations", str(write(tmp_path, [OTHER], "o.json"))])
    err = capsys.readouterr().err
    assert rc == 2 and "leave --demonstrations out" in err and err.count("\n") == 1


def test_cred_run_starts_from_the_demonstrations(tmp_path, capsys):
    path = write(tmp_path, [ROUTE, ROUTE])
    base = ["run", "--map", MAP, "--method", "rr", "--true-weights=-0.5,-0.2,-0.3", "--iterations", "1",
            "--test-map", MAP, "--quiet"]
    assert cli.main(base + ["--out", str(tmp_path / "plain")]) == 0
    assert cli.main(base + ["--out", str(tmp_path / "demo"), "--demonstrations", str(path)]) == 0
    capsys.readouterr()
    plain = json.loads((tmp_path / "plain" / "run.json").read_text())
    demo = json.loads((tmp_path / "demo" / "run.json").read_text())
    assert demo["config"]["demonstrations"] == [ROUTE, ROUTE] and plain["config"]["demonstrations"] == []
    assert demo["log"][0]["belief_mean"] != plain["log"][0]["belief_mean"]
    assert demo["log"][0]["entropy"] < plain["log"][0]["entropy"]
    # the same run again is the same run
    assert cli.main(base + ["--out", str(tmp_path / "demo2"), "--demonstrations", str(path)]) == 0
    again = json.loads((tmp_path / "demo2" / "run.json").read_text())
    assert [r["belief_mean"] for r in again["log"]] == [r["belief_mean"] for r in demo["log"]]


@pytest.mark.parametrize("tau", [1.0, 0.01])
def test_the_scaled_normaliser_is_the_log_space_one(tau):
    from credtorch.belief.evidence import DemonstrationLikelihood, _utilities

    grid = load_environment("arid_highlands").to_mdp()
    lik = DemonstrationLikelihood(grid, tau, 40)
    w = torch.randn(64, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    w = w / w.norm(dim=1, keepdim=True) * torch.rand(64, 1, generator=torch.Generator().manual_seed(1),
                                                      dtype=torch.float64)
    u = _utilities(grid.features, w, tau)
    slow = lik._log_partition_log_space(u)
    assert torch.allclose(lik.log_partition(w), slow, atol=1e-9, rtol=1e-12)  # tau 0.01: the log-space path
    if tau == 1.0:
        assert torch.allclose(lik._log_partition_scaled(u), slow, atol=1e-10, rtol=1e-12)


def test_a_resumed_rr_session_asks_the_live_next_question(tmp_path):
    """RR draws its pool once: from round 1's generator, live and on a resume."""
    config = SessionConfig(MAP, "rr", seed=3, rounds=4)
    with Session.open(tmp_path / "s", config) as s:
        s.submit("a")
        s.submit("b")
        live = s.current_query().description
    with Session.open(tmp_path / "s") as s:
        assert s.current_query().description == live
