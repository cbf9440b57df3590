"""The settings of a run, checked in one place: :class:`RunSettings`.

Every command that runs the preference loop (``cred run``, ``cred experiment``, ``cred ask``, ``cred serve``;
``cred compare-queries`` for the settings it takes) and the Python API build a :class:`RunSettings` from
their options; it checks every value when it is built, one line per bad value (a
:class:`~credtorch.errors.CredError`, exit status 2 from the CLI), with the same message whichever command
gave it, and normalises what has several spellings (the horizon rule, ``k``'s default per query type).
What depends on the domain (which methods and design spaces it offers, the planning model of an
environment's own reward) is checked by :meth:`RunSettings.for_domain`.

The vocabularies stay with what they name (the query forms in :mod:`credtorch.core.types`, the
acquisitions in :mod:`credtorch.queries.acquisition`, the batch rules in :mod:`credtorch.queries.batch`, the
samplers in :mod:`credtorch.belief`, the planning models in :mod:`credtorch.envs.mdp`, the planners in
:mod:`credtorch.learned.registry`, the count bounds in :mod:`credtorch.limits`); this is where a run's
values meet them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from credtorch.errors import CredError

#: The most questions per round: a round's joint information (:func:`credtorch.queries.batch.
#: batch_information`) enumerates every combination of its answers, ``3^b`` with "about equal".
MAX_BATCH = 10


def check_batch(b: int, candidates: int = 0) -> int:
    """``b`` if it is a whole number of questions per round, 1 to :data:`MAX_BATCH`, and (with ``candidates``
    > 0 trajectories per query, ``--candidates``) at most their ``candidates (candidates - 1) / 2`` pairs;
    else a one-line CredError (before anything is written). Every method's default candidates hold more
    pairs (or designed environments) than :data:`MAX_BATCH`."""
    from credtorch.errors import CredError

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
DIVERSE = ("cr", "cred", "cr-walks", "cred-walks")


@dataclass(frozen=True)
class RunSettings:
    """The settings of a run (of every run of an experiment), as the options name them: ``method``
    (``--method``; an experiment's methods are checked one by one), ``model`` (``--model``), ``planner``,
    ``equal_band``, ``design_space`` (``""``: the domain's first), ``horizon`` (a rule of
    :mod:`credtorch.planning.horizon`), ``candidates`` (0: each method's own), ``diversity``,
    ``acquisition``, ``batch``, ``batch_method``, ``query_type``, ``k`` (``None``: 2 for a pair, 3 for a choice
    or a ranking), ``sampler``, ``iterations`` (``--iterations``, a session's ``--rounds``), ``seed``,
    ``user_demonstrations``. Built, it is checked (module docstring); the fields hold the normalised values."""

    method: str = "cr"
    model: str = "route-cost"
    planner: str = "exact"
    equal_band: float = 0.0
    design_space: str = ""
    horizon: str = "2e"
    candidates: int = 0
    diversity: str = "cosine"
    acquisition: str = "mutual_information"
    batch: int = 1
    batch_method: str = "greedy"
    query_type: str = "pair"
    k: int | None = None
    sampler: str = "am"
    iterations: int = 30
    seed: int = 0
    user_demonstrations: int = 0

    def __post_init__(self) -> None:
        from credtorch.belief import check_sampler
        from credtorch.core.types import check_query_form, default_k
        from credtorch.envs.mdp import MODELS
        from credtorch.learned.registry import PLANNERS
        from credtorch.limits import check_count
        from credtorch.planning.horizon import parse_horizon
        from credtorch.queries.acquisition import check_acquisition
        from credtorch.queries.batch import check_batch_method
        from credtorch.queries.counterfactual import DIVERSITY_RULES
        from credtorch.queries.methods import ALL_METHODS

        def put(name: str, value) -> None:
            object.__setattr__(self, name, value)

        if self.method not in ALL_METHODS:
            raise CredError(f"unknown method {self.method!r} (choose from {', '.join(ALL_METHODS)})")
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

    @classmethod
    def from_args(cls, args, **given) -> "RunSettings":
        """The settings of parsed command-line options ``args`` (the attributes the commands share, where
        ``args`` has them), ``given`` taking precedence."""
        names = [f for f in cls.__dataclass_fields__ if f not in given and hasattr(args, f)]
        values = {f: getattr(args, f) for f in names if getattr(args, f) is not None}
        return cls(**values, **given)

    def for_domain(self, domain: str) -> "RunSettings":
        """The settings for a run in ``domain``: the method is one the domain runs, the design space one it
        offers (``""`` for a method that designs nothing, so that its runs are shared by every space), the
        diversity rule ``cosine`` for a method that draws no counterfactual weights, the planning model its
        maps are planned under (:func:`credtorch.queries.methods.planning_model_for`)."""
        from credtorch.queries.methods import DESIGNING, check_design_space, check_methods, planning_model_for

        check_methods(domain, [self.method])
        space = check_design_space(domain, self.design_space)
        return replace(self, design_space=space if self.method in DESIGNING else "",
                       diversity=self.diversity if self.method in DIVERSE else "cosine",
                       model=planning_model_for(domain, self.model))

    def as_dict(self) -> dict:
        return asdict(self)
