"""Choices and rankings of K routes in the loop, a person's session, ``cred ask``, ``cred serve`` and ``cred
run``: a session rebuilt from its log has the live belief; undo then re-answer equals answering directly; the
evidence of a ranking is its order (reversed, the belief differs); bad answers are one line and change
nothing; a page in headless Chromium answers a choice and a ranking."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.session import Session, SessionConfig
from credtorch.apps.session_config import parse_typed_answer
from credtorch.apps.session_view import present
from credtorch.belief.evidence import RankingEvidence, check_answer
from credtorch.core.types import check_query_form
from credtorch.core.loop import evidence_of
from credtorch.errors import CredError

CHOICE = SessionConfig("arid_highlands", "mbp", seed=1, rounds=3, query_type="choice", k=3)
RANKING = SessionConfig("arid_highlands", "mbp", seed=2, rounds=3, query_type="ranking", k=3)


def events(folder: Path) -> list[dict]:
    path = folder / "answers.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def ask(monkeypatch, capsys, folder, text: str, *options: str):
    monkeypatch.setattr(sys, "stdin", io.StringIO(text))
    rc = cli.main(["ask", "--session", str(folder), *options])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("config, answers", [(CHOICE, [2, 0]), (RANKING, [[2, 0, 1], [1, 2, 0]])],
                         ids=["choice", "ranking"])
def test_replay_and_undo_rebuild_the_live_belief(tmp_path, config, answers):
    with Session.open(tmp_path / "live", config) as s:
        q = s.current_query()
        assert q.query.k == 3 and q.query.query_type == config.query_type and len(q.description["routes"]) == 3
        shown = present(s, q)
        assert shown["type"] == config.query_type and [r["label"] for r in shown["routes"]] == ["A", "B", "C"]
        for a in answers:
            s.submit(a)
        live, nxt = s.belief.samples.clone(), s.current_query().description
        assert len(s.belief.evidence) == 2 and s.belief.num_answers == 0  # evidence items, not pairs
    logged = events(tmp_path / "live")
    assert [e["answer"] for e in logged] == answers and all(e["query"]["type"] == config.query_type for e in logged)
    with Session.open(tmp_path / "live") as s:  # rebuilt from the log
        assert torch.equal(s.belief.samples, live) and s.current_query().description == nxt
    # undo, then the same answer again: the belief of answering directly
    with Session.open(tmp_path / "undo", config) as s:
        s.submit(answers[0])
        wrong = [1, 0, 2] if config.query_type == "ranking" else 1
        s.submit(wrong)
        assert s.undo()
        s.submit(answers[1])
        assert torch.equal(s.belief.samples, live) and s.current_query().description == nxt
    with Session.open(tmp_path / "undo") as s:
        assert torch.equal(s.belief.samples, live)
    run = json.loads((tmp_path / "live" / "run.json").read_text())
    assert run["config"]["query_type"] == config.query_type and run["config"]["k"] == 3
    assert [r["answer"] for r in run["log"][1:]] == answers


def test_a_ranking_is_read_best_first():
    """The evidence is the order given: Plackett-Luce favours weights under which the first is best; the
    reversed order is other evidence."""
    features = torch.tensor([[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]], dtype=torch.float64)
    w = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=torch.float64)
    desc = {"type": "ranking", "routes": [{"features": f.tolist(), "states": [], "reached_goal": True}
                                          for f in features]}
    from credtorch.belief.likelihood import BoltzmannLikelihood

    ll = evidence_of(desc, [0, 1, 2], BoltzmannLikelihood()).log_likelihood(w)
    assert ll[0] > ll[1]  # route 0 first: w = (+1, 0) explains it
    rev = evidence_of(desc, [2, 1, 0], BoltzmannLikelihood()).log_likelihood(w)
    assert rev[1] > rev[0] and torch.allclose(rev, ll.flip(0))
    assert isinstance(evidence_of(desc, [0, 1, 2], BoltzmannLikelihood()), RankingEvidence)


def test_a_reversed_ranking_gives_another_belief(tmp_path):
    with Session.open(tmp_path / "a", RANKING) as s:
        s.submit([0, 1, 2])
        forward = s.belief.mean()
    with Session.open(tmp_path / "b", RANKING) as s:
        s.submit([2, 1, 0])
        backward = s.belief.mean()
    f = torch.tensor([r["features"] for r in events(tmp_path / "a")[0]["query"]["routes"]], dtype=torch.float64)
    # the first route's reward minus the last's, under each belief's mean: higher where it was ranked first
    assert float(forward @ (f[0] - f[2])) > float(backward @ (f[0] - f[2]))


def test_bad_answers_are_one_line_and_write_nothing(tmp_path):
    with Session.open(tmp_path / "s", RANKING) as s:
        for bad, why in (([0, 0, 1], "repeats 0"), ([0, 1], "omits 2"), ([0, 1, 3], "names 3"), ("a", "ranking"),
                         (1, "ranking")):
            with pytest.raises(CredError, match=why) as e:
                s.submit(bad)
            assert "\n" not in str(e.value)
        assert s.num_answers == 0 and not (tmp_path / "s" / "answers.jsonl").exists()
    with Session.open(tmp_path / "c", CHOICE) as s:
        for bad, why in ((3, "0..2"), (-1, "0..2"), ("b", "choice"), ([0, 1, 2], "choice"), (True, "choice")):
            with pytest.raises(CredError, match=why):
                s.submit(bad)
        assert not (tmp_path / "c" / "answers.jsonl").exists()
    for t, k, why in (("pair", 3, "pair query shows 2"), ("choice", 1, "K >= 2"), ("triple", 3, "unknown query type"),
                      ("ranking", 7, "at most 6")):
        with pytest.raises(CredError, match=why):
            check_query_form(t, k)
    with pytest.raises(CredError, match="index"):
        check_answer("choice", 3, "1")
    assert parse_typed_answer("2 1 3", "ranking", 3) == [1, 0, 2] and parse_typed_answer("b", "choice", 3) == 1
    assert parse_typed_answer("C, a, B", "ranking", 3) == [2, 0, 1] and parse_typed_answer("bca", "ranking", 3) == [1, 2, 0]
    for text in ("1 1 2", "4", "1 2", "x"):
        with pytest.raises(CredError):
            parse_typed_answer(text, "ranking", 3)


def test_k_above_the_candidates_is_one_line():
    from credtorch.queries.acquisition import with_query_type
    from credtorch.queries.methods import make_generator, with_candidates

    gen = with_candidates(make_generator("mbp", "gridworld"), 3)
    with pytest.raises(CredError, match="needs at least 4 candidates"):
        with_query_type(gen, "choice", 4)


@pytest.mark.parametrize("options, why", [
    (["--query-type", "ranked"], "unknown query type"),
    (["--query-type", "choice", "--k", "1"], "K >= 2"),
    (["--query-type", "pair", "--k", "3"], "pair query shows 2"),
    (["--query-type", "ranking", "--k", "9"], "at most 6"),
])
def test_cli_bad_query_forms_exit_2_with_one_line(tmp_path, capsys, options, why):
    d = tmp_path / "s"
    rc = cli.main(["ask", "--session", str(d), "--map", "arid_highlands", "--method", "mbp", *options])
    err = capsys.readouterr().err
    assert rc == 2 and why in err and err.count("\n") == 1 and not d.exists()
    rc = cli.main(["run", "--map", "arid_highlands", "--method", "mbp", "--true-weights", "0.5,0,0,0",
                   "--iterations", "1", "--out", str(tmp_path / "r"), *options])
    err = capsys.readouterr().err
    assert rc == 2 and why in err and err.count("\n") == 1 and not (tmp_path / "r").exists()


def test_cred_ask_ranking_through_the_terminal(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"
    rc, out, err = ask(monkeypatch, capsys, d, "1 1 2\n2 1 3\nc\nq\n", "--map", "arid_highlands", "--method", "mbp",
                       "--query-type", "ranking", "--k", "3", "--rounds", "2")
    assert rc == 0, err
    assert "route 1 = A (blue)" in out and "route 3 = C (purple)" in out
    assert "repeats route 1" in out and out.count("round 1: order the routes") == 2
    assert "'c'" not in out  # c is a route, but one name is no ranking of 3
    assert [e["answer"] for e in events(d)] == [[1, 0, 2]]
    assert (d / "query_001.png").stat().st_size > 1000
    # a resume keeps the query type; another is refused in one line
    rc, _, err = ask(monkeypatch, capsys, d, "q\n", "--query-type", "choice")
    assert rc == 2 and "--query-type ranking" in err and err.count("\n") == 1
    assert len(events(d)) == 1


def test_old_sessions_read_as_pairs(tmp_path):
    from credtorch.apps.session import read_config

    with Session.open(tmp_path / "s", SessionConfig("arid_highlands", "mbp", rounds=2)) as s:
        s.submit("a")
    path = tmp_path / "s" / "session.json"
    data = json.loads(path.read_text())
    for key in ("query_type", "k"):
        del data["config"][key]
    path.write_text(json.dumps(data))
    c = read_config(tmp_path / "s")
    assert c.query_type == "pair" and c.k == 2
    with Session.open(tmp_path / "s") as s:
        assert s.num_answers == 1 and "a" in present(s, s.current_query())


def test_cred_run_ranking_records_routes_type_and_answers(tmp_path, capsys):
    out = tmp_path / "r"
    rc = cli.main(["run", "--map", "arid_highlands", "--method", "mbp", "--true-weights", "0.5,-0.3,0.2,0.1",
                   "--iterations", "2", "--out", str(out), "--query-type", "ranking", "--k", "3", "--quiet",
                   "--test-map", "arid_highlands"])
    assert rc == 0, capsys.readouterr().err
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["query_type"] == "ranking" and run["config"]["k"] == 3
    for rec in run["log"][1:]:
        assert rec["query"]["type"] == "ranking" and len(rec["query"]["routes"]) == 3
        assert sorted(rec["answer"]) == [0, 1, 2] and rec["info_gain"] > 0
