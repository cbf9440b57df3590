"""Statistics for the experiment's results, with the simulated user as the unit of analysis.

:mod:`credtorch.study.report` only formats; every number it tests or bootstraps comes from here.

Why the user is the unit
    Each simulated user is one ground-truth reward (paper, Sec. V: 10 users from K-Means centres). The
    three test maps of one user are evaluated with the *same* learned belief, so the (user, map) values
    are not independent: treating the 30 (user, map) pairs of 10 users × 3 maps as 30 observations
    inflates the sample size. Here every test uses one value per user (:func:`user_values`), and the
    methods are compared *paired* by user (the runs of one user share their random seeds across methods,
    see :mod:`credtorch.study.experiment`), i.e. users are the blocks of a randomized complete block design.

Units
    A *unit* is ``(seed, user)``: ``run.get("seed")`` (``None`` for a single-seed results file) and
    ``run["user"]``. When ``cred report`` pools several seeds (:func:`credtorch.study.pooling.
    combine_results`) each seed's users are distinct ground truths, so each (seed, user) is its own unit,
    even if two seeds used the same user numbers.

Array layouts
    - per-user vectors: shape ``(n_units,)``, ``float``, ``nan`` where a unit has no value;
    - :class:`UserMatrix` ``values``: shape ``(n_units, n_methods)``, rows = units (sorted), columns =
      methods (in the order asked for), ``nan`` where missing;
    - per-user curves (:func:`user_curves`): shape ``(n_units, n_iterations)``.

Definitions and sources
    - Wilcoxon signed-rank test (Wilcoxon 1945), two-sided, ``scipy.stats.wilcoxon`` with its defaults
      (``zero_method="wilcox"``: zero differences are dropped; exact null distribution for small samples
      without ties, normal approximation otherwise).
    - Friedman test (Friedman 1937), ``scipy.stats.friedmanchisquare``: ranks within each user across
      ``k >= 3`` methods, chi-square approximation with ``k - 1`` degrees of freedom.
    - Holm's step-down correction (Holm 1979, "A simple sequentially rejective multiple test procedure",
      Scand. J. Statist. 6:65-70), :func:`holm`; controls the family-wise error rate.
    - Percentile bootstrap (Efron & Tibshirani 1993, "An Introduction to the Bootstrap", ch. 13): resample
      the units with replacement ``n_resamples`` times, recompute the statistic, take the
      ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles. Random numbers come only from an
      explicit ``numpy.random.Generator`` built with ``numpy.random.default_rng(seed)``; the global
      random state is never used, so the same ``seed`` gives the same interval.

Degenerate cases never raise: a test that cannot be computed returns ``p = nan`` with a ``note`` saying
why (fewer than 2 paired users, every difference zero, fewer than 3 methods, all values tied), and such
a test is *not significant*; a bootstrap interval with fewer than 2 users is ``(nan, nan)`` with a note.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import friedmanchisquare, wilcoxon

ALPHA = 0.05
N_RESAMPLES = 10_000
CONFIDENCE = 0.95

Unit = tuple  # (seed or None, user)

__all__ = [
    "ALPHA", "N_RESAMPLES", "CONFIDENCE", "BootstrapCI", "PairedTest", "FriedmanTest", "UserMatrix",
    "Comparison", "ConvergenceBootstrap", "unit_of", "all_units", "user_values", "user_matrix",
    "user_log_means", "log_matrix",
    "user_curves", "holm", "bootstrap_mean_ci", "bootstrap_grouped_mean_ci", "bootstrap_mean_diff_ci", "paired_wilcoxon", "friedman",
    "compare_with_reference", "convergence_iteration", "convergence_iterations", "bootstrap_convergence",
]


# -- reading results.json ----------------------------------------------------------------------------
def is_finite_number(v) -> bool:
    """Whether ``v`` is a finite int or float (not a bool, not None, not NaN or infinite)."""
    return v is not None and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _entries(run: dict) -> dict[int, dict]:
    return {int(e["iteration"]): e for e in run.get("log", []) if e.get("iteration") is not None}


def unit_of(run: dict) -> Unit:
    """The unit of a run: ``(run.get("seed"), int(run["user"]))`` (seed ``None`` unless seeds were pooled)."""
    return (run.get("seed"), int(run.get("user", 0)))


def _unit_key(u: Unit):
    s, user = u
    return (s is None, s if isinstance(s, (int, float)) else str(s), user)


def _runs_by_unit(results: dict, method: str) -> dict[Unit, list[dict]]:
    out: dict[Unit, list[dict]] = {}
    for r in results.get("runs", []):
        if r.get("method") == method:
            out.setdefault(unit_of(r), []).append(r)
    return out


def all_units(results: dict, methods: Sequence[str]) -> list[Unit]:
    """Sorted units (seed ``None`` last, then by seed, then user) that have a run of any of ``methods``."""
    ms = set(methods)
    us = {unit_of(r) for r in results.get("runs", []) if r.get("method") in ms}
    return sorted(us, key=_unit_key)


def _maps(results: dict, maps: Sequence[str] | None) -> list[str]:
    return list(results.get("test_maps", [])) if maps is None else list(maps)


def _run_metric(run: dict, metric: str, iteration: int, maps: Sequence[str]) -> float:
    e = _entries(run).get(iteration)
    mets = (e or {}).get("metrics") or {}
    v = [(mets.get(mp) or {}).get(metric) for mp in maps]
    v = [float(x) for x in v if is_finite_number(x)]
    return float(np.mean(v)) if v else math.nan


def user_values(results: dict, method: str, metric: str, iteration: int, maps: Sequence[str] | None = None,
                units: Sequence[Unit] | None = None) -> tuple[list[Unit], np.ndarray]:
    """Per-user values of ``metric`` for ``method`` at ``iteration``.

    A unit's value is the mean of ``metrics[map][metric]`` over ``maps`` (default: the test maps,
    ``results["test_maps"]``) in its run's log entry for ``iteration``; missing / ``None`` / non-finite
    map values are skipped, and a unit with none is ``nan``. (Should a unit have several runs of the
    method, their values are averaged.) Returns ``(units, values)``: ``units`` sorted (``units`` if
    given, in that order), ``values`` of shape ``(len(units),)``."""
    mp = _maps(results, maps)
    by = _runs_by_unit(results, method)
    us = sorted(by, key=_unit_key) if units is None else list(units)
    vals = []
    for u in us:
        v = [x for x in (_run_metric(r, metric, iteration, mp) for r in by.get(u, [])) if math.isfinite(x)]
        vals.append(float(np.mean(v)) if v else math.nan)
    return us, np.asarray(vals, dtype=float)


def user_log_means(results: dict, method: str, key: str, iterations: Sequence[int],
                   units: Sequence[Unit] | None = None) -> tuple[list[Unit], np.ndarray]:
    """Per-user mean of ``log[key]`` (e.g. ``"info_gain"``, ``"entropy"``) over ``iterations``: for each
    unit, the mean of the finite values of its run's log at those iterations (``nan`` if none). Layout as
    :func:`user_values`."""
    by = _runs_by_unit(results, method)
    us = sorted(by, key=_unit_key) if units is None else list(units)
    vals = []
    for u in us:
        v = []
        for r in by.get(u, []):
            es = _entries(r)
            v += [float(es[i][key]) for i in iterations if i in es and is_finite_number(es[i].get(key))]
        vals.append(float(np.mean(v)) if v else math.nan)
    return us, np.asarray(vals, dtype=float)


@dataclass(frozen=True)
class UserMatrix:
    """Per-user values of several methods: ``values[i, j]`` is unit ``units[i]``'s value for
    ``methods[j]`` (``nan`` when missing); shape ``(len(units), len(methods))``."""

    units: tuple
    methods: tuple
    values: np.ndarray

    def column(self, method: str) -> np.ndarray:
        return self.values[:, self.methods.index(method)]


def _matrix(us: list, methods: Sequence[str], cols: list) -> UserMatrix:
    vals = np.column_stack(cols) if cols else np.zeros((len(us), 0))
    return UserMatrix(tuple(us), tuple(methods), vals.reshape(len(us), len(methods)))


def user_matrix(results: dict, methods: Sequence[str], metric: str, iteration: int | None,
                maps: Sequence[str] | None = None) -> UserMatrix:
    """:func:`user_values` of each method on the union of their units (:func:`all_units`), as a
    :class:`UserMatrix` of shape ``(n_units, len(methods))``."""
    us = all_units(results, methods)
    return _matrix(us, methods, [user_values(results, m, metric, iteration, maps, us)[1] for m in methods])


def log_matrix(results: dict, methods: Sequence[str], key: str, iterations: Sequence[int]) -> UserMatrix:
    """:func:`user_log_means` of each method (per-user mean of ``log[key]`` over ``iterations``) on the
    union of their units, as a :class:`UserMatrix`."""
    us = all_units(results, methods)
    return _matrix(us, methods, [user_log_means(results, m, key, iterations, us)[1] for m in methods])


def user_curves(results: dict, method: str, metric: str, iterations: Sequence[int],
                units: Sequence[Unit], maps: Sequence[str] | None = None) -> np.ndarray:
    """Per-user curves: ``out[i, t]`` = :func:`user_values` of unit ``units[i]`` at ``iterations[t]``;
    shape ``(len(units), len(iterations))``, ``nan`` where missing."""
    out = np.full((len(units), len(iterations)), math.nan)
    for t, it in enumerate(iterations):
        out[:, t] = user_values(results, method, metric, it, maps, units)[1]
    return out


# -- multiple comparisons ----------------------------------------------------------------------------
def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (Holm 1979).

    With the ``m`` finite p-values sorted ascending, ``p_(1) <= ... <= p_(m)``, the adjusted value of the
    ``i``-th (1-based) is ``max_{j <= i} min(1, (m - j + 1) * p_(j))``; rejecting where the adjusted
    p is ``< alpha`` is Holm's procedure at level ``alpha``. Results are returned in the input order.
    ``nan`` entries (tests that could not be computed) stay ``nan`` and are not counted in ``m``.
    Example: ``[0.01, 0.04, 0.03] -> [0.03, 0.06, 0.06]``."""
    p = np.asarray(pvalues, dtype=float).reshape(-1)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(adj)
    return out


# -- bootstrap ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BootstrapCI:
    """A mean over units with its percentile-bootstrap interval: ``mean`` (of the finite values), ``low``,
    ``high`` (``nan`` with fewer than 2 units), ``n`` (units used), ``confidence``, ``note``."""

    mean: float
    low: float
    high: float
    n: int
    confidence: float = CONFIDENCE
    note: str = ""

    def contains(self, x: float) -> bool:
        return math.isfinite(self.low) and self.low <= x <= self.high


def _resample_means(v: np.ndarray, n_resamples: int, rng: np.random.Generator, chunk: int = 2000) -> np.ndarray:
    n = v.size
    out = np.empty(n_resamples)
    for s in range(0, n_resamples, chunk):
        b = min(chunk, n_resamples - s)
        out[s:s + b] = v[rng.integers(0, n, size=(b, n))].mean(axis=1)
    return out


def bootstrap_mean_ci(values: Sequence[float], n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                      seed: int | np.random.Generator = 0) -> BootstrapCI:
    """Percentile bootstrap interval of the mean of ``values`` (one per unit, shape ``(n,)``).

    ``nan`` values are dropped first. Each of the ``n_resamples`` resamples draws ``n`` units with
    replacement (``rng.integers``, ``rng = numpy.random.default_rng(seed)``) and takes their mean; the
    interval is the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles (``numpy.quantile``,
    linear interpolation) of those means (Efron & Tibshirani 1993, ch. 13). With no value: everything
    ``nan``; with one value or constant values the interval is degenerate: ``(nan, nan)`` for ``n < 2``,
    ``(x, x)`` for constant values."""
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return BootstrapCI(math.nan, math.nan, math.nan, 0, confidence, "no values")
    mean = float(v.mean())
    if n < 2:
        return BootstrapCI(mean, math.nan, math.nan, n, confidence, "fewer than 2 users: no interval")
    rng = np.random.default_rng(seed)
    means = _resample_means(v, int(n_resamples), rng)
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return BootstrapCI(mean, float(lo), float(hi), n, confidence)


def bootstrap_grouped_mean_ci(values: np.ndarray, resample_groups: bool, n_resamples: int = N_RESAMPLES,
                              confidence: float = CONFIDENCE, seed: int | np.random.Generator = 0) -> BootstrapCI:
    """Percentile bootstrap interval of the mean of ``values`` ``(G, K)``: ``K`` units in each of ``G`` groups
    (e.g. the weights drawn for each map), every unit counting once.

    Each resample draws, in every group, ``K`` of its units with replacement; with ``resample_groups`` it
    first draws the ``G`` groups with replacement too (the two-stage bootstrap of nested samples, Davison &
    Hinkley 1997, Sec. 3.8): use it when the groups are themselves a random sample (generated maps), not
    when they are fixed (the bundled maps: then only the within-group draws vary). ``rng =
    numpy.random.default_rng(seed)``; the quantiles as in :func:`bootstrap_mean_ci`. Fewer than 2 units in
    all: ``(nan, nan)`` with a note; ``nan`` values are not allowed (every unit has its value)."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"values must be (groups, units), got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("values must be finite")
    G, K = v.shape
    if G * K == 0:
        return BootstrapCI(math.nan, math.nan, math.nan, 0, confidence, "no values")
    mean = float(v.mean())
    if G * K < 2:
        return BootstrapCI(mean, math.nan, math.nan, G * K, confidence, "fewer than 2 units: no interval")
    rng = np.random.default_rng(seed)
    means = np.empty(int(n_resamples))
    chunk = max(1, 2_000_000 // (G * K))
    for s in range(0, len(means), chunk):
        b = min(chunk, len(means) - s)
        g = rng.integers(0, G, size=(b, G)) if resample_groups else np.broadcast_to(np.arange(G), (b, G))
        k = rng.integers(0, K, size=(b, G, K))
        means[s:s + b] = v[g[:, :, None], k].mean(axis=(1, 2))
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return BootstrapCI(mean, float(lo), float(hi), G * K, confidence,
                       "groups and units resampled" if resample_groups else "units resampled within fixed groups")


def _pairs(a, b) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=float).reshape(-1)
    b = np.asarray(b, dtype=float).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal shapes, got {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok]


def bootstrap_mean_diff_ci(a: Sequence[float], b: Sequence[float], n_resamples: int = N_RESAMPLES,
                           confidence: float = CONFIDENCE, seed: int | np.random.Generator = 0) -> BootstrapCI:
    """Percentile bootstrap interval of the mean paired difference ``mean(a - b)``: ``a[i]`` and ``b[i]``
    belong to the same unit (shape ``(n,)`` each); units where either is ``nan`` are dropped, and units
    (i.e. pairs) are resampled, as in :func:`bootstrap_mean_ci` of ``a - b``."""
    x, y = _pairs(a, b)
    return bootstrap_mean_ci(x - y, n_resamples, confidence, seed)


# -- paired tests ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PairedTest:
    """A two-sided paired Wilcoxon signed-rank test of ``a`` against ``b`` over units.

    ``n``: units with both values; ``statistic``, ``p``: from ``scipy.stats.wilcoxon`` (``nan`` when not
    testable, see ``note``); ``p_holm``: Holm-adjusted ``p`` within its family (:func:`holm`; equal to
    ``p`` until :func:`compare_with_reference` sets it); ``mean_a``, ``mean_b``: means over those units;
    ``diff``: :func:`bootstrap_mean_diff_ci` of ``a - b``."""

    n: int
    statistic: float
    p: float
    mean_a: float
    mean_b: float
    diff: BootstrapCI
    note: str = ""
    p_holm: float = math.nan

    @property
    def mean_diff(self) -> float:
        return self.mean_a - self.mean_b

    def significant(self, alpha: float = ALPHA, corrected: bool = True) -> bool:
        """``p_holm < alpha`` (``p < alpha`` with ``corrected=False``); ``nan`` is *not* significant."""
        p = self.p_holm if corrected else self.p
        return math.isfinite(p) and p < alpha


def paired_wilcoxon(a: Sequence[float], b: Sequence[float], n_resamples: int = N_RESAMPLES,
                    confidence: float = CONFIDENCE, seed: int | np.random.Generator = 0) -> PairedTest:
    """Two-sided Wilcoxon signed-rank test of the paired per-unit values ``a`` and ``b`` (shape ``(n,)``
    each, same unit order; pairs with a ``nan`` are dropped), ``scipy.stats.wilcoxon(a, b)`` with its
    defaults, plus the bootstrap interval of the mean difference.

    Degenerate cases: fewer than 2 pairs, or every difference zero, give ``p = nan`` with a note (not
    significant). The smallest attainable two-sided exact p with ``n`` non-zero differences is
    ``2 / 2**n`` (``n = 5``: 0.0625, so 5 users can never be significant at 0.05)."""
    x, y = _pairs(a, b)
    n = int(x.size)
    ma = float(x.mean()) if n else math.nan
    mb = float(y.mean()) if n else math.nan
    diff = bootstrap_mean_ci(x - y, n_resamples, confidence, seed)
    if n < 2:
        return PairedTest(n, math.nan, math.nan, ma, mb, diff, "fewer than 2 paired users", math.nan)
    if not np.any(x - y):
        return PairedTest(n, math.nan, math.nan, ma, mb, diff, "all differences zero", math.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = wilcoxon(x, y)
    stat, p = float(res.statistic), float(res.pvalue)
    note = "" if math.isfinite(p) else "scipy returned nan"
    return PairedTest(n, stat, p, ma, mb, diff, note, p)


@dataclass(frozen=True)
class FriedmanTest:
    """Friedman's test across ``k`` methods with units as blocks: ``statistic`` (chi-square), ``p``
    (``nan`` when not testable, see ``note``), ``n`` complete units used, ``k`` methods."""

    statistic: float
    p: float
    n: int
    k: int
    note: str = ""

    def significant(self, alpha: float = ALPHA) -> bool:
        return math.isfinite(self.p) and self.p < alpha


def friedman(values: np.ndarray) -> FriedmanTest:
    """``scipy.stats.friedmanchisquare`` on a ``(n_units, k_methods)`` array (e.g.
    :attr:`UserMatrix.values`); only units with a finite value for every method are used.

    Degenerate cases (``p = nan`` with a note): ``k < 3`` (the test needs at least 3 methods; use
    :func:`paired_wilcoxon` for 2), fewer than 2 complete units, or every unit's values tied across
    methods."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"friedman needs a (units, methods) array, got shape {v.shape}")
    k = v.shape[1]
    v = v[np.all(np.isfinite(v), axis=1)] if k else v
    n = int(v.shape[0])
    if k < 3:
        return FriedmanTest(math.nan, math.nan, n, k, "needs at least 3 methods")
    if n < 2:
        return FriedmanTest(math.nan, math.nan, n, k, "fewer than 2 users with values for every method")
    if np.all(np.ptp(v, axis=1) == 0):
        return FriedmanTest(math.nan, math.nan, n, k, "all values tied within every user")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = friedmanchisquare(*v.T)
    stat, p = float(res.statistic), float(res.pvalue)
    return FriedmanTest(stat, p, n, k, "" if math.isfinite(p) else "scipy returned nan")


# -- one reference method against the others ---------------------------------------------------------
@dataclass(frozen=True)
class Comparison:
    """Everything the report prints for one metric: per-method bootstrap means (``cis``), Friedman across
    all methods, and ``reference`` (CRED) against each other method (``pairwise``, Holm-adjusted over
    that family). ``significant_vs_all``: ``reference`` has values, there is at least one other method,
    and every pairwise test is significant after Holm; ``better_than_all``: additionally its mean is
    above every other method's (on the paired units); ``worse_than``: methods significantly above
    ``reference`` (after Holm)."""

    matrix: UserMatrix
    reference: str
    cis: dict
    friedman: FriedmanTest
    pairwise: dict
    alpha: float = ALPHA
    significant_vs_all: bool = False
    better_than_all: bool = False
    worse_than: tuple = field(default_factory=tuple)


def compare_with_reference(matrix: UserMatrix, reference: str, alpha: float = ALPHA,
                           n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                           seed: int = 0) -> Comparison:
    """Bootstrap CIs of every method's mean over units, Friedman across all methods of ``matrix`` (needs
    ``>= 3``), and :func:`paired_wilcoxon` of ``reference`` against each other method that has values,
    Holm-corrected over those comparisons (the family is the ``k - 1`` comparisons of this metric). Every
    bootstrap uses ``default_rng(seed)`` afresh, so intervals do not depend on call order."""
    cis = {m: bootstrap_mean_ci(matrix.column(m), n_resamples, confidence, seed) for m in matrix.methods}
    fr = friedman(matrix.values)
    pairwise: dict[str, PairedTest] = {}
    if reference in matrix.methods and cis[reference].n:
        ref = matrix.column(reference)
        for m in matrix.methods:
            if m != reference and cis[m].n:
                pairwise[m] = paired_wilcoxon(ref, matrix.column(m), n_resamples, confidence, seed)
        adj = holm([t.p for t in pairwise.values()])
        pairwise = {m: _with_holm(t, float(a)) for (m, t), a in zip(pairwise.items(), adj)}
    sig = bool(pairwise) and all(t.significant(alpha) for t in pairwise.values())
    better = sig and all(t.mean_diff > 0 for t in pairwise.values())
    worse = tuple(m for m, t in pairwise.items() if t.significant(alpha) and t.mean_diff < 0)
    return Comparison(matrix, reference, cis, fr, pairwise, alpha, sig, better, worse)


def holm_over_family(comparisons: Mapping[str, Comparison]) -> dict[str, Comparison]:
    """The comparisons of several metrics (``metric -> Comparison``, each against the same reference) with
    Holm's correction over the whole family of their paired tests (every baseline on every metric: the
    family a verdict resting on all of them makes) instead of within each metric; the significance flags
    follow the new adjusted p-values."""
    keys = [(met, m) for met, c in comparisons.items() for m in c.pairwise]
    adj = dict(zip(keys, holm([comparisons[met].pairwise[m].p for met, m in keys])))
    out = {}
    for met, c in comparisons.items():
        pairwise = {m: _with_holm(t, float(adj[(met, m)])) for m, t in c.pairwise.items()}
        sig = bool(pairwise) and all(t.significant(c.alpha) for t in pairwise.values())
        better = sig and all(t.mean_diff > 0 for t in pairwise.values())
        worse = tuple(m for m, t in pairwise.items() if t.significant(c.alpha) and t.mean_diff < 0)
        out[met] = Comparison(c.matrix, c.reference, c.cis, c.friedman, pairwise, c.alpha, sig, better, worse)
    return out


def _with_holm(t: PairedTest, p_holm: float) -> PairedTest:
    return PairedTest(t.n, t.statistic, t.p, t.mean_a, t.mean_b, t.diff, t.note, p_holm)


# -- convergence -------------------------------------------------------------------------------------
def convergence_iteration(iters: Sequence[int], values: Sequence[float], tol: float = 0.01) -> int | None:
    """The first iteration from which the curve stays within ``tol`` of its final value:
    ``min{iters[i] : |values[j] - values[-1]| <= tol for all j >= i}``; ``None`` for an empty curve.
    (A curve that only reaches its final value at the end gives the last iteration.)"""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return None
    ok = np.abs(v - v[-1]) <= tol + 1e-12
    i = v.size - 1
    while i > 0 and ok[i - 1]:
        i -= 1
    return int(list(iters)[i])


def convergence_iterations(iters: Sequence[int], curves: np.ndarray, tol: float = 0.01) -> np.ndarray:
    """:func:`convergence_iteration` of each row of ``curves`` (shape ``(b, n_iterations)``), vectorised;
    returns shape ``(b,)`` of iterations."""
    c = np.asarray(curves, dtype=float)
    ok = np.abs(c - c[:, -1:]) <= tol + 1e-12
    trailing = np.cumprod(ok[:, ::-1], axis=1).sum(axis=1)  # >= 1: the last point is always ok
    idx = np.maximum(c.shape[1] - trailing, 0)
    return np.asarray(iters, dtype=int)[idx]


@dataclass(frozen=True)
class ConvergenceBootstrap:
    """:func:`bootstrap_convergence`'s result. Per method: ``point`` (convergence iteration of the mean
    curve over all units), ``final`` (final value of that mean curve), ``low``/``high`` (percentile
    interval of the bootstrap convergence iterations). ``share_first``: share of resamples in which
    ``reference`` converges strictly before every other method; ``share_before``: per other method, the
    share in which ``reference`` converges strictly before it. ``n`` units used (those with a value at
    every iteration for every method), ``n_resamples``, ``note``."""

    iterations: tuple
    point: dict
    final: dict
    low: dict
    high: dict
    share_first: float
    share_before: dict
    n: int
    n_resamples: int
    note: str = ""


def bootstrap_convergence(curves: Mapping[str, np.ndarray], iterations: Sequence[int], reference: str,
                          tol: float = 0.01, n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                          seed: int | np.random.Generator = 0, chunk: int = 500) -> ConvergenceBootstrap:
    """Bootstrap over units of each method's convergence iteration.

    ``curves[m]``: per-user curves of method ``m`` (shape ``(n_units, n_iterations)``, rows = the same
    units in the same order for every method, see :func:`user_curves`). Units with a ``nan`` anywhere
    (any method) are dropped. A method's curve is the mean over units per iteration; its convergence
    iteration is :func:`convergence_iteration` with ``tol``. Each resample draws the units with
    replacement *once* for all methods (paired: a user's runs of different methods belong together), and
    recomputes every method's convergence iteration. Intervals: ``(1 -+ confidence) / 2`` quantiles with
    ``method="inverted_cdf"`` (values that occur in the resamples, i.e. whole iterations).
    ``share_first`` is the share of resamples where ``reference`` converges *strictly* earlier than every
    other method (ties count against it). With fewer than 2 units, or without ``reference`` or another
    method, shares and intervals are ``nan`` with a note."""
    ms = list(curves)
    its = list(iterations)
    if not ms or not its:
        return ConvergenceBootstrap(tuple(its), {}, {}, {}, {}, math.nan, {}, 0, 0, "no curves")
    arr = np.stack([np.asarray(curves[m], dtype=float).reshape(-1, len(its)) for m in ms])  # (k, n, T)
    keep = np.all(np.isfinite(arr), axis=(0, 2))
    arr = arr[:, keep]
    n = int(arr.shape[1])
    others = [m for m in ms if m != reference]
    if n == 0:
        return ConvergenceBootstrap(tuple(its), {}, {}, {}, {}, math.nan, {}, 0, 0,
                                    "no user with a value at every iteration for every method")
    mean = arr.mean(axis=1)  # (k, T)
    point = {m: int(convergence_iterations(its, mean[j:j + 1], tol)[0]) for j, m in enumerate(ms)}
    final = {m: float(mean[j, -1]) for j, m in enumerate(ms)}
    nan_d = {m: math.nan for m in ms}
    if n < 2 or reference not in ms or not others:
        why = "fewer than 2 users" if n < 2 else f"needs {reference} and another method"
        return ConvergenceBootstrap(tuple(its), point, final, dict(nan_d), dict(nan_d), math.nan,
                                    {m: math.nan for m in others}, n, 0, why)
    rng = np.random.default_rng(seed)
    conv = np.empty((len(ms), n_resamples), dtype=int)
    for s in range(0, n_resamples, chunk):
        b = min(chunk, n_resamples - s)
        idx = rng.integers(0, n, size=(b, n))
        for j in range(len(ms)):
            conv[j, s:s + b] = convergence_iterations(its, arr[j][idx].mean(axis=1), tol)
    a = (1.0 - confidence) / 2.0
    low = {m: float(np.quantile(conv[j], a, method="inverted_cdf")) for j, m in enumerate(ms)}
    high = {m: float(np.quantile(conv[j], 1.0 - a, method="inverted_cdf")) for j, m in enumerate(ms)}
    r = ms.index(reference)
    before = {m: float(np.mean(conv[r] < conv[ms.index(m)])) for m in others}
    first = float(np.mean(np.all(conv[r][None, :] < conv[[ms.index(m) for m in others]], axis=0)))
    return ConvergenceBootstrap(tuple(its), point, final, low, high, first, before, n, int(n_resamples))
