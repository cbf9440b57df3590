"""APReL's belief update, re-implemented as a reference for timing and for checking posteriors.

APReL (Biyik et al., "APReL: A Library for Active Preference-based Reward Learning Algorithms", HRI 2022)
samples its ``SamplingBasedBelief`` by one Metropolis-Hastings chain, restarted on every update over the
whole dataset. This module follows that algorithm step for step, in NumPy as APReL is, so that ``cred
bench --query-types`` can time credtorch's belief update against it on the same answers:

- the target: a uniform prior on ``||w|| <= 1`` times ``prod_q P(answer_q | w)``, each answer's
  log-likelihood computed one answer at a time in a Python loop, as APReL's
  ``User.loglikelihood_dataset`` does: ``r = beta * F_q w`` over the ``K`` trajectories ``F_q`` ``[K, d]``
  shown, ``log P = r[k] - logsumexp(r)`` for the chosen ``k`` (``SoftmaxUser.loglikelihood`` for a
  ``Preference``; the pair is ``K = 2`` and equals :class:`~credtorch.belief.BoltzmannLikelihood` at
  ``tau = 1 / beta``);
- the chain: ``burnin + thin * num_samples - 1`` random-walk steps from the initial point (APReL: the
  previous belief's mean, normalised), proposal ``w + step * z`` with ``z ~ N(0, I)``, ``step = 0.05``,
  accepted when ``log u < log p(w') - log p(w)``; the kept samples are every ``thin``-th state after
  ``burnin`` (defaults 200 and 20, 100 samples);
- ``space="sphere"`` (APReL's ``gaussian_proposal``): every proposal is normalised to ``||w|| = 1``, so
  the chain lives on the unit sphere (the proposal stays symmetric there, and the target is the
  likelihood under a uniform prior on the sphere). ``space="ball"``: the same chain without the
  normalisation, which targets credtorch's posterior in the unit ball (the paper's Sec. III prior).

Random numbers come from an explicit ``numpy.random.Generator`` (APReL uses NumPy's global state; the
algorithm is the same). This is a reference, not a sampler credtorch uses: one chain with a fixed step
mixes slowly, which is what the comparison is about.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import logsumexp

from credtorch.errors import CredError

SPACES = ("sphere", "ball")


def log_likelihood(w: np.ndarray, slates: Sequence[np.ndarray], responses: Sequence[int],
                   beta: float = 1.0) -> float:
    """``sum_q (r_q[k_q] - logsumexp(r_q))`` with ``r_q = beta * slates[q] @ w``, one answer at a time:
    w ``[d]``, each slate ``[K, d]``, each response the chosen row's index."""
    total = 0.0
    for slate, k in zip(slates, responses):
        r = beta * (slate @ w)
        total += float(r[k] - logsumexp(r))
    return total


def _log_target(w: np.ndarray, slates, responses, beta: float) -> float:
    if np.linalg.norm(w) > 1.0:  # APReL's uniform_logprior
        return -np.inf
    return log_likelihood(w, slates, responses, beta)


def metropolis_hastings(slates: Sequence[np.ndarray], responses: Sequence[int], initial: np.ndarray,
                        rng: np.random.Generator, num_samples: int = 100, burnin: int = 200, thin: int = 20,
                        step: float = 0.05, beta: float = 1.0, space: str = "sphere") -> np.ndarray:
    """APReL's Metropolis-Hastings update (module docstring) on ``slates`` / ``responses`` from
    ``initial`` ``[d]``: returns ``num_samples`` samples ``[num_samples, d]``."""
    if space not in SPACES:
        raise CredError(f"space must be one of {', '.join(SPACES)}, got {space!r}")
    if num_samples < 1 or burnin < 0 or thin < 1 or not step > 0:
        raise CredError(f"need num_samples >= 1, burnin >= 0, thin >= 1 and step > 0, got {num_samples}, "
                        f"{burnin}, {thin}, {step}")
    slates = [np.asarray(s, dtype=np.float64) for s in slates]
    curr = np.asarray(initial, dtype=np.float64).copy()
    curr_lp = _log_target(curr, slates, responses, beta)
    chain = [curr]
    for _ in range(burnin + thin * num_samples - 1):
        prop = curr + rng.standard_normal(curr.shape[0]) * step
        if space == "sphere":
            prop = prop / np.linalg.norm(prop)
        prop_lp = _log_target(prop, slates, responses, beta)
        if np.log(rng.random()) < prop_lp - curr_lp:
            curr, curr_lp = prop, prop_lp
        chain.append(curr)
    return np.stack(chain[burnin::thin])


def pair_slates(psi: np.ndarray, answers: np.ndarray) -> tuple[list[np.ndarray], list[int]]:
    """credtorch's pair answers as APReL's preference data: query ``q`` shows ``Phi_A = psi_q`` and
    ``Phi_B = 0`` (only the difference matters), answer ``+1`` is row 0 and ``-1`` row 1. psi ``[Q, d]``,
    answers ``[Q]`` in {+1, -1}."""
    psi = np.asarray(psi, dtype=np.float64)
    answers = np.asarray(answers)
    if not np.isin(answers, (1, -1)).all():
        raise CredError("APReL's preference queries take strict answers (+1 or -1) only")
    slates = [np.stack([p, np.zeros_like(p)]) for p in psi]
    return slates, [0 if a == 1 else 1 for a in answers]
