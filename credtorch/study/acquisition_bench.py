"""Speed of the query types, acquisitions and belief samplers at APReL's problem size (``cred bench
--query-types``): numbers to print, never assertions; each the best of a few repetitions.

- ``belief_update``: one belief update at the 30th answer (``d = 4``, 29 answers before it), by adaptive
  Metropolis with its defaults (``am_default``: 1,000 chains, 50 kept steps, 50,000 samples), by adaptive
  Metropolis with ``N`` chains keeping one state each (``am_N``: ``N`` samples, 30 burn-in steps), and by
  SMC on ``N`` particles (``smc_N``, default :class:`~credtorch.belief.smc.SMCConfig`; the time is the mean
  over the 30 updates of a whole run, resample-moves included, ``smc_N_max_ms`` the slowest of them, and
  ``smc_N_resamples`` how many there were). ``aprel_mh``: APReL's own update on the same 30 answers (one
  Metropolis-Hastings chain over the whole dataset, 100 samples, burn-in 200, thin 20, the likelihood a
  Python loop over answers; :mod:`credtorch.study.aprel_reference`), and ``smc_N_speedup_vs_aprel_mh`` /
  ``smc_N_worst_speedup_vs_aprel_mh`` its time over SMC's mean / slowest update
  (``am_default_speedup_vs_aprel_mh`` over adaptive Metropolis's).
- ``best_query``: the search for the best query among ``M`` = 20 or 50 trajectories (random features,
  ``d = 4``) with ``N`` = 100 or 1,000 belief samples (after 30 answers), per query type (``pair``: all
  ``M (M - 1) / 2`` pairs, ``choice3`` and ``ranking3``: all ``C(M, 3)`` sets of three) and acquisition,
  float64 (:func:`~credtorch.queries.acquisition.best_query_among`); ``pair_mi_fast`` is the generators'
  float32-screened pair search (:func:`~credtorch.queries.information.most_informative`).
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np
import torch

from credtorch.belief import AdaptiveMetropolisConfig, Belief, BoltzmannLikelihood, SMCConfig
from credtorch.queries.acquisition import ACQUISITIONS, best_query_among
from credtorch.queries.information import most_informative, pair_indices
from credtorch.study.aprel_reference import metropolis_hastings, pair_slates
from credtorch.study.bench import _best_time

SIZES_TRAJECTORIES = (20, 50)
SIZES_SAMPLES = (100, 1000)
QUERY_TYPES = (("pair", 2), ("choice3", 3), ("ranking3", 3))


def query_type_benchmarks(quick: bool = False, updates_only: bool = False) -> dict:
    """The rows of the module docstring; ``updates_only``: the belief updates without the best-query search."""
    reps = 1 if quick else 3
    g = torch.Generator().manual_seed(0)
    lik = BoltzmannLikelihood()
    true_w = torch.tensor([-0.5, 0.3, -0.6, 0.2], dtype=torch.float64)
    psi = torch.randn(30, 4, generator=g, dtype=torch.float64) * 2
    answers = torch.tensor([float(lik.sample_answer(psi[i], true_w, g)) for i in range(30)])
    out: dict = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                             "torch_threads": torch.get_num_threads()}}

    upd: dict = {}
    before = Belief.prior(4, g).update_many(psi[:29], answers[:29], g)
    upd["am_default_ms"] = 1000 * _best_time(lambda: before.update(psi[29], int(answers[29]), g), reps)
    upd["am_default_samples"] = int(before.samples.shape[0])
    posterior = before.update(psi[29], int(answers[29]), g)
    for n in SIZES_SAMPLES:
        cfg = AdaptiveMetropolisConfig(num_chains=n, burn_in=30, num_steps=1)
        b = Belief.prior(4, g, config=cfg).update_many(psi[:29], answers[:29], g)
        upd[f"am_{n}_ms"] = 1000 * _best_time(lambda: b.update(psi[29], int(answers[29]), g), reps)
        means, worsts = [], []
        for _ in range(reps):  # each update timed: the run's mean and its slowest, best over the repetitions
            s = Belief.prior(4, g, num_samples=n, sampler=SMCConfig())
            resamples, each = 0, []
            for q in range(30):
                t = time.perf_counter()
                s = s.update(psi[q], int(answers[q]), g)
                each.append(time.perf_counter() - t)
                resamples += int(s.diagnostics["resampled"])
            means.append(sum(each) / 30)
            worsts.append(max(each))
        upd[f"smc_{n}_ms"] = 1000 * min(means)
        upd[f"smc_{n}_max_ms"] = 1000 * min(worsts)
        upd[f"smc_{n}_resamples"] = resamples
    slates, responses = pair_slates(psi.numpy(), answers.numpy().astype(int))
    rng = np.random.default_rng(0)
    m = before.mean().numpy()
    start = m / np.linalg.norm(m)  # APReL starts from the previous belief's mean, normalised
    upd["aprel_mh_ms"] = 1000 * _best_time(lambda: metropolis_hastings(slates, responses, start, rng), reps)
    upd["aprel_mh_samples"] = 100
    upd["am_default_speedup_vs_aprel_mh"] = upd["aprel_mh_ms"] / upd["am_default_ms"]
    for n in SIZES_SAMPLES:
        upd[f"smc_{n}_speedup_vs_aprel_mh"] = upd["aprel_mh_ms"] / upd[f"smc_{n}_ms"]
        upd[f"smc_{n}_worst_speedup_vs_aprel_mh"] = upd["aprel_mh_ms"] / upd[f"smc_{n}_max_ms"]
    out["belief_update"] = upd
    if updates_only:
        return out

    bq: dict = {}
    for m in SIZES_TRAJECTORIES:
        feats = torch.randint(0, 30, (m, 4), generator=g).to(torch.float64)
        for n in SIZES_SAMPLES:
            samples = posterior.samples[torch.linspace(0, posterior.samples.shape[0] - 1, n).round().long()]
            pairs = pair_indices(m)
            psi_p = (feats[pairs[:, 0]] - feats[pairs[:, 1]])[None]
            bq[f"pair_mi_fast_M{m}_N{n}_ms"] = 1000 * _best_time(lambda: most_informative(psi_p, samples, lik), reps)
            for qt, k in QUERY_TYPES:
                qtype = qt.rstrip("3")
                for name, acq in ACQUISITIONS.items():
                    if qtype not in acq.applies_to:
                        continue
                    gen = torch.Generator().manual_seed(1)
                    t = _best_time(lambda: best_query_among(feats, samples, k, qtype, name, lik, gen), reps)
                    bq[f"{qt}_{name}_M{m}_N{n}_ms"] = 1000 * t
    out["best_query"] = bq
    return out
