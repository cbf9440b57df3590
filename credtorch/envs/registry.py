"""Domains beyond the two built-in ones (``gridworld``, ``street``), added without editing credtorch.

A domain is registered under a name with a loader of its training map (an :class:`~credtorch.envs.base.
Environment`: anything with ``name`` and ``to_mdp()``), and optionally other named maps, its default test
maps, a design space for environment design, the planning model its maps are planned under, and whether
its ground-truth users' weights lie in the positive orthant::

    from credtorch.envs.registry import register_domain
    register_domain("corridor", lambda: Corridor(), test_maps=("corridor",))

after which ``load_environment("corridor")``, ``cred run --map corridor`` and ``cred experiment --domain
corridor`` (and :func:`credtorch.queries.methods.make_generator` with domain ``"corridor"``) work on it. The
training map is called by the domain's name; ``maps`` names the others.

Three ways in, all lazy (nothing is imported until a name is looked up):

- :func:`register_domain` in the user's own code, before the name is used;
- an entry point of the group :data:`ENTRY_POINT_GROUP` (``credtorch.domains``) in the user's package
  metadata, e.g. in ``pyproject.toml``::

      [project.entry-points."credtorch.domains"]
      corridor = "mypackage.domains:register"

  whose object is called with no arguments (and registers its domains) or is a :class:`Domain`; entry
  points are read once, when a name is not found otherwise (``cred`` in a fresh process sees them);
- a family: a name prefix whose domains are made on demand. ``mo:<env id>`` is one
  (:mod:`credtorch.envs.mo_gym`: ``mo:deep-sea-treasure-v0``, ``mo:fruit-tree-v0``, ``mo:four-room-v0``);
  :func:`register_family` adds others.

Worker processes (``cred experiment --workers N``, :mod:`credtorch.study.sweep`) find entry-point and family
domains themselves; a domain registered by :func:`register_domain` travels with each run
(:func:`worker_registrations`, :func:`apply_registrations`): the worker imports the module whose top-level
code registered it (a spawned worker runs the script's top level itself), or unpickles it where its
functions pickle; otherwise the run stops with one line.

Environment design: a domain registered with ``design_space`` (``template environment -> DesignSpace``,
:class:`~credtorch.envs.design_space.DesignSpace`) runs MBP+ED (BoTorch on exact planning) and CRED; CRED's
surrogate is trained per design space and none ships for a registered one, so CRED designs by the paper's
Bayesian optimisation on exact planning and says so in one line (its ``note``). A domain without one runs
RR, MBP and CR; asking it for MBP+ED or CRED is a one-line :class:`~credtorch.errors.CredError`, and
``cred experiment`` runs RR, MBP and CR there by default.
"""

from __future__ import annotations

import importlib
import pickle
import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from credtorch.envs.mdp import TabularMDP, planning_model
from credtorch.errors import CredError, reason

#: The entry-point group read for third-party domains.
ENTRY_POINT_GROUP = "credtorch.domains"
#: Names a registered domain may not take: the built-in domains and ``cred experiment --domain both``.
RESERVED = ("gridworld", "street", "both")


@dataclass(frozen=True)
class Domain:
    """A registered domain (module docstring).

    ``load()``: its training map, called ``name``; ``maps``: other maps by name (``name -> loader``);
    ``test_maps``: the maps ``cred run`` / ``cred experiment`` evaluate on by default (default: the training
    map); ``design_space``: ``template environment -> DesignSpace`` or ``None``; ``model``: the planning
    model of its maps (:data:`credtorch.envs.mdp.MODELS`; ``native`` for an environment's own reward, which
    no other model may replace); ``positive_weights``: ground-truth users in the positive orthant
    (:func:`credtorch.core.users.ground_truth_users`); ``methods``: the methods its maps run, where not all
    apply (a rollout domain, :mod:`credtorch.envs.gym_rollout`: ``rr``, and ``mbp`` / ``cr`` with a policy),
    ``()``: all that its design space allows (:func:`credtorch.queries.methods.check_methods`)."""

    name: str
    load: Callable[[], Any]
    maps: Mapping[str, Callable[[], Any]] = field(default_factory=dict)
    test_maps: tuple[str, ...] = ()
    design_space: Callable[[Any], Any] | None = None
    model: str = "route-cost"
    positive_weights: bool = False
    description: str = ""
    methods: tuple[str, ...] = ()

    @property
    def train_map(self) -> str:
        return self.name

    @property
    def default_test_maps(self) -> tuple[str, ...]:
        return tuple(self.test_maps) or (self.name,)

    def loader(self, map_name: str) -> Callable[[], Any] | None:
        if map_name == self.name:
            return self.load
        return self.maps.get(map_name)


_DOMAINS: dict[str, Domain] = {}
#: The bundled maps' names, which no domain may take (:mod:`credtorch.envs.maps` adds them when it is
#: imported, which the package ``credtorch.envs`` does before any of its modules runs).
_BUNDLED_NAMES: set[str] = set()
#: domains registered by :func:`register_domain` (not by an entry point): name -> (the module whose code
#: registered it, or ``None``; whether that module's top-level code called :func:`register_domain` itself)
_ORIGINS: dict[str, tuple[str | None, bool]] = {}
_in_entry_point = False
#: prefix -> resolver (``name -> Domain or None``) or ``"module:function"`` imported on first use
_FAMILIES: dict[str, Callable[[str], Domain | None] | str] = {"mo:": "credtorch.learned.mo_domains:domain_for"}
#: prefix -> ``() -> [(domain, test maps, description), ...]`` (or ``"module:function"``): the domains a
#: family can make that ``cred maps list`` shows (without making them)
_LISTINGS: dict[str, Callable[[], list] | str] = {"mo:": "credtorch.learned.mo_domains:listing"}
_entry_points_read = False
_entry_point_errors: list[str] = []


def register_domain(name: str, load: Callable[[], Any], *, maps: Mapping[str, Callable[[], Any]] | None = None,
                    test_maps: Sequence[str] = (), design_space: Callable[[Any], Any] | None = None,
                    model: str = "route-cost", positive_weights: bool = False, description: str = "",
                    replace: bool = False, methods: Sequence[str] = ()) -> Domain:
    """Register a domain (module docstring; :class:`Domain` for the arguments) and return it. A name taken
    by a built-in domain, a bundled map or (unless ``replace``) another registered domain is a
    :class:`CredError`."""
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise CredError(f"a domain's name is a non-empty string without surrounding spaces, got {name!r}")
    if name in RESERVED or name in _BUNDLED_NAMES:
        raise CredError(f"{name!r} is a built-in domain or bundled map: register the domain under another name")
    if name in _DOMAINS and not replace:
        raise CredError(f"domain {name!r} is registered already (pass replace=True to replace it)")
    if not callable(load):
        raise CredError(f"domain {name!r}: load must be a function returning its training map")
    planning_model(model)  # an unknown model fails now
    domain = Domain(name, load, dict(maps or {}), tuple(test_maps), design_space, model, bool(positive_weights),
                    description, tuple(methods))
    _DOMAINS[name] = domain
    if _in_entry_point:
        _ORIGINS.pop(name, None)  # a worker process reads the entry points itself
    else:
        _ORIGINS[name] = _registering_module(sys._getframe(1))
    return domain


def _registering_module(frame) -> tuple[str | None, bool]:
    """The module of the code that called :func:`register_domain` (its ``frame``), and whether that code is
    the module's top level (run again when the module is imported in another process)."""
    return frame.f_globals.get("__name__"), frame.f_code.co_name == "<module>"


def reserve_map_names(names) -> None:
    """Refuse ``names`` (the bundled maps) as the names of registered domains."""
    _BUNDLED_NAMES.update(str(n) for n in names)


def unregister_domain(name: str) -> None:
    """Forget a registered domain (for tests); no error when there is none."""
    _DOMAINS.pop(name, None)
    _ORIGINS.pop(name, None)


# -- registered domains in worker processes ------------------------------------------------------------
#: The modules a spawned worker process runs as its main script (``multiprocessing``'s ``spawn``).
_MAIN = ("__main__", "__mp_main__")


def worker_registrations(names: Sequence[str]) -> tuple:
    """What a worker process (``cred experiment --workers N``, a fresh ``spawn`` process or a Ray task) needs
    to know the domains ``names`` that this process registered with :func:`register_domain`: per domain
    ``(name, module, pickled)``: the module whose top-level code registered it, for the worker to import
    (``None`` where there is none, or it is the script, which a spawned worker runs itself), and the pickled
    :class:`Domain` (``None`` where it does not pickle, e.g. a lambda, or the module's import registers it
    anyway). Built-in, family (``mo:``) and entry-point domains are left out: a worker finds them itself.
    :func:`apply_registrations` is the worker's side."""
    out = []
    for name in dict.fromkeys(names):
        if name not in _DOMAINS or name not in _ORIGINS:
            continue
        module, direct = _ORIGINS[name]
        module = None if module in _MAIN else module
        pickled = None
        if module is None or not direct:
            try:
                pickled = pickle.dumps(_DOMAINS[name])
            except Exception:
                pickled = None
        out.append((name, module, pickled))
    return tuple(out)


def apply_registrations(registrations: Sequence[tuple]) -> None:
    """In a worker process: register the domains of :func:`worker_registrations` that it does not know yet
    (import the registering module, else unpickle the domain); a domain still unknown is a one-line
    :class:`CredError` that says how to make it reach the workers."""
    for name, module, pickled in registrations:
        problem = ""
        if name not in _DOMAINS and module is not None:
            try:
                importlib.import_module(module)
            except Exception as e:
                problem = f"; importing {module} failed ({reason(e)})"
        if name not in _DOMAINS and pickled is not None:
            try:
                _DOMAINS.setdefault(name, pickle.loads(pickled))
            except Exception as e:
                problem += f"; its pickled domain did not load ({reason(e)})"
        if name not in _DOMAINS:
            where = f"importing {module} does not register it" if module else "no module registers it on import"
            raise CredError(f"domain {name!r} does not reach the worker processes: it does not pickle (a lambda "
                            f"or a local function) and {where}{problem}; register it at the top level of a module "
                            "(or of the script) or with module-level functions, use an entry point "
                            "(credtorch.domains), or run with --workers 1")


def register_family(prefix: str, resolve: Callable[[str], Domain | None],
                    listing: Callable[[], list] | None = None) -> None:
    """Domains made on demand for every name starting with ``prefix``: ``resolve(name)`` returns the
    :class:`Domain` (registered for the name on first use) or ``None`` / a :class:`CredError` for a name it
    does not know. ``listing()``, optional, names the domains it knows without making them, as
    ``[(domain, test maps, description), ...]`` (``cred maps list``: :func:`map_rows`)."""
    _FAMILIES[prefix] = resolve
    if listing is not None:
        _LISTINGS[prefix] = listing
    else:
        _LISTINGS.pop(prefix, None)


def map_rows() -> list[tuple[str, str, str, str]]:
    """The maps of the registered domains, ``(map, domain, role, description)`` per row, roles as ``cred maps
    list`` names them: ``training map`` (the domain's own), ``test map`` (a default test map), ``extra test
    map`` (one of its other maps). First the families' known domains (their listings; nothing is made or
    loaded), then the domains registered by :func:`register_domain` or an entry point (read now); a map
    that serves several domains has a row in each."""
    rows: list[tuple[str, str, str, str]] = []

    def add(domain: str, maps: Sequence[str], tests: Sequence[str], description: str) -> None:
        rows.append((domain, domain, "training map", description))
        for m in dict.fromkeys([*tests, *maps]):
            if m != domain:
                rows.append((m, domain, "test map" if m in tests else "extra test map", ""))

    for prefix, listing in list(_LISTINGS.items()):
        if isinstance(listing, str):
            module, fn = listing.split(":")
            listing = getattr(importlib.import_module(module), fn)
            _LISTINGS[prefix] = listing
        for name, tests, description in listing():
            add(name, (), tests, description)
    _read_entry_points()
    for d in list(_DOMAINS.values()):
        if not any(d.name.startswith(p) for p in _FAMILIES):
            add(d.name, list(d.maps), d.default_test_maps, d.description)
    return rows


def _read_entry_points() -> None:
    global _entry_points_read, _in_entry_point
    if _entry_points_read:
        return
    _entry_points_read = True
    from importlib.metadata import entry_points  # lazy: a test monkeypatches importlib.metadata.entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        _in_entry_point = True
        try:
            obj = ep.load()
            if isinstance(obj, Domain):
                _DOMAINS.setdefault(obj.name, obj)
            elif callable(obj):
                obj()
        except Exception as e:  # a broken plugin must not break the others: its error is named on a miss
            _entry_point_errors.append(f"entry point {ep.name!r} ({ep.value}) failed: {reason(e)}")
        finally:
            _in_entry_point = False


def get_domain(name: str) -> Domain | None:
    """The registered domain ``name`` (explicit, a family's, or an entry point's), else ``None``. A family
    that knows the prefix but cannot make the domain raises its :class:`CredError`."""
    if not isinstance(name, str):
        return None
    if name in _DOMAINS:
        return _DOMAINS[name]
    for prefix, resolve in list(_FAMILIES.items()):
        if name.startswith(prefix):
            if isinstance(resolve, str):
                module, fn = resolve.split(":")
                resolve = getattr(importlib.import_module(module), fn)
                _FAMILIES[prefix] = resolve
            domain = resolve(name)
            if domain is not None:
                _DOMAINS.setdefault(domain.name, domain)
                return _DOMAINS[domain.name]
            return None
    _read_entry_points()
    return _DOMAINS.get(name)


def known_domains() -> list[str]:
    """The built-in and registered domain names, and the families' patterns (``mo:<env id>``)."""
    return ["gridworld", "street", *(_DOMAINS), *(f"{p}<env id>" if p == "mo:" else f"{p}..." for p in _FAMILIES)]


def require_domain(name: str) -> Domain:
    """:func:`get_domain`, or a one-line :class:`CredError` listing the known domains."""
    domain = get_domain(name)
    if domain is None:
        extra = f"; {'; '.join(_entry_point_errors)}" if _entry_point_errors else ""
        raise CredError(f"unknown domain {name!r} (choose from {', '.join(known_domains())}){extra}")
    return domain


class DomainChoices:
    """The ``choices`` of a ``--domain`` option: the names in ``fixed`` and every registered domain (a
    family's name that cannot be made passes, so that the command's own check names the problem in one
    line); listed as ``fixed`` and the registered names."""

    def __init__(self, fixed: Sequence[str]) -> None:
        self.fixed = tuple(fixed)

    def __contains__(self, value: object) -> bool:
        if value in self.fixed:
            return True
        try:
            return get_domain(str(value)) is not None
        except CredError:
            return True

    def __iter__(self):
        return iter([*self.fixed, *(n for n in known_domains() if n not in self.fixed)])


class DomainEnvironment:
    """A registered domain's map: the loaded environment, whose compiled MDP's ``meta["domain"]`` is set
    to the domain's name (so that the experiment finds the domain from the map) and checked to be a
    :class:`~credtorch.envs.mdp.TabularMDP` (or a rollout environment, :mod:`credtorch.envs.gym_rollout`, which
    is its own map). Other attributes are the environment's."""

    def __init__(self, env: Any, domain: str) -> None:
        self.env, self.domain = env, domain
        self.name = str(getattr(env, "name", domain))

    def to_mdp(self):
        mdp = self.env.to_mdp()
        if getattr(mdp, "is_rollout", False):  # an environment that is run: its own map (envs.gym_rollout)
            mdp.meta["domain"] = self.domain
            return mdp
        if not isinstance(mdp, TabularMDP):
            raise CredError(f"domain {self.domain!r}: to_mdp() returned {type(mdp).__name__}, not a TabularMDP")
        mdp.meta["domain"] = self.domain
        return mdp

    def __getattr__(self, key: str) -> Any:
        return getattr(self.env, key)


def find_map(key: str) -> tuple[Domain, Callable[[], Any]] | None:
    """The registered domain that has a map called ``key``, and its loader; ``None`` when none has."""
    domain = get_domain(key)
    if domain is not None:
        return domain, domain.load
    for d in list(_DOMAINS.values()):
        loader = d.loader(key)
        if loader is not None:
            return d, loader
    return None


def load_registered(key: str) -> DomainEnvironment | None:
    """The map ``key`` of a registered domain (:class:`DomainEnvironment`), or ``None`` when no registered
    domain has it. A loader that fails or returns no environment is a one-line :class:`CredError`."""
    found = find_map(str(key))
    if found is None:
        return None
    domain, loader = found
    try:
        env = loader()
    except CredError:
        raise
    except Exception as e:
        raise CredError(f"domain {domain.name!r}: loading map {key!r} failed ({reason(e)})") from None
    if not callable(getattr(env, "to_mdp", None)):
        raise CredError(f"domain {domain.name!r}: map {key!r} is a {type(env).__name__}, which has no to_mdp()")
    return env if isinstance(env, DomainEnvironment) else DomainEnvironment(env, domain.name)


# -- what the methods and the experiment ask of a registered domain ------------------------------------
class DomainTable(dict):
    """A ``{domain: value}`` table (the default training map, the default test maps) that answers a
    registered domain missing from it: ``what`` is ``"train_map"`` or ``"test_maps"``."""

    def __init__(self, data: Mapping[str, Any], what: str) -> None:
        super().__init__(data)
        self.what = what

    def __missing__(self, key: str) -> Any:
        domain = get_domain(key)
        if domain is None:
            raise KeyError(key)
        return domain.train_map if self.what == "train_map" else domain.default_test_maps


def has_design_space(domain: str) -> bool:
    d = get_domain(domain)
    return d is not None and d.design_space is not None


def design_space_name(domain: str) -> str:
    """The registered domain's design space's name (``""`` when it has none)."""
    d = require_domain(domain)
    if d.design_space is None:
        return ""
    return str(_space(d, None).name)


def _space(d: Domain, template: Any):
    if d.design_space is None:
        raise CredError(no_design_space(d.name))
    if template is None:
        template = load_registered(d.name)
    return d.design_space(template)


def no_design_space(domain: str) -> str:
    return (f"domain {domain!r} offers no design space: environment design (mbp-ed, cred) needs one "
            "(run rr, mbp or cr, or register the domain with design_space=...)")


def registered_design_space(domain: str, template: Any = None):
    """The registered domain's :class:`~credtorch.envs.design_space.DesignSpace` built on ``template`` (default:
    its training map); a one-line :class:`CredError` where it has none."""
    return _space(require_domain(domain), template)


def check_design_space(domain: str, name: str) -> str:
    """As :func:`credtorch.queries.methods.check_design_space` for a registered domain: ``""`` for its one space
    (named or not); another name is a :class:`CredError`."""
    require_domain(domain)
    if name and name != design_space_name(domain):
        have = design_space_name(domain)
        raise CredError(f"unknown design space {name!r} for {domain} "
                        f"({'choose ' + have if have else 'it has none'})")
    return ""
