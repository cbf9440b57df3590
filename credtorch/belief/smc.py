"""Sequential Monte Carlo belief updates (resample-move; Chopin 2002, Del Moral, Doucet and Jasra 2006).

The belief's samples ``x_1..x_N`` (with log-weights ``l_n``, 0 when equally weighted) approximate the
posterior given the evidence so far. New evidence with log-likelihood ``L(w)`` changes it to

    l_n <- l_n + L(x_n)                      (reweight: the new posterior over the old one is ``exp L``),
    ESS = (sum_n e^{l_n})^2 / sum_n e^{2 l_n},

and when ``ESS < ess_threshold * N`` the particles are resampled (systematic resampling, Kitagawa 1996:
one uniform ``U ~ U[0, 1)`` from the explicit generator, particle ``n`` copied once for each
``(i + U) / N`` with ``i = 0..N-1`` in its slice of the cumulative weights) and then moved by
``move_steps`` Metropolis steps that leave the new posterior invariant: the kernel of
:func:`credtorch.belief.mcmc.adaptive_metropolis`, one chain per particle, its Gaussian proposal fixed to
``2.4^2 / d`` times the resampled particles' covariance (no adaptation during the move, so each step is an
exact Metropolis step). Otherwise the weighted particles are kept for the next update; the belief's
(equally weighted) samples are then a systematic resample of them.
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


def smc_update(particles: torch.Tensor, log_w: torch.Tensor, new_log_likelihood: torch.Tensor,
               log_posterior: Callable[[torch.Tensor], torch.Tensor], config: SMCConfig,
               generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """One update: particles ``[N, D]``, their log-weights ``[N]``, the new evidence's log-likelihood at them
    ``[N]``, the new log posterior (``[M, D] -> [M]``) -> ``(samples [N, D] equally weighted, particles
    [N, D], log-weights [N], diagnostics)``."""
    log_w = log_w + new_log_likelihood
    if not bool(torch.isfinite(log_w).any()):
        raise CredError("the new evidence has probability 0 under every sample of the belief")
    log_w = normalised_log_weights(log_w)
    ess = ess_of(log_w)
    N = particles.shape[0]
    diag = {"sampler": "smc", "ess_before": ess, "resampled": False}
    if ess < config.ess_threshold * N:
        x = particles[systematic_resample(log_w, generator)]
        x, acc = metropolis_move(log_posterior, x, config.move_steps, generator)
        diag.update(resampled=True, acceptance=acc)
        return x, x, torch.zeros(N, dtype=torch.float64), diag
    if bool((log_w == log_w[0]).all()):  # still equally weighted: the particles are the samples
        return particles, particles, torch.zeros(N, dtype=torch.float64), diag
    samples = particles[systematic_resample(log_w, generator)]
    return samples, particles, log_w, diag
