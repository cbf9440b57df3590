"""Sequential Monte Carlo belief updates (resample-move; Chopin 2002, Del Moral, Doucet and Jasra 2006).

The belief's samples ``x_1..x_N`` (with log-weights ``l_n``, 0 when equally weighted) approximate the
posterior given the evidence so far. New evidence with log-likelihood ``L(w)`` changes it to

    l_n <- l_n + L(x_n)                      (reweight: the new posterior over the old one is ``exp L``),
    ESS = (sum_n e^{l_n})^2 / sum_n e^{2 l_n},

and when that keeps ``ESS >= ess_threshold * N`` the weighted particles are kept for the next update; the
belief's (equally weighted) samples are then a systematic resample of them.

Otherwise the evidence enters in stages (adaptive tempering: Jasra, Stephens, Doucet and Tsagaris 2011;
Del Moral, Doucet and Jasra 2012): with ``phi`` the fraction of ``L`` taken in so far (0 at first), the
next stage takes the largest ``delta`` in ``(0, 1 - phi]`` whose reweight ``l_n + delta L(x_n)`` keeps
``ESS = ess_threshold * N`` (found by bisection, 50 halvings), sets ``phi <- phi + delta``, resamples
(systematic resampling, Kitagawa 1996: one uniform ``U ~ U[0, 1)`` from the explicit generator, particle
``n`` copied once for each ``(i + U) / N`` with ``i = 0..N-1`` in its slice of the cumulative weights) and
moves every particle by ``move_steps`` Metropolis steps that leave the stage's density ``old posterior x
exp(phi L)`` invariant: the kernel of :func:`credtorch.belief.mcmc.adaptive_metropolis`, one chain per
particle, its Gaussian proposal fixed to ``2.4^2 / d`` times the resampled particles' covariance (no
adaptation during the move, so each step is an exact Metropolis step). Stages repeat until ``phi = 1``. So
evidence that the old particles explain badly (a demonstration, many answers at once) never reduces them
to a handful of copies; an answer that keeps the ESS above the threshold is one plain reweight, and one
that does not is taken in over as many stages as it needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from credtorch.belief.mcmc import AdaptiveMetropolisConfig, adaptive_metropolis
from credtorch.errors import CredError


@dataclass(frozen=True)
class SMCConfig:
    """``ess_threshold``: resample-move when the ESS falls below this fraction of the particles (0..1];
    ``move_steps``: Metropolis steps per move."""

    ess_threshold: float = 0.5
    move_steps: int = 5

    def __post_init__(self) -> None:
        if not 0.0 < self.ess_threshold <= 1.0:
            raise CredError(f"the SMC ESS threshold is a fraction in (0, 1], got {self.ess_threshold}")
        if self.move_steps < 1:
            raise CredError(f"an SMC move takes at least 1 Metropolis step, got {self.move_steps}")


def normalised_log_weights(log_w: torch.Tensor) -> torch.Tensor:
    """``l - logsumexp(l)``: ``[N] -> [N]``."""
    return log_w - torch.logsumexp(log_w, 0)


def ess_of(log_w: torch.Tensor) -> float:
    """Kish's effective sample size ``(sum e^l)^2 / sum e^{2l}`` of log-weights ``[N]``."""
    l = normalised_log_weights(log_w)
    return float(torch.exp(-torch.logsumexp(2 * l, 0)))


def systematic_resample(log_w: torch.Tensor, generator: torch.Generator, n: int | None = None) -> torch.Tensor:
    """Indices ``[n]`` (default ``N``) of a systematic resample of log-weights ``[N]`` (module docstring)."""
    N = log_w.shape[0]
    n = N if n is None else n
    w = torch.exp(normalised_log_weights(log_w.to(torch.float64)))
    cdf = torch.cumsum(w, 0)
    cdf[-1] = 1.0  # rounding: the last slice ends at 1
    u = (torch.arange(n, dtype=torch.float64) + torch.rand((), generator=generator, dtype=torch.float64)) / n
    return torch.searchsorted(cdf, u, right=True).clamp_max(N - 1)


def metropolis_move(log_density: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, steps: int,
                    generator: torch.Generator) -> tuple[torch.Tensor, float]:
    """``steps`` Metropolis steps of every particle ``x`` ``[N, D]`` (one chain each) with the proposal fixed
    to ``2.4^2 / d`` times their covariance: ``(moved [N, D], acceptance)``."""
    cfg = AdaptiveMetropolisConfig(num_chains=x.shape[0], burn_in=steps - 1, num_steps=1,
                                   adapt_start=steps + 1)  # adapt_start past the last step: no adaptation
    res = adaptive_metropolis(log_density, x, cfg, generator)
    return res.chains[:, -1], res.acceptance


def smc_update(particles: torch.Tensor, log_w: torch.Tensor, new_log_likelihood: Callable[[torch.Tensor], torch.Tensor],
               old_log_posterior: Callable[[torch.Tensor], torch.Tensor], config: SMCConfig,
               generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """One update (module docstring): particles ``[N, D]``, their log-weights ``[N]``, the new evidence's
    log-likelihood ``L`` (``[M, D] -> [M]``), the log posterior before it (``[M, D] -> [M]``) -> ``(samples
    [N, D] equally weighted, particles [N, D], log-weights [N], diagnostics)``; ``diagnostics["stages"]``
    counts the resample-moves. A stage's moves evaluate ``old_log_posterior + phi L``, each term once."""
    ell = new_log_likelihood(particles)
    if not bool(torch.isfinite(log_w + ell).any()):
        raise CredError("the new evidence has probability 0 under every sample of the belief")
    N = particles.shape[0]
    target = config.ess_threshold * N
    diag: dict = {"sampler": "smc", "ess_before": ess_of(log_w + ell), "resampled": False, "stages": 0}
    x, phi, acc = particles, 0.0, []
    while ess_of(log_w + (1.0 - phi) * ell) < target:
        lo, hi = 0.0, 1.0 - phi
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if ess_of(log_w + mid * ell) >= target:
                lo = mid
            else:
                hi = mid
        if config.ess_threshold >= 1.0:  # no reweight keeps an ESS of N: all of it, one resample-move
            delta = 1.0 - phi
        elif lo > 1e-9:  # smaller steps (rounding in the ESS) would not end the loop
            delta = lo
        elif bool(torch.isinf(ell[torch.isfinite(log_w)]).any()):
            delta = hi  # impossible for enough particles: the smallest step removes them, nearly unweighted
        else:
            delta = 1.0 - phi  # no step keeps the threshold (a threshold of 1): all of it, one resample-move
        if phi + delta <= phi:  # a step below float64's resolution at phi
            delta = 1.0 - phi
        phi = min(1.0, phi + delta)
        idx = systematic_resample(log_w + delta * ell, generator)
        rest = 1.0 - phi

        def stage_density(w: torch.Tensor, phi: float = phi) -> torch.Tensor:
            old = old_log_posterior(w)
            inside = torch.isfinite(old)  # the new evidence is evaluated where the old posterior is positive
            out = old.clone()
            if bool(inside.any()):
                out[inside] = old[inside] + phi * new_log_likelihood(w[inside])
            return out

        x, a = metropolis_move(stage_density, x[idx], config.move_steps, generator)
        acc.append(a)
        log_w = torch.zeros(N, dtype=torch.float64)
        ell = new_log_likelihood(x) if rest > 0.0 else torch.zeros(N, dtype=torch.float64)
        diag["stages"] += 1
        if rest == 0.0:
            break
    if diag["stages"]:
        diag.update(resampled=True, acceptance=sum(acc) / len(acc))
    log_w = normalised_log_weights(log_w + (1.0 - phi) * ell)
    if bool((log_w == log_w[0]).all()):  # equally weighted: the particles are the samples
        return x, x, torch.zeros(N, dtype=torch.float64), diag
    samples = x[systematic_resample(log_w, generator)]
    return samples, x, log_w, diag
