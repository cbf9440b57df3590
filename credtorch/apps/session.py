"""A person's preference-learning session: a durable answer log and a belief rebuilt from it (``cred ask``,
:mod:`credtorch.apps.ask`, and ``cred serve``, :mod:`credtorch.apps.serve`, are its two faces).

A session lives in one folder (``--session DIR``):

``session.json``
    what the session is (:class:`SessionConfig`: training map, method, seed, rounds, equal band, ...),
    written once (atomically) when the session starts; a resume reads it.
``answers.jsonl``
    the log, one JSON object a line, appended in order: ``{"event": "answer", "round": k, "answer": ...,
    "query": {...}, "time": ..., "seconds": ...}`` (``query``: the routes with their states and features,
    the environment and the information gain, :func:`credtorch.core.loop.describe_query`; ``answer``: for a
    pair ``"a"`` | ``"b"`` | ``"equal"``, for a choice the index, 0-based, of the route chosen, for a ranking
    the list of the routes' indices, best first: :func:`logged_answer`), and
    ``{"event": "undo", "round": k, "time": ...}`` taking back the answer of round ``k``. A session that
    asks a batch of pairs a round (``batch > 1``) has one record per round, ``{"event": "answer", "round":
    k, "answers": [...], "queries": [{...}, ...], "time", "seconds"}`` (each pair's answer and its described
    query, in order), written when the round's last answer is given (a round's answers given so far are
    not durable: a crash mid-round loses them, and the round is asked again), and an undo takes back the
    whole round. The log is the truth: everything else in the folder is rebuilt from it.
``run.json``, ``belief_samples.npy``
    the layout ``cred run`` writes (``"config"`` with ``"true_weights": null``, ``"log"`` with one record
    per answer, :meth:`credtorch.core.loop.PreferenceLoop.record`) and the current belief's samples, rewritten
    atomically after every answer or undo, so that ``cred evaluate --run DIR`` works on a session folder.
``query_NNN.png``
    the picture of round ``NNN``'s routes (:func:`credtorch.apps.session_view.save_picture`);
    ``query_NNN_J.png``: of pair ``J`` of a round of a batch.

What a question asks is the session's ``query_type`` (:class:`SessionConfig`): a pair (route A or route B,
the paper's), a choice of the best of ``k`` routes, or a ranking of ``k`` routes, best first; a choice's and
a ranking's answers enter the belief as evidence (:meth:`credtorch.core.loop.PreferenceLoop.learn`).

Durability, after SQLite's and write-ahead logs' habits: an answer is one whole line, written with one
``write`` to a file opened for appending, then ``fsync``-ed, *before* the belief is updated and the next
query computed; so a session killed at any moment (SIGKILL included) has every answer it acknowledged. On
open the log is replayed: the belief after ``k`` answers is a function of the seed and those answers only
(:class:`credtorch.core.loop.RoundSeeds`: the prior, each round's proposal and each round's MCMC update draw from
their own generator), so the rebuilt belief has the very same samples, and the next query is the one an
uninterrupted session would ask. An undo is a log record too; the rebuilt belief after it is the belief
before the undone answer, and the question of that round is asked again. A crash in the middle of writing a
line leaves a torn last line: it is dropped (the file is truncated before it), :attr:`Session.notices` says
so in one line, and the session goes on. Anything else that does not read as a log (a bad line before the
last, a record out of order) is a :class:`~credtorch.errors.CredError` and the folder is left as it is.

One process at a time holds a session (an exclusive ``flock`` on ``DIR/.lock``, released by the kernel
even on SIGKILL), so ``cred ask`` and ``cred serve`` can take turns on one folder but never write it at once.

"About equal" answers are the weak-preference model of Biyik et al. 2019
(:mod:`credtorch.belief.likelihood`) with ``delta`` = the session's ``equal_band``.
"""

from __future__ import annotations

import io
import json
import math
import os
import threading
import time
from dataclasses import dataclass, fields, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from credtorch.apps.session_config import (CONFIG_FILE, FORMAT, LOCK_FILE, LOG_FILE, RUN_FILE, SAMPLES_FILE,
                                           SessionConfig, _write_config, answer_value, logged_answer,
                                           read_config)
from credtorch.belief.belief import Belief, prior_for
from credtorch.belief.likelihood import ABOUT_EQUAL
from credtorch.core.demonstrations import demonstration_evidence, routes_json
from credtorch.core.loop import LoopConfig, PreferenceLoop, RoundSeeds, answer_json, describe_query, fewer_pairs_note
from credtorch.core.types import Query
from credtorch.envs import load_environment
from credtorch.envs.mdp import MDPBatch
from credtorch.errors import CredError
from credtorch.queries.methods import make_generator
from credtorch.queries.random_rollouts import RandomRollouts
from credtorch.safeio import fsync_folder, write_atomic


def _fsync_dir(folder: Path) -> None:
    fsync_folder(folder)


class StaleQuery(CredError):
    """An answer to a query that is no longer the current one (answered already, or undone): not counted."""


class NoQuery(CredError):
    """The method's candidates hold no two different routes: no question can be asked (never two equal
    routes); the session keeps its answers and stops."""


# -- the session ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PendingQuery:
    """The question of round ``round`` (1-based): ``query`` as planned, ``description`` as the log stores
    it (JSON-exact), ``id`` unique over the session's history (``"<round>-<log records so far>"``: an
    answer sent for an older id is stale), ``seconds`` it took to compute."""

    id: str
    round: int
    query: Query
    description: dict
    seconds: float
    #: In a round of several pairs (:class:`PendingRound`): this pair's place, ``1..pairs``; 0 otherwise.
    pair: int = 0
    pairs: int = 1


@dataclass(frozen=True, eq=False)
class PendingRound:
    """The round ``round`` (1-based) of a session that asks a batch of pairs (``config.batch > 1``):
    ``pairs``, each a :class:`PendingQuery` (id ``"<round id>-<j>"``, ``pair`` ``j`` = 1, 2, ...), all
    answered at once (:meth:`Session.submit_round`); ``id`` unique over the session's history, as a
    question's; ``note``: a line when the candidates held fewer different pairs than the batch (all of them
    are asked), else None."""

    id: str
    round: int
    pairs: tuple
    seconds: float
    note: str | None = None


class Session:
    """An open session (module docstring). Open with :meth:`open`; close with :meth:`close` or ``with``.

    The API a front-end needs: :attr:`config`, :attr:`num_answers`, :attr:`finished`, :attr:`belief`,
    :meth:`current_query`, :meth:`submit`, :meth:`undo`, :meth:`belief_summary`, :meth:`present`,
    :meth:`save_picture`, :attr:`notices`. Methods are safe to call from several threads.
    """

    def __init__(self, folder: Path, config: SessionConfig, lock_fd: int | None) -> None:
        self.folder = folder
        self.config = config
        self.notices: list[str] = []
        self._lock = threading.RLock()
        self._lock_fd = lock_fd
        self._log_fd: int | None = None
        self.env = load_environment(config.train_map)
        self.train = self.env.to_mdp().with_model(config.model)
        domain = self.train.meta.get("domain", "gridworld")
        config.trajectory_horizon.moves(self.train)  # a horizon the goal cannot be reached in: one line
        self.loop = PreferenceLoop(make_generator(config.method, domain, self.env, horizon=config.trajectory_horizon,
                                                  query_type=config.query_type, k=config.k), self.train,
                                   RoundSeeds(config.seed), LoopConfig(config.rounds, batch=config.batch,
                                                                       batch_method=config.batch_method))
        prior = prior_for(config.sampler, self.train.feature_dim, self.loop.generator_for(0, "prior"),
                          config.likelihood)
        if config.demonstrations:  # checked against the map (one line) before anything is written
            items = demonstration_evidence(config.demonstrations, self.train,
                                           config.trajectory_horizon.moves(self.train), config.temperature)
            prior = prior.observe(items, self.loop.generator_for(0, "demonstrations"))

        if isinstance(self.loop.generator, RandomRollouts):
            # RR's pool is drawn once, by the first proposal: from round 1's generator, as a live session
            # draws it, also when a resume's first proposal is a later round's
            self.loop.generator.candidate_rollouts(prior, MDPBatch.of(self.train), self.loop.generator_for(1, "propose"))
        self._beliefs: list[Belief] = [prior]  # index k: the belief after k answers
        self._records: list[dict] = [self.loop.record(0, prior)]
        self._events = 0
        self._pending: PendingQuery | PendingRound | None = None

    # -- opening ---------------------------------------------------------------------------------------
    @classmethod
    def open(cls, folder: str | Path, config: SessionConfig | None = None) -> "Session":
        """The session in ``folder``: resumed when ``folder`` holds one (``config``, if given, must be the
        same but for ``rounds``, which is then updated), else started with ``config`` in a new or empty
        folder (created with its parents). Replays the log; see :attr:`notices` for a dropped torn line."""
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise CredError(f"--session {folder} exists and is not a folder")
        if config is not None:
            config = replace(config, train_map=SessionConfig.map_key(config.train_map))
        created = not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
        lock_fd = _lock(folder)
        stored = None
        try:
            stored = read_config(folder)  # read under the lock
            if stored is None:
                if config is None:
                    raise CredError(f"{folder} holds no session (no {CONFIG_FILE}): start one with --map and "
                                    "--method")
                if any(p.name != LOCK_FILE for p in folder.iterdir()):
                    raise CredError(f"--session {folder} is not empty and holds no session ({CONFIG_FILE}); "
                                    "choose a new folder")
            elif config is not None:
                for f in fields(SessionConfig):
                    if f.name != "rounds" and getattr(config, f.name) != getattr(stored, f.name):
                        raise CredError(f"the session in {folder} has {f.name} {getattr(stored, f.name)!r}, "
                                        f"not {getattr(config, f.name)!r} (leave the option out to resume it)")
            else:
                config = stored
            session = cls(folder, config, lock_fd)  # loads the map: a bad map fails before anything is written
            if stored != config:  # a new session, or new rounds
                _write_config(folder, config)
        except BaseException:
            os.close(lock_fd)
            if created and stored is None:  # leave no trace of a session that never started
                (folder / LOCK_FILE).unlink(missing_ok=True)
                folder.rmdir()
            raise
        try:
            session._replay()
            session._checkpoint()
        except BaseException:
            session.close()
            raise
        return session

    def close(self) -> None:
        """Release the log and the session's lock."""
        with self._lock:
            for name in ("_log_fd", "_lock_fd"):
                fd = getattr(self, name)
                if fd is not None:
                    os.close(fd)
                    setattr(self, name, None)

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state -----------------------------------------------------------------------------------------
    @property
    def belief(self) -> Belief:
        """The belief after the answers so far."""
        return self._beliefs[-1]

    @property
    def num_answers(self) -> int:
        return len(self._beliefs) - 1

    @property
    def finished(self) -> bool:
        """Whether every round (``config.rounds``) is answered."""
        return self.num_answers >= self.config.rounds

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(self.train.feature_names)

    @property
    def log(self) -> list[dict]:
        """The run log (records of iteration 0 .. :attr:`num_answers`), as ``run.json`` holds it."""
        return list(self._records)

    def belief_summary(self) -> dict:
        """``{"feature_names", "mean", "std", "answers", "rounds"}``: the learned weights (posterior mean
        ``[D]``) and their spread (posterior standard deviation ``[D]``) after ``answers`` answers (rounds
        answered); in a session of batches also ``"questions"``, the pairs those rounds answered."""
        with self._lock:
            b = self.belief
            out = {"feature_names": list(self.feature_names), "mean": b.mean().tolist(), "std": b.std().tolist(),
                   "answers": self.num_answers, "rounds": self.config.rounds}
            if self.batched:
                out["questions"] = sum(len(r["batch"]) for r in self._records[1:])
            return out

    # -- the questions ---------------------------------------------------------------------------------
    @property
    def batched(self) -> bool:
        """Whether a round asks a batch of pairs (``config.batch > 1``: :meth:`current_round`,
        :meth:`submit_round`) rather than one question (:meth:`current_query`, :meth:`submit`)."""
        return self.config.batch > 1

    def current_query(self) -> PendingQuery:
        """The question of the next round, computed once and kept until it is answered or an answer is
        undone (the same question every call, and after a resume)."""
        with self._lock:
            if self.batched:
                raise CredError(f"this session asks {self.config.batch} pairs a round: current_round")
            if self.finished:
                raise CredError(f"all {self.config.rounds} rounds of this session are answered")
            if self._pending is None:
                k = self.num_answers + 1
                t0 = time.perf_counter()
                query = self.loop.propose(self.belief, k)
                if query is None:
                    raise NoQuery(f"round {k}: {self.config.method}'s candidates on {self.train.name} hold no two "
                                  "different routes to ask about; the session stops here (its answers are kept)")
                desc = json.loads(json.dumps(describe_query(query)))  # exactly what the log will hold
                if self._repeats_an_equal_answer(desc):
                    query, desc = self._another_pair(k, query, desc)
                self._pending = PendingQuery(f"{k}-{self._events}", k, query, desc, time.perf_counter() - t0)
            return self._pending

    def _repeats_an_equal_answer(self, desc: dict) -> bool:
        """Whether the described pair ``desc`` is the pair (its two routes, either way round) that the last
        answer called "about equal": a person who found two routes equal learns nothing from seeing them
        again, although the belief may still rate that pair the most informative."""
        last = self._records[-1]
        if last.get("answer") != answer_json(ABOUT_EQUAL) or not last.get("query") or "a" not in desc:
            return False
        q = last["query"]
        if "a" not in q:
            return False
        key = lambda r: json.dumps(r, sort_keys=True)  # noqa: E731
        return {key(q["a"]), key(q["b"])} == {key(desc["a"]), key(desc["b"])}

    def _another_pair(self, k: int, query, desc: dict):
        """The most informative of the generator's other pairs of round ``k`` (the same candidates, the same
        seeds: a resume asks the same), or ``(query, desc)`` when it has none or cannot rank its pairs."""
        try:
            pairs = self.loop.generator.propose_many(self.belief, self.train, self.loop.generator_for(k, "propose"),
                                                     2, at_most=True)
        except CredError:
            return query, desc
        for other in pairs:
            d = json.loads(json.dumps(describe_query(other)))
            if not self._repeats_an_equal_answer(d):
                return other, d
        return query, desc

    def submit(self, answer: Any, query_id: str | None = None) -> dict:
        """Record the answer to the current question, durably, then update the belief: a pair's ``a``,
        ``b``, ``equal``/``=`` or a code; a choice's index (0-based, int) of the route chosen; a ranking's
        list of the routes' indices, best first (:func:`logged_answer`). An answer of another type, or out of
        range, is a one-line :class:`CredError` and nothing is recorded. ``query_id``: the
        :attr:`PendingQuery.id` the answer is for; another id raises :class:`StaleQuery` and nothing is
        recorded. Returns the log record written."""
        logged = logged_answer(self.config, answer)
        with self._lock:
            pending = self.current_query()
            if query_id is not None and query_id != pending.id:
                raise StaleQuery(f"query {query_id} is not the current one ({pending.id}): not counted")
            event = {"event": "answer", "round": pending.round, "answer": logged,
                     "query": pending.description, "time": _now(), "seconds": pending.seconds}
            self._append(event)  # on disk before anything is computed from it
            self._apply(event)
            self._checkpoint()
            return event

    def current_round(self) -> PendingRound:
        """The pairs of the next round (a session of ``config.batch > 1``): the loop's
        :meth:`~credtorch.core.loop.PreferenceLoop.propose_round`, computed once and kept until the round is
        answered or undone (the same pairs every call, and after a resume). :class:`NoQuery` when the
        candidates hold no two different routes; fewer different pairs than the batch are all asked (the
        round's ``note`` says so)."""
        with self._lock:
            if not self.batched:
                raise CredError("this session asks one question a round: current_query")
            if self.finished:
                raise CredError(f"all {self.config.rounds} rounds of this session are answered")
            if self._pending is None:
                k = self.num_answers + 1
                t0 = time.perf_counter()
                queries = self.loop.propose_round(self.belief, k)
                if not queries:
                    raise NoQuery(f"round {k}: {self.config.method}'s candidates on {self.train.name} hold no two "
                                  "different routes to ask about; the session stops here (its answers are kept)")
                seconds = time.perf_counter() - t0
                rid = f"{k}-{self._events}"
                pairs = tuple(PendingQuery(f"{rid}-{j + 1}", k, q, json.loads(json.dumps(describe_query(q))),
                                           seconds, pair=j + 1, pairs=len(queries)) for j, q in enumerate(queries))
                note = None
                if len(queries) < self.config.batch:
                    note = fewer_pairs_note(len(queries), self.config.batch) + ": all of them are asked"
                self._pending = PendingRound(rid, k, pairs, seconds, note)
            return self._pending

    def submit_round(self, answers: Any, query_id: str | None = None) -> dict:
        """Record the answers to the current round's pairs (:meth:`current_round`), one per pair in order,
        each ``a``, ``b``, ``equal``/``=`` or a code, durably as one log record, then update the belief once
        with all of them. A list of another length, or an answer that is not one, is a one-line
        :class:`CredError` and nothing is recorded; ``query_id``: the :attr:`PendingRound.id` the answers
        are for (another raises :class:`StaleQuery`). Returns the log record written."""
        if not isinstance(answers, (list, tuple)):
            raise CredError(f"a round's answers are a list, one per pair, not {answers!r:.40}")
        logged = []
        for j, a in enumerate(answers):
            try:
                logged.append(logged_answer(self.config, a))
            except CredError as e:
                raise CredError(f"answer {j + 1}: {e}") from None
        with self._lock:
            pending = self.current_round()
            if query_id is not None and query_id != pending.id:
                raise StaleQuery(f"round {query_id} is not the current one ({pending.id}): not counted")
            n = len(pending.pairs)
            if len(logged) != n:
                raise CredError(f"round {pending.round} asks {n} pairs: give {n} answers, not {len(logged)}")
            event = {"event": "answer", "round": pending.round, "answers": logged,
                     "queries": [p.description for p in pending.pairs], "time": _now(), "seconds": pending.seconds}
            self._append(event)  # on disk before anything is computed from it
            self._apply(event)
            self._checkpoint()
            return event

    def undo(self) -> bool:
        """Take back the last answer (a log record; in a session of batches, the last whole round); False
        when there is none. The belief is then the one before it, and its question (its round) is asked
        again."""
        with self._lock:
            if self.num_answers == 0:
                return False
            event = {"event": "undo", "round": self.num_answers, "time": _now()}
            self._append(event)
            self._apply(event)
            self._checkpoint()
            return True

    # -- the log ---------------------------------------------------------------------------------------
    def _apply(self, event: dict) -> None:
        """One log record applied to the belief (live or in replay: the same code)."""
        if event["event"] == "answer" and "answers" in event:  # a round of a batch
            k = self.num_answers + 1
            codes = [answer_value(self.config, a) for a in event["answers"]]
            belief, rec = self.loop.learn_round(self.belief, event["queries"], codes, k,
                                                float(event.get("seconds", 0.0)))
            self._beliefs.append(belief)
            self._records.append(rec)
        elif event["event"] == "answer":
            k = self.num_answers + 1
            answer = answer_value(self.config, event["answer"])
            belief = self.loop.learn(self.belief, event["query"], answer, k)
            self._beliefs.append(belief)
            self._records.append(self.loop.record(k, belief, event["query"], answer,
                                                  float(event.get("seconds", 0.0))))
        else:
            self._beliefs.pop()
            self._records.pop()
        self._events += 1
        self._pending = None

    def _append(self, event: dict) -> None:
        """One whole line, one ``write``, then ``fsync`` (and the folder's, when the file is new)."""
        data = (json.dumps(event) + "\n").encode()
        path = self.folder / LOG_FILE
        if self._log_fd is None:
            new = not path.exists()
            self._log_fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            if new:
                _fsync_dir(self.folder)
        view = memoryview(data)
        while view:
            n = os.write(self._log_fd, view)
            view = view[n:]
        os.fsync(self._log_fd)

    def _replay(self) -> None:
        path = self.folder / LOG_FILE
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return
        lines = data.split(b"\n")
        # a file that ends in "\n" splits into [..., b""]; otherwise the last piece is a line cut short
        complete, last = lines[:-1], lines[-1]
        events: list[tuple[int, dict]] = []
        for i, raw in enumerate(complete):
            if not raw.strip():
                continue
            event = self._parse_event(raw)
            if event is None:
                if i == len(complete) - 1 and not last.strip(b"\0 \t\r"):  # the last line is bad: torn
                    self._drop_tail(path, data, sum(len(x) + 1 for x in complete[:i]))
                    break
                raise CredError(f"{path}: line {i + 1} is not a session record; the session cannot be rebuilt "
                                "(the file is left as it is)")
            events.append((i + 1, event))
        else:
            if last and not last.strip(b"\0 \t\r"):  # a tail of zeros or blanks (a power cut): drop it
                self._drop_tail(path, data, len(data) - len(last))
            elif last:
                event = self._parse_event(last)
                if event is None:
                    self._drop_tail(path, data, len(data) - len(last))
                else:  # a whole record whose newline was lost: keep it
                    with open(path, "ab") as f:
                        f.write(b"\n")
                        f.flush()
                        os.fsync(f.fileno())
                    events.append((len(complete) + 1, event))
        for line_no, event in events:
            try:
                self._check_order(event)
                self._apply(event)
            except CredError as e:
                raise CredError(f"{path}: line {line_no}: {e}") from None

    def _drop_tail(self, path: Path, data: bytes, keep: int) -> None:
        with open(path, "r+b") as f:
            f.truncate(keep)
            f.flush()
            os.fsync(f.fileno())
        self.notices.append(f"{path.name}: dropped a torn last line ({len(data) - keep} bytes, a crash while it "
                            "was written); every answer before it is kept")

    def _parse_event(self, raw: bytes) -> dict | None:
        """A log line as a record, or None when it is not one (torn, garbled)."""
        try:
            event = json.loads(raw.decode())
        except (UnicodeDecodeError, ValueError):
            return None
        if not isinstance(event, dict) or not isinstance(event.get("round"), int):
            return None
        if event.get("event") == "undo":
            return event
        if event.get("event") != "answer":
            return None
        c = self.config
        if c.batch > 1:
            answers, queries = event.get("answers"), event.get("queries")
            if not (isinstance(answers, list) and isinstance(queries, list)
                    and 1 <= len(answers) == len(queries) <= c.batch):
                return None
            for a, q in zip(answers, queries):
                if not self._valid_answer(a, q):
                    return None
            return event
        return event if self._valid_answer(event.get("answer"), event.get("query")) else None

    def _valid_answer(self, answer: Any, q: Any) -> bool:
        """Whether ``answer`` to the described query ``q`` reads as one of this session's."""
        c = self.config
        try:
            answer_value(c, answer)
        except CredError:
            return False
        D = self.train.feature_dim
        try:
            if c.query_type == "pair":
                if "routes" in q:
                    return False
                routes = [q["a"], q["b"]]
            else:
                if q["type"] != c.query_type or len(q["routes"]) != c.k:
                    return False
                routes = q["routes"]
            for route in routes:
                f = route["features"]
                if len(f) != D or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in f):
                    return False
                if not isinstance(route["states"], list):
                    return False
            float(q["info_gain"])
        except (KeyError, TypeError, ValueError):
            return False
        return True

    def _check_order(self, event: dict) -> None:
        if event["event"] == "answer" and event["round"] != self.num_answers + 1:
            raise CredError(f"an answer to round {event['round']} after {self.num_answers} answers")
        if event["event"] == "undo" and (self.num_answers == 0 or event["round"] != self.num_answers):
            raise CredError(f"an undo of round {event['round']} after {self.num_answers} answers")

    def _checkpoint(self) -> None:
        """``run.json`` and ``belief_samples.npy`` of the current belief, each written atomically."""

        c = self.config
        # a run's settings as cred run writes them (read back by credtorch.study.spec.read_run_config)
        run = {"config": {**c.spec.to_json(), "true_weights": None, "user": None, "temperature": c.temperature,
                          "session": FORMAT, "demonstrations": routes_json(c.demonstrations),
                          "feature_names": list(self.feature_names)},
               "log": self._records}
        write_atomic(self.folder / RUN_FILE, json.dumps(run, indent=1))
        buf = io.BytesIO()
        np.save(buf, self.belief.samples.numpy(), allow_pickle=False)
        write_atomic(self.folder / SAMPLES_FILE, buf.getvalue())

    # -- showing a question to a person ------------------------------------------------------------------


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _lock(folder: Path) -> int:
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        import fcntl  # lazy: POSIX only
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise CredError(f"the session in {folder} is open in another process (cred ask or cred serve); "
                        "close that one first") from None
    return fd
