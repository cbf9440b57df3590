"""Figures, Table I and a hypothesis report from an experiment's results (``results.json``).

Pure functions: nothing is printed or written; figures come back as matplotlib ``Figure`` objects (Agg
backend) and text as markdown strings, and the caller decides where they go.

The results dict (what ``cred experiment`` writes) is::

    {"domain": "gridworld" | "street", "train_map": str, "test_maps": [str, ...],
     "methods": ["rr", "mbp", "mbp-ed", "cr", "cred"],          # any subset, in this order
     "config": {...},
     "runs": [{"method": str, "user": int, "true_weights": [...],
               "log": [{"iteration": 0, "entropy": float, "info_gain": None, "env": None,
                        "answer": None, "seconds": float,
                        "metrics": {map_name: {"reward_difference_pct": float,
                                               "policy_accuracy": float, "jaccard": float}, ...}},
                       {"iteration": 1, "entropy": ..., "info_gain": float, ...}, ...]}, ...]}

Iteration 0 is the prior (no query yet); ``info_gain`` at iteration ``i`` is that of the query chosen at
iteration ``i`` (``None`` at 0); ``entropy`` and ``metrics`` at iteration ``i`` are those of the belief
after ``i`` answers.

Definitions used throughout (each function's docstring repeats what applies to it):

- A *value* of a metric for a method at an iteration is one (user, map) pair: the metric of that
  user's run, at that iteration, on that map. Unless ``maps`` is given, the maps are the **test maps**
  (``results["test_maps"]``), as in the paper's Fig. 4 and Table I. Missing / ``None`` / non-finite
  entries are skipped.
- ``mean ± std`` is ``numpy.mean`` ± ``numpy.std`` (population std, ``ddof=0``) over those values.
- Significance is a one-way ANOVA (``scipy.stats.f_oneway``) at ``alpha = 0.05``. When all values are
  identical the test is undefined (scipy returns nan): it is reported as "not testable" and treated as
  *not significant*. When every group is constant but the groups differ, scipy returns ``F = inf``,
  ``p = 0``: that perfect separation counts as significant.
- The *final iteration* (default everywhere) is the last iteration that every run in the results
  reached: ``min over runs of max(iteration in its log)``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Iterable, Sequence

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from scipy.stats import f_oneway, wilcoxon  # noqa: E402

# -- names, colours, the paper's numbers -------------------------------------------------------------
METHOD_ORDER: tuple[str, ...] = ("rr", "mbp", "mbp-ed", "cr", "cred")
METHOD_NAMES: dict[str, str] = {"rr": "RR", "mbp": "MBP", "mbp-ed": "MBP+ED", "cr": "CR", "cred": "CRED"}
METHOD_COLOURS: dict[str, str] = {"rr": "#1f77b4", "mbp": "#ff7f0e", "mbp-ed": "#2ca02c",
                                  "cr": "#d62728", "cred": "#9467bd"}
OURS = "cred"

METRICS: tuple[str, ...] = ("reward_difference_pct", "policy_accuracy", "jaccard")
METRIC_NAMES: dict[str, str] = {"reward_difference_pct": "Difference in Rewards (%)",
                                "policy_accuracy": "Policy Accuracy",
                                "jaccard": "Jaccard Similarity"}
TABLE_HEADERS: dict[str, str] = {"reward_difference_pct": "Diff. in Rewards (↑)",
                                 "policy_accuracy": "Policy Accuracy (↑)",
                                 "jaccard": "Jaccard Similarity (↑)"}
DOMAIN_NAMES: dict[str, str] = {"gridworld": "GridWorld", "street": "OpenStreetMaps"}

#: Table I of the paper: domain -> method -> metric -> (mean, std), test maps, final iteration.
PAPER_TABLE: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "gridworld": {
        "rr": {"reward_difference_pct": (-4.43, 13.49), "policy_accuracy": (0.92, 0.07), "jaccard": (0.90, 0.22)},
        "mbp": {"reward_difference_pct": (-6.32, 17.05), "policy_accuracy": (0.93, 0.06), "jaccard": (0.91, 0.18)},
        "mbp-ed": {"reward_difference_pct": (-4.77, 15.26), "policy_accuracy": (0.92, 0.06), "jaccard": (0.91, 0.20)},
        "cr": {"reward_difference_pct": (-4.54, 13.88), "policy_accuracy": (0.92, 0.07), "jaccard": (0.89, 0.24)},
        "cred": {"reward_difference_pct": (-0.70, 6.58), "policy_accuracy": (0.98, 0.02), "jaccard": (0.97, 0.12)},
    },
    "street": {
        "rr": {"reward_difference_pct": (-0.33, 1.28), "policy_accuracy": (0.99, 0.01), "jaccard": (0.99, 0.02)},
        "mbp": {"reward_difference_pct": (-0.62, 2.35), "policy_accuracy": (0.99, 0.01), "jaccard": (0.97, 0.11)},
        "mbp-ed": {"reward_difference_pct": (-3.49, 10.62), "policy_accuracy": (0.97, 0.05), "jaccard": (0.92, 0.14)},
        "cr": {"reward_difference_pct": (-1.72, 7.49), "policy_accuracy": (0.98, 0.03), "jaccard": (0.97, 0.07)},
        "cred": {"reward_difference_pct": (-0.01, 0.05), "policy_accuracy": (1.00, 0.01), "jaccard": (1.00, 0.00)},
    },
}

ALPHA = 0.05


def method_name(method: str) -> str:
    """Display name (the paper's): ``"mbp-ed" -> "MBP+ED"``; unknown keys are upper-cased."""
    return METHOD_NAMES.get(method, method.upper())


def method_colour(method: str) -> str:
    """The paper's colour for a method; unknown methods get gray."""
    return METHOD_COLOURS.get(method, "#7f7f7f")


def domain_name(results: dict) -> str:
    d = results.get("domain", "")
    return DOMAIN_NAMES.get(d, str(d))


# -- reading the results -----------------------------------------------------------------------------
def methods(results: dict) -> list[str]:
    """The methods that have at least one run: ``results["methods"]`` order first, then any others
    found in ``runs`` (in the paper's order, then alphabetically)."""
    with_runs = {r.get("method") for r in results.get("runs", [])}
    out = [m for m in results.get("methods", []) if m in with_runs]
    extra = sorted(with_runs - set(out) - {None},
                   key=lambda m: (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), m))
    return out + extra


def baselines(results: dict) -> list[str]:
    """Every method with runs except CRED."""
    return [m for m in methods(results) if m != OURS]


def _runs(results: dict, method: str) -> list[dict]:
    return sorted((r for r in results.get("runs", []) if r.get("method") == method),
                  key=lambda r: r.get("user", 0))


def _entries(run: dict) -> dict[int, dict]:
    return {int(e["iteration"]): e for e in run.get("log", []) if e.get("iteration") is not None}


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(float(v))


def iterations(results: dict, method: str | None = None) -> list[int]:
    """Sorted iterations that appear in the logs of ``method``'s runs (of all runs if ``None``)."""
    runs = results.get("runs", []) if method is None else _runs(results, method)
    its: set[int] = set()
    for r in runs:
        its.update(_entries(r))
    return sorted(its)


_all_iterations = iterations  # metric_boxplots' parameter is called ``iterations``


def final_iteration(results: dict, method: str | None = None) -> int | None:
    """The last iteration every run (of ``method``, or of all methods if ``None``) reached:
    ``min over runs of max(iteration in log)``; ``None`` without runs."""
    runs = results.get("runs", []) if method is None else _runs(results, method)
    lasts = [max(_entries(r)) for r in runs if _entries(r)]
    return min(lasts) if lasts else None


def _maps(results: dict, maps: Sequence[str] | None) -> list[str]:
    return list(results.get("test_maps", [])) if maps is None else list(maps)


def metric_values(results: dict, method: str, metric: str, iteration: int,
                  maps: Sequence[str] | None = None) -> np.ndarray:
    """The values of ``metric`` for ``method`` at ``iteration``: one per (user, map) pair, users in
    order, maps in the order of ``maps`` (default: the test maps). Missing entries are skipped."""
    out: list[float] = []
    for run in _runs(results, method):
        e = _entries(run).get(iteration)
        if e is None:
            continue
        mets = e.get("metrics") or {}
        for mp in _maps(results, maps):
            v = (mets.get(mp) or {}).get(metric)
            if _finite(v):
                out.append(float(v))
    return np.asarray(out, dtype=float)


def metric_curve(results: dict, method: str, metric: str, maps: Sequence[str] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iterations, mean, std)`` of ``metric`` for ``method``: at each iteration, mean and std
    (``ddof=0``) over the (user, map) values of :func:`metric_values`. Iterations without values are
    left out."""
    its, mu, sd = [], [], []
    for it in iterations(results, method):
        v = metric_values(results, method, metric, it, maps)
        if v.size:
            its.append(it)
            mu.append(v.mean())
            sd.append(v.std())
    return np.asarray(its, dtype=int), np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)


def log_values(results: dict, method: str, key: str, iteration: int) -> np.ndarray:
    """``log[key]`` (e.g. ``"entropy"``, ``"info_gain"``) of each of ``method``'s runs (users) at
    ``iteration``; ``None`` / missing skipped."""
    out = []
    for run in _runs(results, method):
        e = _entries(run).get(iteration)
        if e is not None and _finite(e.get(key)):
            out.append(float(e[key]))
    return np.asarray(out, dtype=float)


def log_curve(results: dict, method: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iterations, mean, std)`` over users of ``log[key]`` per iteration (``ddof=0``); iterations
    where every run has ``None`` (e.g. ``info_gain`` at 0) are left out."""
    its, mu, sd = [], [], []
    for it in iterations(results, method):
        v = log_values(results, method, key, it)
        if v.size:
            its.append(it)
            mu.append(v.mean())
            sd.append(v.std())
    return np.asarray(its, dtype=int), np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)


# -- statistics --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Anova:
    """A one-way ANOVA: ``F``, ``p`` (nan when not testable) and ``note`` (why not testable, or a
    remark such as zero within-group variance; empty otherwise)."""

    F: float
    p: float
    note: str = ""

    def significant(self, alpha: float = ALPHA) -> bool:
        """``p < alpha``; a nan ``p`` (not testable) is *not* significant."""
        return math.isfinite(self.p) and self.p < alpha

    def describe(self) -> str:
        if not math.isfinite(self.p):
            return f"not testable ({self.note}); treated as not significant"
        s = f"F = {_g(self.F)}, p = {_p(self.p)}"
        return f"{s} ({self.note})" if self.note else s


def one_way_anova(*groups: Iterable[float]) -> Anova:
    """``scipy.stats.f_oneway`` over the non-empty groups, guarded: fewer than two groups, all values
    identical, or no within-group degrees of freedom give ``Anova(nan, nan, note)``; groups that are each
    constant but differ give ``F = inf, p = 0`` (significant) with a note."""
    gs = [np.asarray(list(g), dtype=float) for g in groups]
    gs = [g[np.isfinite(g)] for g in gs]
    gs = [g for g in gs if g.size]
    if len(gs) < 2:
        return Anova(math.nan, math.nan, "fewer than two groups with values")
    allv = np.concatenate(gs)
    if np.ptp(allv) == 0:
        return Anova(math.nan, math.nan, "all values identical")
    if allv.size - len(gs) < 1:
        return Anova(math.nan, math.nan, "too few values")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = f_oneway(*gs)
    F, p = float(res.statistic), float(res.pvalue)
    if not math.isfinite(p):
        return Anova(math.nan, math.nan, "degenerate data")
    if math.isinf(F):
        return Anova(F, p, "zero within-group variance")
    return Anova(F, p)


def _g(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.3g}"


def _p(p: float) -> str:
    return "0" if p == 0 else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def _pm(v: np.ndarray, digits: int = 2) -> str:
    return "–" if v.size == 0 else f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


# -- figures -----------------------------------------------------------------------------------------
def _band_panel(ax, results: dict, curve, ylabel: str) -> None:
    for m in methods(results):
        its, mu, sd = curve(m)
        if its.size == 0:
            continue
        c = method_colour(m)
        ax.plot(its, mu, "-", color=c, lw=2, label=method_name(m))
        ax.fill_between(its, mu - sd, mu + sd, color=c, alpha=0.2, lw=0)
    ax.set_xlabel("Iteration")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _legend_below(fig: Figure, ms: Sequence[str]) -> None:
    handles = [Patch(color=method_colour(m), label=method_name(m)) for m in ms]
    fig.legend(handles=handles, loc="lower center", ncol=max(1, len(handles)), frameon=True)


def _curve_figure(results: dict, key: str, ylabel: str, title: str) -> Figure:
    """One Fig. 3 panel: per method, the mean over users of log ``key`` per iteration as a line and
    ± one std (``ddof=0``) over users as a shaded band."""
    fig, ax = plt.subplots(figsize=(6, 4.2))
    _band_panel(ax, results, lambda m: log_curve(results, m, key), ylabel)
    ax.set_title(f"{domain_name(results)}: {title}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def entropy_figure(results: dict) -> Figure:
    """Belief entropy (nats) per iteration (0 = prior): per method, the mean over users as a line and
    ± one std (``ddof=0``) over users as a shaded band (paper Fig. 3, left)."""
    return _curve_figure(results, "entropy", "Belief entropy", "belief entropy")


def info_gain_figure(results: dict) -> Figure:
    """Information gain of the query chosen at each iteration (1, 2, ...; none at 0): per method, mean
    over users as a line and ± one std over users as a band (paper Fig. 3, right)."""
    return _curve_figure(results, "info_gain", "Information gain", "information gain of the chosen query")


def entropy_info_gain_figure(results: dict) -> Figure:
    """Both Fig. 3 panels side by side: entropy (left), information gain (right); see
    :func:`entropy_figure` and :func:`info_gain_figure`."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.4))
    _band_panel(a, results, lambda m: log_curve(results, m, "entropy"), "Belief entropy")
    _band_panel(b, results, lambda m: log_curve(results, m, "info_gain"), "Information gain")
    a.set_title("Belief entropy")
    b.set_title("Information gain")
    fig.suptitle(domain_name(results))
    _legend_below(fig, methods(results))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def learning_curve_figure(results: dict, metric: str = "policy_accuracy",
                          maps: Sequence[str] | None = None) -> Figure:
    """``metric`` per iteration per method: the mean over (user, map) values (default: test maps) as a
    line and ± one std as a band."""
    fig, ax = plt.subplots(figsize=(6, 4.2))
    _band_panel(ax, results, lambda m: metric_curve(results, m, metric, maps), METRIC_NAMES.get(metric, metric))
    where = "test maps" if maps is None else ", ".join(maps)
    ax.set_title(f"{domain_name(results)}: {METRIC_NAMES.get(metric, metric)} ({where})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def default_boxplot_iterations(last: int) -> list[int]:
    """``0..last`` when ``last <= 6``; otherwise every ``5 * ceil(last / 30)`` iterations from 0 plus
    ``last`` (``last = 30`` -> ``[0, 5, 10, 15, 20, 25, 30]``)."""
    if last <= 6:
        return list(range(last + 1))
    step = 5 * math.ceil(last / 30)
    its = list(range(0, last + 1, step))
    if its[-1] != last:
        its.append(last)
    return its


def metric_boxplots(results: dict, iterations: list[int] | None = None,
                    maps: Sequence[str] | None = None) -> Figure:
    """Paper Fig. 4: one panel per metric (difference in rewards %, policy accuracy, Jaccard), box plots
    grouped per iteration with one box per method in its colour. Each box holds the (user, map) values
    at that iteration on ``maps`` (default: the test maps). Box = quartiles, line = median, whiskers at
    1.5 IQR, outliers as small dots, means as black triangles.

    ``iterations`` defaults to :func:`default_boxplot_iterations` of the last iteration in the results;
    iterations that no run has are dropped."""
    ms = methods(results)
    available = set(_all_iterations(results))
    if iterations is None:
        its = default_boxplot_iterations(max(available)) if available else []
    else:
        its = list(iterations)
    its = [i for i in its if i in available]
    k = max(1, len(ms))
    fig, axes = plt.subplots(1, len(METRICS), figsize=(max(12.0, min(20.0, 0.36 * len(its) * (k + 1))), 4.6))
    for ax, metric in zip(axes, METRICS):
        for g, it in enumerate(its):
            for j, m in enumerate(ms):
                v = metric_values(results, m, metric, it, maps)
                if v.size == 0:
                    continue
                pos = g * (k + 1) + j
                bp = ax.boxplot([v], positions=[pos], widths=0.8, whis=1.5, patch_artist=True,
                                showmeans=True, manage_ticks=False,
                                meanprops=dict(marker="^", markerfacecolor="black",
                                               markeredgecolor="black", markersize=5),
                                medianprops=dict(color="black", lw=1),
                                flierprops=dict(marker="o", markersize=2.5,
                                                markerfacecolor=method_colour(m),
                                                markeredgecolor=method_colour(m)))
                for box in bp["boxes"]:
                    box.set_facecolor(method_colour(m))
                    box.set_alpha(0.85)
        ax.set_xticks([g * (k + 1) + (k - 1) / 2 for g in range(len(its))])
        ax.set_xticklabels([str(i) for i in its])
        if its:
            ax.set_xlim(-1, (len(its) - 1) * (k + 1) + k)
        ax.set_xlabel("Iteration")
        ax.set_title(METRIC_NAMES[metric])
        ax.grid(axis="y", alpha=0.3)
    where = "test maps" if maps is None else ", ".join(maps)
    fig.suptitle(f"{domain_name(results)} ({where})")
    handles = [Patch(color=method_colour(m), label=method_name(m)) for m in ms]
    handles.append(plt.Line2D([], [], marker="^", color="black", ls="none", label="mean"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=True)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


# -- Table I -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MetricComparison:
    """One metric at one iteration: per method the values, the across-method ANOVA, and CRED vs each
    baseline (pairwise one-way ANOVA). ``cred_significant`` is True iff CRED and at least one baseline
    have values and CRED differs significantly (p < alpha) from *every* baseline that has values."""

    metric: str
    iteration: int | None
    values: dict[str, np.ndarray]
    overall: Anova
    pairwise: dict[str, Anova]
    cred_significant: bool


def compare_metric(results: dict, metric: str, iteration: int | None = None,
                   maps: Sequence[str] | None = None, alpha: float = ALPHA) -> MetricComparison:
    """The statistics behind one column of :func:`results_table` (see :class:`MetricComparison`).
    ``iteration`` defaults to :func:`final_iteration`; values as :func:`metric_values`."""
    if iteration is None:
        iteration = final_iteration(results)
    ms = methods(results)
    vals = {m: (metric_values(results, m, metric, iteration, maps) if iteration is not None
                else np.zeros(0)) for m in ms}
    overall = one_way_anova(*[vals[m] for m in ms])
    pairwise: dict[str, Anova] = {}
    sig = False
    if OURS in vals and vals[OURS].size:
        pairwise = {b: one_way_anova(vals[OURS], vals[b]) for b in ms if b != OURS and vals[b].size}
        sig = bool(pairwise) and all(a.significant(alpha) for a in pairwise.values())
    return MetricComparison(metric, iteration, vals, overall, pairwise, sig)


def results_table(results: dict, iteration: int | None = None, maps: Sequence[str] | None = None,
                  alpha: float = ALPHA) -> str:
    """Markdown in the form of the paper's Table I.

    Rows: methods; columns: difference in rewards (%), policy accuracy, Jaccard similarity, all
    "higher is better". Each cell is ``mean ± std`` (``ddof=0``, 2 decimals) over the (user, map) values
    on ``maps`` (default: test maps) at ``iteration`` (default: :func:`final_iteration`); "–" if none.
    The highest mean per column is bold (ties on the unrounded means: all tied are bold). An asterisk
    after CRED's cell means CRED differs significantly from every baseline (pairwise one-way ANOVA,
    p < alpha, for each baseline). Below the table, one line per metric: the ANOVA across all methods
    and the pairwise CRED-vs-baseline p-values."""
    if iteration is None:
        iteration = final_iteration(results)
    ms = methods(results)
    comps = {met: compare_metric(results, met, iteration, maps, alpha) for met in METRICS}
    where = "test maps" if maps is None else ", ".join(maps)
    n_users = {m: len(_runs(results, m)) for m in ms}
    lines = [f"**{domain_name(results)}**, {where}, iteration {iteration}: mean ± std over users × maps "
             f"({', '.join(f'{method_name(m)} n = {comps[METRICS[0]].values[m].size}' for m in ms)}; "
             f"users: {', '.join(f'{method_name(m)} {n_users[m]}' for m in ms)}).", "",
             "| Method | " + " | ".join(TABLE_HEADERS[m] for m in METRICS) + " |",
             "|---|" + "---|" * len(METRICS)]
    best = {}
    for met in METRICS:
        means = [v.mean() for v in comps[met].values.values() if v.size]
        best[met] = max(means) if means else None
    for m in ms:
        cells = []
        for met in METRICS:
            v = comps[met].values[m]
            cell = _pm(v)
            if v.size and best[met] is not None and v.mean() >= best[met] - 1e-12 * max(1.0, abs(best[met])):
                cell = f"**{cell}**"
            if m == OURS and comps[met].cred_significant:
                cell += "\\*"
            cells.append(cell)
        lines.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Bold: best mean. \\*: CRED significantly different from every baseline "
                 f"(one-way ANOVA, p < {alpha}).")
    lines.append("")
    for met in METRICS:
        c = comps[met]
        s = f"- {TABLE_HEADERS[met]}: ANOVA across all methods {c.overall.describe()}"
        if c.pairwise:
            s += "; CRED vs " + ", ".join(
                f"{method_name(b)} " + (f"p = {_p(a.p)}" if math.isfinite(a.p) else f"not testable ({a.note})")
                for b, a in c.pairwise.items())
            s += ("; significant vs every baseline" if c.cred_significant
                  else "; not significant vs every baseline")
        lines.append(s + ".")
    return "\n".join(lines) + "\n"


# -- hypotheses --------------------------------------------------------------------------------------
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


def info_gain_summary(results: dict, first: int = 1, last: int = 10) -> dict[str, np.ndarray]:
    """Per method the information gains of the chosen queries at iterations ``first..last``
    (inclusive), pooled over users and iterations (one value per (user, iteration))."""
    out = {}
    for m in methods(results):
        vals = [log_values(results, m, "info_gain", it) for it in range(first, last + 1)]
        out[m] = np.concatenate(vals) if vals else np.zeros(0)
    return out


def _verdict(holds: bool | None) -> str:
    return {True: "**holds**", False: "**does not hold**", None: "**cannot be assessed**"}[holds]


def _h1(results: dict, first: int, last: int, alpha: float) -> list[str]:
    ig = info_gain_summary(results, first, last)
    out = ["## H1: CRED's queries have higher information gain", "",
           f"Information gain of the chosen query, iterations {first}–{last}, mean ± std over "
           f"(user, iteration) pairs. Final belief entropy (nats, mean ± std over users) for context.", "",
           "| Method | Info gain (it. %d–%d) | n | Final entropy |" % (first, last), "|---|---|---|---|"]
    for m in methods(results):
        fi = final_iteration(results, m)
        ent = log_values(results, m, "entropy", fi) if fi is not None else np.zeros(0)
        out.append(f"| {method_name(m)} | {_pm(ig[m], 3)} | {ig[m].size} | {_pm(ent, 3)} |")
    out.append("")
    bs = [b for b in baselines(results) if ig[b].size]
    if OURS not in ig or ig[OURS].size == 0 or not bs:
        out.append(f"Verdict: H1 {_verdict(None)} (needs CRED and at least one baseline with info gains).")
        return out
    c = ig[OURS].mean()
    lower = [b for b in bs if not c > ig[b].mean()]
    holds = not lower
    tests = {b: one_way_anova(ig[OURS], ig[b]) for b in bs}
    out.append("CRED vs baselines (one-way ANOVA on these values): " + ", ".join(
        f"{method_name(b)} {tests[b].describe()}" for b in bs) + ".")
    out.append("")
    if holds:
        out.append(f"Verdict: H1 {_verdict(True)} here: CRED's mean information gain ({c:.3f}) is above "
                   f"every baseline's (best baseline {method_name(max(bs, key=lambda b: ig[b].mean()))} "
                   f"{max(ig[b].mean() for b in bs):.3f}).")
    else:
        out.append(f"Verdict: H1 {_verdict(False)} here: CRED's mean information gain ({c:.3f}) is not above "
                   + ", ".join(f"{method_name(b)}'s ({ig[b].mean():.3f})" for b in lower) + ".")
    return out


def _h2(results: dict, tol: float, reward_tol: float) -> list[str]:
    ms = methods(results)
    tols = {"policy_accuracy": tol, "reward_difference_pct": reward_tol, "jaccard": tol}
    conv: dict[str, dict[str, tuple[float, int | None]]] = {met: {} for met in METRICS}
    for met in METRICS:
        for m in ms:
            its, mu, _ = metric_curve(results, m, met)
            if its.size:
                conv[met][m] = (float(mu[-1]), convergence_iteration(its, mu, tols[met]))
    out = ["## H2: CRED learns accurate rewards in fewer iterations", "",
           "Curves: mean over (user, test map) values per iteration. *Converged at* = first iteration from "
           "which the mean stays within the tolerance of that method's final value (policy accuracy and "
           f"Jaccard ±{tol}, reward difference ±{reward_tol} percentage points).", "",
           "| Method | Final policy acc. | Converged at | Final reward diff. (%) | Converged at | "
           "Final Jaccard | Converged at |", "|---|---|---|---|---|---|---|"]
    for m in ms:
        cells = []
        for met in ("policy_accuracy", "reward_difference_pct", "jaccard"):
            if m in conv[met]:
                f, it = conv[met][m]
                cells += [f"{f:.3f}" if met != "reward_difference_pct" else f"{f:.2f}", str(it)]
            else:
                cells += ["–", "–"]
        out.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    out.append("")

    def judge(met: str, label: str) -> tuple[bool | None, str]:
        c = conv[met]
        bs = [b for b in c if b != OURS]
        if OURS not in c or not bs:
            return None, f"{label}: {_verdict(None)} (needs CRED and a baseline)."
        best = max(bs, key=lambda b: c[b][0])  # first in order among ties
        (cf, ci), (bf, bi) = c[OURS], c[best]
        holds = ci < bi
        s = (f"{label}: best baseline by final value is {method_name(best)} ({bf:.3f}, converged at "
             f"iteration {bi}); CRED final {cf:.3f}, converged at iteration {ci}: "
             f"{'fewer' if ci < bi else ('the same number of' if ci == bi else 'more')} iterations")
        if cf < bf - tols[met]:
            s += (f". Caveat: CRED's final value is below {method_name(best)}'s by {bf - cf:.3f}, so it "
                  f"converges to a worse value")
        return holds, s + "."

    holds, line = judge("policy_accuracy", "Policy accuracy")
    out.append(f"Verdict: H2 {_verdict(holds)} here (criterion: CRED converges in fewer iterations than "
               f"the best baseline, on policy accuracy).")
    out.append("")
    out.append("- " + line)
    for met, label in (("reward_difference_pct", "Reward difference (secondary)"),
                       ("jaccard", "Jaccard (secondary)")):
        out.append("- " + judge(met, label)[1])
    return out


def _h3(results: dict, alpha: float) -> list[str]:
    it = final_iteration(results)
    comps = {met: compare_metric(results, met, it, None, alpha) for met in METRICS}
    out = ["## H3: CRED's rewards generalize better to the test maps", "",
           f"Final iteration {it}, test maps, means over (user, map) values; significance by one-way "
           f"ANOVA CRED vs each baseline (p < {alpha}).", ""]
    ms = methods(results)
    if OURS not in ms or not baselines(results):
        out.append(f"Verdict: H3 {_verdict(None)} (needs CRED and at least one baseline).")
        return out
    better_all = True
    for met in METRICS:
        v = comps[met].values
        if v[OURS].size == 0:
            better_all = False
            out.append(f"- {TABLE_HEADERS[met]}: no CRED values.")
            continue
        c = v[OURS].mean()
        bs = [b for b in baselines(results) if v[b].size]
        not_better = [b for b in bs if not c > v[b].mean()]
        better_all &= not not_better and bool(bs)
        best = max(bs, key=lambda b: v[b].mean()) if bs else None
        s = f"- {TABLE_HEADERS[met]}: CRED {c:.3f}"
        if best is not None:
            s += f", best baseline {method_name(best)} {v[best].mean():.3f}"
            if met == "reward_difference_pct" and v[best].mean() != 0:
                red = 100 * (1 - abs(c) / abs(v[best].mean()))
                s += f" ({red:.0f}% reduction in |reward difference|; paper: 84% GridWorld, 97% OSM)"
            elif met != "reward_difference_pct":
                s += f" ({c - v[best].mean():+.3f} absolute)"
        s += "; " + ("better than every baseline" if not not_better else
                     "not better than " + ", ".join(method_name(b) for b in not_better))
        sig = [b for b, a in comps[met].pairwise.items() if a.significant(alpha)]
        s += ("; significant vs every baseline" if comps[met].cred_significant else
              "; significant vs " + (", ".join(method_name(b) for b in sig) if sig else "none"))
        out.append(s + ".")
    out.append("")
    n_sig = sum(comps[m].cred_significant for m in METRICS)
    if better_all:
        out.append(f"Verdict: H3 {_verdict(True)} here: CRED's mean is above every baseline's on all three "
                   f"metrics (significant vs every baseline on {n_sig} of 3).")
    else:
        out.append(f"Verdict: H3 {_verdict(False)} here: CRED is not better than every baseline on all "
                   f"three metrics (significant vs every baseline on {n_sig} of 3).")
    return out


def _paper_comparison(results: dict) -> list[str]:
    dom = results.get("domain")
    out = ["## Comparison with the paper's Table I", ""]
    if dom not in PAPER_TABLE:
        return out + [f"No paper numbers for domain {dom!r}."]
    it = final_iteration(results)
    out += [f"Paper ({DOMAIN_NAMES[dom]}) vs here (test maps, iteration {it}), mean ± std.", "",
            "| Method | " + " | ".join(f"{TABLE_HEADERS[m]} paper | here" for m in METRICS) + " |",
            "|---|" + "---|---|" * len(METRICS)]
    here = {}
    for m in methods(results):
        cells = []
        for met in METRICS:
            p = PAPER_TABLE[dom].get(m, {}).get(met)
            v = metric_values(results, m, met, it) if it is not None else np.zeros(0)
            here[(m, met)] = v
            cells += ["–" if p is None else f"{p[0]:.2f} ± {p[1]:.2f}", _pm(v)]
        out.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    out.append("")
    if OURS not in methods(results):
        return out + ["CRED was not run: no comparison of CRED with the paper."]
    parts, meets_all = [], True
    for met in METRICS:
        v = here[(OURS, met)]
        p = PAPER_TABLE[dom][OURS][met][0]
        if v.size == 0:
            meets_all = False
            parts.append(f"{TABLE_HEADERS[met]}: no values")
            continue
        ok = round(float(v.mean()), 2) >= p
        meets_all &= ok
        parts.append(f"{TABLE_HEADERS[met]} {v.mean():.2f} vs {p:.2f} ({'meets/beats' if ok else 'below'})")
    out.append(("CRED **meets or beats** the paper's numbers on all three metrics" if meets_all else
                "CRED **does not meet** the paper's numbers on every metric")
               + " (means rounded to 2 decimals, higher is better): " + "; ".join(parts) + ".")
    return out


def paired_test(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value of the paired values ``a - b`` (one pair per (user, map):
    the methods of one user share their random seeds, so pairing is sound); ``None`` when it cannot be
    computed (unequal lengths, fewer than 2 pairs, or every difference zero)."""
    if a.shape != b.shape or a.size < 2 or not np.any(a - b):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(wilcoxon(a, b).pvalue)


def _user_weights(results: dict) -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for r in results.get("runs", []):
        if r.get("true_weights") is not None:
            out.setdefault(int(r.get("user", 0)), list(r["true_weights"]))
    return out


def _spread(results: dict, bad: float = -10.0) -> list[str]:
    """Where the reward-difference means come from: the prior's values, robust summaries, and users."""
    fi = final_iteration(results)
    ms = methods(results)
    out = ["## Where the means come from", ""]
    if fi is None or not ms:
        return out + ["No runs."]
    prior = {met: metric_values(results, ms[0], met, 0) for met in METRICS}
    if all(v.size for v in prior.values()):
        out += [f"Before any query (iteration 0, the prior; the same for every method), test-map means: "
                + ", ".join(f"{TABLE_HEADERS[met]} {_g(float(prior[met].mean()))}" for met in METRICS)
                + ". The paper reports about 0.90 policy accuracy at iteration 0 on its OSM test maps.", ""]
    out += [f"Reward difference on the test maps at iteration {fi}, one value per (user, map). The mean is "
            f"sensitive to a few bad (user, map) pairs; the median and the share worse than {bad:g} % show "
            "how typical they are. *p (paired)*: Wilcoxon signed-rank test of CRED against the method, "
            "paired by (user, map).", "",
            "| Method | Mean | Median | Worst | Share < " + f"{bad:g} % | p (paired) vs CRED |", "|---|---|---|---|---|---|"]
    vals = {m: metric_values(results, m, "reward_difference_pct", fi) for m in ms}
    for m in ms:
        v = vals[m]
        if not v.size:
            continue
        p = None if m == OURS or OURS not in vals else paired_test(vals[OURS], v)
        out.append(f"| {method_name(m)} | {v.mean():.2f} | {np.median(v):.2f} | {v.min():.2f} | "
                   f"{(v < bad).mean():.2f} | {'–' if p is None else _p(p)} |")
    weights = _user_weights(results)
    users = sorted(weights)
    if users:
        out += ["", f"Per user: mean reward difference over the test maps at iteration {fi}, and the user's "
                "smallest |true weight|: a component near 0 has a sign that a few answers cannot settle, and "
                "on a new map the sign can change the route (a positive weight rewards detours).", "",
                "| User | True weights | min \|w_i\| | " + " | ".join(method_name(m) for m in ms) + " |",
                "|---|---|---|" + "---|" * len(ms)]
        n_maps = len(results.get("test_maps", []))
        for u in users:
            cells = []
            for m in ms:
                run = next((r for r in _runs(results, m) if int(r.get("user", 0)) == u), None)
                e = _entries(run).get(fi) if run else None
                v = [((e or {}).get("metrics") or {}).get(mp, {}).get("reward_difference_pct")
                     for mp in results.get("test_maps", [])]
                v = [x for x in v if _finite(x)]
                cells.append(f"{np.mean(v):.2f}" if v and len(v) == n_maps else "–")
            w = weights[u]
            out.append(f"| {u} | " + ", ".join(f"{x:+.2f}" for x in w) + f" | {min(abs(x) for x in w):.2f} | "
                       + " | ".join(cells) + " |")
    return out


def hypotheses_report(results: dict, h1_iterations: tuple[int, int] = (1, 10), tol: float = 0.01,
                      reward_tol: float = 0.5, alpha: float = ALPHA) -> str:
    """``report.md`` for one domain: whether H1–H3 hold here, with the numbers, plus Table I and a
    comparison with the paper.

    - **H1** holds iff CRED's mean information gain over iterations ``h1_iterations`` (inclusive; one
      value per (user, iteration), see :func:`info_gain_summary`) is strictly above every baseline's.
    - **H2** holds iff CRED's mean test policy accuracy converges (see :func:`convergence_iteration`,
      tolerance ``tol``) at an earlier iteration than that of the best baseline, i.e. the baseline with
      the highest final mean test policy accuracy (first in method order among ties). The same is
      reported, as secondary, for reward difference (tolerance ``reward_tol`` percentage points) and
      Jaccard (``tol``); a caveat is added when CRED converges to a value worse than the best baseline's.
    - **H3** holds iff CRED's final-iteration mean on the test maps is strictly above every baseline's on
      all three metrics; per metric it says whether CRED differs significantly from every baseline.
    - Paper comparison: CRED "meets or beats" a paper number iff its mean, rounded to 2 decimals (as the
      paper prints), is ``>=`` the paper's mean (all metrics are higher-is-better).
    - Where the means come from: the prior's (iteration 0) test-map values; per method the mean, median,
      worst value and share below -10 % of the final reward difference, with a paired Wilcoxon test
      against CRED; and each user's mean over the test maps next to their true weights.

    Methods missing from the results are skipped; a hypothesis without CRED or without any baseline
    "cannot be assessed"."""
    ms = methods(results)
    fi = final_iteration(results)
    lines = [f"# CRED report: {domain_name(results)}", "",
             f"Train map: {results.get('train_map', '?')}; test maps: "
             f"{', '.join(results.get('test_maps', [])) or '–'}; final iteration: {fi}; methods: "
             + (", ".join(f"{method_name(m)} ({len(_runs(results, m))} users)" for m in ms) or "none") + ".",
             ""]
    seeds = (results.get("config") or {}).get("seeds")
    if seeds:
        lines += [f"Seeds {', '.join(str(s) for s in seeds)} pooled: each seed's ten ground-truth users are "
                  "replicates, renumbered one after another.", ""]
    missing = [m for m in METHOD_ORDER if m not in ms]
    if missing:
        lines += [f"Not run (skipped): {', '.join(method_name(m) for m in missing)}.", ""]
    lines += _h1(results, *h1_iterations, alpha) + [""]
    lines += _h2(results, tol, reward_tol) + [""]
    lines += _h3(results, alpha) + [""]
    lines += ["## Table I (here)", "", results_table(results, alpha=alpha).rstrip(), ""]
    lines += _paper_comparison(results) + [""]
    lines += _spread(results) + [""]
    return "\n".join(lines)


__all__ = [
    "METHOD_ORDER", "METHOD_NAMES", "METHOD_COLOURS", "METRICS", "METRIC_NAMES", "PAPER_TABLE",
    "Anova", "MetricComparison", "method_name", "method_colour", "methods", "baselines", "iterations",
    "final_iteration", "metric_values", "metric_curve", "log_values", "log_curve", "one_way_anova",
    "compare_metric", "entropy_figure", "info_gain_figure", "entropy_info_gain_figure",
    "learning_curve_figure", "default_boxplot_iterations", "metric_boxplots", "results_table",
    "convergence_iteration", "info_gain_summary", "hypotheses_report", "paired_test",
]
