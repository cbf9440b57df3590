"""The five query-generation methods of the paper by name, for both domains.

``make_generator("cred", "gridworld")`` builds the method with its documented defaults; a registry of
factories, one per method, keeps the choice in one place.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs import load_environment, registry
from credtorch.envs.design_space import DesignSpace, StreetDesignSpace
from credtorch.envs.gridworld import GridWorld
from credtorch.envs.mo_rollout import PREFIX, ROLLOUT_ENVS
from credtorch.envs.registry import DomainTable
from credtorch.errors import CredError
from credtorch.learned.planners import CHECKED_PLANNER_VERSION, LEARNED_PLANNER_VERSION
from credtorch.learned.registry import make_planner
from credtorch.nn.graph_vae import DEFAULT_CHECKPOINT as GRAPH_VAE
from credtorch.nn.grid_vae import DEFAULT_CHECKPOINT, DEFAULT_CHECKPOINT as GRID_VAE, load_grid_vae
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS as META_POLICY
from credtorch.nn.surrogate import DEFAULT_CHECKPOINTS as SURROGATE, default_checkpoint, load_surrogate, space_fingerprint
from credtorch.planning.horizon import DEFAULT_HORIZON, parse_horizon
from credtorch.queries.acquisition import with_acquisition, with_query_type
from credtorch.queries.base import QueryGenerator
from credtorch.queries.counterfactual import Counterfactual, CounterfactualWithWalks, DIVERSITY_RULES
from credtorch.queries.design import EnvironmentDesign, GridLatentDesignSpace, SurrogateDesign
from credtorch.queries.graph_design import load_street_latent_space
from credtorch.queries.mean_belief_policy import MeanBeliefPolicy
from credtorch.queries.random_rollouts import RandomRollouts
from credtorch.queries.rollout_methods import NEEDS_POLICY, ROLLOUT_DESIGNING, ROLLOUT_FACTORIES, RolloutDesign

METHODS: tuple[str, ...] = ("rr", "mbp", "mbp-ed", "cr", "cred")
#: Generators beyond the paper's five (``cred run`` / ``cred experiment --methods`` take them; the
#: experiment runs only :data:`METHODS` unless asked): CR's counterfactual routes and random walks scored
#: together (:class:`~credtorch.queries.counterfactual.CounterfactualWithWalks`), alone and inside CRED's design;
#: and the same at CR's and CRED's own pair budget (``-matched``: 10 counterfactual routes and 10 walks, 20
#: candidates and 190 pairs an environment, as CR's 20 routes; :data:`MATCHED_ROUTES`, :data:`MATCHED_WALKS`).
EXTRA_METHODS: tuple[str, ...] = ("cr-walks", "cred-walks", "cr-walks-matched", "cred-walks-matched")
#: The counterfactual routes and random walks of the ``-matched`` methods.
MATCHED_ROUTES, MATCHED_WALKS = 10, 10
ALL_METHODS: tuple[str, ...] = METHODS + EXTRA_METHODS
DISPLAY_NAMES = {"rr": "RR", "mbp": "MBP", "mbp-ed": "MBP+ED", "cr": "CR", "cred": "CRED",
                 "cr-walks": "CR+walks", "cred-walks": "CRED+walks", "cr-walks-matched": "CR+walks (matched)",
                 "cred-walks-matched": "CRED+walks (matched)"}
DOMAINS = ("gridworld", "street")
#: Registered domains (credtorch.envs.registry) answer these tables too: their map, their test maps.
DEFAULT_TRAIN_MAP = DomainTable({"gridworld": "arid_highlands", "street": "street_3x3"}, "train_map")
DEFAULT_TEST_MAPS = DomainTable({"gridworld": ("mill_creek", "water_meadows", "crossroads_pass", "coastal_village",
                                               "forest_desert"),
                                 "street": ("helsinki_long", "sf_central_long", "helsinki", "sf_north",
                                            "sf_south")}, "test_maps")
#: Table I's groups of test maps per domain, ``(title, maps, the paper's)``: the report gives Table I for each
#: group the runs evaluated (a user's value is their mean over the group's maps) and judges H2 and H3 on the
#: first. GridWorld's first group holds the maps on which the users' optimal routes differ and detour (at
#: least 5 of each seed's 10 users detour, at least 8 distinct routes: tests/test_test_maps.py); on the paper's
#: three test maps every user takes a fewest-move route, and they differ only in how ties among the
#: shortest routes are broken. The street domain's first group: two real maps on which 40 unit-ball users
#: take at least 8 distinct optimal routes (10 and 9; the paper's three: 8, 1 and 3).
TEST_MAP_GROUPS: dict[str, tuple[tuple[str, tuple[str, ...], bool], ...]] = {
    "gridworld": (("maps whose users' routes differ", ("mill_creek", "water_meadows"), False),
                  ("the paper's test maps: ties among shortest routes",
                   ("crossroads_pass", "coastal_village", "forest_desert"), True)),
    "street": (("maps whose users' routes differ most", ("helsinki_long", "sf_central_long"), False),
               ("the paper's test maps", ("helsinki", "sf_north", "sf_south"), True)),
}


def first_test_maps(domain: str) -> tuple[str, ...]:
    """The first group of :data:`TEST_MAP_GROUPS` of ``domain`` (the maps whose users' routes differ; the
    domain's test maps where it has no groups): what H2, H3 and the side studies' metrics average over."""
    groups = TEST_MAP_GROUPS.get(domain, ())
    return tuple(groups[0][1]) if groups else tuple(DEFAULT_TEST_MAPS[domain])


def paper_test_maps(domain: str) -> tuple[str, ...]:
    """The paper's own test maps of ``domain`` (its group of :data:`TEST_MAP_GROUPS`; the domain's test maps
    where none is the paper's): what the studies measured before the other maps joined keep reading."""
    return next((maps for _, maps, paper in TEST_MAP_GROUPS.get(domain, ()) if paper), tuple(DEFAULT_TEST_MAPS[domain]))


# -- which methods a domain runs, under which planning model ---------------------------------------
def check_methods(domain: str, methods: Sequence[str]) -> tuple[str, ...]:
    """``methods``, or a :class:`CredError` where one designs environments in a domain without a space, or is
    not among the methods a domain registered with ``methods`` runs."""
    d = registry.get_domain(domain) if domain not in registry.RESERVED else None
    if d is not None and d.methods:
        bad = [m for m in methods if m not in d.methods]
        if bad:
            raise CredError(f"domain {domain!r} runs {', '.join(d.methods)}, not {', '.join(bad)}")
    if domain not in registry.RESERVED and not registry.has_design_space(domain):
        bad = [m for m in methods if m in DESIGNING]
        if bad:
            raise CredError(registry.no_design_space(domain))
    return tuple(methods)


def default_methods(domain: str) -> tuple[str, ...]:
    """The methods ``cred experiment`` runs by default: the paper's five, less environment design in a
    registered domain without a design space."""
    d = registry.get_domain(domain) if domain not in registry.RESERVED else None
    if d is not None and d.methods:
        return tuple(d.methods)
    if domain in registry.RESERVED or registry.has_design_space(domain):
        return METHODS
    return tuple(m for m in METHODS if m not in DESIGNING)


def planning_model_for(domain: str, requested: str) -> str:
    """The planning model of ``domain``'s maps: ``requested`` (the run's ``--model``), except that a domain
    registered with ``native`` (an environment's own reward) plans ``native`` when the request is the default
    ``route-cost`` or ``native``, and refuses any other in one line."""
    d = registry.get_domain(domain) if domain not in registry.RESERVED else None
    if d is None or d.model != "native":
        return requested
    if requested in ("route-cost", "native"):
        return "native"
    raise CredError(f"domain {domain!r} is planned under its own reward (planning model native); "
                    f"--model {requested} does not apply to it")


#: Design spaces by name (``DesignSpace.name``) and their domain; the first of a domain is its default.
DESIGN_SPACES: dict[str, str] = {"grid_vae_latent": "gridworld", "street_params": "street",
                                 "street_graph_vae_latent": "street"}


def design_space(domain: str, template=None, name: str | None = None, grid_vae=None) -> DesignSpace:
    """The environment-design space ``name`` (default: the domain's first in :data:`DESIGN_SPACES`: the
    grid VAE's latent space, or the 36 street params). ``grid_vae``: a grid VAE checkpoint folder whose
    latent space ``grid_vae_latent`` is, instead of the shipped ``checkpoints/grid_vae`` (for studies of a
    candidate; the space's fingerprint records the decoder either way)."""
    if domain not in DOMAINS:  # a registered domain's own space (credtorch.envs.registry)
        return registry.registered_design_space(domain, template)
    name = resolved_design_space(domain, name or "")
    if name == "street_params":
        return StreetDesignSpace()
    if name == "street_graph_vae_latent":
        return load_street_latent_space()

    if not isinstance(template, GridWorld):
        template = load_environment(DEFAULT_TRAIN_MAP["gridworld"])
    return GridLatentDesignSpace(load_grid_vae(grid_vae or DEFAULT_CHECKPOINT), template)


#: The methods that design environments (and so depend on a design space).
DESIGNING: tuple[str, ...] = ("mbp-ed", "cred", "cred-walks", "cred-walks-matched")


def default_design_space(domain: str) -> str:
    """The domain's default design space: its first in :data:`DESIGN_SPACES`."""
    if domain not in DOMAINS:
        return registry.design_space_name(domain)
    return next(n for n, d in DESIGN_SPACES.items() if d == domain)


def check_design_space(domain: str, name: str) -> str:
    """``name`` as a run records it: ``""`` for the domain's default space (named or not, so that naming it
    changes no run), the name for another space of ``domain``; a one-line :class:`CredError` listing the
    domain's spaces for anything else."""
    if domain not in DOMAINS:
        return registry.check_design_space(domain, name)
    if name and DESIGN_SPACES.get(name) != domain:
        raise CredError(f"unknown design space {name!r} for {domain} "
                        f"(choose from {', '.join(n for n, d in DESIGN_SPACES.items() if d == domain)})")
    return "" if name == default_design_space(domain) else name


def resolved_design_space(domain: str, name: str = "") -> str:
    """The design space ``name`` stands for: itself, or the domain's default for ``""``."""
    return check_design_space(domain, name) or default_design_space(domain)


#: ``factory(domain, train_env, planner or None, design space name or "")`` -> the method's generator.
FACTORIES: dict[str, Callable[[str, object, object, str], QueryGenerator]] = {
    "rr": lambda domain, env, planner, space: RandomRollouts(),
    "mbp": lambda domain, env, planner, space: MeanBeliefPolicy(planner=planner),
    "mbp-ed": lambda domain, env, planner, space: EnvironmentDesign(MeanBeliefPolicy(planner=planner),
                                                                    design_space(domain, env, space)),
    "cr": lambda domain, env, planner, space: Counterfactual(planner=planner),
    "cred": lambda domain, env, planner, space: surrogate_design(Counterfactual(planner=planner),
                                                                 design_space(domain, env, space)),
    "cr-walks": lambda domain, env, planner, space: CounterfactualWithWalks(planner=planner),
    "cred-walks": lambda domain, env, planner, space: surrogate_design(CounterfactualWithWalks(planner=planner),
                                                                       design_space(domain, env, space)),
    "cr-walks-matched": lambda domain, env, planner, space: _matched_walks(planner),
    "cred-walks-matched": lambda domain, env, planner, space: surrogate_design(_matched_walks(planner),
                                                                               design_space(domain, env, space)),
}


def _matched_walks(planner) -> CounterfactualWithWalks:
    """CR+walks at CR's pair budget: :data:`MATCHED_ROUTES` counterfactual routes (the most diverse of CR's
    100 weights drawn) and :data:`MATCHED_WALKS` random walks, every pair of the 20 scored (190)."""
    gen = CounterfactualWithWalks(planner=planner, walks=MATCHED_WALKS)
    gen.config = replace(gen.config, num_diverse=MATCHED_ROUTES)
    gen.name = "cr-walks-matched"
    return gen


def surrogate_design(inner: Counterfactual, space: DesignSpace) -> SurrogateDesign | EnvironmentDesign:
    """CRED's environment design: :class:`SurrogateDesign` with the shipped surrogate of ``space``
    (``checkpoints/surrogate/<space.name>``; a missing or unreadable one is a one-line CredError). Where
    that surrogate does not cover the space (it was trained on maps of another size, start or goal, or
    another decoder: :func:`~credtorch.nn.surrogate.space_fingerprint` differs), the paper's own upper
    level instead: :class:`EnvironmentDesign` (BO on exact planning, Algorithm 2), whose ``note`` says so."""
    if space.name not in DESIGN_SPACES:  # a registered domain's space: no surrogate ships for it
        gen = EnvironmentDesign(inner, space)
        gen.note = (f"no surrogate is trained for design space {space.name}; environments are designed by "
                    "Bayesian optimisation on exact planning")
        return gen
    net, meta = load_surrogate(default_checkpoint(space))
    if meta.get("space") != space_fingerprint(space):
        gen = EnvironmentDesign(inner, space)
        gen.note = (f"the shipped surrogate of {space.name} does not cover this map (trained on another size, "
                    "start or goal); environments are designed by Bayesian optimisation on exact planning")
        return gen
    return SurrogateDesign(inner, space, net)


def network_files(method: str, domain: str, planner: str = "exact", design_space: str = "") -> dict[str, Path]:
    """The shipped checkpoints whose weights decide what ``make_generator(method, domain, planner=planner,
    design_space=design_space)`` asks: the surrogate of the design space (default: the domain's) and the
    VAE that decodes it, the grid VAE or the graph VAE (CRED); that VAE (MBP+ED); the domain's meta-policy
    (every method that plans, under a ``learned`` or ``checked`` planner); a continuous MO domain's meta-policy
    (MBP and CR on :mod:`credtorch.envs.mo_rollout`'s environments). ``{role: model.pt path}``; empty for RR
    and exact MBP / CR."""
    files: dict[str, Path] = {}

    if domain.startswith(PREFIX) and domain[len(PREFIX):] in ROLLOUT_ENVS and method in ("mbp", "cr"):
        files["mo_policy"] = checkpoint_dir("mo_policy", domain[len(PREFIX):], check=False) / "model.pt"
    if domain not in DOMAINS:
        return files
    space = resolved_design_space(domain, design_space)
    if method in DESIGNING and method != "mbp-ed":  # CRED and its variants design by the surrogate
        files["surrogate"] = SURROGATE / space / "model.pt"
    if method in DESIGNING and space == "grid_vae_latent":
        files["grid_vae"] = GRID_VAE / "model.pt"
    if method in DESIGNING and space == "street_graph_vae_latent":
        files["graph_vae"] = GRAPH_VAE / "model.pt"
    if planner in ("learned", "checked") and method != "rr":
        files["meta_policy"] = META_POLICY / domain / "model.pt"
    return files


def network_fingerprints(method: str, domain: str, planner: str = "exact", design_space: str = "") -> dict[str, str]:
    """SHA-256 of each checkpoint of :func:`network_files`: its ``model.pt`` and the ``config.json`` beside
    it (which holds settings that change results, e.g. the meta-policy's lookahead), ``"missing"`` where a
    file is absent, and under ``planner="learned"`` or ``"checked"`` that planner's version (loop repair and
    the checked planner's tie rule change routes without a checkpoint change); so that a stored run can tell whether it was made with the
    networks that would make it now."""
    fp = {role: _file_sha256(path) + "+" + _file_sha256(path.parent / "config.json")
          for role, path in network_files(method, domain, planner, design_space).items()}
    if planner in ("learned", "checked") and "meta_policy" in fp:  # the planner's own code changes routes too

        fp[f"{planner}_planner"] = {"learned": LEARNED_PLANNER_VERSION, "checked": CHECKED_PLANNER_VERSION}[planner]
    return fp


def _file_sha256(path) -> str:
    try:
        st = os.stat(path)
    except OSError:
        return "missing"
    return _sha256_cached(str(path), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=64)
def _sha256_cached(path: str, mtime_ns: int, size: int) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def with_candidates(gen: QueryGenerator, n: int) -> QueryGenerator:
    """``gen`` scoring ``n`` candidate trajectories per environment instead of its default: RR's pool of
    random rollouts, MBP's epsilon-greedy rollouts, CR's counterfactual weights (``M``; ``N`` raised to ``M``
    where it is smaller), also inside MBP+ED and CRED. ``n <= 0`` leaves ``gen`` as it is. For comparisons
    at a matched candidate budget (RR's 100 walks against CR's 20 routes by default)."""
    if n <= 0:
        return gen
    if n < 2:
        raise CredError(f"--candidates must be at least 2 (a query is a pair), got {n}")
    target = getattr(gen, "inner", gen)
    if isinstance(target, RandomRollouts):
        target.config = replace(target.config, pool_size=n)
    elif isinstance(target, MeanBeliefPolicy):
        target.config = replace(target.config, num_rollouts=n)
    elif isinstance(target, Counterfactual):
        target.config = replace(target.config, num_diverse=n, num_samples=max(n, target.config.num_samples))
    return gen


def with_diversity(gen: QueryGenerator, rule: str) -> QueryGenerator:
    """``gen`` with CR's diversity rule ``rule`` (:data:`~credtorch.queries.counterfactual.DIVERSITY_RULES`;
    also CR inside CRED); no change for the methods without counterfactual weights."""
    if rule not in DIVERSITY_RULES:
        raise CredError(f"unknown diversity rule {rule!r} (choose from {', '.join(DIVERSITY_RULES)})")
    target = getattr(gen, "inner", gen)
    if isinstance(target, Counterfactual):
        target.config = replace(target.config, diversity=rule)
    return gen


def make_generator(method: str, domain: str, train_env=None, planner: str = "exact",
                   design_space: str = "", horizon: str = DEFAULT_HORIZON, candidates: int = 0,
                   diversity: str = "cosine", acquisition: str = "mutual_information",
                   query_type: str = "pair", k: int = 2) -> QueryGenerator:
    """The method's query generator; ``planner`` (``exact``, ``learned``, ``checked`` or ``dijkstra``,
    :func:`credtorch.learned.registry.make_planner`) plans its counterfactual and mean-belief routes;
    ``design_space`` (a name of :data:`DESIGN_SPACES`, ``""``: the domain's default) is where MBP+ED and
    CRED design environments; ``horizon`` (a rule of :mod:`credtorch.planning.horizon`, default ``2e``) caps
    every trajectory it shows, the same for every method; ``candidates`` > 0: :func:`with_candidates`;
    ``diversity``: how CR (and CRED's CR) picks its counterfactual weights, :func:`with_diversity`;
    ``acquisition``: how its pairs are chosen (:func:`credtorch.queries.acquisition.with_acquisition`; the
    default, mutual information, leaves the generator unchanged); ``query_type`` and ``k``: what it asks,
    a pair (the default) or a choice or ranking of ``k`` trajectories
    (:func:`credtorch.queries.acquisition.with_query_type`)."""
    rule = parse_horizon(horizon)  # a bad rule fails before a checkpoint is read
    if method not in FACTORIES:
        raise CredError(f"unknown method {method!r} (choose from {', '.join(ALL_METHODS)})")
    if getattr(train_env, "is_rollout", False):  # an environment that is run, not compiled
        return _rollout_generator(method, train_env, int(candidates), acquisition, query_type, k, domain,
                                  design_space)
    if domain not in DOMAINS:  # a registered domain, else one line naming the known ones
        check_methods(registry.require_domain(domain).name, [method])

    check_design_space(domain, design_space)
    gen = FACTORIES[method](domain, train_env, make_planner(planner, domain) if planner != "exact" else None,
                            design_space)
    gen.name = method
    if acquisition != "mutual_information":
        with_acquisition(gen, acquisition)
    gen = with_diversity(with_candidates(gen, int(candidates)), diversity).with_horizon(rule)
    if query_type != "pair" or k != 2:
        with_query_type(gen, query_type, k)
    return gen


def _rollout_generator(method: str, env, candidates: int, acquisition: str, query_type: str = "pair",
                       k: int = 2, domain: str = "", space: str = "") -> QueryGenerator:
    """RR, MBP or CR on a rollout environment (:mod:`credtorch.queries.rollout_methods`), and MBP+ED and CRED
    where the domain has a design space of rollout maps (:class:`~credtorch.queries.rollout_methods.
    RolloutDesign`); another method, or MBP / CR on an environment without a policy for a weight, is a
    one-line :class:`CredError`."""
    designing = method in ROLLOUT_DESIGNING and domain and registry.has_design_space(domain)
    if method not in ROLLOUT_FACTORIES and not designing:
        offered = ", ".join(ROLLOUT_FACTORIES) + (", " + ", ".join(ROLLOUT_DESIGNING) if
                                                  domain and registry.has_design_space(domain) else "")
        raise CredError(f"{env.name} is run, not compiled: it takes {offered} (environment design needs a design "
                        f"space of its maps), not {method}")
    if (method in NEEDS_POLICY or designing) and env.policy is None:
        raise CredError(f"{env.name} has no policy for a weight (no meta-policy): {method} cannot run on it; rr can")
    if designing:
        gen = RolloutDesign(ROLLOUT_DESIGNING[method](), registry.registered_design_space(domain, env))
    else:
        gen = ROLLOUT_FACTORIES[method]()
    gen.name = method
    if acquisition != "mutual_information":
        with_acquisition(gen, acquisition)
    gen = with_candidates(gen, candidates)
    if query_type != "pair" or k != 2:
        with_query_type(gen, query_type, k)
    return gen
