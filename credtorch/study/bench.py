"""Speed benchmarks behind ``cred bench``: numbers to print, never assertions.

Each figure is the best of a few repetitions (the least disturbed by other work on the machine).

- ``value_iteration.grid15_solves_per_s``: exact value-iteration solves per second on the 15 x 15
  training map, a batch of 1,000 weight vectors in one call (planning only; ``grid15_rollouts_per_s``
  adds the greedy rollouts).
- ``mcmc``: one belief update at 30 answered queries with the default sampler; ``effective_samples_per_s``
  is its effective sample size divided by its time.
- ``information_gain.pair_samples_per_s``: mutual information of 190 pairs (the pairs of 20
  trajectories) against 5,000 belief samples (float32), pairs x samples per second.
- ``queries``: seconds per query of each method with its defaults, on the 15 x 15 training map and on
  the 3 x 3 street network, at a belief after 10 answers (``cred_grid15_s`` is one CRED query on the 15 x 15
  training map).
- ``reproduction``: seconds of one loop iteration (query, answer, belief update, entropy, metrics on
  the training and the paper's three test maps) per method and domain, and from them an estimate of the whole
  reproduction (10 users x 30 iterations x 5 methods x 2 domains) spread over the machine's cores.
  The measured wall time of a real run is in the README.

Progress: ``run_benchmarks(progress=...)`` calls ``progress(step, done, total)`` before each of its
``total`` steps (the three core benchmarks, then one per method and domain of the query benchmarks) and
once at the end (``done == total``); ``cred bench`` draws it as a bar on stderr.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Callable

import torch

from credtorch.belief import Belief, sample_unit_ball
from credtorch.core.loop import LoopConfig, active_preference_learning
from credtorch.core.users import SimulatedUser
from credtorch.envs import load_environment, load_mdp
from credtorch.planning import ValueIteration, rollout
from credtorch.queries import information_gain
from credtorch.queries.methods import DEFAULT_TRAIN_MAP, METHODS, make_generator, paper_test_maps


def _best_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


#: ``progress(step, done, total)``: the step about to run, the steps done and all of them.
ProgressFn = Callable[[str, int, int], None]

CORE_STEPS = ("value iteration", "MCMC", "information gain")


def query_steps() -> list[str]:
    """The query benchmarks' steps, in the order they run: ``"<method> <domain>"``."""
    return [f"{method} {domain}" for domain in ("gridworld", "street") for method in METHODS]


def run_benchmarks(quick: bool = False, skip_queries: bool = False, progress: ProgressFn | None = None) -> dict:
    steps = list(CORE_STEPS) + ([] if skip_queries else query_steps())
    counter = {"done": 0}

    def step(name: str | None = None) -> None:
        if progress is not None:
            progress(name or "done", counter["done"], len(steps))
        counter["done"] += 1

    reps = 2 if quick else 5
    g = torch.Generator().manual_seed(0)
    out: dict = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                             "torch_threads": torch.get_num_threads(), "torch": torch.__version__}}

    step(CORE_STEPS[0])
    mdp = load_mdp("arid_highlands")
    w = sample_unit_ball(1000, 4, g)
    vi = ValueIteration()
    t_plan = _best_time(lambda: vi.plan(mdp, w), reps)
    t_both = _best_time(lambda: rollout(vi.plan(mdp, w)), reps)
    out["value_iteration"] = {"grid15_solves_per_s": 1000 / t_plan, "grid15_rollouts_per_s": 1000 / t_both,
                              "batch": 1000, "horizon": mdp.horizon}

    step(CORE_STEPS[1])
    true_w = torch.tensor([-0.5, 0.3, -0.6, 0.2], dtype=torch.float64)
    psi = torch.randint(-6, 7, (30, 4), generator=g).double()
    answers = torch.where(psi @ true_w >= 0, 1.0, -1.0)
    belief = Belief.prior(4, g).update_many(psi[:29], answers[:29], g)
    results = []
    t_mcmc = _best_time(lambda: results.append(belief.update(psi[29], int(answers[29]), g)), reps)
    ess = min(r.diagnostics["ess"] for r in results)
    out["mcmc"] = {"effective_samples_per_s": ess / t_mcmc, "update_ms": 1000 * t_mcmc, "ess": ess,
                   "samples": int(results[-1].samples.shape[0]), "answers": 30,
                   "acceptance": results[-1].diagnostics["acceptance"]}

    step(CORE_STEPS[2])
    feats = torch.randint(0, 30, (20, 4), generator=g).float()
    pairs = torch.triu_indices(20, 20, 1).T
    psi_pairs = feats[pairs[:, 0]] - feats[pairs[:, 1]]
    samples = results[-1].samples[:5000].float()
    t_ig = _best_time(lambda: information_gain(psi_pairs, samples), reps * 4)
    out["information_gain"] = {"pair_samples_per_s": psi_pairs.shape[0] * samples.shape[0] / t_ig,
                               "ms_190x5000": 1000 * t_ig}
    if not skip_queries:
        out["queries"], out["reproduction"] = _query_benchmarks(1 if quick else 3, step)
    counter["done"] = len(steps)
    step()
    return out


def _query_benchmarks(reps: int, step: Callable[[str], None] = lambda name: None) -> tuple[dict, dict]:
    queries: dict = {}
    per_iteration: dict = {}
    for domain, tag in (("gridworld", "grid15"), ("street", "street3x3")):
        env = load_environment(DEFAULT_TRAIN_MAP[domain])
        train = env.to_mdp()
        tests = {n: load_environment(n).to_mdp() for n in paper_test_maps(domain)}
        g = torch.Generator().manual_seed(1)
        true_w = torch.full((train.feature_dim,), -0.5, dtype=torch.float64)
        psi = torch.randint(-4, 5, (10, train.feature_dim), generator=g).double()
        belief = Belief.prior(train.feature_dim, g).update_many(psi, torch.where(psi @ true_w >= 0, 1.0, -1.0), g)
        for method in METHODS:
            step(f"{method} {domain}")
            gen = make_generator(method, domain, env)
            queries[f"{method.replace('-', '_')}_{tag}_s"] = _best_time(lambda: gen.propose(belief, train, g), reps)
            user = SimulatedUser(true_w, torch.Generator().manual_seed(2))
            t = time.perf_counter()
            active_preference_learning(gen, user, belief, train, g, LoopConfig(iterations=2),
                                       eval_maps=tests, true_w=true_w, start_iteration=0)
            # 2 queries and 3 records (the prior's too): charging it all to the 2 queries over-estimates a little
            per_iteration[f"{method}_{domain}"] = (time.perf_counter() - t) / 2
    total = sum(per_iteration.values()) * 10 * 30
    cores = os.cpu_count() or 1
    reproduction = {"seconds_per_iteration": per_iteration,
                    "estimate_minutes": total / cores / 60, "cores": cores}
    return queries, reproduction
