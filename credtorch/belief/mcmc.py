"""Adaptive Metropolis (Haario, Saksman and Tamminen, 2001), run as many vectorised chains.

Every chain proposes ``x' = x + L_t z``, ``z ~ N(0, I)``, with ``L_t L_t^T = C_t``:

    C_t = s_d * (Cov_0 + eps * I)                          for t < t_0 (``adapt_start``),
    C_t = s_d * (Cov(history up to t - 1) + eps * I)       afterwards,     s_d = 2.4^2 / d,

and accepts with probability ``min(1, p(x') / p(x))``. ``s_d`` is Haario's choice (the optimal scaling of
Gelman, Roberts and Gilks); ``eps`` keeps ``C_t`` positive definite.

One deliberate difference from the single-chain algorithm: the history whose covariance adapts the
proposal is pooled over all chains (inter-chain adaptation, Craiu, Rosenthal and Yang 2009), and
``Cov_0`` is the covariance of the chains' starting points. Our chains are short (a few hundred steps,
restarted at every belief update from the previous posterior's samples); a per-chain history that short
estimates a covariance badly and the proposals shrink. The pooled history has ``C`` times more points
and the proposal remains a fixed function of the past, so the adaptation argument of Haario et al.
carries over. After ``burn_in`` steps every ``thin``-th state is kept.

:func:`effective_sample_size` is the multi-chain ESS of Gelman et al. (BDA3, Sec. 11.5) with Geyer's
initial monotone sequence, per dimension.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch


@dataclass(frozen=True)
class AdaptiveMetropolisConfig:
    """Defaults measured to give >= 1,000 effective samples per belief update of a 4-D belief at 30
    answers in under 100 ms on 2 CPU cores (``cred bench``): the cost of a step is mostly fixed overhead,
    so many chains (1,000) and few steps (30 burn-in, 50 kept) are cheapest; the chains restart from the
    previous posterior, so a short burn-in suffices."""

    num_chains: int = 1000
    burn_in: int = 30
    num_steps: int = 50
    thin: int = 1
    adapt_start: int = 10
    initial_scale: float = 0.1
    eps: float = 1e-6


@dataclass(frozen=True, eq=False)
class MCMCResult:
    """``chains`` ``[C, K, D]``: ``K`` kept states of ``C`` chains; ``acceptance`` the mean acceptance rate."""

    chains: torch.Tensor
    acceptance: float

    @property
    def samples(self) -> torch.Tensor:
        """All kept states, chain after chain. Shape ``[C * K, D]``."""
        return self.chains.reshape(-1, self.chains.shape[-1])

    def ess(self) -> float:
        """The smallest per-dimension effective sample size."""
        return float(effective_sample_size(self.chains).min())


def adaptive_metropolis(log_density: Callable[[torch.Tensor], torch.Tensor], init: torch.Tensor,
                        config: AdaptiveMetropolisConfig, generator: torch.Generator) -> MCMCResult:
    """Sample ``log_density`` (``[C, D] -> [C]``, ``-inf`` outside the support) from ``init`` ``[C, D]``."""
    C, D = init.shape
    dtype = init.dtype
    sd = 2.4 ** 2 / D
    eye = torch.eye(D, dtype=dtype)
    x = init.clone()
    lp = log_density(x)
    if not torch.isfinite(lp).all():
        raise ValueError("every chain must start inside the support")
    # pooled history statistics (batched Welford): count, mean [D], sum of squared deviations [D, D]
    n, mean = C, x.mean(0)
    m2 = (x - mean).T @ (x - mean)
    cov0 = m2 / max(C - 1, 1) if C > D else config.initial_scale ** 2 * eye
    chol = _safe_cholesky(sd * (cov0 + config.eps * eye), eye)
    total = config.burn_in + config.num_steps * config.thin
    kept = torch.empty(C, config.num_steps, D, dtype=dtype)
    accepted = 0
    for t in range(1, total + 1):
        prop = x + torch.randn(C, D, generator=generator, dtype=dtype) @ chol.T
        lp_prop = log_density(prop)
        log_u = torch.rand(C, generator=generator, dtype=dtype).log()
        acc = log_u < lp_prop - lp
        x = torch.where(acc[:, None], prop, x)
        lp = torch.where(acc, lp_prop, lp)
        if t > config.burn_in:
            accepted += int(acc.sum())
        batch_mean = x.mean(0)
        delta = batch_mean - mean
        dev = x - batch_mean
        n_new = n + C
        mean = mean + delta * (C / n_new)
        m2 = m2 + dev.T @ dev + torch.outer(delta, delta) * (n * C / n_new)
        n = n_new
        if t >= config.adapt_start:
            chol = _safe_cholesky(sd * (m2 / (n - 1) + config.eps * eye), eye)
        j = t - config.burn_in
        if j > 0 and j % config.thin == 0:
            kept[:, j // config.thin - 1] = x
    acceptance = accepted / max(1, C * config.num_steps * config.thin)
    return MCMCResult(kept, acceptance)


def _safe_cholesky(cov: torch.Tensor, eye: torch.Tensor) -> torch.Tensor:
    L, info = torch.linalg.cholesky_ex(cov)
    if bool((info != 0).any()):
        L = torch.linalg.cholesky(cov + 1e-6 * eye)
    return L


def effective_sample_size(chains: torch.Tensor) -> torch.Tensor:
    """Multi-chain ESS per dimension (BDA3 with Geyer's initial monotone sequence). chains ``[C, K, D]``
    -> ``[D]``."""
    C, K, D = chains.shape
    x = chains.to(torch.float64)
    if K < 4:
        return torch.full((D,), float(C * K), dtype=torch.float64)
    centred = x - x.mean(dim=1, keepdim=True)
    n = 1 << math.ceil(math.log2(2 * K))
    f = torch.fft.rfft(centred, n=n, dim=1)
    acov = torch.fft.irfft(f * f.conj(), n=n, dim=1)[:, :K] / K  # [C, K, D] autocovariance per chain
    chain_var = acov[:, 0] * K / (K - 1)  # [C, D]
    W = chain_var.mean(0)
    B_over_n = x.mean(dim=1).var(dim=0) if C > 1 else torch.zeros(D, dtype=torch.float64)
    var_plus = W * (K - 1) / K + B_over_n
    rho = 1.0 - (W - acov.mean(0)) / var_plus  # [K, D]
    rho[0] = 1.0
    ess = torch.empty(D, dtype=torch.float64)
    for d in range(D):
        r = rho[:, d]
        if not bool(torch.isfinite(r).all()) or float(var_plus[d]) <= 0:
            ess[d] = float(C * K)
            continue
        pairs = r[: (K // 2) * 2].view(-1, 2).sum(1)  # Geyer: Gamma_m = rho_2m + rho_2m+1
        positive = pairs > 0
        m = int(positive.long().cumprod(0).sum())
        gam = pairs[:max(m, 1)]
        gam = torch.cummin(gam, dim=0).values  # initial monotone sequence
        tau = -1.0 + 2.0 * float(gam.sum())
        ess[d] = C * K / max(tau, 1.0 / math.log10(C * K + 10))
    return ess
