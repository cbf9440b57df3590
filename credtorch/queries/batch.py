"""Batch queries: ask ``b`` questions at once (Biyik and Sadigh 2018, "Batch Active Preference-Based
Learning of Reward Functions", CoRL).

Given a generator's ``P`` candidate pairs, their ``psi = Phi(A) - Phi(B)`` ``[P, D]`` and their acquisition
scores ``[P]`` (mutual information, Eq. 2, by default; higher is better), :func:`select_batch` picks ``b``
of them. Every decision is made in float64; ties go to the lowest candidate index. Distances are Euclidean
between the candidates' ``psi``.

``greedy``
    the ``b`` best scores (Biyik and Sadigh's "greedy selection"): ignores that near-equal questions
    teach the same thing.
``medoids`` (Biyik and Sadigh's "medoids selection")
    the pool of the ``M = min(P, POOL_FACTOR * b)`` best-scoring candidates is clustered by k-medoids into
    ``b`` clusters and the ``b`` medoids are asked: the medoids ``S`` (``|S| = b``, ``S`` within the pool)
    minimise ``sum_{x in pool} min_{s in S} ||x - s||``. Exact (every ``b``-subset of the pool, the first in
    lexicographic order on ties) when there are at most :data:`EXACT_MEDOIDS_SUBSETS` subsets; else PAM
    (Kaufman and Rousseeuw 1990): greedy BUILD, then the best single medoid/non-medoid SWAP while one
    lowers the objective (a local optimum).
``boundary_medoids`` (Biyik and Sadigh's "boundary medoids selection")
    as ``medoids``, restricted to the pool's candidates that are vertices of the convex hull of the pool's
    ``psi`` (``psi_i`` is not a convex combination of the other distinct ``psi``'s: an LP feasibility test,
    HiGHS, which works in any dimension and for degenerate point sets). The paper's argument: the queries
    of the hull's boundary cut the belief most. If fewer than ``b`` are vertices, the best-scoring
    non-vertices of the pool join them (in score order) so that ``b`` can be asked.
``successive_elimination`` (Biyik and Sadigh's "successive elimination")
    from the pool of the ``M`` best, repeatedly take the closest pair of remaining candidates (the first
    ``(i, j)``, ``i < j``, in pool order on ties) and drop the one with the lower score (the later one on
    equal scores) until ``b`` remain.
``dpp`` (Kulesza and Taskar 2012, greedy MAP of Chen, Zhang and Zhou 2018)
    over all candidates, the L-ensemble ``L_ij = q_i S_ij q_j`` with quality ``q_i`` the score and
    similarity ``S_ij = exp(-||psi_i - psi_j||^2 / (2 sigma^2))``, ``sigma`` the median distance between
    distinct candidates (1 when all coincide); greedily add the candidate that maximises
    ``det L_{Y + i}`` (its Schur complement ``d_i^2 = L_ii - L_{iY} L_Y^{-1} L_{Yi}``, by incremental
    Cholesky). When no candidate adds volume (every ``d_i^2 <= DPP_EPS``, e.g. all remaining scores 0)
    the best-scoring remaining candidate is added.

The pool selections (medoids, boundary medoids, successive elimination) return the ``b`` chosen in
decreasing score order; greedy and the DPP in the order chosen.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from scipy.optimize import linprog

from credtorch.belief.evidence import PairModel
from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B
from credtorch.core.metrics import evenly_spaced
from credtorch.core.types import Query
from credtorch.errors import CredError
from credtorch.queries.acquisition import acquisition_generator, get_acquisition
from credtorch.queries.information import DISTINCT_ATOL, distinct_pairs, information_gain, pair_indices

#: The batch selection rules (module docstring).
BATCH_METHODS = ("greedy", "medoids", "boundary_medoids", "successive_elimination", "dpp")
#: The pool of the pool-based rules: the ``POOL_FACTOR * b`` best-scoring candidates.
POOL_FACTOR = 4
#: k-medoids is solved exactly by enumeration up to this many ``b``-subsets of the pool, else by PAM.
EXACT_MEDOIDS_SUBSETS = 20000
#: A DPP candidate whose Schur complement is at most this adds no volume.
DPP_EPS = 1e-12


def check_batch_method(name: str) -> str:
    """``name`` if it is one of :data:`BATCH_METHODS`, else a one-line :class:`CredError`."""
    if name not in BATCH_METHODS:
        raise CredError(f"unknown batch method {name!r} (choose from {', '.join(BATCH_METHODS)})")
    return name


def check_batch_size(b: int, available: int) -> int:
    """``b`` if ``1 <= b <= available``, else a one-line :class:`CredError`."""
    if int(b) < 1:
        raise CredError(f"a batch asks at least 1 question, got {b}")
    if int(b) > int(available):
        raise CredError(f"a batch of {b} questions needs {b} different candidate pairs; the generator has "
                        f"{available}")
    return int(b)


def _by_score(scores: torch.Tensor) -> torch.Tensor:
    """Indices by decreasing score, the lowest index first among equal scores. ``[P]``."""
    return torch.sort(-scores.to(torch.float64), stable=True).indices


def greedy(psi: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """The ``b`` best scores: ``[P, D], [P] -> [b]`` long."""
    return _by_score(scores)[:b]


def pool_of(scores: torch.Tensor, b: int) -> torch.Tensor:
    """The pool of the pool-based rules: the ``min(P, POOL_FACTOR * b)`` best, by decreasing score. ``[M]``."""
    return _by_score(scores)[: min(scores.shape[0], POOL_FACTOR * b)]


def medoid_cost(dist: torch.Tensor, medoids) -> float:
    """The k-medoids objective ``sum_x min_{s in medoids} dist[x, s]``: ``dist`` ``[M, M]``."""
    return float(dist[:, list(medoids)].amin(dim=1).sum())


def k_medoids(dist: torch.Tensor, k: int) -> list[int]:
    """``k`` medoids of the ``M`` points of the distance matrix ``dist`` ``[M, M]`` (float64): exact when
    ``C(M, k) <= EXACT_MEDOIDS_SUBSETS`` (the first optimal subset in lexicographic order), else PAM
    (module docstring). Returns sorted point indices."""
    M = dist.shape[0]
    if k >= M:
        return list(range(M))
    if math.comb(M, k) <= EXACT_MEDOIDS_SUBSETS:
        best, best_cost = None, math.inf
        for subset in itertools.combinations(range(M), k):
            c = medoid_cost(dist, subset)
            if c < best_cost - 1e-12:
                best, best_cost = list(subset), c
        return best
    # PAM BUILD: the point that lowers the objective most, one at a time
    chosen: list[int] = [int(torch.argmin(dist.sum(dim=0)))]
    while len(chosen) < k:
        near = dist[:, chosen].amin(dim=1)  # [M]
        costs = torch.minimum(near[:, None], dist).sum(dim=0)  # [M]: the objective with each point added
        costs[chosen] = math.inf
        chosen.append(int(torch.argmin(costs)))
    # PAM SWAP: the best improving (medoid, non-medoid) exchange, until none improves
    cost = medoid_cost(dist, chosen)
    while True:
        best_swap, best_cost = None, cost
        for a in range(k):
            for h in range(M):
                if h in chosen:
                    continue
                trial = chosen[:a] + [h] + chosen[a + 1:]
                c = medoid_cost(dist, trial)
                if c < best_cost - 1e-12:
                    best_swap, best_cost = trial, c
        if best_swap is None:
            return sorted(chosen)
        chosen, cost = best_swap, best_cost


def medoids(psi: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """k-medoids of the pool (module docstring): ``[P, D], [P] -> [b]`` long."""
    pool = pool_of(scores, b)
    x = psi[pool].to(torch.float64)
    picked = k_medoids(torch.cdist(x, x), b)
    return pool[torch.tensor(sorted(picked), dtype=torch.long)]


def hull_vertices(x: torch.Tensor) -> torch.Tensor:
    """Which rows of ``x`` ``[M, D]`` are vertices of their convex hull: bool ``[M]``. A row is a vertex when
    it is not a convex combination of the other rows that differ from it (LP feasibility, HiGHS); of equal
    rows only the first can be a vertex."""
    X = x.to(torch.float64).numpy()
    M = X.shape[0]
    out = torch.zeros(M, dtype=torch.bool)
    for i in range(M):
        same = np.all(np.abs(X - X[i]) <= 1e-12, axis=1)
        if np.argmax(same) != i:  # a repeat of an earlier row
            continue
        others = X[~same]
        if others.shape[0] == 0:
            out[i] = True
            continue
        n = others.shape[0]
        A_eq = np.vstack([others.T, np.ones((1, n))])
        b_eq = np.concatenate([X[i], [1.0]])
        res = linprog(np.zeros(n), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
        out[i] = res.status != 0  # infeasible: not inside the hull of the others
    return out


def boundary_medoids(psi: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """k-medoids of the pool's convex-hull vertices (module docstring): ``[P, D], [P] -> [b]`` long."""
    pool = pool_of(scores, b)
    x = psi[pool].to(torch.float64)
    vert = hull_vertices(x)
    idx = vert.nonzero().view(-1)
    if idx.numel() < b:  # too few vertices: the best-scoring others of the pool join them
        rest = (~vert).nonzero().view(-1)[: b - idx.numel()]
        return pool[torch.sort(torch.cat([idx, rest])).values]
    picked = k_medoids(torch.cdist(x[idx], x[idx]), b)
    return pool[idx[torch.tensor(sorted(picked), dtype=torch.long)]]


def successive_elimination(psi: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """Drop the lower-scoring of the closest remaining pair until ``b`` remain (module docstring):
    ``[P, D], [P] -> [b]`` long."""
    pool = pool_of(scores, b)
    x = psi[pool].to(torch.float64)
    s = scores[pool].to(torch.float64)
    alive = list(range(pool.numel()))
    dist = torch.cdist(x, x)
    while len(alive) > b:
        best, pair = math.inf, None
        for a in range(len(alive)):
            for c in range(a + 1, len(alive)):
                d = float(dist[alive[a], alive[c]])
                if d < best:
                    best, pair = d, (alive[a], alive[c])
        i, j = pair  # i before j in pool order: i scores at least as high
        alive.remove(j if s[i] >= s[j] else i)
    return pool[torch.tensor(alive, dtype=torch.long)]


def dpp_kernel(psi: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """The L-ensemble ``L = diag(q) S diag(q)`` of the module docstring: ``[P, D], [P] -> [P, P]`` float64."""
    x = psi.to(torch.float64)
    q = scores.to(torch.float64).clamp_min(0.0)
    d = torch.cdist(x, x)
    off = d[torch.triu(torch.ones_like(d, dtype=torch.bool), diagonal=1)]
    off = off[off > 1e-12]
    sigma = float(off.median()) if off.numel() else 1.0
    S = torch.exp(-d ** 2 / (2 * sigma ** 2))
    return q[:, None] * S * q[None, :]


def dpp_greedy(L: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """Greedy MAP of the DPP ``L`` ``[P, P]`` (Chen, Zhang and Zhou 2018, incremental Cholesky): ``[b]`` long,
    in the order chosen (module docstring for candidates that add no volume)."""
    P = L.shape[0]
    d2 = torch.diagonal(L).clone().to(torch.float64)  # Schur complements of the empty set
    C = torch.zeros(b, P, dtype=torch.float64)  # rows of the incremental Cholesky factor
    chosen: list[int] = []
    used = torch.zeros(P, dtype=torch.bool)
    for t in range(b):
        avail = torch.where(used, float("-inf"), d2)
        if float(avail.max()) > DPP_EPS:
            k = int(torch.argmax(avail))  # the first maximal index
        else:
            k = int(_by_score(torch.where(used, float("-inf"), scores.to(torch.float64)))[0])
        chosen.append(k)
        used[k] = True
        if float(d2[k]) > DPP_EPS:
            e = (L[k] - C[:t].T @ C[:t, k]) / math.sqrt(float(d2[k]))  # [P]
            C[t] = e
            d2 = d2 - e ** 2
        d2[k] = 0.0
    return torch.tensor(chosen, dtype=torch.long)


def dpp(psi: torch.Tensor, scores: torch.Tensor, b: int) -> torch.Tensor:
    """Greedy MAP of the quality-times-similarity DPP (module docstring): ``[P, D], [P] -> [b]`` long."""
    return dpp_greedy(dpp_kernel(psi, scores), scores, b)


_RULES = {"greedy": greedy, "medoids": medoids, "boundary_medoids": boundary_medoids,
          "successive_elimination": successive_elimination, "dpp": dpp}


def select_batch(psi: torch.Tensor, scores: torch.Tensor, b: int, method: str = "greedy") -> torch.Tensor:
    """``b`` of the ``P`` candidates ``psi`` ``[P, D]`` with scores ``[P]`` by ``method``
    (:data:`BATCH_METHODS`): distinct indices ``[b]`` long. A ``b`` outside ``1..P`` or an unknown method is
    a one-line :class:`CredError`."""
    check_batch_method(method)
    if psi.ndim != 2 or scores.shape != (psi.shape[0],):
        raise CredError(f"batch candidates are psi [P, D] and scores [P], got {tuple(psi.shape)} and "
                        f"{tuple(scores.shape)}")
    check_batch_size(b, psi.shape[0])
    out = _RULES[method](psi.to(torch.float64), scores.to(torch.float64), int(b))
    assert out.numel() == b and out.unique().numel() == b
    return out


def batch_information(psi: torch.Tensor, samples: torch.Tensor, likelihood) -> float:
    """The mutual information between the ``b`` answers of a batch and the weights, in nats:
    ``I(I_1..I_b; w) = H(I_1..I_b) - sum_i E_w[H(I_i | w)]`` (answers independent given ``w``), estimated
    from ``samples`` ``[N, D]`` by enumerating all ``R^b`` answer combinations (``R`` = 2, or 3 with
    "about equal"). psi ``[b, D]``. At most ``b log 2`` (strict answers); equal to Eq. 2 for ``b = 1``."""
    answers = [PREFER_A, PREFER_B] + ([ABOUT_EQUAL] if likelihood.allows_equal else [])
    R, b = len(answers), psi.shape[0]
    if R ** b > 1 << 16:
        raise CredError(f"the information of a batch enumerates {R}^{b} answer combinations; at most 2^16")
    w = samples.to(torch.float64)
    x = psi.to(torch.float64)
    lp = torch.stack([torch.stack([likelihood.log_likelihood(x[i:i + 1], torch.tensor([float(a)]), w)
                                   for a in answers]) for i in range(b)])  # [b, R, N]
    p = lp.exp()
    cond = -torch.where(p > 0, p * lp, 0.0).sum(dim=1).mean(dim=1).sum()  # sum_i E_w H(I_i | w)
    joint = lp[0]  # [R, N]: log P(answers so far | w_n)
    for i in range(1, b):
        joint = (joint[:, None, :] + lp[i][None, :, :]).reshape(-1, w.shape[0])
    pbar = joint.exp().mean(dim=1)  # [R^b]
    marginal = -torch.xlogy(pbar, pbar).sum()
    return float((marginal - cond).clamp_min(0.0))


def unique_candidates(features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The candidate pairs of ``B`` trajectories with features ``[B, D]`` that may be asked together:
    ``(pairs [P', 2], psi [P', D])`` of the pairs (in :func:`~credtorch.queries.information.pair_indices`
    order) whose two trajectories differ (:func:`~credtorch.queries.information.distinct_pairs`) and that
    show a pair of routes not already shown by an earlier pair (routes with the same features are the same
    route): no query is two equal routes, and no pair is asked twice in a batch."""
    pairs = pair_indices(features.shape[0])
    f = features.to(torch.float64)
    psi = f[pairs[:, 0]] - f[pairs[:, 1]]  # [P, D]
    keep = distinct_pairs(psi)
    key = torch.round(f / DISTINCT_ATOL).to(torch.int64)  # routes equal to DISTINCT_ATOL share a key
    seen: set = set()
    for k in range(pairs.shape[0]):
        if not bool(keep[k]):
            continue
        a, c = tuple(key[pairs[k, 0]].tolist()), tuple(key[pairs[k, 1]].tolist())
        sig = (min(a, c), max(a, c))
        if sig in seen:
            keep[k] = False
        seen.add(sig)
    return pairs[keep], psi[keep]


def candidate_scores(features: torch.Tensor, belief, info) -> torch.Tensor:
    """The acquisition scores ``[P]`` float64 of pairs of trajectories ``features`` ``[P, 2, D]``: ``info.acquisition``
    (:data:`~credtorch.queries.acquisition.ACQUISITIONS`) on ``info.num_samples`` evenly strided belief
    samples, every candidate in float64 (mutual information: Eq. 2)."""
    samples = evenly_spaced(belief.samples, info.num_samples).to(torch.float64)
    f = features.to(torch.float64)
    if info.acquisition == "mutual_information":
        return information_gain(f[:, 0] - f[:, 1], samples, belief.likelihood)
    return get_acquisition(info.acquisition)(f, samples, PairModel(belief.likelihood), acquisition_generator(belief))


def batch_of_rollouts(ro, belief, info, b: int, method: str = "greedy", at_most: bool = False) -> list:
    """``b`` queries among the pairs of the rollouts of the first environment of ``ro``
    (:class:`~credtorch.planning.base.Rollouts`, features ``[E, B, D]``): the candidates of
    :func:`unique_candidates`, scored by :func:`candidate_scores`, chosen by :func:`select_batch`. Each
    query's ``info_gain`` is its own mutual information (Eq. 2, float64). ``at_most``: fewer than ``b``
    candidates give a batch of all of them (none: ``[]``) instead of a :class:`CredError`."""
    check_batch_method(method)
    pairs, psi = unique_candidates(ro.features[0])
    if at_most:
        b = min(int(b), pairs.shape[0])
        if b == 0:
            return []
    check_batch_size(b, pairs.shape[0])
    scores = candidate_scores(ro.features[0][pairs], belief, info)
    chosen = select_batch(psi, scores, b, method)
    samples = evenly_spaced(belief.samples, info.num_samples).to(torch.float64)
    gains = information_gain(psi[chosen].to(torch.float64), samples, belief.likelihood)
    return [Query(ro.trajectory(0, int(pairs[k, 0])), ro.trajectory(0, int(pairs[k, 1])), ro.batch.mdps[0],
                  float(g)) for k, g in zip(chosen.tolist(), gains.tolist())]
