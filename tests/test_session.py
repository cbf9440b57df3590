"""``cred ask`` and the durable session: whole stdin sessions, bad input, undo, end of input, resume with the
same belief and next query, a real SIGKILL, a torn last line."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.ask import HELP
from credtorch.apps.session import Session, SessionConfig, StaleQuery
from credtorch.apps.session_view import present, route_text

GRID = SessionConfig("arid_highlands", "mbp", seed=0, rounds=4)


def ask(monkeypatch, capsys, folder, text: str, *options: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "stdin", io.StringIO(text))
    rc = cli.main(["ask", "--session", str(folder), *options])
    out, err = capsys.readouterr()
    return rc, out, err


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "answers.jsonl").read_text().splitlines()]


def reference(tmp_path: Path, answers: list[str], config: SessionConfig = GRID, name: str = "ref"):
    """An uninterrupted session given ``answers``: its belief samples and next query."""
    with Session.open(tmp_path / name, config) as s:
        for a in answers:
            s.submit(a)
        nxt = None if s.finished else s.current_query().description
        return s.belief.samples.clone(), nxt, s.log


def without_seconds(log: list[dict]) -> list[dict]:
    return [{k: v for k, v in rec.items() if k != "seconds"} for rec in log]


def test_whole_session_through_the_cli(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, out, err = ask(monkeypatch, capsys, d, "a\n=\nb\n", "--map", "arid_highlands", "--method", "mbp",
                       "--rounds", "3")
    assert rc == 0, err
    assert "all 3 rounds answered" in out
    # the routes as text with feature names and units, the weights with names and spread after each answer
    assert "route A (blue)" in out and "route B (orange)" in out and "sand" in out and "cells" in out
    assert out.count("learned weights after") == 3 and "learned weights after 3 of 3 answers" in out
    assert "  brick " in out and "+-" in out
    log = events(d)
    assert [e["answer"] for e in log] == ["a", "equal", "b"] and [e["round"] for e in log] == [1, 2, 3]
    for e in log:
        assert e["event"] == "answer" and "time" in e
        for side in ("a", "b"):
            assert e["query"][side]["states"][0] == [0, 0] and len(e["query"][side]["features"]) == 4
    for k in (1, 2, 3):
        assert (d / f"query_{k:03d}.png").stat().st_size > 1000
    run = json.loads((d / "run.json").read_text())
    assert run["config"]["true_weights"] is None and run["config"]["method"] == "mbp"
    assert [r["iteration"] for r in run["log"]] == [0, 1, 2, 3] and [r["answer"] for r in run["log"][1:]] == [1, 0, -1]
    assert run["log"][1]["query"] == {"a": log[0]["query"]["a"], "b": log[0]["query"]["b"]}
    samples, _, _ = reference(tmp_path, ["a", "equal", "b"], SessionConfig("arid_highlands", "mbp", rounds=3))
    assert np.array_equal(np.load(d / "belief_samples.npy"), samples.numpy())
    # a finished session resumed: nothing more to ask
    rc, out, _ = ask(monkeypatch, capsys, d, "")
    assert rc == 0 and "all 3 rounds answered" in out and len(events(d)) == 3


def test_bad_input_gets_one_line_of_help_and_the_same_question(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, out, _ = ask(monkeypatch, capsys, d, "x\nprefer A\n\na\nq\n", "--map", "arid_highlands", "--method", "rr",
                     "--rounds", "3")
    assert rc == 0
    assert out.count(HELP) == 1 + 3  # the banner, then one line per bad input
    assert out.count("round 1: route A or route B?") == 4 and out.count("round 2: route A or route B?") == 1
    assert out.count("round 1 of 3") == 1  # the question is not recomputed or redrawn
    assert [e["answer"] for e in events(d)] == ["a"] and "quit: 1 answers saved" in out


def test_end_of_input_is_a_clean_quit(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, out, err = ask(monkeypatch, capsys, d, "b\n", "--map", "arid_highlands", "--method", "mbp")
    assert rc == 0 and err == "" and "end of input: 1 answers saved" in out
    assert [e["answer"] for e in events(d)] == ["b"]


def test_undo_restores_the_belief_before_the_answer(tmp_path, monkeypatch, capsys):
    before, q2, log1 = reference(tmp_path, ["a"], name="one")
    with Session.open(tmp_path / "s", GRID) as s:
        assert not s.undo()  # nothing to undo yet: nothing written
        assert not (tmp_path / "s" / "answers.jsonl").exists()
        s.submit("a")
        s.submit("b")
        assert not torch.equal(s.belief.samples, before)
        assert s.undo()
        assert s.num_answers == 1 and torch.equal(s.belief.samples, before)
        assert s.current_query().description == q2  # the undone round is asked again
        assert without_seconds(s.log) == without_seconds(log1)
        assert np.array_equal(np.load(tmp_path / "s" / "belief_samples.npy"), before.numpy())
    assert [e["event"] for e in events(tmp_path / "s")] == ["answer", "answer", "undo"]
    with Session.open(tmp_path / "s") as s:  # the undo is in the log: a resume agrees
        assert s.num_answers == 1 and torch.equal(s.belief.samples, before)
    # through the terminal: u takes back the last answer, and with none left says so
    rc, out, _ = ask(monkeypatch, capsys, tmp_path / "s", "u\nu\nq\n")
    assert rc == 0 and "took back the answer of round 1" in out and "nothing to undo yet" in out
    assert [e["event"] for e in events(tmp_path / "s")] == ["answer", "answer", "undo", "undo"]


def test_resume_gives_the_same_belief_and_next_query(tmp_path, monkeypatch, capsys):
    answers = ["a", "equal", "b"]
    samples, nxt, log = reference(tmp_path, answers)
    d = tmp_path / "s"
    for k, a in enumerate(answers):  # one answer per process-like open, closed in between
        with Session.open(d, GRID if k == 0 else None) as s:
            assert s.num_answers == k
            s.submit(a)
    with Session.open(d) as s:
        assert torch.equal(s.belief.samples, samples)
        assert s.current_query().description == nxt
        assert without_seconds(s.log) == without_seconds(log)
    # the same through the CLI: resume without --map/--method, answer the next question
    rc, out, err = ask(monkeypatch, capsys, d, "a\n")
    assert rc == 0, err
    assert "resumed session" in out and "3 of 4 rounds answered" in out
    samples4, _, _ = reference(tmp_path, answers + ["a"], name="ref4")
    assert np.array_equal(np.load(d / "belief_samples.npy"), samples4.numpy())


def test_resume_refuses_other_options_and_a_new_session_needs_map_and_method(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, _, err = ask(monkeypatch, capsys, d, "")
    assert rc == 2 and err.count("\n") == 1 and "--map and --method" in err and not d.exists()
    rc, _, err = ask(monkeypatch, capsys, d, "", "--map", "no_such_map", "--method", "mbp")
    assert rc == 2 and err.count("\n") == 1 and not d.exists()
    assert ask(monkeypatch, capsys, d, "a\n", "--map", "arid_highlands", "--method", "mbp")[0] == 0
    before = (d / "answers.jsonl").read_bytes()
    for opts in (("--method", "rr"), ("--seed", "3"), ("--map", "coastal_village"), ("--equal-band", "0")):
        rc, _, err = ask(monkeypatch, capsys, d, "b\n", *opts)
        assert rc == 2 and err.count("\n") == 1 and opts[0] in err
    assert (d / "answers.jsonl").read_bytes() == before
    # more rounds on a resume are allowed
    rc, out, _ = ask(monkeypatch, capsys, d, "q\n", "--rounds", "50")
    assert rc == 0 and "1 of 50 rounds" in out
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    rc, _, err = ask(monkeypatch, capsys, other, "", "--map", "arid_highlands", "--method", "mbp")
    assert rc == 2 and "not empty" in err and (other / "notes.txt").read_text() == "mine"


def test_one_process_at_a_time(tmp_path, monkeypatch, capsys):
    with Session.open(tmp_path / "s", GRID):
        rc, _, err = ask(monkeypatch, capsys, tmp_path / "s", "a\n")
        assert rc == 2 and "open in another process" in err
    assert ask(monkeypatch, capsys, tmp_path / "s", "q\n")[0] == 0  # released on close


def test_stale_or_repeated_query_ids_are_not_counted(tmp_path):
    with Session.open(tmp_path / "s", GRID) as s:
        q1 = s.current_query()
        s.submit("a", q1.id)
        with pytest.raises(StaleQuery):
            s.submit("a", q1.id)  # a double click
        q2 = s.current_query()
        s.submit("b", q2.id)
        s.undo()
        q2_again = s.current_query()
        assert q2_again.description == q2.description and q2_again.id != q2.id
        with pytest.raises(StaleQuery):
            s.submit("b", q2.id)  # a tab from before the undo
        assert s.num_answers == 1
        assert s.belief_summary()["answers"] == 1 and s.belief_summary()["feature_names"][0] == "brick"


def test_equal_answers_off_with_a_zero_band(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, out, _ = ask(monkeypatch, capsys, d, "=\nq\n", "--map", "arid_highlands", "--method", "mbp",
                     "--equal-band", "0")
    assert rc == 0 and "'=' is off" in out and not (d / "answers.jsonl").exists()


def test_torn_last_line_loses_only_that_line(tmp_path, monkeypatch, capsys):
    samples, nxt, _ = reference(tmp_path, ["a", "b"])
    d = tmp_path / "s"
    with Session.open(d, GRID) as s:
        s.submit("a")
        s.submit("b")
    whole = (d / "answers.jsonl").read_bytes()
    line = json.dumps({"event": "answer", "round": 3, "answer": "a", "query": events(d)[0]["query"]})
    with open(d / "answers.jsonl", "ab") as f:
        f.write(line[: len(line) // 2].encode())  # a crash mid-write
    rc, out, err = ask(monkeypatch, capsys, d, "q\n")
    assert rc == 0 and err.count("\n") == 1 and "torn last line" in err
    assert "2 of 4 rounds answered" in out
    assert (d / "answers.jsonl").read_bytes() == whole
    with Session.open(d) as s:
        assert s.notices == [] and torch.equal(s.belief.samples, samples) and s.current_query().description == nxt
    with open(d / "answers.jsonl", "ab") as f:
        f.write(b"\0" * 64)  # a zero-filled tail, as a power cut can leave
    with Session.open(d) as s:
        assert len(s.notices) == 1 and s.num_answers == 2
    assert (d / "answers.jsonl").read_bytes() == whole
    # a whole record whose newline was lost is kept
    with open(d / "answers.jsonl", "ab") as f:
        f.write(json.dumps({**events(d)[0], "round": 3}).encode())
    with Session.open(d) as s:
        assert s.num_answers == 3 and s.notices == []
    assert (d / "answers.jsonl").read_bytes().endswith(b"\n")


def test_a_garbled_line_before_the_last_is_an_error_and_changes_nothing(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    with Session.open(d, GRID) as s:
        s.submit("a")
        s.submit("b")
    lines = (d / "answers.jsonl").read_bytes().split(b"\n")
    bad = b"\n".join([lines[0][:20]] + lines[1:])
    (d / "answers.jsonl").write_bytes(bad)
    rc, _, err = ask(monkeypatch, capsys, d, "a\n")
    assert rc == 2 and err.count("\n") == 1 and "line 1" in err
    assert (d / "answers.jsonl").read_bytes() == bad


def test_sigkill_keeps_every_fsynced_answer(tmp_path):
    """A real ``cred ask`` process fed answers through a pipe and killed with SIGKILL: every answer on
    disk is kept, the resumed belief is the uninterrupted session's, and it asks the same next question."""
    d = tmp_path / "s"
    sent = ["a", "b", "=", "a", "b", "a", "=", "b"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "credtorch.apps.cli", "ask", "--map", "arid_highlands", "--method",
                             "mbp", "--session", str(d), "--rounds", "20"],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        proc.stdin.write("".join(a + "\n" for a in sent).encode())
        proc.stdin.flush()
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            log = d / "answers.jsonl"
            if log.exists() and log.read_bytes().count(b"\n") >= 3:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)  # wherever it is: computing, writing, waiting
    finally:
        proc.kill()
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    on_disk = [json.loads(x) for x in (d / "answers.jsonl").read_bytes().split(b"\n")[:-1]]
    assert len(on_disk) >= 3
    words = [{"=": "equal"}.get(a, a) for a in sent]
    with Session.open(d) as s:
        kept = s.num_answers
        assert kept >= len(on_disk) and [e["answer"] for e in on_disk] == words[:len(on_disk)]
        samples, nxt, _ = reference(tmp_path, words[:kept], SessionConfig("arid_highlands", "mbp", rounds=20))
        assert torch.equal(s.belief.samples, samples)
        assert s.current_query().description == nxt


def test_cred_on_a_tiny_budget(tmp_path, monkeypatch, capsys):
    """CRED (environment design) on the street network: the designed map is drawn and named, and a resume
    asks the same designed question."""
    d = tmp_path / "s"
    rc, out, err = ask(monkeypatch, capsys, d, "a\n", "--map", "street_3x3", "--method", "cred", "--rounds", "2")
    assert rc == 0, err
    assert "the designed map designed_street_" in out and "length" in out and "travel time" in out
    first = events(d)[0]["query"]
    assert "street_params" in first["env"] and (d / "query_002.png").exists()
    with Session.open(d) as s:
        q = s.current_query()
        assert q.round == 2 and present(s, q)["designed"]


def test_street_routes_are_shown_in_real_units(tmp_path):
    """A real street map's features are scaled (credtorch.envs.street): shown multiplied back, in m and s."""
    with Session.open(tmp_path / "s", SessionConfig("helsinki", "mbp", rounds=1)) as s:
        pending = s.current_query()
        shown = present(s, pending)
        scale = s.train.meta["feature_scale"]
        for side in ("a", "b"):
            feats = shown[side]["features"]
            assert [f["unit"] for f in feats] == ["m", "s", "m"]
            raw = pending.description[side]["features"]
            assert [f["value"] for f in feats] == pytest.approx([x * k for x, k in zip(raw, scale)])
        assert "m, travel time" in route_text(shown["a"]) and route_text(shown["a"]).startswith("length ")


def test_loop_log_records_both_routes_of_each_query():
    """The loop (simulated runs too) logs the two routes of every query: states as map labels, features."""
    from credtorch.belief.belief import Belief
    from credtorch.envs import load_environment
    from credtorch.core.loop import LoopConfig, active_preference_learning
    from credtorch.queries.methods import make_generator
    from credtorch.core.users import SimulatedUser

    env = load_environment("arid_highlands")
    train = env.to_mdp()
    g = torch.Generator().manual_seed(0)
    user = SimulatedUser(torch.tensor([-0.4, 0.1, -0.5, 0.2]), torch.Generator().manual_seed(1))
    belief, log = active_preference_learning(make_generator("mbp", "gridworld", env), user,
                                             Belief.prior(4, g), train, g, LoopConfig(iterations=2))
    assert log[0]["query"] is None
    for rec, psi in zip(log[1:], belief.psi):
        a, b = rec["query"]["a"], rec["query"]["b"]
        assert a["states"][0] == [0, 0] and a["states"][-1] == [14, 14] and a["reached_goal"]
        assert torch.equal(torch.tensor(a["features"]) - torch.tensor(b["features"]), psi)
        # the features are those of the states' cells: one count per entered cell
        assert sum(a["features"]) == len(a["states"]) - 1


def test_designed_street_networks_are_shown_in_units_and_drawn_to_scale(tmp_path):
    """CRED's designed 3 x 3 networks: every feature shown with its unit (m, s, m), and the picture draws each
    street about as long as it is (a lattice drawing would draw every street alike)."""
    from credtorch.envs.street import StreetGrid
    from credtorch.apps.viz import drawn_lengths, to_scale_positions

    with Session.open(tmp_path / "s", SessionConfig("street_3x3", "cred", rounds=1)) as s:
        pending = s.current_query()
        shown = present(s, pending)
        assert shown["designed"]
        for side in ("a", "b"):
            assert [f["unit"] for f in shown[side]["features"]] == ["m", "s", "m"]
        assert " m, travel time " in route_text(shown["a"]) and route_text(shown["a"]).endswith(" m")
        G = StreetGrid("d", np.asarray(pending.query.env.meta["street_params"])).to_graph()
    drawn, real = drawn_lengths(G, to_scale_positions(G))
    assert np.corrcoef(drawn, real)[0, 1] > 0.9
    assert np.median(np.abs(drawn / real - 1)) < 0.15  # one drawn unit is one metre


def test_a_map_without_two_different_routes_stops_the_session_and_keeps_its_answers(tmp_path, monkeypatch, capsys):
    """Never two equal routes: on a corridor (one route) CR has nothing to ask; cred ask says so and stops."""
    corridor = tmp_path / "corridor.json"
    corridor.write_text(json.dumps({"name": "corridor", "legend": {"b": "brick", "v": "gravel", "s": "sand",
                                                                   "g": "grass"},
                                    "rows": ["bvsg"], "start": [0, 0], "goal": [0, 3]}))
    d = tmp_path / "s"
    rc, out, err = ask(monkeypatch, capsys, d, "a\n", "--map", str(corridor), "--method", "cr", "--rounds", "2")
    assert rc == 0, err
    assert "no two different routes to ask about" in out and "route A or route B" not in out
    assert not (d / "answers.jsonl").exists() or events(d) == []


@pytest.mark.parametrize("method,seed", [("mbp", 2), ("cr", 1)])
def test_after_about_equal_the_next_question_is_another_pair(tmp_path, method, seed):
    """An "about equal" answer is followed by a different pair (its routes either way round), and a resume
    asks the same next question. On street_3x3 with these seeds the belief's most informative pair after the
    second "equal" is the pair just called equal."""
    config = SessionConfig("street_3x3", method, seed=seed, rounds=8)

    def routes(desc):
        return {json.dumps(desc["a"], sort_keys=True), json.dumps(desc["b"], sort_keys=True)}

    with Session.open(tmp_path / "s", config) as s:
        shown, answers = [], ["a", "equal", "b", "equal", "equal"]
        for answer in answers:
            q = s.current_query()
            shown.append(routes(q.description))
            s.submit(answer, q.id)
        shown.append(routes(s.current_query().description))
        nxt = s.current_query().description
    after_equal = [i + 1 for i, a in enumerate(answers) if a == "equal"]
    assert all(shown[i] != shown[i - 1] for i in after_equal), shown
    with Session.open(tmp_path / "s") as again:
        assert again.current_query().description == nxt
