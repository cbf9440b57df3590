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
    the picture of round ``NNN``'s routes (:meth:`Session.save_picture`); ``query_NNN_J.png``: of pair ``J``
    of a round of a batch.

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
from dataclasses import asdict, dataclass, fields, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from credtorch.belief.belief import Belief, prior_for
from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.core.demonstrations import read_demonstrations, routes_json
from credtorch.core.loop import LoopConfig, PreferenceLoop, RoundSeeds, answer_json, describe_query
from credtorch.core.types import Query, default_k, route_letter
from credtorch.errors import CredError
from credtorch.planning.horizon import DEFAULT_HORIZON, LEGACY_HORIZON, parse_horizon
from credtorch.safeio import fsync_folder, write_atomic

FORMAT = "credtorch-session/1"
CONFIG_FILE, LOG_FILE, RUN_FILE, SAMPLES_FILE, LOCK_FILE = (
    "session.json", "answers.jsonl", "run.json", "belief_samples.npy", ".lock")
#: Answers as the log spells them, and their codes ``I`` (:mod:`credtorch.belief.likelihood`).
ANSWER_CODES: dict[str, int] = {"a": PREFER_A, "b": PREFER_B, "equal": ABOUT_EQUAL}
ANSWER_WORDS: dict[int, str] = {v: k for k, v in ANSWER_CODES.items()}
#: The weak-preference threshold of a person's session, in reward units: with two equally good routes the
#: model says "about equal" with probability ``tanh(1/2) = 0.46`` (``tau = 1``), and a strict answer says the
#: preferred route is better by about one unit of reward (e.g. two cells of a terrain weighted 0.5).
DEFAULT_EQUAL_BAND = 1.0
#: Rounds of a session unless told otherwise: the paper's 30 queries.
DEFAULT_ROUNDS = 30
#: The most pairs a session's round asks (``--batch``): ``cred run``'s limit.
MAX_SESSION_BATCH = 10
#: Units of the features as a person reads them: grid features count entered cells; street features,
#: multiplied back by the map's ``feature_scale`` (:mod:`credtorch.envs.street`), are metres and seconds.
STREET_UNITS = {"length": "m", "travel_time": "s", "ascent": "m"}


# -- configuration --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SessionConfig:
    """What a session is; fixed when it starts (only ``rounds`` may change on a resume).

    ``train_map``: a bundled map's name or an absolute path to a map file; ``method``: one of
    :data:`credtorch.queries.methods.METHODS`; ``seed`` (>= 0): of :class:`~credtorch.core.loop.RoundSeeds`; ``rounds``:
    answers to ask for; ``equal_band``: ``delta`` of the weak-preference likelihood (0: "about equal" is
    not accepted); ``temperature``: ``tau`` of the likelihood; ``model``: the planning model; ``horizon``:
    the trajectory horizon rule of the routes shown (:mod:`credtorch.planning.horizon`; a session stored
    before it was a setting has ``S-1``, the rule its routes were made with); ``query_type`` and ``k``: what
    each question asks (:class:`~credtorch.core.types.Query`: a ``"pair"``, ``k = 2``, as every session
    stored before they were settings; a ``"choice"`` of one of ``k`` routes; a ``"ranking"`` of ``k`` routes,
    best first); ``demonstrations``: routes (each its states' labels, :mod:`credtorch.core.demonstrations`)
    that start the belief before the first question, each as a demonstration (none in a session stored
    before they were a setting); ``batch`` and ``batch_method``: the pairs asked per round, ``1..``
    :data:`MAX_SESSION_BATCH`, all answered before one belief update, and the rule that picks them among the
    method's candidates (:data:`credtorch.queries.batch.BATCH_METHODS`; as ``cred run --batch``); a batch
    asks pairs only (a session stored before it was a setting asks one question a round, ``batch`` 1);
    ``sampler``: the belief's (:data:`credtorch.belief.SAMPLERS`; ``"am"`` in a session stored before it was
    a setting).
    """

    train_map: str
    method: str
    seed: int = 0
    rounds: int = DEFAULT_ROUNDS
    equal_band: float = DEFAULT_EQUAL_BAND
    temperature: float = 1.0
    model: str = "route-cost"
    horizon: str = DEFAULT_HORIZON
    query_type: str = "pair"
    k: int = 2
    demonstrations: tuple = ()
    batch: int = 1
    batch_method: str = "greedy"
    sampler: str = "am"

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", parse_horizon(self.horizon).rule)
        from credtorch.core.demonstrations import canonical_routes

        if not isinstance(self.demonstrations, (list, tuple)) or not all(
                isinstance(r, (list, tuple)) for r in self.demonstrations):
            raise CredError(f"the demonstrations are a list of routes, not {self.demonstrations!r:.60}")
        object.__setattr__(self, "demonstrations", canonical_routes(self.demonstrations))
        from credtorch.core.types import check_query_form

        check_query_form(self.query_type, self.k)
        from credtorch.envs.mdp import MODELS
        from credtorch.queries.methods import METHODS

        if self.method not in METHODS:
            raise CredError(f"unknown method {self.method!r} (choose from {', '.join(METHODS)})")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise CredError(f"the seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.rounds, int) or isinstance(self.rounds, bool) or self.rounds < 1:
            raise CredError(f"the rounds must be a positive integer, got {self.rounds!r}")
        for name in ("equal_band", "temperature"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CredError(f"{name} must be a finite number, got {v!r}")
        if self.equal_band < 0:
            raise CredError(f"the equal band must be >= 0, got {self.equal_band}")
        if self.temperature <= 0:
            raise CredError(f"the temperature must be positive, got {self.temperature}")
        if self.model not in MODELS:
            raise CredError(f"unknown planning model {self.model!r} (choose from {', '.join(MODELS)})")
        from credtorch.queries.batch import check_batch_method

        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or not 1 <= self.batch <= MAX_SESSION_BATCH:
            raise CredError(f"--batch is the number of pairs asked per round, 1 to {MAX_SESSION_BATCH}, not "
                            f"{self.batch!r}")
        if self.batch != 1 and self.query_type != "pair":
            raise CredError(f"--batch {self.batch} asks pairs; a {self.query_type} is asked one a round (leave "
                            "--batch out, or --query-type)")
        check_batch_method(self.batch_method)
        from credtorch.belief import check_sampler

        check_sampler(self.sampler)

    @property
    def likelihood(self) -> BoltzmannLikelihood:
        return BoltzmannLikelihood(float(self.temperature), delta=float(self.equal_band))

    @staticmethod
    def map_key(map_arg: str) -> str:
        """How a session names its map: a bundled name as it is, a file as an absolute path (so that a
        resume from another folder finds it)."""
        from credtorch.envs.maps import BUNDLED

        return map_arg if map_arg in BUNDLED else str(Path(map_arg).expanduser().resolve())


def read_config(folder: str | Path) -> SessionConfig | None:
    """The configuration of the session in ``folder``, or None when there is none yet."""
    path = Path(folder) / CONFIG_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise CredError(f"{path}: unreadable session file ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("config"), dict):
        raise CredError(f"{path}: not a session file of cred ask (format {FORMAT})")
    known = {f.name for f in fields(SessionConfig)}
    cfg = {"horizon": LEGACY_HORIZON, **data["config"]}
    try:
        return SessionConfig(**{k: v for k, v in cfg.items() if k in known})
    except TypeError as e:
        raise CredError(f"{path}: incomplete session configuration ({e})") from None


def _write_config(folder: Path, config: SessionConfig) -> None:

    write_atomic(folder / CONFIG_FILE, json.dumps({"format": FORMAT, "config": asdict(config)}, indent=1))


def _fsync_dir(folder: Path) -> None:
    fsync_folder(folder)


def parse_answer(text: Any) -> int:
    """An answer as people and the web page give it: ``a``, ``b``, ``=``/``equal`` (case and spaces
    ignored), or a code +1, -1, 0. Returns the code; anything else is a :class:`CredError`."""
    if isinstance(text, str):
        word = text.strip().lower()
        if word == "=":
            word = "equal"
        if word in ANSWER_CODES:
            return ANSWER_CODES[word]
    elif isinstance(text, int) and not isinstance(text, bool) and text in ANSWER_WORDS:
        return int(text)
    raise CredError(f"an answer is 'a', 'b' or 'equal' ('='), not {text!r}")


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
        from credtorch.envs import load_environment
        from credtorch.queries.methods import make_generator

        self.folder = folder
        self.config = config
        self.notices: list[str] = []
        self._lock = threading.RLock()
        self._lock_fd = lock_fd
        self._log_fd: int | None = None
        self.env = load_environment(config.train_map)
        self.train = self.env.to_mdp().with_model(config.model)
        domain = self.train.meta.get("domain", "gridworld")
        parse_horizon(config.horizon).moves(self.train)  # a horizon the goal cannot be reached in: one line
        self.loop = PreferenceLoop(make_generator(config.method, domain, self.env, horizon=config.horizon,
                                                  query_type=config.query_type, k=config.k), self.train,
                                   RoundSeeds(config.seed), LoopConfig(config.rounds, batch=config.batch,
                                                                       batch_method=config.batch_method))
        prior = prior_for(config.sampler, self.train.feature_dim, self.loop.generator_for(0, "prior"),
                          config.likelihood)
        if config.demonstrations:  # checked against the map (one line) before anything is written
            from credtorch.core.demonstrations import demonstration_evidence

            items = demonstration_evidence(config.demonstrations, self.train,
                                           parse_horizon(config.horizon).moves(self.train), config.temperature)
            prior = prior.observe(items, self.loop.generator_for(0, "demonstrations"))
        from credtorch.envs.mdp import MDPBatch
        from credtorch.queries.random_rollouts import RandomRollouts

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
                    from credtorch.core.loop import fewer_pairs_note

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
        run = {"config": {"method": c.method, "train_map": c.train_map, "true_weights": None,
                          "iterations": c.rounds, "seed": c.seed, "test_maps": [], "user": None,
                          "metric_samples": LoopConfig().metric_samples, "model": c.model,
                          "equal_band": c.equal_band, "temperature": c.temperature, "session": FORMAT,
                          "horizon": c.horizon, "query_type": c.query_type, "k": c.k, "batch": c.batch,
                          "batch_method": c.batch_method, "sampler": c.sampler,
                          "demonstrations": routes_json(c.demonstrations),
                          "feature_names": list(self.feature_names)},
               "log": self._records}
        write_atomic(self.folder / RUN_FILE, json.dumps(run, indent=1))
        buf = io.BytesIO()
        np.save(buf, self.belief.samples.numpy(), allow_pickle=False)
        write_atomic(self.folder / SAMPLES_FILE, buf.getvalue())

    # -- showing a question to a person ------------------------------------------------------------------
    def picture_path(self, round_: int, pair: int = 0) -> Path:
        """The picture of round ``round_``'s question, ``query_NNN.png``; of its pair ``j`` in a round of a
        batch, ``query_NNN_J.png``."""
        return self.folder / (f"query_{round_:03d}_{pair}.png" if pair else f"query_{round_:03d}.png")

    def present_round(self, pending: PendingRound) -> dict:
        """A round of a batch as a person reads it: ``{"id", "round", "rounds", "type": "pair", "batch",
        "note", "pairs"}``, ``pairs`` each pair as :meth:`present` shows a question (with its own ``id`` and
        ``picture``, and ``pair``, its place ``1..``), ``batch`` the session's batch, ``note`` None or the
        line saying the candidates held fewer different pairs (:attr:`PendingRound.note`)."""
        return {"id": pending.id, "round": pending.round, "rounds": self.config.rounds, "type": "pair",
                "batch": self.config.batch, "note": pending.note,
                "pairs": [{**self.present(p), "pair": p.pair} for p in pending.pairs]}

    def present(self, pending: PendingQuery) -> dict:
        """The question as a person reads it: ``{"id", "round", "rounds", "map", "designed", "type", "k",
        "picture"}`` and its routes, each ``{"states", "moves", "reached_goal", "features": [{"name",
        "value", "unit"}]}`` in the units of the map (street features multiplied back by its
        ``feature_scale``): a pair's as ``"a"`` and ``"b"``; a choice's or ranking's as ``"routes"``, a list
        of ``k`` (each also with its ``"label"``, ``A``, ``B``, ``C``, ...). ``picture``: its file name."""
        mdp = pending.query.env
        units, scale = _display_units(mdp)
        out: dict[str, Any] = {"id": pending.id, "round": pending.round, "rounds": self.config.rounds,
                               "map": mdp.name, "designed": mdp is not self.train,
                               "type": self.config.query_type, "k": pending.query.k,
                               "picture": self.picture_path(pending.round, pending.pair).name}

        def shown(route: dict) -> dict:
            return {"states": route["states"], "moves": len(route["states"]) - 1,
                    "reached_goal": route["reached_goal"],
                    "features": [{"name": n, "value": v * s, "unit": u} for n, v, s, u in
                                 zip(mdp.feature_names, route["features"], scale, units)]}

        if "routes" in pending.description:
            out["routes"] = [{"label": route_letter(i), **shown(r)}
                             for i, r in enumerate(pending.description["routes"])]
        else:
            for side in ("a", "b"):
                out[side] = shown(pending.description[side])
        return out

    def save_picture(self, pending: PendingQuery) -> Path:
        """Draw the routes of ``pending`` on their map (:func:`credtorch.apps.viz.map_figure`: route ``k`` in
        colour ``k`` of :data:`~credtorch.apps.viz.ROUTE_COLOURS`, the legend naming each route, ``route A:
        ...``, with its features) to ``query_NNN.png``, atomically; returns the path."""
        import matplotlib.pyplot as plt

        from credtorch.apps.viz import map_figure

        q = pending.query
        shown = self.present(pending)
        routes = shown_routes(shown)
        labels = [f"route {route_letter(i)}: " + route_text(r) for i, r in enumerate(routes)]
        ask = {"pair": "which route do you prefer?", "choice": "which route is best?",
               "ranking": "order the routes, best first"}[self.config.query_type]
        where = f"round {pending.round}" + (f", pair {pending.pair} of {pending.pairs}" if pending.pair else "")
        title = f"{where}: {ask}" + (f" (designed map {q.env.name})" if shown["designed"] else "")
        fig = map_figure(_environment_of(q.env, self.env, self.train), q.env, [r.states for r in q.routes],
                         labels, title)
        buf = io.BytesIO()
        try:
            fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        finally:
            plt.close(fig)
        path = self.picture_path(pending.round, pending.pair)
        write_atomic(path, buf.getvalue())
        return path


def shown_routes(shown: dict) -> list[dict]:
    """The routes of a presented question (:meth:`Session.present`), in order: a pair's ``[a, b]``."""
    return shown["routes"] if "routes" in shown else [shown["a"], shown["b"]]


def logged_answer(config: SessionConfig, answer: Any):
    """An answer to a question of ``config``'s type, as the log records it: a pair's word (``"a"``,
    ``"b"``, ``"equal"``; from :func:`parse_answer`), a choice's index ``0..k-1`` (int), a ranking's
    indices, best first (a list, each route once). A one-line :class:`CredError` for an answer of another
    type, out of range, a ranking that repeats or omits a route, or "about equal" where the equal band is 0."""
    if config.query_type == "pair":
        if isinstance(answer, (list, tuple)) or (isinstance(answer, int) and answer not in ANSWER_WORDS):
            raise CredError(f"this session asks pairs: an answer is 'a', 'b' or 'equal' ('='), not {answer!r}")
        code = parse_answer(answer)
        if code == ABOUT_EQUAL and not config.likelihood.allows_equal:
            raise CredError("'about equal' answers are off in this session (its equal band is 0)")
        return ANSWER_WORDS[code]
    from credtorch.belief.evidence import check_answer
    from credtorch.core.loop import answer_json

    try:
        return answer_json(check_answer(config.query_type, config.k, answer))
    except CredError as e:
        raise CredError(f"this session asks a {config.query_type} of {config.k} routes: {e}") from None


def answer_value(config: SessionConfig, logged: Any):
    """A logged answer (:func:`logged_answer`) as the loop takes it
    (:meth:`~credtorch.core.loop.PreferenceLoop.learn`): a pair's code ``+1``/``-1``/``0``, a choice's
    index, a ranking's tuple; a one-line :class:`CredError` for one that is not an answer of this session."""
    if config.query_type == "pair":
        if not isinstance(logged, str) or logged not in ANSWER_CODES:
            raise CredError(f"a pair's logged answer is 'a', 'b' or 'equal', not {logged!r}")
        return ANSWER_CODES[logged]
    from credtorch.belief.evidence import check_answer

    return check_answer(config.query_type, config.k, logged)


def parse_typed_answer(text: str, query_type: str, k: int):
    """An answer to a choice or a ranking as a person types it: routes named by number (``1``..``k``) or
    letter (``a``..), case and spaces ignored, separated by spaces or commas; a choice names one route, a
    ranking every route once, best first (``"2 1 3"``, ``"b a c"``, ``"bac"``). Returns the answer as
    :meth:`Session.submit` takes it (0-based: an index, or a list); a one-line :class:`CredError`
    otherwise."""
    words = text.replace(",", " ").split()
    if len(words) == 1 and words[0].isalpha() and len(words[0]) > 1:
        words = list(words[0])  # "bac"
    last = route_letter(k - 1).lower()
    picked = []
    for w in words:
        w = w.lower()
        if w.isdigit() and 1 <= int(w) <= k:
            picked.append(int(w) - 1)
        elif len(w) == 1 and "a" <= w <= last:
            picked.append(ord(w) - ord("a"))
        else:
            raise CredError(f"{w!r} names no route: name a route by its number 1..{k} or its letter a..{last}")
    if query_type == "choice":
        if len(picked) != 1:
            raise CredError(f"name the one best route (1..{k} or a..{last}), not {len(picked)}")
        return picked[0]
    from credtorch.belief.evidence import check_ranking

    if not picked:
        raise CredError(f"name every route once, best first (e.g. {' '.join(str(i + 1) for i in range(k))})")
    try:
        return list(check_ranking(picked, k))
    except CredError:
        r = [x + 1 for x in picked]
        repeated = sorted({x for x in r if r.count(x) > 1})
        missing = sorted(set(range(1, k + 1)) - set(r))
        why = f"repeats route {repeated[0]}" if repeated else f"omits route {missing[0]}"
        raise CredError(f"a ranking names each of the {k} routes once, best first; {' '.join(map(str, r))} "
                        f"{why}") from None


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _lock(folder: Path) -> int:
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise CredError(f"the session in {folder} is open in another process (cred ask or cred serve); "
                        "close that one first") from None
    return fd


def _display_units(mdp) -> tuple[list[str], list[float]]:
    """Per feature: its unit and the factor to it (the map's ``feature_scale``). Grid features count cells;
    street features are metres, seconds and metres of ascent, on the real maps and on the synthetic
    networks (``street_3x3`` and designed ones, whose streets are given in those units:
    :class:`~credtorch.envs.street.StreetGrid`)."""
    D = mdp.feature_dim
    if mdp.meta.get("domain") == "gridworld":
        return ["cells"] * D, [1.0] * D
    scale = [float(s) for s in mdp.meta.get("feature_scale", [1.0] * D)]
    return [STREET_UNITS.get(n, "") for n in mdp.feature_names], scale


def _environment_of(mdp, train_env, train_mdp):
    """The environment to draw a query's MDP on: the training map, or a designed grid / street network
    rebuilt from the MDP's own description."""
    from credtorch.envs.gridworld import GridWorld
    from credtorch.envs.street import StreetGrid

    if mdp is train_mdp:
        return train_env
    if mdp.meta.get("domain") == "gridworld":
        labels = mdp.state_labels
        return GridWorld(mdp.name, np.asarray(mdp.meta["terrain"]), tuple(labels[mdp.start]), tuple(labels[mdp.goal]))
    if "street_params" in mdp.meta:
        return StreetGrid(mdp.name, np.asarray(mdp.meta["street_params"]))
    return train_env


def route_text(route: dict) -> str:
    """A presented route (:meth:`Session.present`) in one line: its features with names and units."""
    parts = []
    for f in route["features"]:
        unit = "" if not f["unit"] else " cell" if f["unit"] == "cells" and f["value"] == 1 else f" {f['unit']}"
        parts.append(f"{f['name'].replace('_', ' ')} {f['value']:.4g}{unit}")
    return ", ".join(parts)


# -- the session's options (cred ask, cred serve) ------------------------------------------------
def session_config(args) -> SessionConfig:
    """The configuration ``cred ask`` / ``cred serve`` open ``--session`` with: a new session's from
    ``--map``, ``--method``, ``--seed``, ``--rounds``, ``--equal-band``, ``--batch``, ...; a stored one's, where a given option
    must agree with it (``--rounds`` sets a new total)."""
    folder = Path(args.session)
    stored = read_config(folder)
    if stored is None:
        if args.map is None or args.method is None:
            raise CredError(f"{folder} holds no session yet: start one with --map and --method")
        query_type = "pair" if args.query_type is None else args.query_type
        demos = () if args.demonstrations is None else read_demonstrations(args.demonstrations)
        return SessionConfig(args.map, args.method, 0 if args.seed is None else args.seed,
                             DEFAULT_ROUNDS if args.rounds is None else args.rounds,
                             DEFAULT_EQUAL_BAND if args.equal_band is None else args.equal_band,
                             horizon=DEFAULT_HORIZON if args.horizon is None else args.horizon,
                             query_type=query_type, k=default_k(query_type) if args.k is None else args.k,
                             demonstrations=demos, batch=1 if args.batch is None else args.batch,
                             batch_method="greedy" if args.batch_method is None else args.batch_method,
                             sampler="am" if args.sampler is None else args.sampler)
    if args.demonstrations is not None and read_demonstrations(args.demonstrations) != stored.demonstrations:
        had = f"{len(stored.demonstrations)} other" if stored.demonstrations else "no"
        raise CredError(f"the session in {folder} was started with {had} demonstrations, not those of "
                        f"{args.demonstrations}: leave --demonstrations out to resume it")
    given = {"train_map": None if args.map is None else SessionConfig.map_key(args.map), "method": args.method,
             "seed": args.seed, "equal_band": args.equal_band,
             "horizon": None if args.horizon is None else parse_horizon(args.horizon).rule,
             "query_type": args.query_type, "k": args.k, "batch": args.batch, "batch_method": args.batch_method,
             "sampler": args.sampler}
    options = {"train_map": "--map", "method": "--method", "seed": "--seed", "equal_band": "--equal-band",
               "horizon": "--horizon", "query_type": "--query-type", "k": "--k", "batch": "--batch",
               "batch_method": "--batch-method", "sampler": "--sampler"}
    for key, value in given.items():
        if value is not None and value != getattr(stored, key):
            raise CredError(f"the session in {folder} was started with {options[key]} {getattr(stored, key)}, "
                            f"not {value}: leave {options[key]} out to resume it")
    return stored if args.rounds is None else replace(stored, rounds=args.rounds)


def _non_negative_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _rounds(text: str) -> int:
    import argparse

    from credtorch.limits import check_count

    try:
        return check_count("--rounds", _non_negative_int(text))
    except CredError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _seed(text: str) -> int:
    import argparse

    from credtorch.limits import check_count

    try:
        return check_count("--seed", _non_negative_int(text))
    except CredError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _band(text: str) -> float:
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def add_session_arguments(p) -> None:
    """The options ``cred ask`` and ``cred serve`` share: the session folder and a new session's settings."""
    p.add_argument("--session", required=True, metavar="DIR", help="the session folder (new, or one to resume)")
    p.add_argument("--map", help="training map of a new session: a bundled map's name (cred maps list) or a map "
                                 "file (.json grid, .graphml street)")
    p.add_argument("--method", help="query method of a new session: rr, mbp, mbp-ed, cr or cred")
    p.add_argument("--rounds", type=_rounds, help=f"answers to give (default {DEFAULT_ROUNDS}; on a resume: "
                                                        "a new total)")
    p.add_argument("--seed", type=_seed, help="seed of the session's queries and belief (default 0)")
    p.add_argument("--equal-band", type=_band, metavar="DELTA",
                   help=f"weak-preference threshold: how much better (in reward) a route must be not to be "
                        f"'about equal' (default {DEFAULT_EQUAL_BAND}; 0 turns '=' off)")
    from credtorch.core.types import MAX_QUERY_OPTIONS, QUERY_TYPES

    p.add_argument("--query-type", metavar="TYPE",
                   help="what each question of a new session asks: " + ", ".join(QUERY_TYPES) + " (default pair: "
                        "route A or route B?; choice: which of K routes is best; ranking: order K routes, best "
                        "first)")
    p.add_argument("--k", type=int, metavar="K",
                   help=f"the routes each question of a new session shows: 2 for a pair, 2..{MAX_QUERY_OPTIONS} "
                        "for a choice or a ranking (default 2 for a pair, 3 for those)")
    p.add_argument("--demonstrations", metavar="FILE",
                   help="routes that start a new session's belief before the first question, each as a "
                        "demonstration: a JSON list of routes, each its list of states ([row, col] on a grid, "
                        "node ids on a street map; or an object with \"states\", as cred plan --json prints)")
    from credtorch.queries.batch import BATCH_METHODS

    p.add_argument("--batch", type=int, metavar="B",
                   help=f"pairs each round of a new session asks (1..{MAX_SESSION_BATCH}, default 1), all answered "
                        "before one update of the belief (as cred run --batch); pairs only; --rounds counts rounds")
    p.add_argument("--batch-method", metavar="NAME",
                   help="how a new session's round picks its pairs among the method's candidates: "
                        + ", ".join(BATCH_METHODS) + " (default greedy: the B best; docs/queries.md)")
    from credtorch.belief import SAMPLERS

    p.add_argument("--sampler", metavar="NAME",
                   help="how a new session's belief is sampled after each answer: " + ", ".join(SAMPLERS)
                        + " (default am, adaptive Metropolis; smc reweights 5,000 particles by the new answer "
                        "alone: much faster after --demonstrations)")
    p.add_argument("--horizon", metavar="RULE",
                   help=f"the most moves of a route shown, for a new session: 2e (default: twice the goal "
                        f"eccentricity), shortest, S-1 or a number of moves")
