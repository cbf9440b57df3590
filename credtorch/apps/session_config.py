"""A session's configuration, its folder's files, its command-line options (``cred ask``, ``cred serve``)
and how answers are spelt: what :class:`~credtorch.apps.session.Session` opens a folder with."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from credtorch.apps import options
from credtorch.apps.options import run_spec
from credtorch.belief.evidence import check_answer, check_ranking
from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.core.loop import answer_json
from credtorch.core.types import route_letter
from credtorch.envs.maps import BUNDLED
from credtorch.errors import CredError
from credtorch.limits import check_count
from credtorch.planning.horizon import DEFAULT_HORIZON, LEGACY_HORIZON, Horizon
from credtorch.queries.methods import METHODS
from credtorch.safeio import write_atomic
from credtorch.study.spec import MAX_BATCH, RunSpec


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
MAX_SESSION_BATCH = MAX_BATCH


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
        if not isinstance(self.rounds, int) or isinstance(self.rounds, bool) or self.rounds < 1:
            raise CredError(f"--rounds must be a whole number of at least 1, got {self.rounds!r}")
        v = self.temperature
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise CredError(f"the temperature must be a positive finite number, got {v!r}")
        # the settings a session shares with every run, checked and normalised where every command's are
        spec = RunSpec(method=self.method, train_map=self.train_map, iterations=self.rounds, seed=self.seed,
                       model=self.model, equal_band=self.equal_band, horizon=self.horizon, batch=self.batch,
                       batch_method=self.batch_method, query_type=self.query_type, k=self.k,
                       demonstrations=self.demonstrations, sampler=self.sampler)
        object.__setattr__(self, "horizon", spec.horizon)
        object.__setattr__(self, "demonstrations", spec.demonstrations)
        object.__setattr__(self, "_spec", spec)

        if self.method not in METHODS:  # the extra methods are for simulated users' studies
            raise CredError(f"a session asks the queries of {', '.join(METHODS)}, not {self.method}")

    @property
    def spec(self) -> RunSpec:
        """The session's settings as every run's (:class:`~credtorch.study.spec.RunSpec`: ``rounds`` its
        ``iterations``; no true weights), checked when the configuration was made."""
        return self._spec

    @property
    def trajectory_horizon(self) -> Horizon:
        """The horizon rule as the planners take it (:class:`~credtorch.planning.horizon.Horizon`)."""
        return self.spec.trajectory_horizon

    @property
    def likelihood(self) -> BoltzmannLikelihood:
        return BoltzmannLikelihood(float(self.temperature), delta=float(self.equal_band))

    @staticmethod
    def map_key(map_arg: str) -> str:
        """How a session names its map: a bundled name as it is, a file as an absolute path (so that a
        resume from another folder finds it)."""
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


# -- the session's options (cred ask, cred serve) ------------------------------------------------
def session_config(args) -> SessionConfig:
    """The configuration ``cred ask`` / ``cred serve`` open ``--session`` with: a new session's from
    ``--map``, ``--method``, ``--seed``, ``--rounds``, ``--equal-band``, ``--batch``, ...; a stored one's, where a given option
    must agree with it (``--rounds`` sets a new total). Every given value is checked first, as every
    command checks it (:func:`credtorch.apps.options.run_spec`)."""
    folder = Path(args.session)
    stored = read_config(folder)
    spec = run_spec(args)  # the given values, checked and normalised (the others: the RunSpec's defaults)
    if stored is None:
        if args.map is None or args.method is None:
            raise CredError(f"{folder} holds no session yet: start one with --map and --method")
        return SessionConfig(args.map, args.method, spec.seed, DEFAULT_ROUNDS if args.rounds is None else args.rounds,
                             DEFAULT_EQUAL_BAND if args.equal_band is None else args.equal_band,
                             horizon=spec.horizon, query_type=spec.query_type, k=spec.k,
                             demonstrations=spec.demonstrations, batch=spec.batch, batch_method=spec.batch_method,
                             sampler=spec.sampler)
    if args.demonstrations is not None and spec.demonstrations != stored.demonstrations:
        had = f"{len(stored.demonstrations)} other" if stored.demonstrations else "no"
        raise CredError(f"the session in {folder} was started with {had} demonstrations, not those of "
                        f"{args.demonstrations}: leave --demonstrations out to resume it")
    given = {"train_map": None if args.map is None else SessionConfig.map_key(args.map), "method": args.method,
             "seed": args.seed, "equal_band": args.equal_band,
             "horizon": None if args.horizon is None else spec.horizon,
             "query_type": args.query_type, "k": args.k, "batch": args.batch, "batch_method": args.batch_method,
             "sampler": args.sampler}
    flags = {"train_map": "--map", "method": "--method", "seed": "--seed", "equal_band": "--equal-band",
             "horizon": "--horizon", "query_type": "--query-type", "k": "--k", "batch": "--batch",
             "batch_method": "--batch-method", "sampler": "--sampler"}
    for key, value in given.items():
        if value is not None and value != getattr(stored, key):
            raise CredError(f"the session in {folder} was started with {flags[key]} {getattr(stored, key)}, "
                            f"not {value}: leave {flags[key]} out to resume it")
    return stored if args.rounds is None else replace(stored, rounds=args.rounds)


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _rounds(text: str) -> int:
    try:
        return check_count("--rounds", _non_negative_int(text))
    except CredError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_session_arguments(p) -> None:
    """The options ``cred ask`` and ``cred serve`` share: the session folder and a new session's settings
    (each defined once for every command, :mod:`credtorch.apps.options`)."""
    p.add_argument("--session", required=True, metavar="DIR", help="the session folder (new, or one to resume)")
    options.map_argument(p, session=True)
    options.method_argument(p, session=True)
    p.add_argument("--rounds", type=_rounds, help=f"answers to give (default {DEFAULT_ROUNDS}; on a resume: "
                                                        "a new total)")
    options.seed_argument(p, session=True)
    options.equal_band_argument(p, session_default=DEFAULT_EQUAL_BAND)
    options.query_type_arguments(p, session=True)
    options.demonstrations_argument(p, session=True)
    options.batch_arguments(p, session=True)
    options.sampler_argument(p, session=True)
    options.horizon_argument(p, session=True)
