"""The paper's experiment: every method for every ground-truth user, on one domain.

One run = one (method, user) pair: the loop of :mod:`credtorch.loop` with a simulated user, evaluated on
the training map and the test maps at every iteration. Runs of one user share their random seeds across
methods (common random numbers: the same answer noise stream, the same starting belief draws), derived
from ``(seed, user)`` with ``numpy.random.SeedSequence``. Runs are independent, so they spread over
processes; results do not depend on how many.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from credtorch.belief.belief import Belief
from credtorch.envs.maps import load_environment
from credtorch.loop import LoopConfig, active_preference_learning
from credtorch.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, METHODS, make_generator
from credtorch.users import SimulatedUser, check_weights, ground_truth_weights


@dataclass(frozen=True)
class RunSpec:
    """One simulated user's run."""

    method: str
    train_map: str
    true_weights: tuple[float, ...]
    iterations: int
    seed: int
    test_maps: tuple[str, ...] = ()
    user: int = 0
    metric_samples: int = 100


def run_seeds(seed: int, user: int) -> tuple[int, int]:
    """Seeds of the user's answers and of the algorithm, the same for every method."""
    a, b = np.random.SeedSequence([seed, user]).generate_state(2)
    return int(a), int(b)


def execute_run(spec: RunSpec, on_iteration: Callable | None = None) -> tuple[dict, Belief]:
    """Run one spec; returns ``({"spec", "log"}, final belief)``."""
    train_env = load_environment(spec.train_map)
    train = train_env.to_mdp()
    domain = train.meta.get("domain", "gridworld")
    test = {name: load_environment(name).to_mdp() for name in spec.test_maps}
    true_w = check_weights(torch.tensor(spec.true_weights), train.feature_dim)
    seed_user, seed_algo = run_seeds(spec.seed, spec.user)
    user = SimulatedUser(true_w, torch.Generator().manual_seed(seed_user))
    rng = torch.Generator().manual_seed(seed_algo)
    generator = make_generator(spec.method, domain, train_env)
    belief = Belief.prior(train.feature_dim, rng)
    belief, log = active_preference_learning(
        generator, user, belief, train, rng, LoopConfig(spec.iterations, spec.metric_samples),
        eval_maps={train.name: train, **test}, true_w=true_w, on_iteration=on_iteration)
    return {"spec": asdict(spec), "domain": domain, "log": log}, belief


def _worker(spec: RunSpec) -> dict:
    torch.set_num_threads(1)
    result, _ = execute_run(spec)
    return result


def _indexed_worker(job: tuple[int, RunSpec]) -> tuple[int, dict]:
    return job[0], _worker(job[1])


#: Submission order: the slowest methods first (environment design costs about 3x the others per query),
#: so that the last runs to finish are short ones and no core idles for long at the end. Results are put
#: back in run order, so this changes the wall time only.
_SCHEDULE = {"cred": 0, "mbp-ed": 1, "rr": 2, "cr": 3, "mbp": 4}


def _sigterm_as_exit(signum, frame):  # pragma: no cover - exercised by the CLI test in a subprocess
    sys.exit(128 + signum)


@dataclass(frozen=True)
class ExperimentSpec:
    domain: str
    users: int = 10
    iterations: int = 30
    methods: tuple[str, ...] = METHODS
    seed: int = 0
    train_map: str = ""
    test_maps: tuple[str, ...] = field(default_factory=tuple)
    metric_samples: int = 100

    def resolved(self) -> "ExperimentSpec":
        return ExperimentSpec(self.domain, self.users, self.iterations, self.methods, self.seed,
                              self.train_map or DEFAULT_TRAIN_MAP[self.domain],
                              self.test_maps or DEFAULT_TEST_MAPS[self.domain], self.metric_samples)


def run_experiment(spec: ExperimentSpec, workers: int | None = None,
                   progress: Callable[[int, int], None] | None = None) -> dict:
    """Every method for every user; the results dict that ``results.json`` holds (timings left out, so
    the same seed gives the same results)."""
    spec = spec.resolved()
    dim = load_environment(spec.train_map).to_mdp().feature_dim
    users = ground_truth_weights(dim, num_users=10, seed=spec.seed)[: spec.users]
    runs = [RunSpec(m, spec.train_map, tuple(users[u].tolist()), spec.iterations, spec.seed,
                    tuple(spec.test_maps), u, spec.metric_samples)
            for u in range(spec.users) for m in spec.methods]
    workers = workers or os.cpu_count() or 1
    results: list[dict | None] = [None] * len(runs)
    if workers == 1:
        for i, r in enumerate(runs):
            results[i] = _worker(r)
            if progress:
                progress(i + 1, len(runs))
    else:
        import multiprocessing as mp

        order = sorted(range(len(runs)), key=lambda i: (_SCHEDULE.get(runs[i].method, len(_SCHEDULE)), i))
        # SIGTERM to this process becomes SystemExit, so leaving the ``with`` terminates the workers too
        # (a spawn worker would otherwise run on after its parent is gone)
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _sigterm_as_exit)
        try:
            with mp.get_context("spawn").Pool(processes=workers) as pool:
                jobs = [(i, runs[i]) for i in order]
                for done, (i, r) in enumerate(pool.imap_unordered(_indexed_worker, jobs), 1):
                    results[i] = r
                    if progress:
                        progress(done, len(runs))
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    out_runs, timings = [], []
    for r in results:
        assert r is not None
        s = r["spec"]
        timings.append([rec.pop("seconds") for rec in r["log"]])
        out_runs.append({"method": s["method"], "user": s["user"], "true_weights": s["true_weights"],
                         "log": r["log"]})
    return {"domain": spec.domain, "train_map": spec.train_map, "test_maps": list(spec.test_maps),
            "methods": [m for m in METHODS if m in spec.methods],
            "config": {**asdict(spec), "users_weights": users.tolist()},
            "runs": out_runs, "_timings": timings}


def parse_methods(names: Sequence[str]) -> tuple[str, ...]:
    from credtorch.errors import CredError

    bad = [n for n in names if n not in METHODS]
    if bad:
        raise CredError(f"unknown method {bad[0]!r} (choose from {', '.join(METHODS)})")
    return tuple(m for m in METHODS if m in names)


def merge_results(parts: Sequence[dict]) -> dict:
    """One results dict from several of the same domain, maps and seed (e.g. methods run separately).

    Runs are keyed by (method, user); a pair present twice must be identical, as the same seed makes it.
    """
    from credtorch.errors import CredError

    if not parts:
        raise CredError("no results to merge")
    first = parts[0]
    try:
        runs: dict[tuple[str, int], dict] = {}
        for p in parts:
            for key in ("domain", "train_map", "test_maps"):
                if p[key] != first[key]:
                    raise CredError(f"cannot merge results with different {key}: {p[key]!r} and {first[key]!r}")
            if p["config"].get("seed") != first["config"].get("seed"):
                raise CredError("cannot merge results of different seeds")
            for r in p["runs"]:
                k = (r["method"], int(r["user"]))
                if k in runs and runs[k] != r:
                    raise CredError(f"two different runs of method {k[0]} for user {k[1]}")
                runs[k] = r
    except (KeyError, TypeError) as e:
        raise CredError(f"not a results file of cred experiment (missing {e})") from None
    methods = [m for m in METHODS if any(k[0] == m for k in runs)]
    ordered = [runs[k] for k in sorted(runs, key=lambda k: (k[1], METHODS.index(k[0])))]
    config = dict(first["config"])
    config["methods"] = methods
    return {"domain": first["domain"], "train_map": first["train_map"], "test_maps": first["test_maps"],
            "methods": methods, "config": config, "runs": ordered}


def combine_results(parts: Sequence[dict]) -> dict:
    """One results dict from several: parts of the same seed are merged (:func:`merge_results`), and
    several seeds are pooled as replicates.

    Each seed has its own ten ground-truth users, so pooling renumbers them: the run of user ``u`` of the
    ``i``-th seed (seeds in increasing order) becomes user ``i * n + u``, with ``n`` one more than the
    largest user index of any seed, and keeps its ``seed``. ``config["seeds"]`` lists the pooled seeds.
    """
    from credtorch.errors import CredError

    if not parts:
        raise CredError("no results to merge")
    by_seed: dict = {}
    try:
        for p in parts:
            by_seed.setdefault(p["config"].get("seed"), []).append(p)
    except (KeyError, TypeError, AttributeError) as e:
        raise CredError(f"not a results file of cred experiment (missing {e})") from None
    merged = {seed: merge_results(group) for seed, group in by_seed.items()}
    if len(merged) == 1:
        return next(iter(merged.values()))
    seeds = sorted(merged, key=lambda s: (s is None, s))
    first = merged[seeds[0]]
    for s in seeds[1:]:
        for key in ("domain", "train_map", "test_maps"):
            if merged[s][key] != first[key]:
                raise CredError(f"cannot pool results with different {key}: {merged[s][key]!r} and {first[key]!r}")
    n = 1 + max(int(r["user"]) for m in merged.values() for r in m["runs"])
    runs = []
    for i, s in enumerate(seeds):
        for r in merged[s]["runs"]:
            runs.append({**r, "user": i * n + int(r["user"]), "seed": s})
    methods = [m for m in METHODS if any(r["method"] == m for r in runs)]
    config = {k: v for k, v in first["config"].items() if k not in ("seed", "users_weights")}
    config.update(methods=methods, seeds=seeds, users=len({r["user"] for r in runs}))
    return {"domain": first["domain"], "train_map": first["train_map"], "test_maps": first["test_maps"],
            "methods": methods, "config": config, "runs": runs}


def load_run(run_dir) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """A folder written by ``cred run``: final belief samples ``[N, D]``, true weights ``[D]``, run.json."""
    import json
    from pathlib import Path

    from credtorch.errors import CredError

    run_dir = Path(run_dir)
    try:
        run = json.loads((run_dir / "run.json").read_text())
        samples = torch.from_numpy(np.load(run_dir / "belief_samples.npy", allow_pickle=False))
        true_w = torch.tensor(run["config"]["true_weights"], dtype=torch.float64)
    except FileNotFoundError as e:
        raise CredError(f"{run_dir} is not a run folder ({Path(e.filename).name} is missing)") from None
    except (ValueError, KeyError, json.JSONDecodeError) as e:
        raise CredError(f"{run_dir}: unreadable run ({type(e).__name__}: {e})") from None
    return samples, true_w, run


def evaluate_run(run_dir, maps: Sequence[str], num_samples: int = 100) -> dict:
    """``{"maps": {name: {reward_difference_pct, policy_accuracy, jaccard}}}`` of a run's final belief."""
    from credtorch.errors import CredError
    from credtorch.loop import evaluate_belief

    samples, true_w, _ = load_run(run_dir)
    mdps = {}
    for m in maps:
        mdp = load_environment(m).to_mdp()
        if mdp.feature_dim != samples.shape[1]:
            raise CredError(f"map {m} has {mdp.feature_dim} features, the run's belief {samples.shape[1]}")
        mdps[mdp.name] = mdp
    belief = Belief(samples, torch.zeros(0, samples.shape[1], dtype=torch.float64), torch.zeros(0))
    return {"maps": evaluate_belief(belief, true_w, mdps, num_samples)}
