"""``cred serve`` asking a choice or a ranking of K routes: the API's routes and type, the ``choice`` and
``ranking`` answers, 400s that record nothing, undo; and the page in headless Chromium (skipped when no
chromium is installed) answering a K = 3 choice and a K = 3 ranking by clicking routes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from credtorch.apps.serve import build_app
from credtorch.apps.session import Session, SessionConfig

from test_serve import Server, chromium_path, free_port  # noqa: E402  (tests/ is on the path)

starlette_testclient = pytest.importorskip("starlette.testclient", reason="cred serve needs starlette (and httpx2)")
TestClient = starlette_testclient.TestClient


def events(folder: Path) -> list[dict]:
    path = folder / "answers.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def one_line_error(response, status: int) -> str:
    assert response.status_code == status, response.text
    message = response.json()["error"]
    assert isinstance(message, str) and message and "\n" not in message
    return message


def test_ranking_through_the_api(tmp_path):
    config = SessionConfig("arid_highlands", "mbp", seed=3, rounds=3, query_type="ranking", k=3)
    with Session.open(tmp_path / "s", config) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["type"] == "ranking" and q["k"] == 3 and "a" not in q and len(q["routes"]) == 3
        assert [r["label"] for r in q["routes"]] == ["A", "B", "C"] and len({r["colour"] for r in q["routes"]}) == 3
        for body, why in (({"id": q["id"], "ranking": [0, 0, 1]}, "repeats 0"),
                          ({"id": q["id"], "ranking": [0, 1]}, "omits 2"),
                          ({"id": q["id"], "ranking": [0, 1, 5]}, "names 5"),
                          ({"id": q["id"], "ranking": "0 1 2"}, "list"),
                          ({"id": q["id"], "answer": "a"}, "ranking of 3 routes"),
                          ({"id": q["id"], "choice": 1}, "ranking of 3 routes"),
                          ({"id": q["id"]}, "missing field 'ranking'")):
            assert why in one_line_error(c.post("/api/answer", json=body), 400)
        assert events(s.folder) == [] and s.num_answers == 0
        q2 = c.post("/api/answer", json={"id": q["id"], "ranking": [2, 0, 1]}).json()
        assert q2["round"] == 2
        q2b = c.post("/api/answer", json={"id": q2["id"], "ranking": [0, 1, 2]}).json()
        again = c.post("/api/undo", json={"id": q2b["id"]}).json()
        assert again["round"] == 2 and again["routes"] == q2["routes"]  # the same question (a new id)
        c.post("/api/answer", json={"id": again["id"], "ranking": [1, 2, 0]})
        assert [e["answer"] for e in events(s.folder) if e["event"] == "answer"] == [[2, 0, 1], [0, 1, 2], [1, 2, 0]]
        live = s.belief.samples.clone()
    with Session.open(tmp_path / "direct", config) as d:
        d.submit([2, 0, 1])
        d.submit([1, 2, 0])
        assert torch.equal(d.belief.samples, live)


def test_choice_through_the_api_and_a_pair_refuses_a_choice(tmp_path):
    config = SessionConfig("arid_highlands", "mbp", seed=4, rounds=2, query_type="choice", k=3)
    with Session.open(tmp_path / "s", config) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["type"] == "choice"
        for body, why in (({"id": q["id"], "choice": 3}, "0..2"), ({"id": q["id"], "choice": True}, "index"),
                          ({"id": q["id"], "choice": "1"}, "index"), ({"id": q["id"], "answer": "b"}, "choice")):
            assert why in one_line_error(c.post("/api/answer", json=body), 400)
        assert events(s.folder) == []
        assert c.post("/api/answer", json={"id": q["id"], "choice": 1}).json()["round"] == 2
        assert events(s.folder)[0]["answer"] == 1
    with Session.open(tmp_path / "p", SessionConfig("arid_highlands", "mbp", rounds=2)) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["type"] == "pair" and "routes" not in q
        assert "asks pairs" in one_line_error(c.post("/api/answer", json={"id": q["id"], "choice": 0}), 400)
        assert events(s.folder) == []


@pytest.mark.slow
@pytest.mark.parametrize("query_type", ["choice", "ranking"])
def test_the_page_answers_a_k_query_in_headless_chromium(tmp_path, query_type):
    """Clicks routes (a ranking: all three in order, a reset, again), submits, undoes, answers again, and
    checks the log. Screenshot: tmp_path, and docs/serve_<type>.png when CRED_UPDATE_SCREENSHOT=1."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the browser test needs playwright")
    executable = chromium_path()
    if executable is None:
        pytest.skip("no chromium found (apt-get install chromium): Playwright cannot download its own browser here")
    expect = sync_api.expect
    expect.set_options(timeout=120_000)  # a ranking's next question takes seconds on a busy machine
    d, port = tmp_path / "s", free_port()
    server = Server(d, port, "--map", "arid_highlands", "--method", "mbp", "--rounds", "3", "--query-type",
                    query_type, "--k", "3")
    errors: list[str] = []
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, headless=True)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 1000})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.set_default_timeout(120_000)
                rnd = page.locator("#round")
                page.goto(server.url + "/")
                expect(rnd).to_have_text("round 1 of 3")
                expect(page.locator("#routes-k .route")).to_have_count(3)
                expect(page.locator("#answer-a")).to_be_hidden()
                expect(page.locator("#submit-k")).to_be_disabled()
                if query_type == "choice":
                    page.click("#route-k-0")
                    page.click("#route-k-2")  # changed my mind: route C
                    expect(page.locator("#route-k-2 .place")).to_have_text("(best)")
                    first = [2]
                else:
                    page.click("#route-k-1")
                    page.click("#route-k-0")
                    expect(page.locator("#submit-k")).to_be_disabled()  # not every route yet
                    page.click("#reset-k")
                    expect(page.locator("#route-k-1 .place")).to_have_text("")
                    for i in (2, 0, 1):
                        page.click(f"#route-k-{i}")
                    expect(page.locator("#route-k-2 .place")).to_have_text("(1st)")
                    expect(page.locator("#route-k-1 .place")).to_have_text("(3rd)")
                    first = [2, 0, 1]
                page.click("#submit-k")
                expect(rnd).to_have_text("round 2 of 3")
                expect(page.locator("#belief-caption")).to_contain_text("after 1 of")
                page.keyboard.press("2")  # by key: route B first
                if query_type == "ranking":
                    page.keyboard.press("1")
                    page.keyboard.press("3")
                page.keyboard.press("Enter")
                expect(rnd).to_have_text("round 3 of 3")
                page.click("#undo-k")
                expect(rnd).to_have_text("round 2 of 3")
                page.click("#route-k-0")
                if query_type == "ranking":
                    page.click("#route-k-2")
                    page.click("#route-k-1")
                page.click("#submit-k")
                expect(rnd).to_have_text("round 3 of 3")
                shot = tmp_path / f"serve_{query_type}.png"
                page.screenshot(path=str(shot), full_page=True)
                if os.environ.get("CRED_UPDATE_SCREENSHOT") == "1":  # docs/serve_choice.png, docs/serve_ranking.png
                    shutil.copyfile(shot, Path(__file__).resolve().parents[1] / "docs" / shot.name)
            finally:
                browser.close()
    finally:
        stopped = server.stop() if server.proc.poll() is None else (None, "")
    assert stopped[0] == 0 and errors == []
    second, redo = ([1], [0]) if query_type == "choice" else ([1, 0, 2], [0, 2, 1])
    logged = events(d)
    assert [e["event"] for e in logged] == ["answer", "answer", "undo", "answer"]
    assert [e["answer"] for e in logged if e["event"] == "answer"] == [
        first[0] if query_type == "choice" else first, second[0] if query_type == "choice" else second,
        redo[0] if query_type == "choice" else redo]
