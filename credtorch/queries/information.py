"""Information gain of a pairwise query (paper, Eq. 2), estimated from belief samples.

    f(A, B) = H(w) - E_I[H(w | I)] = I(I; w) = H(I) - E_w[H(I | w)]
            ~ h(mean_n p_n) - mean_n h(p_n),        p_n = P(I = +1 | w_n),   h = binary entropy,

the mutual information between the answer and the weights (Erdem et al. 2020), in nats. It lies in
``[0, log 2]``: at most one bit can be learned from a binary answer, and it is 0 when both trajectories
have the same features (``psi = 0``, so ``p_n = 1/2`` for every sample).

With logits ``l = w . psi / tau``: ``h(sigmoid(l)) = softplus(l) - sigmoid(l) * l`` (stable for any ``l``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from credtorch.belief.likelihood import BoltzmannLikelihood

LOG2 = math.log(2.0)


def binary_entropy(p: torch.Tensor) -> torch.Tensor:
    """``-p log p - (1 - p) log(1 - p)`` in nats, 0 at the ends."""
    return -(torch.xlogy(p, p) + torch.xlogy(1 - p, 1 - p))


#: The most ``P x N`` entries :func:`information_gain` computes at once (about 16 MB per float32 temporary).
BLOCK_ELEMENTS = 1 << 22


def information_gain(psi: torch.Tensor, samples: torch.Tensor,
                     likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> torch.Tensor:
    """Mutual information of every query with the weights: psi ``[P, D]``, samples ``[N, D]`` -> ``[P]``.

    Computed in the samples' dtype (float32 samples are about twice as fast as float64), in blocks of
    queries of at most :data:`BLOCK_ELEMENTS` ``P x N`` entries (each query's gain is computed from its own
    row alone; the blocks bound the memory, ``[P, N]`` temporaries of 128,520 pairs and 5,000 samples would
    take about 8 GB, and may move a float64 gain by a few ulps, far below :data:`TIE_ATOL`).
    """
    rows = max(1, BLOCK_ELEMENTS // max(1, samples.shape[0]))
    if psi.shape[0] > rows:
        return torch.cat([information_gain(psi[i:i + rows], samples, likelihood)
                          for i in range(0, psi.shape[0], rows)])
    logits = likelihood.logits(psi, samples)  # [P, N]
    n = logits.shape[1]
    sp = F.softplus(logits)  # -log(1 - p)
    p = torch.exp(logits - sp)  # sigmoid(l) = exp(l - softplus(l)), reusing the softplus
    cond = (sp.sum(1) - torch.linalg.vecdot(p, logits)) / n  # E_w[H(I | w)], [P]
    marginal = binary_entropy(p.mean(1))  # H(I), [P]
    return (marginal - cond).clamp(0.0, LOG2)


def pair_indices(n: int) -> torch.Tensor:
    """All unordered pairs ``i < j`` of ``n`` items, row-major. Shape ``[n (n - 1) / 2, 2]``."""
    return torch.triu_indices(n, n, offset=1).T


#: Pairs whose float32 gain is within ``SCREEN_ATOL`` nats of the best float32 gain of their environment
#: are recomputed in float64 before one is chosen. float32 and float64 gains of the same pair differ by at
#: most about ``2e-6`` nats with 5,000 samples (1.5e-6 seen between AVX-512 and AVX2 kernels), so the
#: float64 best pair is always among the screened ones.
SCREEN_ATOL = 1e-3
#: Float64 gains within ``TIE_ATOL`` nats of the best are a tie, won by the lowest pair index (float64
#: rounding noise of a gain is below ``1e-13``).
TIE_ATOL = 1e-10
#: Two trajectories whose features differ by at most ``DISTINCT_ATOL`` in every component are the same to
#: a person (same states give the same features; features are sums of per-move values of order 1-100): no
#: pair of them is ever asked (:func:`distinct_pairs`).
DISTINCT_ATOL = 1e-9


def distinct_pairs(psi: torch.Tensor) -> torch.Tensor:
    """Which candidate pairs show two different trajectories: ``psi`` ``[..., D]`` -> bool ``[...]``, False
    where ``|psi|`` is at most :data:`DISTINCT_ATOL` in every component."""
    return psi.abs().amax(dim=-1) > DISTINCT_ATOL


def most_informative(psi: torch.Tensor, samples: torch.Tensor,
                     likelihood: BoltzmannLikelihood = BoltzmannLikelihood(),
                     allowed: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The most informative query of each of ``E`` groups of ``P`` candidates, decided in float64.

    psi ``[E, P, D]``, samples ``[N, D]`` -> ``(best [E] long, gains [E, P] float64)``. ``allowed``
    ``[E, P]`` bool: only these candidates may be chosen (a group with none returns index 0; the caller
    checks ``allowed``).

    Every gain is first computed in float32 (the fast path); the candidates within :data:`SCREEN_ATOL` of
    their group's best are recomputed in float64, and the winner is the lowest index whose float64 gain
    is within :data:`TIE_ATOL` of the best float64 gain. ``gains`` holds the float64 values of the
    screened candidates and the float32 values (cast) of the others, so ``gains[e, best[e]]`` is exact to
    float64 and the choice does not depend on the CPU's float32 kernels.
    """
    E, P, D = psi.shape
    s64 = samples.to(torch.float64)
    g32 = information_gain(psi.reshape(-1, D).float(), s64.float(), likelihood).view(E, P)  # [E, P]
    screen = g32 if allowed is None else torch.where(allowed, g32, float("-inf"))
    cand = screen >= screen.amax(dim=1, keepdim=True) - SCREEN_ATOL  # [E, P]
    if allowed is not None:
        cand &= allowed
    e_idx, p_idx = cand.nonzero(as_tuple=True)
    gains = g32.to(torch.float64)
    gains[e_idx, p_idx] = information_gain(psi[e_idx, p_idx].to(torch.float64), s64, likelihood)
    refined = torch.where(cand, gains, float("-inf"))
    near = refined >= refined.amax(dim=1, keepdim=True) - TIE_ATOL
    return near.to(torch.int8).argmax(dim=1), gains  # argmax returns the first maximal index


def best_pair(features: torch.Tensor, samples: torch.Tensor,
              likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> tuple[int, int, float, torch.Tensor]:
    """The most informative pair among ``M`` trajectories with features ``[M, D]``
    (:func:`most_informative`).

    Returns ``(i, j, gain, gains)``, ``gains`` ``[M (M - 1) / 2]`` in :func:`pair_indices` order; the first
    best pair wins ties.
    """
    pairs = pair_indices(features.shape[0])
    psi = features[pairs[:, 0]] - features[pairs[:, 1]]  # [P, D]
    best, gains = most_informative(psi[None], samples, likelihood)
    k = int(best[0])
    return int(pairs[k, 0]), int(pairs[k, 1]), float(gains[0, k]), gains[0]
