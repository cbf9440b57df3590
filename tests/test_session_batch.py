"""Sessions that ask a batch of B pairs a round (``cred ask --batch B``, ``cred serve --batch B``): one log
record per round, the belief updated once per round by the loop's own stages, resume and undo that rebuild the
same belief and the same next round, one-line refusals that write nothing, a round with fewer different pairs
than B, the API, and the page answering a round of B = 2 in headless Chromium (skipped without chromium)."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.session import Session, SessionConfig, StaleQuery, read_config
from credtorch.apps.session_config import MAX_SESSION_BATCH
from credtorch.apps.session_view import present_round
from credtorch.errors import CredError

BATCH = SessionConfig("arid_highlands", "mbp", seed=2, rounds=3, batch=2)


def events(folder: Path) -> list[dict]:
    path = folder / "answers.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def pairs_of(pending) -> list[dict]:
    return [p.description for p in pending.pairs]


def test_the_limit_is_cred_runs():
    from credtorch.study.spec import MAX_BATCH

    assert MAX_SESSION_BATCH == MAX_BATCH == 10


def test_a_round_is_one_record_and_resume_rebuilds_the_same_belief_and_round(tmp_path):
    with Session.open(tmp_path / "s", BATCH) as s:
        r1 = s.current_round()
        assert s.current_round() is r1 and len(r1.pairs) == 2 and r1.note is None
        assert [p.id for p in r1.pairs] == [f"{r1.id}-1", f"{r1.id}-2"]
        assert pairs_of(r1)[0] != pairs_of(r1)[1]
        with pytest.raises(CredError, match="pairs a round"):
            s.current_query()
        rec = s.submit_round(["a", "equal"], r1.id)
        assert rec["answers"] == ["a", "equal"] and rec["queries"] == pairs_of(r1) and rec["round"] == 1
        assert s.num_answers == 1 and s.belief.num_answers == 2
        s.submit_round(["b", "b"])
        live, nxt = s.belief.samples.clone(), pairs_of(s.current_round())
        log = s.log
    logged = events(tmp_path / "s")
    assert [(e["event"], e["round"], e["answers"]) for e in logged] == [("answer", 1, ["a", "equal"]),
                                                                      ("answer", 2, ["b", "b"])]
    # run.json: a round's record as cred run --batch writes it
    run = json.loads((tmp_path / "s" / "run.json").read_text())
    assert run["config"]["batch"] == 2 and run["config"]["batch_method"] == "greedy"
    assert [r["questions"] for r in run["log"][1:]] == [2, 4]
    assert [b["answer"] for b in run["log"][1]["batch"]] == [1, 0] and len(run["log"][2]["info_gains"]) == 2
    assert json.loads((tmp_path / "s" / "session.json").read_text())["config"]["batch"] == 2
    # resumed: the same belief, records and next round
    with Session.open(tmp_path / "s") as s:
        assert s.config.batch == 2 and s.num_answers == 2
        assert torch.equal(s.belief.samples, live)
        assert pairs_of(s.current_round()) == nxt
        assert [{k: v for k, v in r.items() if k != "seconds"} for r in s.log] == \
            [{k: v for k, v in r.items() if k != "seconds"} for r in log]


def test_undo_takes_back_the_whole_round_and_reanswering_equals_answering_directly(tmp_path):
    with Session.open(tmp_path / "s", BATCH) as s:
        prior = s.belief.samples.clone()
        r1 = s.current_round()
        s.submit_round(["a", "b"])
        r2 = s.current_round()
        s.submit_round(["equal", "a"])
        assert s.undo()  # round 2, both its answers
        assert s.num_answers == 1 and s.belief.num_answers == 2
        again = s.current_round()
        assert again.id != r2.id and pairs_of(again) == pairs_of(r2)
        with pytest.raises(StaleQuery):
            s.submit_round(["b", "b"], r2.id)
        s.submit_round(["b", "b"], again.id)
        live, nxt = s.belief.samples.clone(), pairs_of(s.current_round())
        assert s.undo() and s.undo() and not s.undo()
        assert torch.equal(s.belief.samples, prior) and pairs_of(s.current_round()) == pairs_of(r1)
    assert [e["event"] for e in events(tmp_path / "s")] == ["answer", "answer", "undo", "answer", "undo", "undo"]
    with Session.open(tmp_path / "direct", BATCH) as d:
        d.submit_round(["a", "b"])
        d.submit_round(["b", "b"])
        assert torch.equal(d.belief.samples, live) and pairs_of(d.current_round()) == nxt


def test_the_session_updates_as_the_loops_round_does(tmp_path):
    """The session's round is the loop's: one update_many with the round's B answers from the round's
    "update" generator (RoundSeeds), as PreferenceLoop.update_round does."""
    from credtorch.core.loop import psi_of

    with Session.open(tmp_path / "s", BATCH) as s:
        before = s.belief
        r1 = s.current_round()
        s.submit_round(["a", "b"])
        psi = torch.stack([psi_of(d) for d in pairs_of(r1)])
        expect = before.update_many(psi, torch.tensor([1.0, -1.0], dtype=torch.float64),
                                    s.loop.generator_for(1, "update"))
        assert torch.equal(s.belief.samples, expect.samples)


def test_bad_answers_are_one_line_and_write_nothing(tmp_path):
    with Session.open(tmp_path / "s", BATCH) as s:
        r = s.current_round()
        for answers, why in ((["a"], "give 2 answers, not 1"), (["a", "b", "a"], "not 3"), ([], "not 0"),
                             (["a", "c"], "answer 2"), ("ab", "a list"), ([["a"], "b"], "answer 1")):
            with pytest.raises(CredError, match=why) as e:
                s.submit_round(answers, r.id)
            assert "\n" not in str(e.value)
        assert not (s.folder / "answers.jsonl").exists() and s.num_answers == 0


@pytest.mark.parametrize("options, message", [
    (("--batch", "0"), "at least 1, got 0"),
    (("--batch", "11"), "at most 10 questions per round"),
    (("--batch", "2", "--query-type", "choice"), "asks pairs; a choice"),
    (("--batch", "2", "--query-type", "ranking", "--k", "3"), "asks pairs; a ranking"),
    (("--batch", "2", "--batch-method", "nope"), "unknown batch method"),
])
@pytest.mark.parametrize("command", ["ask", "serve"])
def test_bad_options_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, monkeypatch, command, options,
                                                           message):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    d = tmp_path / "s"
    rc = cli.main([command, "--session", str(d), "--map", "arid_highlands", "--method", "mbp", *options,
                   *(["--port", "0"] if command == "serve" else [])])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not d.exists()


def test_cred_ask_asks_each_pair_then_saves_the_round(tmp_path, monkeypatch, capsys):
    d = tmp_path / "s"

    def ask(text, *options):
        monkeypatch.setattr(sys, "stdin", io.StringIO(text))
        rc = cli.main(["ask", "--session", str(d), *options])
        return rc, capsys.readouterr().out

    # pair 1 a, nonsense, u (back to pair 1), b, =: round 1 saved; round 2: pair 1 a, then end of input
    rc, out = ask("a\nx\nu\nb\n=\na\n", "--map", "arid_highlands", "--method", "mbp", "--seed", "2",
                  "--rounds", "3", "--batch", "2")
    assert rc == 0 and "asking 2 pairs a round (greedy)" in out
    assert "round 1, pair 2 of 2: route A or route B?" in out and "took back the answer to pair 1" in out
    assert "learned weights after 1 of 3 rounds (2 answers)" in out
    assert "end of input: 1 round saved" in out and "round 2's answers so far, 1, are not saved" in out
    assert (d / "query_001_1.png").stat().st_size > 1000 and (d / "query_001_2.png").exists()
    assert [e["answers"] for e in events(d)] == [["b", "equal"]]
    # resumed: round 2 from its first pair; u at the first pair takes back round 1; then two whole rounds
    rc, out = ask("u\na\na\nb\na\n")
    assert rc == 0 and "resumed session" in out and "took back the 2 answers of round 1" in out
    assert "end of input: 2 rounds saved" in out
    assert [(e["event"], e.get("answers")) for e in events(d)] == [
        ("answer", ["b", "equal"]), ("undo", None), ("answer", ["a", "a"]), ("answer", ["b", "a"])]
    # a resume with another --batch is refused
    rc = cli.main(["ask", "--session", str(d), "--batch", "3"])
    assert rc == 2 and "started with --batch 2, not 3" in capsys.readouterr().err
    with Session.open(tmp_path / "direct", SessionConfig("arid_highlands", "mbp", seed=2, rounds=3, batch=2)) as s:
        s.submit_round(["a", "a"])
        s.submit_round(["b", "a"])
        direct = s.belief.samples.clone()
    with Session.open(d) as s:
        assert torch.equal(s.belief.samples, direct)


def test_a_round_with_fewer_pairs_asks_all_of_them_and_says_so(tmp_path, monkeypatch):
    from credtorch.core.loop import PreferenceLoop

    propose = PreferenceLoop.propose_round
    monkeypatch.setattr(PreferenceLoop, "propose_round", lambda self, b, it: propose(self, b, it)[:1])
    config = SessionConfig("arid_highlands", "mbp", seed=2, rounds=2, batch=3)
    with Session.open(tmp_path / "s", config) as s:
        r = s.current_round()
        assert len(r.pairs) == 1 and "1 different pairs to ask about, fewer than the batch of 3" in r.note
        assert present_round(s, r)["note"] == r.note and len(present_round(s, r)["pairs"]) == 1
        with pytest.raises(CredError, match="give 1 answers, not 3"):
            s.submit_round(["a", "a", "a"])
        s.submit_round(["b"])
        assert "fewer than the batch of 3" in s.log[1]["note"]
        live = s.belief.samples.clone()
    monkeypatch.setattr(PreferenceLoop, "propose_round", propose)
    with Session.open(tmp_path / "s") as s:  # the log is the truth: the round of one pair replays as it was
        assert torch.equal(s.belief.samples, live) and s.belief.num_answers == 1


def test_an_old_session_reads_as_one_question_a_round(tmp_path):
    with Session.open(tmp_path / "s", SessionConfig("arid_highlands", "mbp", rounds=2)) as s:
        s.submit("a")
    path = tmp_path / "s" / "session.json"
    data = json.loads(path.read_text())
    for key in ("batch", "batch_method"):
        del data["config"][key]
    path.write_text(json.dumps(data))
    assert read_config(tmp_path / "s").batch == 1
    with Session.open(tmp_path / "s") as s:
        assert not s.batched and s.num_answers == 1 and s.current_query().round == 2


def test_a_torn_round_record_is_dropped_and_the_rounds_before_it_kept(tmp_path):
    with Session.open(tmp_path / "s", BATCH) as s:
        s.submit_round(["a", "b"])
        after_one = s.belief.samples.clone()
        s.submit_round(["b", "b"])
    log = tmp_path / "s" / "answers.jsonl"
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - 200])  # the second round's line cut short (a crash while it was written)
    with Session.open(tmp_path / "s") as s:
        assert s.num_answers == 1 and torch.equal(s.belief.samples, after_one)
        assert any("torn last line" in n for n in s.notices)


# -- cred serve --------------------------------------------------------------------------------------------
def test_a_round_through_the_api(tmp_path):
    pytest.importorskip("starlette.testclient", reason="cred serve needs starlette (and httpx2)")
    from starlette.testclient import TestClient

    from credtorch.apps.serve import build_app

    with Session.open(tmp_path / "s", BATCH) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["done"] is False and q["batch"] == 2 and q["type"] == "pair" and q["note"] is None
        assert [p["id"] for p in q["pairs"]] == [f"{q['id']}-1", f"{q['id']}-2"] and q["answers"] == 0
        assert [p["pair"] for p in q["pairs"]] == [1, 2]
        for p in q["pairs"]:
            assert p["a"]["colour"] != p["b"]["colour"] and p["a"]["states"][0] == [0, 0]
            picture = c.get(p["picture"])
            assert picture.status_code == 200 and picture.content[:4] == b"\x89PNG"
        for body, why in (({"id": q["id"], "answers": ["a"]}, "give 2 answers, not 1"),
                          ({"id": q["id"], "answers": ["a", "b", "b"]}, "not 3"),
                          ({"id": q["id"], "answers": ["a", "c"]}, "answer 2 must be"),
                          ({"id": q["id"], "answers": ["a", 1]}, "answer 2 must be"),
                          ({"id": q["id"], "answers": "ab"}, "must be a list"),
                          ({"id": q["id"], "answer": "a"}, "asks 2 pairs a round"),
                          ({"id": q["id"]}, "missing field 'answers'")):
            r = c.post("/api/answer", json=body)
            assert r.status_code == 400 and why in r.json()["error"] and "\n" not in r.json()["error"]
        assert events(s.folder) == [] and s.num_answers == 0
        q2 = c.post("/api/answer", json={"id": q["id"], "answers": ["b", "equal"]}).json()
        assert q2["round"] == 2 and q2["answers"] == 1 and "query_002_1.png" in q2["pairs"][0]["picture"]
        assert c.post("/api/answer", json={"id": q["id"], "answers": ["a", "a"]}).status_code == 409
        assert c.get("/api/belief").json()["answers"] == 1 and c.get("/api/belief").json()["questions"] == 2
        back = c.post("/api/undo", json={"id": q2["id"]}).json()
        assert back["round"] == 1 and [p["a"] for p in back["pairs"]] == [p["a"] for p in q["pairs"]]
        q2 = c.post("/api/answer", json={"id": back["id"], "answers": ["a", "b"]}).json()
        assert [(e["event"], e.get("answers")) for e in events(s.folder)] == [
            ("answer", ["b", "equal"]), ("undo", None), ("answer", ["a", "b"])]
    # a one-question session refuses a round's answers
    with Session.open(tmp_path / "p", SessionConfig("arid_highlands", "mbp", rounds=2)) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        r = c.post("/api/answer", json={"id": q["id"], "answers": ["a"]})
        assert r.status_code == 400 and "one question a round" in r.json()["error"]


@pytest.mark.slow
def test_the_page_answers_a_round_of_two_pairs_in_headless_chromium(tmp_path):
    """Answers both pairs of round 1 by clicking (one changed), submits, checks the log, undoes the round."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the browser test needs playwright")
    from test_serve import Server, chromium_path, free_port  # noqa: E402  (tests/ is on the path)

    executable = chromium_path()
    if executable is None:
        pytest.skip("no chromium found (apt-get install chromium): Playwright cannot download its own browser here")
    expect = sync_api.expect
    expect.set_options(timeout=120_000)
    d, port = tmp_path / "s", free_port()
    server = Server(d, port, "--map", "arid_highlands", "--method", "mbp", "--seed", "2", "--rounds", "3",
                    "--batch", "2")
    errors: list[str] = []
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, headless=True)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 1400})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.set_default_timeout(120_000)
                rnd = page.locator("#round")
                page.goto(server.url + "/")
                expect(rnd).to_have_text("round 1 of 3: 2 pairs")
                expect(page.locator("#batch-pairs .batch-pair")).to_have_count(2)
                expect(page.locator("#answer-a")).to_be_hidden()
                expect(page.locator("#batch-pair-1 img")).to_have_attribute("src", "/pictures/query_001_2.png?v=1-0-2")
                expect(page.locator("#batch-pair-0 .route")).to_have_count(2)
                expect(page.locator("#submit-batch")).to_be_disabled()
                expect(page.locator("#undo-batch")).to_be_disabled()
                page.click("#batch-0-a")
                expect(page.locator("#submit-batch")).to_be_disabled()  # pair 2 not answered yet
                page.click("#batch-1-b")
                page.click("#batch-1-equal")  # changed my mind
                expect(page.locator("#batch-pair-1 .chosen-text")).to_have_text("(about equal)")
                expect(page.locator("body")).to_have_attribute("data-chosen", "a,equal")
                page.click("#submit-batch")
                expect(rnd).to_have_text("round 2 of 3: 2 pairs")
                expect(page.locator("#belief-caption")).to_contain_text("after 1 of 3 rounds, 2 answers")
                expect(page.locator("body")).to_have_attribute("data-chosen", ",")
                logged = events(d)
                assert [(e["event"], e["round"], e["answers"]) for e in logged] == [("answer", 1, ["a", "equal"])]
                assert len(logged[0]["queries"]) == 2
                page.keyboard.press("b")  # by key: the first pair not yet answered
                expect(page.locator("body")).to_have_attribute("data-chosen", "b,")
                page.click("#undo-batch")  # takes back round 1
                expect(rnd).to_have_text("round 1 of 3: 2 pairs")
                page.screenshot(path=str(tmp_path / "serve_batch.png"), full_page=True)
            finally:
                browser.close()
    finally:
        stopped = server.stop() if server.proc.poll() is None else (None, "")
    assert stopped[0] == 0 and errors == []
    assert [e["event"] for e in events(d)] == ["answer", "undo"]
