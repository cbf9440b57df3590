"""``cred serve``: a person answers preference queries in a local web page.

The page (``credtorch/apps/web/``: ``index.html``, ``app.js``, ``style.css``; plain HTML and JavaScript, no build
step) shows the routes of the current question as a picture (the session's ``query_NNN.png``,
:func:`credtorch.apps.session_view.save_picture`) and as text (features with names and units), the round,
and the learned weights with their spread. A pair has buttons "route A" / "about equal" / "route B" /
"undo"; a choice of ``K`` routes is answered by clicking the best route, then "submit"; a ranking by clicking
the routes in order of preference (each shows its place; "reset" starts again), then "submit". A round of a
batch (``--batch B``) shows its ``B`` pairs one after another, each with its picture and its buttons, and one
"submit" for the round.
Everything durable is the session's (:mod:`credtorch.apps.session`): the same folder, log and belief as
``cred ask``, so a session moves between the two; a server killed at any moment (SIGKILL included) has
every answer it acknowledged, and ``cred serve --session DIR`` resumes it.

HTTP API (JSON; errors are ``{"error": "<one line>"}``):

``GET /api/query``
    the current question, :func:`~credtorch.apps.session_view.present` with ``picture`` a URL: ``{"done": false, "id",
    "round", "rounds", "answers", "map", "designed", "type", "k", "equal_allowed", "picture", "a", "b"}``,
    each route ``{"states", "moves", "reached_goal", "features": [{"name", "value", "unit"}], "colour"}``
    (the route's colour in the picture, :data:`credtorch.apps.viz.ROUTE_COLOURS`). ``type``: ``"pair"``, or
    ``"choice"`` / ``"ranking"``, whose ``k`` routes are the list ``"routes"`` (each also with its
    ``"label"``, A, B, C, ...) in place of ``"a"`` and ``"b"``. When every round is answered:
    ``{"done": true, "id": "done-<answers>", "round": null, "rounds", "answers", "message"}``. A session
    of batches (``--batch B``): the round, ``{"done": false, "id", "round", "rounds", "answers", "type":
    "pair", "batch", "note", "equal_allowed", "pairs"}``, ``pairs`` its ``B`` pairs (fewer when the
    candidates hold fewer, ``note`` then says so), each as a single question shows it (its own ``id``,
    ``picture``, ``a`` and ``b``) with ``pair``, its place 1, 2, ...; ``answers`` counts rounds.
``POST /api/answer``
    body ``{"id": <the question's id>, "answer": "a" | "b" | "equal"}`` (a pair); in a session that asks a
    choice of ``k`` routes ``{"id", "choice": i}`` (``i`` the chosen route's index, ``0..k-1``), and in one
    that asks a ranking ``{"id", "ranking": [i, j, ...]}`` (every route's index once, best first). An answer
    of the wrong type for the session, out of range, or a ranking that repeats or omits a route is 400 and
    nothing is recorded. In a session of batches, ``{"id": <the round's id>, "answers": ["a" | "b" |
    "equal", ...]}``, one answer per pair in order, all at once; another count or an unknown answer is 400
    and nothing is recorded. Answers the question, durably
    (:meth:`Session.submit`), and returns the next question (as ``GET /api/query``). An ``id`` that is
    not the current question's (answered already: a double click, another tab; or undone) is 409 and is
    not counted; so is any answer once every round is answered.
``POST /api/undo``
    body ``{"id": <the id shown>}``: takes back the last answer (:meth:`Session.undo`; in a session of
    batches the last whole round) and returns the question asked again. An ``id`` that is not the current one, or nothing to undo, is 409.
``GET /api/belief``
    :meth:`Session.belief_summary`: ``{"feature_names", "mean", "std", "answers", "rounds"}`` (posterior
    mean and standard deviation of ``w``, each ``[D]``) and ``"samples"``, the number of belief samples.
``GET /pictures/query_NNN.png``
    a question's picture from the session folder (``query_NNN_J.png``: pair ``J`` of a round of a batch).

A malformed request (a body that is not JSON or not an object, a missing field, a field of the wrong type,
an unknown answer) is 400 with a one-line reason; a POST that does not say ``Content-Type:
application/json`` is 415 (so a form on another web site cannot answer: browsers send JSON across sites
only after a CORS preflight, which this server never grants); a body over :data:`MAX_BODY` bytes is 413.
Bound to a loopback address (the default, 127.0.0.1), only requests whose ``Host`` is a loopback name
are served (Starlette's ``TrustedHostMiddleware``), so another site cannot reach the page by DNS
rebinding. An unexpected error in a request is 500 with one line (and one line on the server's standard
error); the server goes on.

Computing the next question and updating the belief take seconds: they run in worker threads
(``starlette.concurrency.run_in_threadpool``), never on the event loop; :class:`Session` is thread-safe,
and answers and undos are taken one at a time (:attr:`SessionApi._writes`), so two requests for one
question count once.
"""

from __future__ import annotations

import argparse
import importlib.util
import ipaddress
import json
import re
import socket
import sys
import threading
from pathlib import Path
from typing import Any, Callable

from matplotlib.colors import to_hex

from credtorch.apps.session import NoQuery, Session, StaleQuery
from credtorch.apps.session_config import (ANSWER_CODES, RUN_FILE, SAMPLES_FILE, _non_negative_int,
                                           add_session_arguments, read_config, session_config)
from credtorch.apps.session_view import present, present_round, save_picture, shown_routes
from credtorch.apps.viz import ROUTE_COLOURS
from credtorch.errors import CredError

#: Where the page's files are (package data).
WEB_DIR = Path(__file__).resolve().parent / "web"
#: The largest request body accepted, in bytes (an answer is under 100).
MAX_BODY = 16 * 1024
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: ``Host`` header names served when the server listens on a loopback address.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
PICTURE = re.compile(r"query_\d{3,}(_\d+)?\.png")
NO_STORE = {"Cache-Control": "no-store"}


class ApiError(Exception):
    """A request the API refuses: HTTP ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = " ".join(str(message).split())


class SessionApi:
    """The API's work on one open :class:`Session`, in plain synchronous methods (the routes of
    :func:`build_app` run them in worker threads). Each returns a JSON-ready dict or raises
    :class:`ApiError`."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self._writes = threading.Lock()  # answers and undos one at a time (check, then act)
        self._draw = threading.Lock()
        self._drawn: set[str] = set()  # ids of the questions whose picture this server has drawn

    # -- reading -----------------------------------------------------------------------------------------
    def _done(self) -> dict:
        s = self.session
        n, rounds = s.num_answers, s.config.rounds
        return {"done": True, "id": f"done-{n}", "round": None, "rounds": rounds, "answers": n,
                "message": f"all {rounds} rounds answered: {s.folder / RUN_FILE} and {SAMPLES_FILE} hold the "
                           f"learned belief (cred evaluate --run {s.folder} --map MAP)"}

    def _stopped(self, why: NoQuery) -> dict:
        n, rounds = self.session.num_answers, self.session.config.rounds
        return {"done": True, "id": f"stopped-{n}", "round": None, "rounds": rounds, "answers": n,
                "message": str(why)}

    def query(self) -> dict:
        """The current question (computed when needed, its picture drawn once per question), or the
        finished state (module docstring)."""
        s = self.session
        if s.finished:
            return self._done()
        try:
            pending = s.current_round() if s.batched else s.current_query()
        except NoQuery as e:  # no two different routes: the session stops, its answers kept
            return self._stopped(e)
        questions = pending.pairs if s.batched else (pending,)
        with self._draw:
            for q in questions:
                if q.id not in self._drawn:
                    save_picture(s, q)
                    self._drawn.add(q.id)
        shown = present_round(s, pending) if s.batched else present(s, pending)
        for q in shown["pairs"] if s.batched else (shown,):
            q["picture"] = f"/pictures/{q['picture']}?v={q['id']}"
            for k, route in enumerate(shown_routes(q)):
                route["colour"] = to_hex(ROUTE_COLOURS[k])
        shown.update(done=False, answers=pending.round - 1, equal_allowed=s.config.likelihood.allows_equal)
        return shown

    def belief(self) -> dict:
        """The learned weights: :meth:`Session.belief_summary` and the number of samples."""
        summary = self.session.belief_summary()
        summary["samples"] = int(self.session.belief.samples.shape[0])
        return summary

    # -- writing -----------------------------------------------------------------------------------------
    def _current_id(self) -> str:
        s = self.session
        if s.finished:
            return self._done()["id"]
        try:
            return (s.current_round() if s.batched else s.current_query()).id
        except NoQuery as e:
            return self._stopped(e)["id"]

    def answer(self, query_id: str, answer) -> dict:
        """Record ``answer`` (a pair's word, a choice's index, a ranking's list: :meth:`Session.submit`; in a
        session of batches the list of the round's answers, :meth:`Session.submit_round`) to the question
        (the round) ``query_id`` (it must be the current one) and return the next question."""
        s = self.session
        with self._writes:
            if s.finished:
                raise ApiError(409, f"all {s.config.rounds} rounds are answered; this answer is not counted")
            round_text = query_id.split("-", 1)[0]
            if round_text != str(s.num_answers + 1):  # an older round: stale, without computing anything
                raise ApiError(409, f"query {query_id} is not the current one (round {s.num_answers + 1}): "
                                    "not counted")
            try:
                if s.batched:
                    s.submit_round(answer, query_id)
                else:
                    s.submit(answer, query_id)
            except StaleQuery as e:
                raise ApiError(409, str(e)) from None
            except CredError as e:
                raise ApiError(400, str(e)) from None
        return self.query()

    def undo(self, query_id: str) -> dict:
        """Take back the last answer, if ``query_id`` is the id now shown; return the question asked again."""
        s = self.session
        with self._writes:
            current = self._current_id()
            if query_id != current:
                raise ApiError(409, f"{query_id} is not the question now shown ({current}): nothing undone")
            if not s.undo():
                raise ApiError(409, "nothing to undo yet")
        return self.query()


# -- requests ----------------------------------------------------------------------------------------------
async def _json_object(request) -> dict:
    """The request's body as a JSON object (415, 413 or 400 otherwise)."""
    ctype = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if ctype != "application/json":
        raise ApiError(415, "send a JSON body with Content-Type: application/json")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_BODY:
            raise ApiError(413, f"the body is larger than {MAX_BODY} bytes")
    try:
        data = json.loads(bytes(body))
    except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
        raise ApiError(400, f"the body is not JSON ({e})") from None
    if not isinstance(data, dict):
        raise ApiError(400, f"the body must be a JSON object like {{\"id\": ..., ...}}, not {type(data).__name__}")
    return data


def _string_field(data: dict, name: str) -> str:
    if name not in data:
        raise ApiError(400, f"missing field {name!r}")
    value = data[name]
    if not isinstance(value, str):
        raise ApiError(400, f"field {name!r} must be a string, not {json.dumps(value)[:40]}")
    return value


def _answer_field(data: dict) -> str:
    word = _string_field(data, "answer")
    if word not in ANSWER_CODES:
        *first, last = [repr(w) for w in ANSWER_CODES]
        choices = f"{', '.join(first)} or {last}"
        raise ApiError(400, f"answer must be {choices}, not {json.dumps(word)[:40]}")
    return word


#: The field of ``POST /api/answer`` that holds the answer, by the session's query type.
ANSWER_FIELDS = {"pair": "answer", "choice": "choice", "ranking": "ranking"}


def _typed_answer(data: dict, query_type: str, k: int):
    """The answer of a ``POST /api/answer`` body to a session of ``query_type`` (:data:`ANSWER_FIELDS`): a
    pair's ``"answer"`` word, a choice's ``"choice"`` index, a ranking's ``"ranking"`` list; 400 for the
    field of another type, or a value of the wrong JSON type (ranges are the session's to check)."""
    want = ANSWER_FIELDS[query_type]
    if want not in data and "answers" in data:
        raise ApiError(400, f"this session asks one question a round: send {{\"id\": ..., \"{want}\": ...}}, not "
                            "'answers'")
    if want not in data:
        sent = [f for f in ANSWER_FIELDS.values() if f in data and f != want]
        what = "pairs" if query_type == "pair" else f"a {query_type} of {k} routes"
        shape = {"answer": '"a" | "b" | "equal"', "choice": f"0..{k - 1}",
                 "ranking": f"[{', '.join(str(i) for i in range(k))}] in order of preference"}[want]
        if sent:
            raise ApiError(400, f"this session asks {what}: send {{\"id\": ..., \"{want}\": {shape}}}, not "
                                f"{sent[0]!r}")
        raise ApiError(400, f"missing field {want!r}")
    if query_type == "pair":
        return _answer_field(data)
    value = data[want]
    if query_type == "choice" and (isinstance(value, bool) or not isinstance(value, int)):
        raise ApiError(400, f"field 'choice' must be the index of a route (0..{k - 1}), not "
                            f"{json.dumps(value)[:40]}")
    if query_type == "ranking" and (not isinstance(value, list)
                                    or any(isinstance(x, bool) or not isinstance(x, int) for x in value)):
        raise ApiError(400, f"field 'ranking' must be a list of the routes' indices (0..{k - 1}), best first, "
                            f"not {json.dumps(value)[:40]}")
    return value


def _batch_answers(data: dict, batch: int) -> list[str]:
    """The answers of a ``POST /api/answer`` body to a session of batches: ``"answers"``, a list of
    ``"a"`` | ``"b"`` | ``"equal"``, one per pair of the round (its length is the session's to check); 400
    for another field or a value of another JSON type."""
    if "answers" not in data:
        sent = [f for f in ANSWER_FIELDS.values() if f in data]
        shape = '{"id": ..., "answers": ["a" | "b" | "equal", ...]}'
        if sent:
            raise ApiError(400, f"this session asks {batch} pairs a round: send {shape}, one answer per pair, not "
                                f"{sent[0]!r}")
        raise ApiError(400, "missing field 'answers'")
    value = data["answers"]
    if not isinstance(value, list):
        raise ApiError(400, f"field 'answers' must be a list, one answer per pair, not {json.dumps(value)[:40]}")
    for j, word in enumerate(value):
        if not isinstance(word, str) or word not in ANSWER_CODES:
            raise ApiError(400, f"answer {j + 1} must be 'a', 'b' or 'equal', not {json.dumps(word)[:40]}")
    return value


def _log_line(text: str) -> None:
    sys.stderr.write(" ".join(f"cred serve: {text}".split()) + "\n")
    sys.stderr.flush()


def build_app(session: Session, allowed_hosts: list[str] | None = None):
    """The Starlette application of the page and the API (module docstring) over an open ``session``.
    ``allowed_hosts``: the ``Host`` names served (None: any; :func:`cmd_serve` passes
    :data:`LOOPBACK_NAMES` when it listens on a loopback address)."""
    from starlette.applications import Starlette  # lazy: optional package starlette
    from starlette.concurrency import run_in_threadpool  # lazy: optional package starlette
    from starlette.exceptions import HTTPException  # lazy: optional package starlette
    from starlette.middleware import Middleware  # lazy: optional package starlette
    from starlette.middleware.trustedhost import TrustedHostMiddleware  # lazy: optional package starlette
    from starlette.responses import FileResponse, JSONResponse  # lazy: optional package starlette
    from starlette.routing import Mount, Route  # lazy: optional package starlette
    from starlette.staticfiles import StaticFiles  # lazy: optional package starlette

    api = SessionApi(session)

    def endpoint(work: Callable[[Any], Any]):
        """A route: ``work(request)`` (a coroutine) to JSON; refusals and failures to one-line errors."""

        async def route(request):
            try:
                return JSONResponse(await work(request), headers=NO_STORE)
            except ApiError as e:
                return JSONResponse({"error": e.message}, status_code=e.status, headers=NO_STORE)
            except Exception as e:  # nothing a request does stops the server
                _log_line(f"internal error in {request.method} {request.url.path}: {type(e).__name__}: {e}")
                return JSONResponse({"error": " ".join(f"internal error: {type(e).__name__}: {e}".split())},
                                    status_code=500, headers=NO_STORE)

        return route

    async def get_query(request):
        return await run_in_threadpool(api.query)

    async def get_belief(request):
        return await run_in_threadpool(api.belief)

    async def post_answer(request):
        data = await _json_object(request)
        c = session.config
        query_id = _string_field(data, "id")
        answer = _batch_answers(data, c.batch) if session.batched else _typed_answer(data, c.query_type, c.k)
        return await run_in_threadpool(api.answer, query_id, answer)

    async def post_undo(request):
        data = await _json_object(request)
        return await run_in_threadpool(api.undo, _string_field(data, "id"))

    async def index(request):
        return FileResponse(WEB_DIR / "index.html", headers=NO_STORE)

    async def picture(request):
        name = request.path_params["name"]
        path = session.folder / name
        if not PICTURE.fullmatch(name) or not path.is_file():
            raise HTTPException(404, f"no picture {name}")
        return FileResponse(path, media_type="image/png", headers=NO_STORE)

    async def http_error(request, exc):
        return JSONResponse({"error": " ".join(str(exc.detail).split())}, status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    routes = [
        Route("/", index),
        Route("/api/query", endpoint(get_query)),
        Route("/api/belief", endpoint(get_belief)),
        Route("/api/answer", endpoint(post_answer), methods=["POST"]),
        Route("/api/undo", endpoint(post_undo), methods=["POST"]),
        Route("/pictures/{name}", picture),
        Mount("/static", StaticFiles(directory=WEB_DIR), name="static"),
    ]
    middleware = [] if allowed_hosts is None else [Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)]
    app = Starlette(routes=routes, middleware=middleware, exception_handlers={HTTPException: http_error})
    app.state.api = api
    return app


# -- cred serve --------------------------------------------------------------------------------------------
def listen(host: str, port: int):
    """A socket bound to ``host:port`` (``port`` 0: a free one), or a :class:`CredError` saying why not."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
    except (socket.gaierror, UnicodeError) as e:
        raise CredError(f"--host {host}: not an address of this machine ({e})") from None
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
    except OSError as e:
        sock.close()
        raise CredError(f"cannot listen on {host}:{port} ({e.strerror or e}); choose another --port") from None
    return sock


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_serve(args) -> int:
    """``cred serve``: the page and its API on ``--host:--port`` until Ctrl-C."""
    missing = [name for name in ("starlette", "uvicorn") if importlib.util.find_spec(name) is None]
    if missing:
        raise CredError(f"cred serve needs {' and '.join(missing)}: pip install starlette uvicorn")
    import uvicorn  # lazy: optional package uvicorn
    folder = Path(args.session)
    resumed = read_config(folder) is not None
    config = session_config(args)
    sock = listen(args.host, args.port)  # before the session: a busy port touches nothing
    try:
        session = Session.open(folder, config)
    except BaseException:
        sock.close()
        raise
    with session:
        for note in session.notices:
            _log_line(note)
        host, port = sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in host else host
        c = session.config
        asks = f", {c.batch} pairs a round ({c.batch_method})" if session.batched else ""
        print(f"{'resumed' if resumed else 'new'} session {folder}: method {c.method} on {c.train_map}{asks}, "
              f"{session.num_answers} of {c.rounds} rounds answered", flush=True)
        if not _is_loopback(args.host):
            print(f"listening on {args.host}: anyone who can reach this machine can answer", flush=True)
        print(f"open http://{shown}:{port}/ in a browser (Ctrl-C to stop)", flush=True)
        app = build_app(session, list(LOOPBACK_NAMES) if _is_loopback(args.host) else None)
        server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                                               lifespan="off", timeout_graceful_shutdown=5))
        try:
            server.run(sockets=[sock])
        except KeyboardInterrupt:  # uvicorn stops on Ctrl-C, then raises it again
            pass
        finally:
            sock.close()
        print(f"stopped: {session.num_answers} answers saved in {folder}; resume with cred serve --session "
              f"{folder} (or cred ask --session {folder})", flush=True)
    return 0


def _port(text: str) -> int:
    v = _non_negative_int(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {v}")
    return v


def register(groups: dict) -> None:
    """Add ``cred serve`` to the top-level subcommands."""
    p = groups["cred"].add_parser(
        "serve", help=groups["help"]["serve"],
        description="Serves a page that shows each round's routes (a picture and their features) with "
                    "buttons route A / about equal / route B / undo (with --query-type choice or ranking: the K "
                    "routes to click, best first, and submit; with --batch B: the round's B pairs one after "
                    "another, each with its buttons, and one submit), the round and the learned weights. The "
                    "session folder is cred ask's: every answer is on disk (DIR/answers.jsonl, fsynced) "
                    "before the next question; 'cred serve --session DIR' or 'cred ask --session DIR' resumes.")
    add_session_arguments(p)
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address to listen on (default {DEFAULT_HOST}: this machine only)")
    p.add_argument("--port", type=_port, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; 0: a free one)")
    p.set_defaults(func=cmd_serve)
