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


def information_gain(psi: torch.Tensor, samples: torch.Tensor,
                     likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> torch.Tensor:
    """Mutual information of every query with the weights: psi ``[P, D]``, samples ``[N, D]`` -> ``[P]``.

    Computed in the samples' dtype (float32 samples are about twice as fast as float64).
    """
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


def best_pair(features: torch.Tensor, samples: torch.Tensor,
              likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> tuple[int, int, float, torch.Tensor]:
    """The most informative pair among ``M`` trajectories with features ``[M, D]``.

    Returns ``(i, j, gain, gains)``, ``gains`` ``[M (M - 1) / 2]`` in :func:`pair_indices` order; the first
    best pair wins ties.
    """
    pairs = pair_indices(features.shape[0])
    psi = features[pairs[:, 0]] - features[pairs[:, 1]]  # [P, D]
    gains = information_gain(psi.to(samples.dtype), samples, likelihood)
    k = int(torch.argmax(gains))
    return int(pairs[k, 0]), int(pairs[k, 1]), float(gains[k]), gains
