"""``cred serve``: the HTTP API through Starlette's TestClient (rounds, 409 on a repeated or stale id, 400s,
the belief, undo, errors that leave the server running), the command line (bad options, a busy port, a
session held elsewhere), a real server process killed with SIGKILL and resumed, and the page end to end in
headless Chromium driven by Playwright (skipped when no chromium is installed)."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from credtorch.apps import cli
from credtorch.apps.serve import LOOPBACK_NAMES, MAX_BODY, build_app
from credtorch.apps.session import Session, SessionConfig

starlette_testclient = pytest.importorskip("starlette.testclient", reason="cred serve needs starlette (and httpx2)")
TestClient = starlette_testclient.TestClient

GRID = SessionConfig("arid_highlands", "mbp", seed=0, rounds=3)
REPO = Path(__file__).resolve().parents[1]


def events(folder: Path) -> list[dict]:
    path = folder / "answers.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def answers(folder: Path) -> list[str]:
    """The answers in effect after the log's undos, in order."""
    out: list[str] = []
    for e in events(folder):
        if e["event"] == "answer":
            out.append(e["answer"])
        else:
            out.pop()
    return out


def reference_samples(tmp_path: Path, words: list[str], config: SessionConfig, name: str = "ref") -> torch.Tensor:
    """The belief samples of an uninterrupted session given ``words``."""
    with Session.open(tmp_path / name, config) as s:
        for w in words:
            s.submit(w)
        return s.belief.samples.clone()


@pytest.fixture
def served(tmp_path):
    """An open session (GRID) and a TestClient on its app."""
    with Session.open(tmp_path / "s", GRID) as session:
        yield session, TestClient(build_app(session))


def post(client, path: str, body) -> "object":
    return client.post(path, json=body)


def one_line_error(response, status: int) -> str:
    assert response.status_code == status, response.text
    message = response.json()["error"]
    assert isinstance(message, str) and message and "\n" not in message
    return message


# -- the API ------------------------------------------------------------------------------------------------
def test_rounds_through_the_api_then_done(served, tmp_path, monkeypatch, capsys):
    session, c = served
    r = c.get("/api/query")
    assert r.status_code == 200
    q = r.json()
    assert q["done"] is False and q["round"] == 1 and q["rounds"] == 3 and q["answers"] == 0 and q["id"]
    assert q["map"] == "arid_highlands" and q["equal_allowed"] is True
    for side in ("a", "b"):
        route = q[side]
        assert route["states"][0] == [0, 0] and route["moves"] == len(route["states"]) - 1
        assert [f["name"] for f in route["features"]] == ["brick", "gravel", "sand", "grass"]
        assert {f["unit"] for f in route["features"]} == {"cells"}
        assert sum(f["value"] for f in route["features"]) == route["moves"]
    assert q["a"]["colour"] != q["b"]["colour"]
    picture = c.get(q["picture"])  # the session's query_001.png
    assert picture.status_code == 200 and picture.headers["content-type"] == "image/png"
    assert picture.content[:8] == b"\x89PNG\r\n\x1a\n" and picture.content == (session.folder / "query_001.png").read_bytes()
    assert c.get("/api/query").json() == q  # asking again gives the same question

    r = post(c, "/api/answer", {"id": q["id"], "answer": "a"})
    assert r.status_code == 200
    q2 = r.json()
    assert q2["round"] == 2 and q2["answers"] == 1 and q2["id"] != q["id"] and "query_002.png" in q2["picture"]
    b = c.get("/api/belief").json()
    assert b["feature_names"] == ["brick", "gravel", "sand", "grass"] and b["answers"] == 1 and b["rounds"] == 3
    assert b["samples"] == session.belief.samples.shape[0]
    assert b["mean"] == pytest.approx(session.belief.mean().tolist()) and len(b["std"]) == 4
    assert all(s > 0 for s in b["std"])

    q3 = post(c, "/api/answer", {"id": q2["id"], "answer": "equal"}).json()
    assert q3["round"] == 3
    done = post(c, "/api/answer", {"id": q3["id"], "answer": "b"}).json()
    assert done["done"] is True and done["answers"] == 3 and "all 3 rounds answered" in done["message"]
    assert c.get("/api/query").json() == done
    late = post(c, "/api/answer", {"id": q3["id"], "answer": "a"})
    assert "rounds are answered" in one_line_error(late, 409)
    assert answers(session.folder) == ["a", "equal", "b"]
    assert c.get("/api/belief").json()["answers"] == 3

    # the same session log as cred ask: the belief an uninterrupted session has, and cred ask resumes it
    assert torch.equal(session.belief.samples, reference_samples(tmp_path, ["a", "equal", "b"], GRID))
    session.close()
    monkeypatch.setattr(sys, "stdin", io.StringIO("a\n"))
    assert cli.main(["ask", "--session", str(session.folder), "--rounds", "4"]) == 0
    out = capsys.readouterr().out
    assert "resumed session" in out and "3 of 4 rounds answered" in out and "all 4 rounds answered" in out
    assert answers(session.folder) == ["a", "equal", "b", "a"]


def test_a_repeated_or_stale_id_is_409_and_not_counted(served):
    session, c = served
    q1 = c.get("/api/query").json()
    assert post(c, "/api/answer", {"id": q1["id"], "answer": "a"}).status_code == 200
    assert "not the current one" in one_line_error(post(c, "/api/answer", {"id": q1["id"], "answer": "a"}), 409)
    assert "not the current one" in one_line_error(post(c, "/api/answer", {"id": "7-0", "answer": "a"}), 409)
    assert "not the current one" in one_line_error(post(c, "/api/answer", {"id": "nonsense", "answer": "a"}), 409)
    assert answers(session.folder) == ["a"]

    # two requests for one question at the same moment (a double click, two tabs): one counts
    q2 = c.get("/api/query").json()
    codes: list[int] = []
    start = threading.Barrier(2)

    def click():
        start.wait()
        codes.append(post(c, "/api/answer", {"id": q2["id"], "answer": "b"}).status_code)

    threads = [threading.Thread(target=click) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(codes) == [200, 409]
    assert answers(session.folder) == ["a", "b"] and session.num_answers == 2

    # an id from before an undo (the same round asked again has a new id)
    q3 = c.get("/api/query").json()
    again = post(c, "/api/undo", {"id": q3["id"]}).json()
    assert again["round"] == 2 and again["id"] != q2["id"]
    assert again["a"] == q2["a"] and again["b"] == q2["b"]  # the undone round's question, asked again
    assert "not the current one" in one_line_error(post(c, "/api/answer", {"id": q2["id"], "answer": "a"}), 409)
    assert answers(session.folder) == ["a"]


def test_undo(served):
    session, c = served
    q1 = c.get("/api/query").json()
    assert "nothing to undo" in one_line_error(post(c, "/api/undo", {"id": q1["id"]}), 409)
    assert not (session.folder / "answers.jsonl").exists()
    before = session.belief.samples.clone()
    q2 = post(c, "/api/answer", {"id": q1["id"], "answer": "b"}).json()
    back = post(c, "/api/undo", {"id": q2["id"]})
    assert back.status_code == 200 and back.json()["round"] == 1 and back.json()["a"] == q1["a"]
    assert torch.equal(session.belief.samples, before)
    # a double click on undo takes back one answer only
    assert "not the question now shown" in one_line_error(post(c, "/api/undo", {"id": q2["id"]}), 409)
    assert [e["event"] for e in events(session.folder)] == ["answer", "undo"]
    # undo from the finished state
    q = back.json()
    for word in ("a", "b", "a"):
        q = post(c, "/api/answer", {"id": q["id"], "answer": word}).json()
    assert q["done"]
    again = post(c, "/api/undo", {"id": q["id"]}).json()
    assert again["done"] is False and again["round"] == 3 and answers(session.folder) == ["a", "b"]


MALFORMED = [
    (b"{", "not JSON"),
    (b"\xff\xfe", "not JSON"),
    (b"", "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'"a"', "JSON object"),
    (b"null", "JSON object"),
    (b'{"answer": "a"}', "missing field 'id'"),
    (b'{"id": "1-0"}', "missing field 'answer'"),
    (b'{"id": 1, "answer": "a"}', "'id' must be a string"),
    (b'{"id": null, "answer": "a"}', "'id' must be a string"),
    (b'{"id": "1-0", "answer": 1}', "'answer' must be a string"),
    (b'{"id": "1-0", "answer": ["a"]}', "'answer' must be a string"),
    (b'{"id": "1-0", "answer": "c"}', "answer must be 'a', 'b' or 'equal'"),
    (b'{"id": "1-0", "answer": "A"}', "answer must be"),
    (b'{"id": "1-0", "answer": "prefer a"}', "answer must be"),
]


def test_malformed_requests_get_400_with_one_line(served):
    session, c = served
    q = c.get("/api/query").json()
    assert q["id"] == "1-0"  # the bodies above name the current question
    for body, reason in MALFORMED:
        r = c.post("/api/answer", content=body, headers={"Content-Type": "application/json"})
        assert reason in one_line_error(r, 400), body
    for body in (b"{", b'{"x": 1}', b'{"id": 3}'):
        r = c.post("/api/undo", content=body, headers={"Content-Type": "application/json"})
        one_line_error(r, 400)
    r = c.post("/api/answer", content=b'{"id": "1-0", "answer": "a"}', headers={"Content-Type": "text/plain"})
    assert "application/json" in one_line_error(r, 415)  # a form on another site cannot answer
    big = json.dumps({"id": "1-0", "answer": "a", "pad": "x" * MAX_BODY}).encode()
    r = c.post("/api/answer", content=big, headers={"Content-Type": "application/json"})
    one_line_error(r, 413)
    assert session.num_answers == 0 and not (session.folder / "answers.jsonl").exists()
    assert c.get("/api/query").json()["id"] == "1-0"  # nothing changed; the right request still works
    assert post(c, "/api/answer", {"id": "1-0", "answer": "a", "note": "extra fields are ignored"}).status_code == 200


def test_equal_is_400_when_the_session_has_no_equal_band(tmp_path):
    with Session.open(tmp_path / "s", SessionConfig("arid_highlands", "rr", rounds=2, equal_band=0.0)) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["equal_allowed"] is False
        assert "equal band is 0" in one_line_error(post(c, "/api/answer", {"id": q["id"], "answer": "equal"}), 400)
        assert s.num_answers == 0


def test_an_internal_error_is_500_and_the_server_goes_on(served, monkeypatch, capsys):
    session, c = served

    def broken():
        raise RuntimeError("disk on fire\nsecond line")

    monkeypatch.setattr(session, "belief_summary", broken)
    message = one_line_error(c.get("/api/belief"), 500)
    assert "RuntimeError: disk on fire second line" in message
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "GET /api/belief" in err and "Traceback" not in err
    monkeypatch.undo()
    assert c.get("/api/belief").status_code == 200 and c.get("/api/query").status_code == 200


def test_page_static_files_pictures_and_unknown_paths(served):
    session, c = served
    page = c.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    for ref in ('src="/static/app.js"', 'href="/static/style.css"', 'id="answer-a"', 'id="answer-b"',
                'id="answer-equal"', 'id="undo"', 'id="belief-rows"', 'id="round"'):
        assert ref in page.text
    js = c.get("/static/app.js")
    assert js.status_code == 200 and "/api/answer" in js.text and "/api/belief" in js.text
    assert c.get("/static/style.css").status_code == 200
    one_line_error(c.get("/pictures/query_001.png"), 404)  # not drawn yet
    c.get("/api/query")
    assert c.get("/pictures/query_001.png").status_code == 200
    (session.folder / "query_0x.png").write_bytes(b"no")
    for bad in ("/pictures/session.json", "/pictures/..%2Fsession.json", "/pictures/query_0x.png",
                "/static/../session.py", "/nope", "/api/nope"):
        assert c.get(bad).status_code == 404, bad
    assert one_line_error(c.get("/api/answer"), 405) and one_line_error(c.post("/api/query"), 405)


def test_only_loopback_host_names_when_bound_to_loopback(served):
    session, _ = served
    c = TestClient(build_app(session, list(LOOPBACK_NAMES)), base_url="http://127.0.0.1:8765")
    assert c.get("/api/belief").status_code == 200
    assert c.get("/api/belief", headers={"Host": "localhost:8765"}).status_code == 200
    assert c.get("/api/belief", headers={"Host": "evil.example:8765"}).status_code == 400  # DNS rebinding


# -- the command line -------------------------------------------------------------------------------------
def serve_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(["serve", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_bad_command_lines_are_one_line_and_status_2(tmp_path, capsys):
    d = tmp_path / "s"
    rc, _, err = serve_cli(capsys, "--session", str(d), "--port", "0")
    assert rc == 2 and err.count("\n") == 1 and "--map and --method" in err and not d.exists()
    rc, _, err = serve_cli(capsys, "--session", str(d), "--map", "no_such_map", "--method", "mbp", "--port", "0")
    assert rc == 2 and err.count("\n") == 1 and not d.exists()
    with pytest.raises(SystemExit) as e:
        cli.main(["serve", "--session", str(d), "--port", "70000"])
    assert e.value.code == 2 and capsys.readouterr().err.count("\n") == 1
    # a port in use: one line, and no session folder made
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        rc, _, err = serve_cli(capsys, "--session", str(d), "--map", "arid_highlands", "--method", "mbp",
                               "--port", str(busy.getsockname()[1]))
    finally:
        busy.close()
    assert rc == 2 and err.count("\n") == 1 and "cannot listen" in err and not d.exists()
    rc, _, err = serve_cli(capsys, "--session", str(d), "--map", "arid_highlands", "--method", "mbp",
                           "--host", "192.0.2.1", "--port", "0")  # not an address of this machine
    assert rc == 2 and err.count("\n") == 1 and "cannot listen" in err and not d.exists()
    # a session held by another process (cred ask), or resumed with other options
    with Session.open(d, GRID):
        rc, _, err = serve_cli(capsys, "--session", str(d), "--port", "0")
        assert rc == 2 and err.count("\n") == 1 and "open in another process" in err
    rc, _, err = serve_cli(capsys, "--session", str(d), "--method", "rr", "--port", "0")
    assert rc == 2 and err.count("\n") == 1 and "--method" in err


# -- a real server process --------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m credtorch.apps.cli serve ...`` in a subprocess, up once ``/api/belief`` answers."""

    def __init__(self, folder: Path, port: int, *options: str, timeout: float = 120) -> None:
        self.url = f"http://127.0.0.1:{port}"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "credtorch.apps.cli", "serve", "--session", str(folder),
                                      "--port", str(port), *options], cwd=REPO, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"cred serve exited with {self.proc.returncode}: "
                                     f"{self.proc.stderr.read().decode()}")
            try:
                if self.request("GET", "/api/belief")[0] == 200:
                    return
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.kill()
                raise AssertionError("cred serve did not come up")
            time.sleep(0.1)

    def request(self, method: str, path: str, body=None) -> tuple[int, dict]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"} if body is not None else {})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)

    def stop(self) -> tuple[int, str]:
        """Ctrl-C (SIGINT): a clean stop. Returns the exit status and what it printed."""
        self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=60)
        return self.proc.returncode, out.decode()


@pytest.mark.slow
def test_server_process_killed_with_sigkill_resumes_with_every_answer(tmp_path):
    d, port = tmp_path / "s", free_port()
    server = Server(d, port, "--map", "arid_highlands", "--method", "mbp", "--rounds", "4")
    try:
        q = server.request("GET", "/api/query")[1]
        for word in ("a", "equal"):
            status, q = server.request("POST", "/api/answer", {"id": q["id"], "answer": word})
            assert status == 200
        assert q["round"] == 3
    finally:
        server.kill()  # SIGKILL, between rounds
    assert server.proc.returncode == -signal.SIGKILL
    assert answers(d) == ["a", "equal"]
    server = Server(d, port)  # resumed: map, method and seed from the session, on the same port
    try:
        status, again = server.request("GET", "/api/query")
        assert status == 200 and again == q  # the same question, the same id
        assert server.request("GET", "/api/belief")[1]["answers"] == 2
        status, q4 = server.request("POST", "/api/answer", {"id": again["id"], "answer": "b"})
        assert status == 200 and q4["round"] == 4
    finally:
        rc, out = server.stop()
    assert rc == 0 and "resumed session" in out and "stopped: 3 answers saved" in out
    assert answers(d) == ["a", "equal", "b"]
    assert np.array_equal(np.load(d / "belief_samples.npy"),
                          reference_samples(tmp_path, ["a", "equal", "b"], SessionConfig(
                              "arid_highlands", "mbp", rounds=4)).numpy())


# -- the page in a real browser -------------------------------------------------------------------------------
def chromium_path() -> str | None:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


@pytest.mark.slow
def test_the_page_end_to_end_in_headless_chromium(tmp_path):
    """Answers several rounds by clicking, double-clicks a button (counted once), answers a stale question
    from a second tab (409: shown the current one), has the server SIGKILLed between rounds and restarted
    (the page reconnects and resumes with every answer), undoes, and finishes. Screenshot: tmp_path, and
    docs/serve.png when CRED_UPDATE_SCREENSHOT=1."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the browser test needs playwright")
    executable = chromium_path()
    if executable is None:
        pytest.skip("no chromium found (apt-get install chromium): Playwright cannot download its own browser here")
    expect = sync_api.expect
    expect.set_options(timeout=120_000)  # a question takes seconds on a busy machine (the default waits 5 s)
    d, port, rounds = tmp_path / "s", free_port(), 5
    server = Server(d, port, "--map", "arid_highlands", "--method", "mbp", "--rounds", str(rounds))
    errors: list[str] = []
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, headless=True)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 1000})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.set_default_timeout(90_000)
                rnd = page.locator("#round")

                def shown_id() -> str:
                    return page.evaluate("document.body.dataset.queryId")

                page.goto(server.url + "/")
                expect(rnd).to_have_text(f"round 1 of {rounds}")
                expect(page.locator("#route-a .features li")).to_have_count(4)
                first = server.request("GET", "/api/query")[1]["a"]["features"][0]
                expect(page.locator("#route-a .features li").first).to_have_text(
                    f"brick: {first['value']:g} {'cell' if first['value'] == 1 else 'cells'}")
                assert page.evaluate("document.getElementById('picture').naturalWidth") > 100  # the picture loaded
                expect(page.locator("#belief-rows tr")).to_have_count(4)
                page.click("#answer-a")
                expect(rnd).to_have_text(f"round 2 of {rounds}")
                expect(page.locator("#belief-caption")).to_contain_text("after 1 of")

                page.dblclick("#answer-b")  # a double click: counted once
                expect(rnd).to_have_text(f"round 3 of {rounds}")
                page.wait_for_timeout(500)
                assert answers(d) == ["a", "b"]

                other = browser.new_page()  # a second tab on the same question
                other.goto(server.url + "/")
                expect(other.locator("#round")).to_have_text(f"round 3 of {rounds}")
                page.keyboard.press("=")  # about equal, by key
                expect(rnd).to_have_text(f"round 4 of {rounds}")
                other.click("#answer-a")  # the stale tab: 409, not counted, shown the current question
                expect(other.locator("#status")).to_contain_text("not the current one")
                expect(other.locator("#round")).to_have_text(f"round 4 of {rounds}")
                other.close()
                assert answers(d) == ["a", "b", "equal"]
                before_kill = shown_id()

                server.kill()  # SIGKILL between rounds
                page.click("#answer-b")  # the server is gone: the page says so and retries
                expect(page.locator("#status")).to_contain_text("Lost the connection")
                expect(page.locator("#answer-a")).to_be_disabled()
                server = Server(d, port)  # restarted: resumes from the log
                expect(page.locator("#status")).to_contain_text("Reconnected", timeout=120_000)
                expect(rnd).to_have_text(f"round 4 of {rounds}")
                assert shown_id() == before_kill  # the same question, nothing lost
                assert answers(d) == ["a", "b", "equal"]
                expect(page.locator("#belief-caption")).to_contain_text("after 3 of")

                page.click("#answer-b")
                expect(rnd).to_have_text(f"round 5 of {rounds}")
                page.click("#undo")  # take it back: round 4 again
                expect(rnd).to_have_text(f"round 4 of {rounds}")
                page.click("#answer-a")
                expect(rnd).to_have_text(f"round 5 of {rounds}")
                expect(page.locator("#belief-caption")).to_contain_text("after 4 of")
                page.wait_for_timeout(300)
                shot = tmp_path / "serve.png"
                page.screenshot(path=str(shot), full_page=True)
                assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
                if os.environ.get("CRED_UPDATE_SCREENSHOT") == "1":
                    (REPO / "docs").mkdir(exist_ok=True)
                    shutil.copyfile(shot, REPO / "docs" / "serve.png")
                page.click("#answer-b")
                expect(rnd).to_have_text(f"all {rounds} rounds answered")
                expect(page.locator("#finished-message")).to_contain_text("run.json")
            finally:
                browser.close()
    finally:
        stopped = server.stop() if server.proc.poll() is None else (None, "")
    assert stopped[0] == 0 and "stopped: 5 answers saved" in stopped[1]
    assert errors == []
    words = ["a", "b", "equal", "a", "b"]
    assert answers(d) == words
    assert [e["event"] for e in events(d)] == ["answer"] * 4 + ["undo"] + ["answer"] * 2
    assert np.array_equal(np.load(d / "belief_samples.npy"),
                          reference_samples(tmp_path, words, SessionConfig("arid_highlands", "mbp",
                                                                           rounds=rounds)).numpy())


def test_a_map_without_two_different_routes_shows_why_the_session_stops(tmp_path):
    """Never two equal routes: the page gets a finished state that says why, and nothing is recorded."""
    corridor = tmp_path / "corridor.json"
    corridor.write_text(json.dumps({"name": "corridor", "legend": {"b": "brick", "v": "gravel", "s": "sand",
                                                                   "g": "grass"},
                                    "rows": ["bvsg"], "start": [0, 0], "goal": [0, 3]}))
    with Session.open(tmp_path / "s", SessionConfig(str(corridor), "cr", rounds=2)) as s:
        c = TestClient(build_app(s))
        q = c.get("/api/query").json()
        assert q["done"] is True and q["id"] == "stopped-0" and "no two different routes" in q["message"]
        assert "nothing to undo" in one_line_error(post(c, "/api/undo", {"id": "stopped-0"}), 409)
        assert s.num_answers == 0
