"""The settings of a run, checked in one place: :class:`RunSpec`.

A :class:`RunSpec` holds every setting of one run of the preference loop (one simulated user's, or the
template of an experiment's runs): the training map and test maps, the method, the planning model and
planner, the horizon, the candidates, the diversity rule, the acquisition, the sampler, the query type and
``k``, the batch and its method, the design space, the demonstrations, the user and their true weights, the
seed and the budget (iterations). Every command that runs the loop (``cred run``, ``cred experiment``,
``cred compare-queries`` for the settings it takes, ``cred ask``, ``cred serve``) builds one from its
options (:mod:`credtorch.apps.options`), and so does the Python API (``RunSpec(...)``,
:class:`~credtorch.study.experiment.ExperimentSpec`). Built, it checks every value, one line per bad value
(a :class:`~credtorch.errors.CredError`, exit status 2 from the CLI), with the same message whichever command
gave it, and normalises what has several spellings (the horizon rule, ``k``'s default per query type, the
demonstrations' labels). What depends on the domain (which methods and design spaces it offers, the
planning model of an environment's own reward, its default maps) is applied by :meth:`RunSpec.for_domain`,
and what depends on the training map itself (the weights' length, the test maps' features, a horizon the
goal can be reached in, demonstrations that are routes of the map) by :meth:`RunSpec.for_map`. The layers
below take the checked values (the parsed horizon, :attr:`RunSpec.trajectory_horizon`, not its text); the
public functions among them (``make_generator``, ``execute_run``, ``compare_queries``) keep the checks their
direct callers rely on. :meth:`RunSpec.to_json` is run.json's ``config``
(and a stored run's ``spec``); :meth:`RunSpec.from_json` reads it back, older files included
(:data:`SPEC_DEFAULTS`).

The vocabularies stay with what they name (the query forms in :mod:`credtorch.core.types`, the
acquisitions in :mod:`credtorch.queries.acquisition`, the batch rules in :mod:`credtorch.queries.batch`, the
samplers in :mod:`credtorch.belief`, the planning models in :mod:`credtorch.envs.mdp`, the planners in
:mod:`credtorch.learned.registry`, the count bounds in :mod:`credtorch.limits`); this is where a run's
values meet them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import torch

from credtorch.belief import check_sampler
from credtorch.core.demonstrations import canonical_routes, demonstration_trajectories
from credtorch.core.types import check_query_form, default_k
from credtorch.core.users import check_weights
from credtorch.envs.maps import load_environment
from credtorch.envs.mdp import MODELS
from credtorch.errors import CredError
from credtorch.learned.registry import PLANNERS
from credtorch.limits import check_count
from credtorch.planning.horizon import DEFAULT_HORIZON, LEGACY_HORIZON, Horizon, parse_horizon
from credtorch.queries.acquisition import check_acquisition
from credtorch.queries.batch import check_batch_method
from credtorch.queries.counterfactual import DIVERSITY_RULES
from credtorch.queries.methods import (ALL_METHODS, DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, DESIGNING, check_design_space,
                                       check_methods, planning_model_for)

#: The most questions per round: a round's joint information (:func:`credtorch.queries.batch.
#: batch_information`) enumerates every combination of its answers, ``3^b`` with "about equal".
MAX_BATCH = 10


def check_batch(b: int, candidates: int = 0) -> int:
    """``b`` if it is a whole number of questions per round, 1 to :data:`MAX_BATCH`, and (with ``candidates``
    > 0 trajectories per query, ``--candidates``) at most their ``candidates (candidates - 1) / 2`` pairs;
    else a one-line CredError (before anything is written). Every method's default candidates hold more
    pairs (or designed environments) than :data:`MAX_BATCH`."""
    pairs = int(candidates) * (int(candidates) - 1) // 2
    if candidates and not isinstance(b, bool) and int(b) == b and int(b) > pairs:
        raise CredError(f"--batch {b} is larger than the {pairs} pairs of --candidates {candidates}")

    if isinstance(b, bool) or int(b) != b or int(b) < 1:
        raise CredError(f"--batch is the number of questions per round, at least 1, got {b}")
    if int(b) > MAX_BATCH:
        raise CredError(f"--batch {b}: at most {MAX_BATCH} questions per round (a round's joint information "
                        "enumerates every combination of its answers)")
    return int(b)


#: The methods whose counterfactual weights follow ``diversity`` (the others ignore it).
DIVERSE = ("cr", "cred", "cr-walks", "cred-walks", "cr-walks-matched", "cred-walks-matched")


#: Fields added after runs were stored, with the value every older run had: a stored run without them is
#: the same run as a spec with these values (so a rerun still resumes it, and an old run.json still
#: loads). Runs stored before the planning model was a setting planned undiscounted; runs stored before the
#: horizon was a setting rolled out to the planner's bound, ``S - 1`` under ``route-cost``.
SPEC_DEFAULTS = {"model": "undiscounted", "planner": "exact", "equal_band": 0.0, "design_space": "", "horizon": LEGACY_HORIZON,
                 "candidates": 0, "diversity": "cosine", "acquisition": "mutual_information", "batch": 1,
                 "batch_method": "greedy", "query_type": "pair", "k": 2, "demonstrations": [],
                 "sampler": "am", "user_demonstrations": 0}


@dataclass(frozen=True)
class RunSpec:
    """Every setting of a run, as the options name them (module docstring). ``train_map``: a map's name or
    file (``""``: the domain's training map, :meth:`for_domain`); ``true_weights``: the simulated user's
    (``()`` where there is none yet: an experiment's template, whose users come from its seed);
    ``iterations``: the budget, rounds of questions (``--iterations``, a session's ``--rounds``);
    ``test_maps``: the maps the run is evaluated on (``None``: the domain's, :meth:`for_domain`); ``user``:
    the simulated user's number (of the seed's ground truth); ``metric_samples``: belief samples per metric;
    ``model`` (:data:`credtorch.envs.mdp.MODELS`); ``planner`` (:data:`credtorch.learned.registry.PLANNERS`);
    ``equal_band`` (> 0: "about equal" answers); ``design_space`` (``""``: the domain's first; always ``""``
    for a method that designs nothing); ``horizon`` (a rule of :mod:`credtorch.planning.horizon`);
    ``candidates`` (0: each method's own); ``diversity``; ``acquisition``; ``batch`` and ``batch_method``;
    ``query_type`` and ``k`` (``None``: 2 for a pair, 3 for a choice or a ranking); ``demonstrations``
    (routes, each its states' labels, that start the belief); ``sampler``; ``user_demonstrations`` (drawn
    by the simulated user before the first query). Built, it is checked; the fields hold the normalised
    values. The field order is run.json's."""

    method: str = "cr"
    train_map: str = ""
    true_weights: tuple[float, ...] = ()
    iterations: int = 30
    seed: int = 0
    test_maps: tuple[str, ...] | None = ()
    user: int = 0
    metric_samples: int = 100
    model: str = "route-cost"
    planner: str = "exact"
    equal_band: float = 0.0
    design_space: str = ""
    horizon: str = DEFAULT_HORIZON
    candidates: int = 0
    diversity: str = "cosine"
    acquisition: str = "mutual_information"
    batch: int = 1
    batch_method: str = "greedy"
    query_type: str = "pair"
    k: int | None = None
    demonstrations: tuple = ()
    sampler: str = "am"
    user_demonstrations: int = 0

    def __post_init__(self) -> None:
        def put(name: str, value) -> None:
            object.__setattr__(self, name, value)

        if self.method not in ALL_METHODS:
            raise CredError(f"unknown method {self.method!r} (choose from {', '.join(ALL_METHODS)})")
        if not isinstance(self.train_map, str):
            raise CredError(f"the training map is a map's name or file, not {self.train_map!r}")
        if self.test_maps is not None:
            if isinstance(self.test_maps, str) or not all(isinstance(t, str) for t in self.test_maps):
                raise CredError(f"the test maps are a list of maps' names or files, not {self.test_maps!r}")
            put("test_maps", tuple(self.test_maps))
        if self.true_weights:
            put("true_weights", _checked_weights(self.true_weights))
        if self.model not in MODELS:
            raise CredError(f"unknown planning model {self.model!r} (choose from {', '.join(MODELS)})")
        if self.planner not in PLANNERS:
            raise CredError(f"unknown planner {self.planner!r} (choose from {', '.join(PLANNERS)})")
        band = self.equal_band
        if isinstance(band, bool) or not isinstance(band, (int, float)) or not math.isfinite(band) or band < 0:
            raise CredError(f"the equal band must be a finite number >= 0, got {band!r}")
        put("equal_band", float(band))
        if not isinstance(self.design_space, str):
            raise CredError(f"the design space is a name, not {self.design_space!r}")
        put("horizon", parse_horizon(self.horizon).rule)
        put("iterations", check_count("--iterations", self.iterations))
        put("seed", check_count("--seed", self.seed))
        if isinstance(self.user, bool) or not isinstance(self.user, int) or self.user < 0:
            raise CredError(f"the user is a whole number >= 0, got {self.user!r}")
        put("metric_samples", check_count("--samples", self.metric_samples))
        put("user_demonstrations", check_count("--user-demonstrations", self.user_demonstrations))
        if self.candidates != 0:  # 0: each method's own
            put("candidates", check_count("--candidates", self.candidates))
        if self.diversity not in DIVERSITY_RULES:
            raise CredError(f"unknown diversity rule {self.diversity!r} (choose from {', '.join(DIVERSITY_RULES)})")
        query_type, k = check_query_form(self.query_type, default_k(self.query_type) if self.k is None else self.k)
        put("query_type", query_type)
        put("k", k)
        put("acquisition", check_acquisition(self.acquisition, query_type))
        put("batch", check_batch(self.batch, self.candidates))
        put("batch_method", check_batch_method(self.batch_method))
        if query_type != "pair" and self.batch != 1:
            raise CredError(f"--batch asks pairs; a {query_type} is asked one a round (leave --batch out)")
        if self.candidates and k > self.candidates:
            raise CredError(f"--k {k} is more than the {self.candidates} candidate trajectories per query "
                            "(--candidates)")
        put("sampler", check_sampler(self.sampler))
        if not isinstance(self.demonstrations, (list, tuple)) or not all(
                isinstance(r, (list, tuple)) for r in self.demonstrations):
            raise CredError(f"the demonstrations are a list of routes, not {self.demonstrations!r:.60}")
        put("demonstrations", canonical_routes(self.demonstrations))

    @property
    def trajectory_horizon(self) -> Horizon:
        """The horizon rule as the planners take it (:class:`~credtorch.planning.horizon.Horizon`)."""
        return Horizon(self.horizon)

    @classmethod
    def from_args(cls, args, **given) -> "RunSpec":
        """The spec of parsed command-line options ``args`` (its attributes named as the fields, where
        ``args`` has them and they are not ``None``), ``given`` taking precedence."""
        names = [f.name for f in fields(cls) if f.name not in given and hasattr(args, f.name)]
        values = {f: getattr(args, f) for f in names if getattr(args, f) is not None}
        return cls(**values, **given)

    def for_domain(self, domain: str) -> "RunSpec":
        """The spec for a run in ``domain``: the method is one the domain runs, the design space one it
        offers (``""`` for a method that designs nothing, so that its runs are shared by every space), the
        diversity rule ``cosine`` for a method that draws no counterfactual weights, the planning model its
        maps are planned under (:func:`credtorch.queries.methods.planning_model_for`), the domain's training
        map where none is named and its test maps where ``test_maps`` is ``None``."""
        check_methods(domain, [self.method])
        return replace(self, design_space=check_design_space(domain, self.design_space),
                       model=planning_model_for(domain, self.model),
                       train_map=self.train_map or DEFAULT_TRAIN_MAP[domain],
                       test_maps=DEFAULT_TEST_MAPS[domain] if self.test_maps is None else self.test_maps
                       ).for_method(self.method)

    def for_method(self, method: str) -> "RunSpec":
        """The spec of ``method``'s run: its design space only for a method that designs environments (``""``
        for the others, so that their runs are shared by every space), its diversity rule only for a method
        that draws counterfactual weights (``cosine`` for the others). The design space is the one
        :meth:`for_domain` checked."""
        return replace(self, method=method, design_space=self.design_space if method in DESIGNING else "",
                       diversity=self.diversity if method in DIVERSE else "cosine")

    def for_map(self, mdp) -> "RunSpec":
        """The spec for a run on the training map ``mdp`` (compiled under the spec's model): its domain's
        rules (:meth:`for_domain`) and the model ``mdp`` is planned under; a one-line CredError where the
        true weights are not one per feature of the map, a test map has other features, the horizon is
        too short for the map's goal, a demonstration is not a route of the map, or the simulated user
        demonstrates on a map that is run, not compiled (a demonstration's normaliser needs its states)."""
        domain = mdp.meta.get("domain", "gridworld")
        spec = replace(self.for_domain(domain), model=mdp.model.name)
        if spec.true_weights and len(spec.true_weights) != mdp.feature_dim:
            raise CredError(f"the weights need {mdp.feature_dim} components for this map, got "
                            f"{len(spec.true_weights)}")
        for t in spec.test_maps:
            tm = load_environment(t).to_mdp()
            if tm.feature_dim != mdp.feature_dim:
                raise CredError(f"test map {t} has {tm.feature_dim} features, the training map {mdp.feature_dim}")
        moves = spec.trajectory_horizon.moves(mdp)  # a horizon the goal cannot be reached in: one line
        if spec.demonstrations:
            demonstration_trajectories(spec.demonstrations, mdp, moves)
        if spec.user_demonstrations and getattr(mdp, "is_rollout", False):
            raise CredError(f"--user-demonstrations needs a compiled map; {domain}'s training map {spec.train_map} is "
                            "run, not compiled")
        return spec

    def to_json(self) -> dict:
        """The spec as run.json's ``config`` (and a stored run's ``spec``) holds it, in field order."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "RunSpec":
        """The spec of run.json's ``config`` (or a stored run's ``spec``), a file written before a field was
        a setting included (:data:`SPEC_DEFAULTS`); a one-line CredError for one that is not a spec."""
        if not isinstance(data, dict):
            raise CredError(f"a run's settings are a JSON object, not {data!r:.60}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise CredError(f"a run's settings hold no {unknown[0]!r}")
        values = {**SPEC_DEFAULTS, **data}
        for key in ("true_weights", "test_maps"):
            if isinstance(values.get(key), list):
                values[key] = tuple(values[key])
        return cls(**values)


#: What run.json's ``config`` holds beside a :class:`RunSpec`'s fields: a person's session (``cred ask``,
#: ``cred serve``) records its likelihood's temperature, its session format and the map's feature names.
RUN_EXTRAS = ("temperature", "session", "feature_names")


def read_run_config(config) -> tuple[RunSpec, dict]:
    """run.json's ``config`` (written by ``cred run``, ``cred experiment`` or a person's session) as ``(spec,
    extras)``: the :class:`RunSpec` it records (checked, older files included: :meth:`RunSpec.from_json`)
    and its :data:`RUN_EXTRAS`. A session has no true weights (``"true_weights": null``: the spec's ``()``)
    and no simulated user (``"user": null``: 0). A one-line CredError for anything that is not a run's
    settings. A ``null`` training map (a run file that names its features instead) is ``""``."""
    if not isinstance(config, dict):
        raise CredError(f"a run's settings are a JSON object, not {config!r:.60}")
    extras = {k: config[k] for k in RUN_EXTRAS if k in config}
    values = {k: v for k, v in config.items() if k not in RUN_EXTRAS}
    for key, none in (("true_weights", ()), ("user", 0), ("train_map", "")):
        if key in values and values[key] is None:
            values[key] = none
    return RunSpec.from_json(values), extras


def _checked_weights(w) -> tuple[float, ...]:
    """``w`` as a tuple if its numbers are finite and ``||w|| <= 1`` (:func:`credtorch.core.users.check_weights`;
    their number is checked against the map by :meth:`RunSpec.for_map`), else a one-line CredError."""
    if isinstance(w, str) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in w):
        raise CredError(f"the weights must be numbers, got {w!r:.60}")
    values = tuple(w)
    check_weights(torch.tensor([float(x) for x in values], dtype=torch.float64), len(values))
    return values
