"""What a verdict needs beyond a difference test: equivalence within margins set in advance, and how many
answers each user needs until the learned reward reaches the ground truth.

**Equivalence (TOST).** "No significant difference" is not "level": absence of evidence is not evidence of
absence. Two methods are *level* on a metric only where a two one-sided tests procedure (Schuirmann 1987,
"A comparison of the two one-sided tests procedure and the power approach for assessing the equivalence of
average bioavailability", J. Pharmacokinet. Biopharm. 15) rejects both ``H01: mean(d) <= -margin`` and
``H02: mean(d) >= +margin`` for the users' paired differences ``d = a - b``: each by a one-sided paired
t-test at level ``alpha``, the TOST p-value the larger of the two. It rejects exactly where the
``1 - 2 alpha`` t-interval of ``mean(d)`` lies inside ``(-margin, +margin)`` (:func:`tost_paired`). The
margin is a number of the metric's own units, written down before the runs (:data:`MARGINS`).

**Iterations to the ground truth (the paper's H2).** Per user, the first iteration from which a curve
(policy accuracy on the training map, say) stays at or above a threshold set before the run, up to the
budget; a user who never gets there is *censored* at the budget (:func:`iterations_to_truth`). Users are
compared paired by a Wilcoxon signed-rank test on the iterations with a censored user counted as
``budget + 1``, which can only understate a method that reaches the truth late or never
(:func:`compare_iterations_to_truth`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import stats as st

from credtorch.study.stats import ALPHA

#: Equivalence margins per metric, set before the runs: the largest difference of means between two methods
#: that still counts as level. Policy accuracy and Jaccard are fractions of states (0.02: one state in
#: fifty); the reward differences are percentages of each user's scale (2 points).
MARGINS: dict[str, float] = {"policy_accuracy": 0.02, "jaccard": 0.02, "reward_difference_pct": 2.0,
                             "paper_reward_difference_pct": 2.0, "normalised_regret_pct": 2.0}


@dataclass(frozen=True)
class Equivalence:
    """A TOST of paired users: ``mean_diff`` (``a - b``), its ``1 - 2 alpha`` t-interval ``low``, ``high``,
    the two one-sided p-values, ``p`` (their maximum), ``margin``, ``n`` users and whether the two are
    ``equivalent`` (``p < alpha``)."""

    mean_diff: float
    low: float
    high: float
    p_lower: float
    p_upper: float
    p: float
    margin: float
    n: int
    alpha: float
    equivalent: bool


def tost_paired(a: Sequence[float], b: Sequence[float], margin: float, alpha: float = ALPHA) -> Equivalence:
    """TOST of the paired values ``a`` and ``b`` (one per user, in the same order; pairs with a NaN are
    dropped) within ``(-margin, +margin)`` (module docstring). Fewer than 2 pairs, or a margin that is not
    positive and finite: a ``ValueError``. Differences that are all equal have no spread: equivalent
    exactly when that difference lies inside the margins (p 0 or 1)."""
    if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin > 0):
        raise ValueError(f"the equivalence margin must be a positive number, got {margin!r}")
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired values of different lengths: {x.shape} and {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = x[keep] - y[keep]
    n = int(d.size)
    if n < 2:
        raise ValueError(f"a TOST needs at least 2 paired users, got {n}")
    mean = float(d.mean())
    se = float(d.std(ddof=1)) / math.sqrt(n)
    if se == 0.0:
        inside = -margin < mean < margin
        p_lo = p_hi = 0.0 if inside else 1.0
        return Equivalence(mean, mean, mean, p_lo, p_hi, max(p_lo, p_hi), float(margin), n, alpha, inside)
    df = n - 1
    p_lo = float(st.t.sf((mean + margin) / se, df))  # H01: mean <= -margin
    p_hi = float(st.t.cdf((mean - margin) / se, df))  # H02: mean >= +margin
    half = float(st.t.ppf(1.0 - alpha, df)) * se
    p = max(p_lo, p_hi)
    return Equivalence(mean, mean - half, mean + half, p_lo, p_hi, p, float(margin), n, alpha, p < alpha)


def iterations_to_truth(iterations: Sequence[int], values: Sequence[float], threshold: float) -> int | None:
    """The first of ``iterations`` (ascending) from which ``values`` stay ``>= threshold`` up to the last;
    ``None`` (censored) where the last value is below it or is not a number."""
    its = list(iterations)
    v = np.asarray(values, dtype=float)
    if len(its) != v.size:
        raise ValueError(f"{len(its)} iterations and {v.size} values")
    if v.size == 0 or not np.isfinite(v[-1]) or v[-1] < threshold:
        return None
    below = np.flatnonzero(~(v >= threshold))  # NaN counts as not reached
    return int(its[0]) if below.size == 0 else int(its[int(below[-1]) + 1])


@dataclass(frozen=True)
class IterationComparison:
    """Two methods' iterations to the ground truth over the same users: the per-user iterations (``None``:
    censored), the medians (censored counted as ``budget + 1``), how many reached the truth, the paired
    Wilcoxon p-value (``nan`` where every pair ties) and the mean difference ``a - b``."""

    a: tuple
    b: tuple
    median_a: float
    median_b: float
    reached_a: int
    reached_b: int
    mean_diff: float
    p: float
    budget: int


def compare_iterations_to_truth(a: Sequence[int | None], b: Sequence[int | None], budget: int) -> IterationComparison:
    """Paired comparison of two methods' :func:`iterations_to_truth` over the same users (module
    docstring): a censored user counts as ``budget + 1``."""
    if len(a) != len(b):
        raise ValueError(f"paired users of different counts: {len(a)} and {len(b)}")
    x = np.array([budget + 1 if v is None else v for v in a], dtype=float)
    y = np.array([budget + 1 if v is None else v for v in b], dtype=float)
    d = x - y
    p = float("nan") if not np.any(d != 0) else float(st.wilcoxon(x, y, zero_method="wilcox").pvalue)
    return IterationComparison(tuple(a), tuple(b), float(np.median(x)), float(np.median(y)),
                               sum(v is not None for v in a), sum(v is not None for v in b), float(d.mean()), p,
                               int(budget))
