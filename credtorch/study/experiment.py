"""The paper's experiment: every method for every ground-truth user, on one domain.

One run = one (method, user) pair: the loop of :mod:`credtorch.core.loop` with a simulated user, evaluated on
the training map and the test maps at every iteration. Runs of one user share their random seeds across
methods (common random numbers: the same answer noise stream, the same starting belief draws), derived
from ``(seed, user)`` with ``numpy.random.SeedSequence``. Runs are independent, so they spread over
processes or a Ray cluster (:mod:`credtorch.study.sweep`); results do not depend on how many, nor on the backend.
Each finished run can be kept on disk as it completes, so that an interrupted experiment resumes
(:func:`run_experiments`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from credtorch.belief.belief import Belief, prior_for
from credtorch.belief.evidence import DemonstrationEvidence, DemonstrationLikelihood
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.core.demonstrations import demonstration_evidence
from credtorch.core.loop import LoopConfig, active_preference_learning, described_routes
from credtorch.core.metrics import evenly_spaced
from credtorch.core.users import SimulatedUser, ground_truth_users
from credtorch.envs import registry
from credtorch.envs.maps import load_environment
from credtorch.envs.registry import apply_registrations
from credtorch.errors import CredError
from credtorch.limits import check_count
from credtorch.queries.methods import (ALL_METHODS, DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, METHODS, check_design_space,
                                       check_methods, make_generator, network_fingerprints, planning_model_for)
from credtorch.safeio import write_atomic
from credtorch.study.spec import SPEC_DEFAULTS, RunSpec
from credtorch.study.sweep import make_backend, report_progress

#: What the experiment offers, the run settings it runs (:mod:`credtorch.study.spec`) included.
__all__ = ["RunSpec", "SPEC_DEFAULTS", "ExperimentSpec", "execute_run", "horizon_record", "demonstration_generator",
           "run_seeds", "check_user_demonstrations", "plan_runs", "run_file", "load_finished_run", "Progress",
           "run_experiments", "run_experiment", "parse_methods"]


def demonstration_generator(seed: int, user: int) -> torch.Generator:
    """The generator a simulated user's demonstrations are drawn from: its own stream, apart from
    :func:`run_seeds`'."""
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, user, 2]).generate_state(1)[0]))


def run_seeds(seed: int, user: int) -> tuple[int, int]:
    """Seeds of the user's answers and of the algorithm, the same for every method."""
    a, b = np.random.SeedSequence([seed, user]).generate_state(2)
    return int(a), int(b)


def execute_run(spec: RunSpec, on_iteration: Callable | None = None,
                notify: Callable[[str], None] | None = None) -> tuple[dict, Belief]:
    """Run one spec; returns ``({"spec", "domain", "log", "networks", "horizon", "budget", "final_samples"}
    (and ``"user_demonstrations"``, the routes the simulated user showed first, where there are some; and
    ``"design"`` for a method that designs environments: :meth:`~credtorch.queries.design._Designer.
    design_record`), final belief)``, ``final_samples`` the ``metric_samples`` evenly strided samples of the
    final belief that its last metrics were computed on ``[n, D]``; ``notify`` sees the design's note (one
    line) before the first query, where there is one,
    ``networks`` the fingerprints of the checkpoints that decided it
    (:func:`credtorch.queries.methods.network_fingerprints`, taken before the run starts), ``horizon`` the trajectory
    horizon (:func:`horizon_record`) and ``budget`` the candidates the method scores per query
    (:meth:`credtorch.queries.base.QueryGenerator.budget`)."""
    train_env = load_environment(spec.train_map)
    train = train_env.to_mdp().with_model(spec.model)
    domain = train.meta.get("domain", "gridworld")
    test = {name: load_environment(name).to_mdp().with_model(spec.model) for name in spec.test_maps}
    # the weights are finite and in the unit ball (RunSpec); their number is the map's (RunSpec.for_map, and
    # here for a spec that did not pass it)
    true_w = torch.tensor(spec.true_weights).to(torch.float64)
    if true_w.numel() != train.feature_dim:
        raise CredError(f"the weights need {train.feature_dim} components for this map, got {true_w.numel()}")
    seed_user, seed_algo = run_seeds(spec.seed, spec.user)
    likelihood = BoltzmannLikelihood(delta=spec.equal_band)  # band 0: the paper's strict answers
    user = SimulatedUser(true_w, torch.Generator().manual_seed(seed_user), likelihood)
    rng = torch.Generator().manual_seed(seed_algo)
    networks = network_fingerprints(spec.method, domain, spec.planner, spec.design_space)
    horizon = spec.trajectory_horizon
    horizon.moves(train)  # a horizon the training map's goal cannot be reached in fails before the run
    generator = make_generator(spec.method, domain, train_env, planner=spec.planner,
                               design_space=spec.design_space, horizon=horizon, candidates=spec.candidates,
                               diversity=spec.diversity, acquisition=spec.acquisition,
                               query_type=spec.query_type, k=spec.k)
    design = generator.design_record() if hasattr(generator, "design_record") else None
    if design is not None and design["upper_level"] == "bo":
        networks.pop("surrogate", None)  # the surrogate decides nothing in this run
    if design is not None and design["note"] and notify is not None:
        notify(design["note"])
    belief = prior_for(spec.sampler, train.feature_dim, rng, likelihood)
    if spec.demonstrations:
        items = demonstration_evidence(spec.demonstrations, train, horizon.moves(train), likelihood.temperature)
        belief = belief.observe(items, rng)
    shown = []
    if spec.user_demonstrations:
        lik = DemonstrationLikelihood(train, likelihood.temperature, horizon.moves(train))
        # from their own generator, so that the user's answers are those of the same run without them
        trajs = lik.sample(true_w, spec.user_demonstrations, demonstration_generator(spec.seed, spec.user))
        shown = [list(t.labels()) for t in trajs]
        belief = belief.observe([DemonstrationEvidence(t, lik) for t in trajs], rng)
    belief, log = active_preference_learning(
        generator, user, belief, train, rng, LoopConfig(spec.iterations, spec.metric_samples, spec.batch,
                                                                 spec.batch_method),
        eval_maps={train.name: train, **test}, true_w=true_w, on_iteration=on_iteration)

    result = {"spec": spec.to_json(), "domain": domain, "log": log, "networks": networks,
              "horizon": horizon_record(horizon, train, log), "budget": generator.budget(),
              # the belief samples the final metrics used, so that a map added later is scored on the same ones
              "final_samples": evenly_spaced(belief.samples, spec.metric_samples).tolist()}
    if design is not None:
        result["design"] = design
    if shown:
        result["user_demonstrations"] = shown  # each route's states, as the map names them
    return result, belief


def horizon_record(horizon, train, log: Sequence[dict]) -> dict:
    """What a run records of its trajectory horizon: ``{"rule", "moves" (T of the training map),
    "longest" (the most moves of any trajectory it showed)}``."""
    shown = [len(r["states"]) - 1 for rec in log if rec.get("query")
             for q in rec.get("batch", [rec["query"]]) for r in described_routes(q)]
    return {"rule": str(horizon), "moves": {train.name: horizon.moves(train)},
            "longest": max(shown) if shown else None}


def _worker(job: "tuple[RunSpec, tuple]") -> dict:
    """One run in a worker (a pool process, a Ray task, or this process): the function every backend calls,
    with the run and the domains this process registered that the run needs
    (:func:`credtorch.envs.registry.worker_registrations`, registered in the worker first). After each
    iteration it reports the iteration's number (:func:`credtorch.study.sweep.report_progress`)."""
    spec, registrations = job
    apply_registrations(registrations)
    torch.set_num_threads(1)
    result, _ = execute_run(spec, on_iteration=lambda rec, belief: report_progress(int(rec["iteration"])))
    return result


#: Submission order: the slowest methods first (environment design costs about 3x the others per query),
#: so that the last runs to finish are short ones and no core idles for long at the end. Results are put
#: back in run order, so this changes the wall time only.
_SCHEDULE = {"cred-walks": 0, "cred-walks-matched": 0, "cred": 0, "cr-walks-matched": 2, "mbp-ed": 1, "rr": 2, "cr-walks": 2, "cr": 3, "mbp": 4}


#: The settings of :class:`~credtorch.study.spec.RunSpec` an experiment's runs share, in results.json's
#: ``config`` order (each run adds its method, user and true weights; an experiment shows no fixed
#: demonstrations).
SHARED_SETTINGS: tuple[str, ...] = ("iterations", "seed", "train_map", "test_maps", "metric_samples", "model",
                                    "planner", "equal_band", "design_space", "horizon", "candidates", "diversity",
                                    "acquisition", "batch", "batch_method", "query_type", "k", "sampler",
                                    "user_demonstrations")


@dataclass(frozen=True, init=False)
class ExperimentSpec:
    """Every method of ``methods`` for ``users`` ground-truth users of ``domain``, under the settings of one
    :class:`~credtorch.study.spec.RunSpec`, ``shared`` (checked when built; its method is the first of
    ``methods``, its user and true weights are each run's own). Built from the settings by name,
    ``ExperimentSpec("gridworld", users=3, iterations=10)``, or from a RunSpec (:meth:`of`); the settings read
    as attributes (``spec.iterations``; ``spec.test_maps`` is ``()`` where the domain's are meant)."""

    domain: str
    users: int
    methods: tuple[str, ...]
    shared: RunSpec

    def __init__(self, domain: str, users: int = 10, methods: Sequence[str] = METHODS,
                 shared: RunSpec | None = None, **settings) -> None:
        unknown = sorted(set(settings) - set(SHARED_SETTINGS))
        if unknown:
            raise TypeError(f"ExperimentSpec got an unknown setting {unknown[0]!r}")
        methods = tuple(methods)
        if "test_maps" in settings:  # () names none: the domain's
            settings["test_maps"] = tuple(settings["test_maps"] or ()) or None
        if shared is None:
            shared = RunSpec(methods[0] if methods else "cr", **{"test_maps": None, **settings})
        elif settings:
            shared = replace(shared, **settings)
        for name, value in (("domain", domain), ("users", users), ("methods", methods), ("shared", shared)):
            object.__setattr__(self, name, value)

    def __getattr__(self, name: str):
        if name in SHARED_SETTINGS and "shared" in self.__dict__:
            value = getattr(self.__dict__["shared"], name)
            return tuple(value or ()) if name == "test_maps" else value
        raise AttributeError(name)

    @classmethod
    def of(cls, spec: RunSpec, domain: str, users: int = 10, methods: Sequence[str] = METHODS) -> "ExperimentSpec":
        """Every method of ``methods`` for ``users`` ground-truth users in ``domain``, under the settings of
        ``spec`` (whose method, user and true weights are each run's own)."""
        methods = tuple(methods)
        return cls(domain, users, methods, replace(spec, method=methods[0] if methods else spec.method,
                                                   true_weights=(), user=0, demonstrations=(),
                                                   test_maps=tuple(spec.test_maps or ()) or None))

    @classmethod
    def from_config(cls, config: dict) -> "ExperimentSpec":
        """The spec a results.json ``config`` records (:meth:`config`; a setting missing from an older file
        takes the value its runs had, :data:`~credtorch.study.spec.SPEC_DEFAULTS`)."""
        cfg = {**{k: v for k, v in SPEC_DEFAULTS.items() if k in SHARED_SETTINGS}, **config}
        settings = {k: tuple(cfg[k]) if isinstance(cfg[k], list) else cfg[k] for k in SHARED_SETTINGS if k in cfg}
        return cls(cfg["domain"], cfg.get("users", 10), tuple(cfg.get("methods", METHODS)), **settings)

    def config(self) -> dict:
        """The settings as results.json's ``config`` holds them: ``domain``, ``users``, the shared settings
        and ``methods``, flat (the order of the files written before the settings were one RunSpec)."""
        out = {"domain": self.domain, "users": self.users}
        for name in SHARED_SETTINGS:
            out[name] = list(getattr(self, name)) if name == "test_maps" else getattr(self, name)
            if name == "iterations":
                out["methods"] = list(self.methods)
        return out

    def run_spec(self) -> RunSpec:
        """The settings every run of the experiment shares, as a :class:`~credtorch.study.spec.RunSpec` (built,
        so checked: one line per bad value); its runs are this with a method, a user and their weights
        (:func:`plan_runs`). Its test maps are ``None`` where the experiment names none: the domain's."""
        return self.shared

    def resolved(self) -> "ExperimentSpec":
        """The spec with every setting checked (:meth:`run_spec`, each of its methods by the run settings'
        own check) and its domain's rules applied (:func:`credtorch.queries.methods.check_methods`, the
        design space, the planning model of its maps, :func:`check_user_demonstrations`) and defaults
        filled in: the training and test maps."""
        s = self.run_spec()
        for m in self.methods[1:]:
            replace(s, method=m)
        s = replace(s, train_map=s.train_map or DEFAULT_TRAIN_MAP[self.domain],
                    test_maps=DEFAULT_TEST_MAPS[self.domain] if s.test_maps is None else s.test_maps)
        s = replace(s, model=planning_model_for(self.domain, s.model),
                    design_space=check_design_space(self.domain, s.design_space),
                    user_demonstrations=check_user_demonstrations(s.user_demonstrations, self.domain, s.train_map))
        return ExperimentSpec(self.domain, self.users, check_methods(self.domain, self.methods), s)


def check_user_demonstrations(n: int, domain: str, train_map: str) -> int:
    """``n`` if it is a whole number of demonstrations each simulated user shows first (within
    :data:`credtorch.limits.BOUNDS`), and the domain's training map is compiled (a demonstration's
    normaliser needs its states and moves); else a one-line CredError. (The count of an experiment's
    runs is checked by their :class:`~credtorch.study.spec.RunSpec`; this checks it too for its direct
    callers.)"""
    n = check_count("--user-demonstrations", n)
    if n and getattr(load_environment(train_map).to_mdp(), "is_rollout", False):
        raise CredError(f"--user-demonstrations needs a compiled map; {domain}'s training map {train_map} is run, "
                        "not compiled")
    return int(n)


def plan_runs(spec: ExperimentSpec) -> tuple[torch.Tensor, list[RunSpec]]:
    """The ground-truth users' weights and the runs of a resolved spec, in run order (users, then methods)."""
    dim = load_environment(spec.train_map).to_mdp().feature_dim
    users = ground_truth_users(spec.domain, dim, seed=spec.seed)[: spec.users]  # ground_truth_weights or a domain's own
    shared = replace(spec.run_spec(), test_maps=tuple(spec.test_maps))
    runs = [replace(shared, true_weights=tuple(users[u].tolist()), user=u).for_method(m)
            for u in range(spec.users) for m in spec.methods]
    return users, runs


# -- finished runs on disk (resume) ------------------------------------------------------------------
def run_file(runs_dir, run: RunSpec):
    """Where a finished run is kept: ``RUNS_DIR/user<U>_<method>.json``."""
    return Path(runs_dir) / f"user{run.user}_{run.method}.json"


def load_finished_run(runs_dir, run: RunSpec) -> dict | None:
    """The stored result of ``run`` when its file exists and holds exactly this spec, made with the networks
    that would make it now (:func:`credtorch.queries.methods.network_fingerprints`: a run of CRED stored before a
    new surrogate, or a checked run before a new meta-policy, is stale and runs again), else None. A run
    without recorded ``networks`` (stored before they were recorded) is stale when its method uses any
    network: which ones made it is unknown."""
    path = run_file(runs_dir, run)
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(stored, dict) or not isinstance(stored.get("spec"), dict) or "log" not in stored:
        return None
    try:
        if RunSpec.from_json(stored["spec"]) != run:  # older files read with SPEC_DEFAULTS
            return None
    except (CredError, TypeError):  # not a spec of this version
        return None
    if stored.get("networks", {}) != network_fingerprints(run.method, stored.get("domain", ""), run.planner,
                                                          run.design_space):
        return None
    return stored


#: ``progress(done, total, runs_done, runs_total)``: iterations (answered queries) done of all the sweep's
#: runs, and whole runs done (see :func:`run_experiments`).
Progress = Callable[[int, int, int, int], None]


def run_experiments(specs: Sequence[ExperimentSpec], workers: int | None = None,
                    progress: Progress | None = None, backend: str = "process",
                    ray_address: str | None = None, runs_dirs: Sequence | None = None) -> list[dict]:
    """Several experiments (e.g. seeds, domains) in one sweep over one backend; one results dict each, as
    :func:`run_experiment` returns.

    With ``runs_dirs`` (one folder per spec), each finished run is written there as it completes
    (:func:`run_file`, atomically), runs already there with the same spec are not run again, and the results
    are assembled from the files, so they are the same whether the runs came in one go or from a resume.
    ``_skipped`` and ``_stale`` of each result count its runs taken from disk and its stored runs of other
    settings that ran again. A stored run is matched by its :class:`RunSpec` and by the fingerprints of the
    networks it was made with (:func:`load_finished_run`); after a change of the code that changes
    results, delete the runs folder (or use a new ``--out``).

    ``progress(done, total, runs_done, runs_total)`` is called once before any work (runs found on disk
    count as done) and then whenever a run reports an iteration or finishes: ``done`` of ``total`` is the
    number of answered queries, a run of ``n`` iterations counting ``n`` (iteration 0, the prior, counts
    nothing), and ``runs_done`` of ``runs_total`` whole runs. Iterations come from the workers as they
    happen (:func:`credtorch.study.sweep.report_progress`); a run's count never goes back, and a finished run
    counts all its iterations whatever messages were lost.
    """
    if runs_dirs is not None and len(runs_dirs) != len(specs):
        raise ValueError("one runs folder per spec")
    runner = make_backend(backend, workers, ray_address)
    specs = [s.resolved() for s in specs]
    plans = [plan_runs(s) for s in specs]
    flat = [(k, i) for k, (_, runs) in enumerate(plans) for i in range(len(runs))]
    results: list[list[dict | None]] = [[None] * len(runs) for _, runs in plans]
    skipped, stale = [0] * len(specs), [0] * len(specs)
    todo = []
    for n, (k, i) in enumerate(flat):
        run = plans[k][1][i]
        if runs_dirs is not None:
            stored = load_finished_run(runs_dirs[k], run)
            if stored is not None:
                results[k][i] = stored
                skipped[k] += 1
                continue
            if run_file(runs_dirs[k], run).exists():
                stale[k] += 1
        todo.append(n)
    total, done = len(flat), len(flat) - len(todo)
    length = [plans[k][1][i].iterations for k, i in flat]  # iterations of each run
    reached = [length[n] for n in range(len(flat))]
    for n in todo:
        reached[n] = 0
    its_total = sum(length)
    its_done = sum(reached)

    def show() -> None:
        if progress:
            progress(its_done, its_total, done, total)

    def advance(n: int, iteration) -> None:
        nonlocal its_done
        try:
            it = min(int(iteration), length[n])
        except (TypeError, ValueError):
            return
        if it > reached[n]:
            its_done += it - reached[n]
            reached[n] = it
            show()

    show()
    for d in runs_dirs or ():
        os.makedirs(d, exist_ok=True)

    def finished(n: int, result: dict) -> None:
        nonlocal done, its_done
        k, i = flat[n]
        if runs_dirs is not None:
            text = json.dumps(result, indent=1)
            write_atomic(run_file(runs_dirs[k], plans[k][1][i]), text)
            result = json.loads(text)  # exactly what a resume reads back
        results[k][i] = result
        done += 1
        its_done += length[n] - reached[n]
        reached[n] = length[n]
        show()

    order = sorted(todo, key=lambda n: (_SCHEDULE.get(plans[flat[n][0]][1][flat[n][1]].method, len(_SCHEDULE)), n))
    registrations = _registrations(specs)
    runner.run(_worker, [(n, (plans[flat[n][0]][1][flat[n][1]], registrations)) for n in order], finished,
               on_progress=advance if progress else None)
    return [_assemble(spec, users, res, skipped[k], stale[k])
            for k, (spec, (users, _), res) in enumerate(zip(specs, plans, results))]


def _registrations(specs: Sequence[ExperimentSpec]) -> tuple:
    """The registered domains the specs' maps belong to, as the workers receive them
    (:func:`credtorch.envs.registry.worker_registrations`)."""
    names = []
    for spec in specs:
        for key in (spec.domain, spec.train_map, *spec.test_maps):
            found = registry.find_map(key) if key not in registry.RESERVED else None
            if found is not None:
                names.append(found[0].name)
    return registry.worker_registrations(names)


def _assemble(spec: ExperimentSpec, users: torch.Tensor, results: list, skipped: int, stale: int) -> dict:
    out_runs, timings = [], []
    for r in results:
        assert r is not None
        s = r["spec"]
        log = [dict(rec) for rec in r["log"]]
        timings.append([rec.pop("seconds") for rec in log])
        out_runs.append({"method": s["method"], "user": s["user"], "true_weights": s["true_weights"],
                         "networks": r.get("networks", {}), "log": log,
                         **{k: r[k] for k in ("horizon", "budget", "final_samples") if k in r}})
    return {"domain": spec.domain, "train_map": spec.train_map, "test_maps": list(spec.test_maps),
            "methods": [m for m in ALL_METHODS if m in spec.methods],
            "config": {**spec.config(), "users_weights": users.tolist()},
            "runs": out_runs, "_timings": timings, "_skipped": skipped, "_stale": stale}


def run_experiment(spec: ExperimentSpec, workers: int | None = None,
                   progress: Progress | None = None, backend: str = "process",
                   ray_address: str | None = None, runs_dir=None) -> dict:
    """Every method for every user; the results dict that ``results.json`` holds (timings, under
    ``_timings``, and the resume counts ``_skipped``/``_stale`` are for the caller to pop, so the same seed
    gives the same results). ``backend``: see :mod:`credtorch.study.sweep`; ``runs_dir``: see
    :func:`run_experiments`."""
    return run_experiments([spec], workers, progress, backend, ray_address,
                           None if runs_dir is None else [runs_dir])[0]


def parse_methods(names: Sequence[str]) -> tuple[str, ...]:
    bad = [n for n in names if n not in ALL_METHODS]
    if bad:
        raise CredError(f"unknown method {bad[0]!r} (choose from {', '.join(ALL_METHODS)})")
    return tuple(m for m in ALL_METHODS if m in names)
