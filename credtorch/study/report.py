"""Figures, Table I and a hypothesis report from an experiment's results (``results.json``).

Pure functions: nothing is printed or written; figures come back as matplotlib ``Figure`` objects (Agg
backend) and text as markdown strings, and the caller decides where they go. The statistics (per-user
values, paired tests, Holm's correction, bootstrap intervals) live in :mod:`credtorch.study.stats`; this module
only formats them.

The results dict (what ``cred experiment`` writes) is::

    {"domain": "gridworld" | "street", "train_map": str, "test_maps": [str, ...],
     "methods": ["rr", "mbp", "mbp-ed", "cr", "cred"],          # any subset, in this order
     "config": {...},
     "runs": [{"method": str, "user": int, "true_weights": [...],   # "seed": int when seeds were pooled
               "log": [{"iteration": 0, "entropy": float, "info_gain": None, "env": None,
                        "answer": None, "seconds": float,
                        "metrics": {map_name: {"reward_difference_pct": float,
                                               "policy_accuracy": float, "jaccard": float}, ...}},
                       {"iteration": 1, "entropy": ..., "info_gain": float, ...}, ...]}, ...]}

Iteration 0 is the prior (no query yet); ``info_gain`` at iteration ``i`` is that of the query chosen at
iteration ``i`` (``None`` at 0); ``entropy`` and ``metrics`` at iteration ``i`` are those of the belief
after ``i`` answers.

Definitions used throughout (each function's docstring repeats what applies to it):

- The **unit** of every test and interval is the simulated user, ``(seed, user)`` (see
  :mod:`credtorch.study.stats`): a user's value of a metric, for a method at an iteration, is their mean over
  the evaluated maps (default: the **test maps**, ``results["test_maps"]``, as in the paper's Fig. 4 and
  Table I). Missing / ``None`` / non-finite entries are skipped.
- Means are means over users, with a 95 % percentile-bootstrap interval over users
  (:func:`credtorch.study.stats.bootstrap_mean_ci`, ``n_resamples`` resamples, ``numpy.random.default_rng(seed)``).
- Significance: two-sided paired Wilcoxon signed-rank tests over users (the methods of one user share
  their seeds, so users are blocks), CRED against each baseline, Holm-corrected over the family of those
  comparisons (one family per metric, or per hypothesis), at ``alpha = 0.05``; Friedman's test across all
  methods (``>= 3``) as the omnibus test. A test that cannot be computed (every difference zero, fewer
  than 2 users) has ``p = nan``, is reported as "not testable" and is *not significant*.
- The figures and the "mean ± std" of the paper comparison are descriptive and use the (user, map)
  values (:func:`metric_values`), like the paper's figures and Table I.
- The *final iteration* (default everywhere) is the last iteration that every run in the results
  reached: ``min over runs of max(iteration in its log)``.
"""

from __future__ import annotations

import math
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from credtorch.study import stats  # noqa: E402
from credtorch.study.stats import (  # noqa: E402
    CONFIDENCE,
    N_RESAMPLES,
    BootstrapCI,
    Comparison,
    PairedTest,
    convergence_iteration,
)

# -- names, colours, the paper's numbers -------------------------------------------------------------
METHOD_ORDER: tuple[str, ...] = ("rr", "mbp", "mbp-ed", "cr", "cred")
METHOD_NAMES: dict[str, str] = {"rr": "RR", "mbp": "MBP", "mbp-ed": "MBP+ED", "cr": "CR", "cred": "CRED",
                                "cr-walks": "CR+walks", "cred-walks": "CRED+walks"}
METHOD_COLOURS: dict[str, str] = {"rr": "#1f77b4", "mbp": "#ff7f0e", "mbp-ed": "#2ca02c",
                                  "cr": "#d62728", "cred": "#9467bd", "cr-walks": "#8c564b", "cred-walks": "#e377c2"}
OURS = "cred"

METRICS: tuple[str, ...] = ("reward_difference_pct", "policy_accuracy", "jaccard")
METRIC_NAMES: dict[str, str] = {"reward_difference_pct": "Difference in Rewards (%)",
                                "policy_accuracy": "Policy Accuracy",
                                "jaccard": "Jaccard Similarity"}
TABLE_HEADERS: dict[str, str] = {"reward_difference_pct": "Diff. in Rewards (↑)",
                                 "policy_accuracy": "Policy Accuracy (↑)",
                                 "jaccard": "Jaccard Similarity (↑)",
                                 "paper_reward_difference_pct": "Paper's Diff. in Rewards (↑)"}
#: The paper's reward difference (:mod:`credtorch.core.metrics`: ``w . Phi`` alone, no move cost), reported beside
#: Table I's three metrics where the runs recorded it; the hypotheses are judged on :data:`METRICS` and the
#: ranking is checked under both reward differences.
PAPER_METRIC = "paper_reward_difference_pct"
METRIC_DEFINITIONS: dict[str, str] = {
    "reward_difference_pct": "100 (R_est - R_gt) / |R_gt| with R the true weights' return under the planning "
                             "model (w . Phi minus the move cost every user shares), of the optimal routes of "
                             "a belief sample and of the true weights",
    PAPER_METRIC: "the paper's (Sec. V-C): 100 (w . Phi_est - w . Phi_gt) / |w . Phi_gt|, the true reward w . Phi "
                  "of the same two routes without the move cost, as -|.|: under route-cost a learned route can "
                  "have more w . Phi than the true one (paying more move cost), and a deviation either way counts "
                  "against it (where the paper's value is <= 0 the two are equal)",
}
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

ALPHA = stats.ALPHA  # 0.05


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



def _g(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.3g}"


def _p(p: float) -> str:
    return "0" if p == 0 else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def _pm(v: np.ndarray, digits: int = 2) -> str:
    return "–" if v.size == 0 else f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


# -- figures -----------------------------------------------------------------------------------------
#: The range each metric can take (reward difference is ``<= 0``, the other two lie in ``[0, 1]``): curves'
#: bands are clipped to it and axes stop at it.
METRIC_RANGES: dict[str, tuple[float, float]] = {"reward_difference_pct": (-math.inf, 0.0),
                                                 "policy_accuracy": (0.0, 1.0), "jaccard": (0.0, 1.0)}
#: y-axis labels with units.
METRIC_AXIS_LABELS: dict[str, str] = {"reward_difference_pct": "Difference in rewards (%)",
                                      "policy_accuracy": "Policy accuracy (fraction of states)",
                                      "jaccard": "Jaccard similarity of visited states"}
LN2 = math.log(2.0)  # nats: the information gain of one binary answer is at most ln 2
ITERATION_LABEL = "Iteration (queries answered)"
BAND_TEXT = "shaded band: ± 1 std over users"
#: The reward difference's curves are drawn on a symlog scale, linear within this many percent of 0.
REWARD_LINTHRESH = 1.0


def _band_panel(ax, results: dict, curve, ylabel: str, clip: tuple[float, float] = (-math.inf, math.inf)
                ) -> None:
    """Per method: the mean as a line and ± one std as a shaded band, clipped to ``clip``."""
    lo, hi = clip
    for m in methods(results):
        its, mu, sd = curve(m)
        if its.size == 0:
            continue
        c = method_colour(m)
        ax.plot(its, np.clip(mu, lo, hi), "-", color=c, lw=2, label=method_name(m))
        ax.fill_between(its, np.clip(mu - sd, lo, hi), np.clip(mu + sd, lo, hi), color=c, alpha=0.2, lw=0)
    ax.set_xlabel(ITERATION_LABEL)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _band_handle() -> Patch:
    return Patch(color="#7f7f7f", alpha=0.3, label="± 1 std over users")


def _panel_legend(ax) -> None:
    """The methods, the band and any labelled reference line, right of the axes (covering no curve)."""
    handles = ax.get_legend_handles_labels()[0] + [_band_handle()]
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def _legend_below(fig: Figure, ms: Sequence[str]) -> None:
    handles = [Patch(color=method_colour(m), label=method_name(m)) for m in ms] + [_band_handle()]
    fig.legend(handles=handles, loc="lower center", ncol=max(1, len(handles)), frameon=True)


def _info_gain_ceiling(ax) -> plt.Line2D:
    """The ln 2 ceiling of the information gain of a binary answer, as a dashed line; y from 0 to it."""
    line = ax.axhline(LN2, color="black", ls="--", lw=1, label=f"ln 2 = {LN2:.3f} nats\n(the most one answer "
                                                                "can give)")
    ax.set_ylim(0.0, LN2 * 1.08)
    return line


def _curve_figure(results: dict, key: str, ylabel: str, title: str) -> Figure:
    """One Fig. 3 panel: per method, the mean over users of log ``key`` per iteration as a line and
    ± one std (``ddof=0``) over users as a shaded band (clipped to ``[0, ln 2]`` for information gain,
    whose ceiling is drawn)."""
    fig, ax = plt.subplots(figsize=(7.6, 4.4))
    clip = (0.0, LN2) if key == "info_gain" else (-math.inf, math.inf)
    _band_panel(ax, results, lambda m: log_curve(results, m, key), ylabel, clip)
    if key == "info_gain":
        _info_gain_ceiling(ax)
    ax.set_title(f"{domain_name(results)}: {title}\nline: mean over users; {BAND_TEXT}", fontsize=10)
    _panel_legend(ax)
    fig.tight_layout()
    return fig


def entropy_figure(results: dict) -> Figure:
    """Belief entropy (nats: the differential entropy of a KDE of the belief samples,
    :func:`credtorch.core.metrics.belief_entropy`, so it can be negative) per iteration (0 = prior): per
    method, the mean over users as a line and ± one std (``ddof=0``) over users as a shaded band (paper
    Fig. 3, left)."""
    return _curve_figure(results, "entropy", "Belief entropy (nats)", "belief entropy")


def info_gain_figure(results: dict) -> Figure:
    """Information gain (nats) of the query chosen at each iteration (1, 2, ...; none at 0): per method,
    mean over users as a line and ± one std over users as a band clipped to ``[0, ln 2]``, with the ``ln 2``
    ceiling of a binary answer drawn (paper Fig. 3, right)."""
    return _curve_figure(results, "info_gain", "Information gain (nats)", "information gain of the chosen query")


def entropy_info_gain_figure(results: dict) -> Figure:
    """Both Fig. 3 panels side by side: entropy (left), information gain (right); see
    :func:`entropy_figure` and :func:`info_gain_figure`."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.4))
    _band_panel(a, results, lambda m: log_curve(results, m, "entropy"), "Belief entropy (nats)")
    _band_panel(b, results, lambda m: log_curve(results, m, "info_gain"), "Information gain (nats)", (0.0, LN2))
    ceiling = _info_gain_ceiling(b)
    b.legend(handles=[ceiling], fontsize=8, loc="upper right")
    a.set_title("Belief entropy")
    b.set_title("Information gain of the chosen query")
    fig.suptitle(f"{domain_name(results)} (line: mean over users; {BAND_TEXT})")
    _legend_below(fig, methods(results))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def _symlog_axis(ax) -> None:
    """A symlog y scale, linear within :data:`REWARD_LINTHRESH` of 0, ticks written as plain numbers."""
    from matplotlib.ticker import FixedLocator, FuncFormatter

    ax.set_yscale("symlog", linthresh=REWARD_LINTHRESH)
    steps = [m * 10.0 ** e for e in range(-1, 5) for m in (1, 2.5, 5)]  # 0.1, 0.25, 0.5, 1, 2.5, ...
    ax.yaxis.set_major_locator(FixedLocator([0.0] + [-REWARD_LINTHRESH * x for x in steps if x >= 0.25]))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))


def _metric_axis(ax, metric: str, values: np.ndarray) -> None:
    """y limits at the metric's range (:data:`METRIC_RANGES`), with a little room, down to the lowest of
    ``values`` (what is drawn); for the reward difference a symlog scale, linear within
    :data:`REWARD_LINTHRESH` % of 0 (so iteration 0's large losses do not flatten the later differences)."""
    lo, hi = METRIC_RANGES.get(metric, (-math.inf, math.inf))
    finite = values[np.isfinite(values)] if values.size else values
    if metric == "reward_difference_pct":
        _symlog_axis(ax)
        bottom = min(-REWARD_LINTHRESH, float(finite.min())) if finite.size else -REWARD_LINTHRESH
        ax.set_ylim(bottom * 1.3, 0.1 * REWARD_LINTHRESH)
    elif math.isfinite(lo) and math.isfinite(hi):
        bottom = float(finite.min()) if finite.size else lo
        pad = 0.03 * (hi - max(lo, bottom))
        ax.set_ylim(max(lo, bottom) - pad, hi + pad)


def learning_curve_figure(results: dict, metrics: Sequence[str] | str = METRICS,
                          maps: Sequence[str] | None = None) -> Figure:
    """One panel per metric (default all three: difference in rewards %, policy accuracy, Jaccard) per
    iteration per method: the mean over (user, map) values (default: test maps) as a line and ± one std
    as a band, both clipped to the metric's range (:data:`METRIC_RANGES`). The reward difference is on a
    symlog scale (linear within :data:`REWARD_LINTHRESH` % of 0), stated on its axis."""
    metrics = [metrics] if isinstance(metrics, str) else list(metrics)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.4), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        curves = {m: metric_curve(results, m, metric, maps) for m in methods(results)}
        clip = METRIC_RANGES.get(metric, (-math.inf, math.inf))
        label = METRIC_AXIS_LABELS.get(metric, metric)
        if metric == "reward_difference_pct":
            label += f"\n(symlog scale: linear within ±{REWARD_LINTHRESH:g} %)"
        _band_panel(ax, results, lambda m: curves[m], label, clip)
        drawn = [np.clip(mu - sd, *clip) for _, mu, sd in curves.values() if mu.size]
        _metric_axis(ax, metric, np.concatenate(drawn) if drawn else np.zeros(0))
        ax.set_title(METRIC_NAMES.get(metric, metric))
    where = "test maps" if maps is None else ", ".join(maps)
    fig.suptitle(f"{domain_name(results)} ({where}): line = mean over (user, map) values; shaded band = ± 1 "
                 "std over them; both clipped to the metric's range")
    _legend_below(fig, methods(results))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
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


def _boxes(ax, results: dict, metric: str, its: Sequence[int], ms: Sequence[str], k: int,
           maps: Sequence[str] | None) -> list[tuple[float, float]]:
    """One box per (iteration, method) on ``ax``; returns each box's whisker range ``(low, high)``."""
    from matplotlib import cbook

    spans = []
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
            st = cbook.boxplot_stats(v, whis=1.5)[0]
            spans.append((float(min(st["whislo"], st["mean"])), float(max(st["whishi"], st["mean"]))))
    ax.set_xticks([g * (k + 1) + (k - 1) / 2 for g in range(len(its))])
    ax.set_xticklabels([str(i) for i in its])
    if its:
        ax.set_xlim(-1, (len(its) - 1) * (k + 1) + k)
    ax.set_xlabel(ITERATION_LABEL)
    ax.grid(axis="y", alpha=0.3)
    return spans


def zoom_limits(spans: Sequence[tuple[float, float]], metric: str) -> tuple[float, float] | None:
    """y limits of a zoomed panel: the range of the boxes' whiskers and means (``spans``), padded by 8 %
    of it (at least 0.005), clipped to the metric's range (:data:`METRIC_RANGES`) plus that padding;
    ``None`` without boxes."""
    if not spans:
        return None
    lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
    pad = max(0.08 * (hi - lo), 0.005)
    rlo, rhi = METRIC_RANGES.get(metric, (-math.inf, math.inf))
    return max(lo - pad, rlo - pad), min(hi + pad, rhi + pad)


def metric_boxplots(results: dict, iterations: list[int] | None = None,
                    maps: Sequence[str] | None = None) -> Figure:
    """Paper Fig. 4: one column per metric (difference in rewards %, policy accuracy, Jaccard), box plots
    grouped per iteration with one box per method in its colour. Each box holds the (user, map) values
    at that iteration on ``maps`` (default: the test maps). Box = quartiles, line = median, whiskers at
    1.5 IQR, outliers as small dots, means as black triangles.

    Top row: every chosen iteration on a common, linear scale (iteration 0, the prior, sets it). Bottom
    row (when more than one iteration is shown): the same boxes without the first iteration, zoomed to
    the range of their whiskers and means (:func:`zoom_limits`), so the differences between methods
    after a few answers are visible; outliers beyond it are off the scale and counted in the panel. The
    figure's caption says so.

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
    zoom = its[1:] if len(its) > 1 else []
    rows = 2 if zoom else 1
    width = max(12.0, min(20.0, 0.36 * len(its) * (k + 1)))
    fig, axes = plt.subplots(rows, len(METRICS), figsize=(width, 4.2 * rows + 0.8), squeeze=False)
    for col, metric in enumerate(METRICS):
        ax = axes[0, col]
        _boxes(ax, results, metric, its, ms, k, maps)
        ax.set_title(METRIC_NAMES[metric] + ("" if not zoom else ": all iterations, full scale"), fontsize=10)
        ax.set_ylabel(METRIC_AXIS_LABELS[metric])
        if zoom:
            zx = axes[1, col]
            spans = _boxes(zx, results, metric, zoom, ms, k, maps)
            lim = zoom_limits(spans, metric)
            off = 0
            if metric == "reward_difference_pct":  # from -25 % to -0.1 %: linear near 0, logarithmic beyond
                _symlog_axis(zx)
                if lim is not None:
                    lim = (lim[0] * 1.2 if lim[0] < 0 else lim[0], 0.1 * REWARD_LINTHRESH)
            if lim is not None:
                zx.set_ylim(*lim)
                off = sum(int(((v < lim[0]) | (v > lim[1])).sum())
                          for it in zoom for m in ms for v in [metric_values(results, m, metric, it, maps)])
            zx.set_title(f"{METRIC_NAMES[metric]}: iterations {zoom[0]}–{zoom[-1]}, zoomed"
                         + (" (symlog)" if metric == "reward_difference_pct" else "")
                         + (f"\n{off} outlier{'s' if off != 1 else ''} off the scale" if off else ""), fontsize=10)
            zx.set_ylabel(METRIC_AXIS_LABELS[metric] + (f"\nsymlog: linear within ±{REWARD_LINTHRESH:g} %"
                                                        if metric == "reward_difference_pct" else ""))
    where = "test maps" if maps is None else ", ".join(maps)
    fig.suptitle(f"{domain_name(results)} ({where}): box = quartiles of the (user, map) values, line = median, "
                 "▲ = mean, whiskers 1.5 IQR, dots = outliers"
                 + ("" if not zoom else f"\ntop: every iteration on one linear scale, set by iteration {its[0]}; "
                    f"bottom: iterations {zoom[0]}–{zoom[-1]} zoomed to their whiskers (outliers beyond are off the "
                    f"scale), the reward difference on a symlog scale (linear within ±{REWARD_LINTHRESH:g} %)"),
                 fontsize=11)
    handles = [Patch(color=method_colour(m), label=method_name(m)) for m in ms]
    handles.append(plt.Line2D([], [], marker="^", color="black", ls="none", label="mean"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=True)
    fig.tight_layout(rect=(0, 0.5 / fig.get_figheight(), 1, 1))
    return fig


def _ci(ci: BootstrapCI, digits: int = 2) -> str:
    """``mean [low, high]``; ``mean (n = 1)`` without an interval; "–" without values."""
    if ci.n == 0 or not math.isfinite(ci.mean):
        return "–"
    if not (math.isfinite(ci.low) and math.isfinite(ci.high)):
        return f"{ci.mean:.{digits}f} (n = {ci.n})"
    return f"{ci.mean:.{digits}f} [{ci.low:.{digits}f}, {ci.high:.{digits}f}]"


def _interval(ci: BootstrapCI, digits: int = 2) -> str:
    if not (math.isfinite(ci.low) and math.isfinite(ci.high)):
        return "[no interval]"
    return f"[{ci.low:+.{digits}f}, {ci.high:+.{digits}f}]"


def _test_txt(t: PairedTest) -> str:
    if not math.isfinite(t.p):
        return f"not testable ({t.note})"
    return f"p = {_p(t.p)}, Holm p = {_p(t.p_holm)}"


def _friedman_txt(fr: stats.FriedmanTest) -> str:
    if not math.isfinite(fr.p):
        return f"not testable ({fr.note})"
    return f"χ² = {_g(fr.statistic)}, p = {_p(fr.p)} ({fr.k} methods, {fr.n} users)"


def _pairwise_txt(comp: Comparison, digits: int = 2) -> str:
    return "; ".join(f"{method_name(b)} {t.mean_diff:+.{digits}f} {_interval(t.diff, digits)}, {_test_txt(t)}"
                     for b, t in comp.pairwise.items())


# -- Table I -----------------------------------------------------------------------------------------
def compare_metric(results: dict, metric: str, iteration: int | None = None,
                   maps: Sequence[str] | None = None, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES,
                   seed: int = 0) -> Comparison:
    """The statistics behind one column of :func:`results_table`: the per-user values of every method
    (:func:`credtorch.study.stats.user_matrix`; a user's value is their mean over ``maps``, default the test
    maps, at ``iteration``, default :func:`final_iteration`) and
    :func:`credtorch.study.stats.compare_with_reference` with CRED as the reference: bootstrap CIs of each
    mean over users, Friedman across all methods, paired Wilcoxon CRED vs each baseline with Holm over
    the baselines. ``.significant_vs_all`` is the table's asterisk."""
    if iteration is None:
        iteration = final_iteration(results)
    matrix = stats.user_matrix(results, methods(results), metric, iteration, maps)
    return stats.compare_with_reference(matrix, OURS, alpha, n_resamples, CONFIDENCE, seed)


def table_metrics(results: dict) -> tuple[str, ...]:
    """Table I's columns: :data:`METRICS`, and :data:`PAPER_METRIC` when any run recorded it."""
    has = any(PAPER_METRIC in (m or {}) for r in results.get("runs", []) for rec in r.get("log", [])[-1:]
              for m in (rec.get("metrics") or {}).values())
    return METRICS + ((PAPER_METRIC,) if has else ())


def horizon_note(results: dict) -> str:
    """One sentence on the trajectory horizon ``T`` the runs share (rule, moves on the training map, the
    longest trajectory each method showed); empty when the runs did not record it."""
    runs = [r for r in results.get("runs", []) if r.get("horizon")]
    if not runs:
        rule = (results.get("config") or {}).get("horizon")
        return f"Trajectory horizon T: {rule}." if rule else ""
    rules = sorted({r["horizon"]["rule"] for r in runs})
    moves = sorted({n for r in runs for n in r["horizon"]["moves"].values()})
    longest = {m: max((r["horizon"].get("longest") or 0) for r in runs if r["method"] == m)
               for m in methods(results) if any(r["method"] == m for r in runs)}
    return (f"Trajectory horizon T: rule {', '.join(rules)}, {', '.join(map(str, moves))} moves on "
            f"{results.get('train_map', 'the training map')}; the longest trajectory shown: "
            + ", ".join(f"{method_name(m)} {n}" for m, n in longest.items()) + ".")


def budget_cell(results: dict, method: str) -> str:
    """The candidates a method scored per query (its runs' recorded ``budget``): ``trajectories / pairs``,
    with the environments planned exactly when there are several; "–" when not recorded."""
    b = next((r["budget"] for r in results.get("runs", []) if r["method"] == method and r.get("budget")), None)
    if not b:
        return "–"
    cell = f"{b['trajectories']:,} / {b['pairs']:,}"
    if b.get("environments", 1) > 1:
        cell += f" in {b['environments']} envs"
    if b.get("surrogate_environments"):
        cell += f" (+ {b['surrogate_environments']} by the surrogate)"
    return cell


def results_table(results: dict, iteration: int | None = None, maps: Sequence[str] | None = None,
                  alpha: float = ALPHA, n_resamples: int = N_RESAMPLES, seed: int = 0) -> str:
    """Markdown in the form of the paper's Table I, with the simulated user as the unit.

    Rows: methods; columns: difference in rewards (%), policy accuracy, Jaccard similarity, all
    "higher is better", then the paper's difference in rewards (:data:`PAPER_METRIC`, where recorded) and
    the candidates each method scored per query (:func:`budget_cell`, where the runs recorded them). Each cell is ``mean [low, high]``
    (2 decimals): the mean over users of each user's mean over ``maps`` (default: test maps) at
    ``iteration`` (default: :func:`final_iteration`), and its 95 % percentile-bootstrap interval over users
    (``n_resamples`` resamples, ``numpy.random.default_rng(seed)``); "–" if no values. The highest mean per
    column is bold (ties on the unrounded means: all tied are bold). An asterisk after CRED's cell means
    CRED differs significantly from every baseline: two-sided paired Wilcoxon signed-rank test over users,
    Holm's correction over the CRED-vs-baseline comparisons of that metric, adjusted ``p < alpha``. Above
    the table: the trajectory horizon (:func:`horizon_note`). Below it, each reward difference's definition
    and, per metric, Friedman's test across all methods, and per baseline the mean paired difference CRED −
    baseline with its bootstrap interval and the raw and Holm-adjusted p."""
    if iteration is None:
        iteration = final_iteration(results)
    ms = methods(results)
    cols = table_metrics(results)
    comps = {met: compare_metric(results, met, iteration, maps, alpha, n_resamples, seed) for met in cols}
    where = "test maps" if maps is None else ", ".join(maps)
    n_maps = len(_maps(results, maps))
    n_users = {m: comps[METRICS[0]].cis[m].n for m in ms}
    lines = [f"**{domain_name(results)}**, {where}, iteration {iteration}: mean over users "
             f"[{100 * CONFIDENCE:g} % bootstrap interval over users, {n_resamples:,} resamples, seed {seed}]; "
             f"a user's value is their mean over the {n_maps} {'test ' if maps is None else ''}"
             f"map{'s' if n_maps != 1 else ''} "
             f"(users: {', '.join(f'{method_name(m)} {n_users[m]}' for m in ms)}).", ""]
    note = horizon_note(results)
    if note:
        lines += [note, ""]
    budgets = any(r.get("budget") for r in results.get("runs", []))  # runs made since they record it
    lines += ["| Method | " + " | ".join(TABLE_HEADERS[m] for m in cols)
              + (" | candidates / query: trajectories / pairs" if budgets else "") + " |",
              "|---|" + "---|" * (len(cols) + budgets)]
    best = {}
    for met in cols:
        means = [c.mean for c in comps[met].cis.values() if c.n]
        best[met] = max(means) if means else None
    for m in ms:
        cells = []
        for met in cols:
            ci = comps[met].cis[m]
            cell = _ci(ci)
            if ci.n and best[met] is not None and ci.mean >= best[met] - 1e-12 * max(1.0, abs(best[met])):
                cell = f"**{cell}**"
            if m == OURS and comps[met].significant_vs_all:
                cell += "\\*"
            cells.append(cell)
        if budgets:
            cells.append(budget_cell(results, m))
        lines.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    lines.append("")
    k = len([m for m in ms if m != OURS])
    lines.append(f"Bold: best mean. \\*: CRED differs significantly from every baseline: two-sided paired "
                 f"Wilcoxon signed-rank test over users (users as blocks), Holm-corrected over the {k} "
                 f"CRED-vs-baseline comparisons of the metric, adjusted p < {alpha}. Omnibus: Friedman's "
                 "test across all methods, users as blocks.")
    lines.append("")
    for met in cols:
        if met in METRIC_DEFINITIONS:
            lines.append(f"- {TABLE_HEADERS[met]}: {METRIC_DEFINITIONS[met]}.")
    for met in cols:
        c = comps[met]
        s = f"- {TABLE_HEADERS[met]}: Friedman {_friedman_txt(c.friedman)}"
        if c.pairwise:
            s += "; CRED − baseline, mean paired difference [95 % CI]: " + _pairwise_txt(c)
            if c.significant_vs_all:
                s += "; significant vs every baseline"
            else:
                sig = [method_name(b) for b, t in c.pairwise.items() if t.significant(alpha)]
                s += ("; not significant vs every baseline (significant after Holm vs "
                      + (", ".join(sig) if sig else "none") + ")")
        lines.append(s + ".")
    return "\n".join(lines) + "\n"


# -- hypotheses --------------------------------------------------------------------------------------
def info_gain_summary(results: dict, first: int = 1, last: int = 10) -> dict[str, np.ndarray]:
    """Per method the information gains of the chosen queries at iterations ``first..last``
    (inclusive), pooled over users and iterations (one value per (user, iteration)); descriptive only:
    H1's test uses each user's mean over these iterations (:func:`credtorch.study.stats.log_matrix`)."""
    out = {}
    for m in methods(results):
        vals = [log_values(results, m, "info_gain", it) for it in range(first, last + 1)]
        out[m] = np.concatenate(vals) if vals else np.zeros(0)
    return out


_VERDICTS = {True: "**holds**", False: "**does not hold**", None: "**cannot be assessed**",
             "nsd": "**no significant difference**"}


def _verdict(holds) -> str:
    return _VERDICTS[holds]


def _reference_verdict(comp: Comparison):
    """``True`` (CRED's mean above every baseline's and significant vs each after Holm), ``False`` (some
    baseline significantly above CRED), ``"nsd"`` otherwise; ``None`` without CRED or baselines."""
    if OURS not in comp.matrix.methods or not comp.pairwise:
        return None
    if comp.better_than_all:
        return True
    if comp.worse_than:
        return False
    return "nsd"


def _h1(results: dict, first: int, last: int, alpha: float, n_resamples: int, seed: int) -> list[str]:
    ms = methods(results)
    comp = stats.compare_with_reference(stats.log_matrix(results, ms, "info_gain", range(first, last + 1)),
                                        OURS, alpha, n_resamples, CONFIDENCE, seed)
    fi = final_iteration(results)
    ent = stats.compare_with_reference(stats.log_matrix(results, ms, "entropy", [] if fi is None else [fi]),
                                       OURS, alpha, n_resamples, CONFIDENCE, seed)
    out = ["## H1: CRED's queries have higher information gain", "",
           f"Per user: the mean information gain of the chosen queries over iterations {first}–{last}. "
           f"Cells: mean over users [95 % bootstrap interval over users]. Final belief entropy (nats, "
           f"iteration {fi}) for context.", "",
           "| Method | Info gain (it. %d–%d) | Users | Final entropy |" % (first, last), "|---|---|---|---|"]
    for m in ms:
        out.append(f"| {method_name(m)} | {_ci(comp.cis[m], 3)} | {comp.cis[m].n} | {_ci(ent.cis[m], 3)} |")
    out.append("")
    verdict = _reference_verdict(comp)
    if verdict is None:
        out.append(f"Verdict: H1 {_verdict(None)} (needs CRED and at least one baseline with info gains).")
        return out
    out.append(f"Friedman across methods: {_friedman_txt(comp.friedman)}. CRED − baseline (mean paired "
               f"difference [95 % CI]; two-sided paired Wilcoxon signed-rank over users, Holm over the "
               f"{len(comp.pairwise)} comparisons): {_pairwise_txt(comp, 3)}.")
    out.append("")
    crit = (f"criterion: CRED's mean above every baseline's and the Holm-corrected paired test against each "
            f"significant at {alpha}")
    c = comp.cis[OURS].mean
    if verdict is True:
        bb = max(comp.pairwise, key=lambda b: comp.pairwise[b].mean_b)
        out.append(f"Verdict: H1 {_verdict(True)} here ({crit}): CRED's mean information gain ({c:.3f}) is "
                   f"significantly above every baseline's (best baseline {method_name(bb)} "
                   f"{comp.pairwise[bb].mean_b:.3f}).")
    elif verdict is False:
        out.append(f"Verdict: H1 {_verdict(False)} here ({crit}): "
                   + ", ".join(f"{method_name(b)} ({comp.pairwise[b].mean_b:.3f})" for b in comp.worse_than)
                   + f" significantly above CRED ({c:.3f}).")
    else:
        ns = [b for b, t in comp.pairwise.items() if not (t.significant(alpha) and t.mean_diff > 0)]
        out.append(f"Verdict: H1 {_verdict('nsd')} here ({crit}): CRED ({c:.3f}) is not significantly above "
                   + ", ".join(f"{method_name(b)} ({comp.pairwise[b].mean_b:.3f})" for b in ns) + ".")
    return out


def _share(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.1f} %"


def _conv_cell(cb: stats.ConvergenceBootstrap, m: str) -> str:
    if m not in cb.point:
        return "–"
    lo, hi = cb.low.get(m, math.nan), cb.high.get(m, math.nan)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return str(cb.point[m])
    return f"{cb.point[m]} [{lo:.0f}, {hi:.0f}]"


def _h2(results: dict, tol: float, reward_tol: float, n_resamples: int, seed: int,
        share_needed: float = 0.95) -> list[str]:
    ms = methods(results)
    fi = final_iteration(results)
    its = [i for i in iterations(results) if fi is not None and i <= fi]
    units = stats.all_units(results, ms)
    tols = {"policy_accuracy": tol, "reward_difference_pct": reward_tol, "jaccard": tol}
    boots = {met: stats.bootstrap_convergence({m: stats.user_curves(results, m, met, its, units) for m in ms},
                                              its, OURS, tols[met], n_resamples, CONFIDENCE, seed)
             for met in METRICS}
    order = ("policy_accuracy", "reward_difference_pct", "jaccard")
    out = ["## H2: CRED learns accurate rewards in fewer iterations", "",
           "Curves: per iteration, the mean over users of each user's mean over the test maps. *Converged at* "
           "= first iteration from which the mean curve stays within the tolerance of its final value "
           f"(policy accuracy and Jaccard ±{tol}, reward difference ±{reward_tol} percentage points), with "
           f"[a 95 % interval] from {n_resamples:,} bootstrap resamples of the users (the same resampled users "
           "for every method; users with a value at every iteration for every method). *CRED before*: share "
           "of resamples in which CRED converges strictly before that method.", "",
           "| Method | Final policy acc. | Converged at | CRED before | Final reward diff. (%) | Converged at | "
           "CRED before | Final Jaccard | Converged at | CRED before |", "|---|---|---|---|---|---|---|---|---|---|"]
    for m in ms:
        cells = []
        for met in order:
            cb = boots[met]
            if m in cb.point:
                f = cb.final[m]
                cells += [f"{f:.2f}" if met == "reward_difference_pct" else f"{f:.3f}", _conv_cell(cb, m),
                          "–" if m == OURS else _share(cb.share_before.get(m, math.nan))]
            else:
                cells += ["–", "–", "–"]
        out.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    out.append("")

    def judge(met: str, label: str):
        cb = boots[met]
        bs = [b for b in cb.point if b != OURS]
        if OURS not in cb.point or not bs or not math.isfinite(cb.share_first):
            why = cb.note or "needs CRED and a baseline"
            return None, f"{label}: {_verdict(None)} ({why})."
        s = cb.share_first
        v = True if s >= share_needed else (False if s <= 1 - share_needed else "nsd")
        best = max(bs, key=lambda b: cb.final[b])  # first in order among ties
        line = (f"{label}: CRED converges at iteration {_conv_cell(cb, OURS)} and strictly first in "
                f"{_share(s)} of {cb.n_resamples:,} resamples (before "
                + ", ".join(f"{method_name(b)} {_share(cb.share_before[b])}" for b in bs)
                + f"); best baseline by final value {method_name(best)} (final {cb.final[best]:.3f}, converged "
                f"at {_conv_cell(cb, best)}), CRED final {cb.final[OURS]:.3f}")
        if cb.final[OURS] < cb.final[best] - tols[met]:
            line += (f". Caveat: CRED's final value is below {method_name(best)}'s by "
                     f"{cb.final[best] - cb.final[OURS]:.3f}, so it converges to a worse value")
        return v, line + "."

    holds, line = judge("policy_accuracy", "Policy accuracy")
    out.append(f"Verdict: H2 {_verdict(holds)} here (criterion, on policy accuracy: CRED converges strictly "
               f"before every baseline in at least {100 * share_needed:g} % of the bootstrap resamples of the "
               f"users; \"does not hold\" when it does so in at most {100 * (1 - share_needed):g} %)"
               + (f": CRED is first in {_share(boots['policy_accuracy'].share_first)} of them."
                  if holds is not None else "."))
    out.append("")
    out.append("- " + line)
    for met, label in (("reward_difference_pct", "Reward difference (secondary)"),
                       ("jaccard", "Jaccard (secondary)")):
        out.append("- " + judge(met, label)[1])
    return out


def _h3(results: dict, alpha: float, n_resamples: int, seed: int) -> list[str]:
    it = final_iteration(results)
    comps = {met: compare_metric(results, met, it, None, alpha, n_resamples, seed) for met in METRICS}
    k = len(baselines(results))
    out = ["## H3: CRED's rewards generalize better to the test maps", "",
           f"Final iteration {it}, test maps; per user the mean over the test maps. CRED − baseline: mean "
           f"paired difference over users [95 % bootstrap CI]; two-sided paired Wilcoxon signed-rank over "
           f"users, Holm-corrected over the {k} comparisons of each metric (as in Table I), alpha = {alpha}.",
           ""]
    if OURS not in methods(results) or not baselines(results):
        out.append(f"Verdict: H3 {_verdict(None)} (needs CRED and at least one baseline).")
        return out
    verdicts = {}
    for met in METRICS:
        c = comps[met]
        verdicts[met] = _reference_verdict(c)
        if verdicts[met] is None:
            out.append(f"- {TABLE_HEADERS[met]}: no CRED values.")
            continue
        cm = c.cis[OURS].mean
        bs = list(c.pairwise)
        best = max(bs, key=lambda b: c.cis[b].mean)
        bm = c.cis[best].mean
        s = f"- {TABLE_HEADERS[met]}: CRED {_ci(c.cis[OURS], 3)}, best baseline {method_name(best)} {bm:.3f}"
        if met == "reward_difference_pct" and bm != 0:
            s += (f" ({100 * (1 - abs(cm) / abs(bm)):.0f}% reduction in |reward difference|; "
                  "paper: 84% GridWorld, 97% OSM)")
        elif met != "reward_difference_pct":
            s += f" ({cm - bm:+.3f} absolute)"
        s += "; CRED − " + _pairwise_txt(c, 3)
        if verdicts[met] is True:
            s += "; significantly above every baseline"
        else:
            if c.worse_than:
                s += "; significantly below " + ", ".join(method_name(b) for b in c.worse_than)
            ns = [b for b, t in c.pairwise.items() if not (t.significant(alpha) and t.mean_diff > 0)
                  and b not in c.worse_than]
            if ns:
                s += "; not significantly above " + ", ".join(method_name(b) for b in ns)
        out.append(s + ".")
    out.append("")
    n_sig = sum(v is True for v in verdicts.values())
    crit = ("criterion: on all three metrics CRED's mean is above every baseline's and the Holm-corrected "
            "paired test against each is significant")
    if n_sig == len(METRICS):
        out.append(f"Verdict: H3 {_verdict(True)} here ({crit}).")
    elif any(v is False for v in verdicts.values()):
        worse = [TABLE_HEADERS[m] for m, v in verdicts.items() if v is False]
        out.append(f"Verdict: H3 {_verdict(False)} here ({crit}): a baseline is significantly above CRED on "
                   f"{', '.join(worse)}; CRED is significantly above every baseline on {n_sig} of 3 metrics.")
    else:
        out.append(f"Verdict: H3 {_verdict('nsd')} here ({crit}): CRED is significantly above every baseline on "
                   f"{n_sig} of 3 metrics.")
    if PAPER_METRIC in table_metrics(results):
        out += ["", ranking_under_both(results, it, alpha, n_resamples, seed)]
    return out


def ranking_under_both(results: dict, iteration: int, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES,
                       seed: int = 0) -> str:
    """One line: the methods ranked by their mean reward difference under this package's definition and
    under the paper's (:data:`METRIC_DEFINITIONS`), whether the two rankings agree, and CRED against each
    baseline under the paper's (paired, Holm)."""
    ranks = {}
    for met in ("reward_difference_pct", PAPER_METRIC):
        c = compare_metric(results, met, iteration, None, alpha, n_resamples, seed)
        ranks[met] = (sorted((m for m in methods(results) if c.cis[m].n), key=lambda m: -c.cis[m].mean), c)
    ours, paper = ranks["reward_difference_pct"][0], ranks[PAPER_METRIC][0]
    c = ranks[PAPER_METRIC][1]
    txt = (f"Ranking by reward difference (best first): {' > '.join(method_name(m) for m in ours)}; by the "
           f"paper's: {' > '.join(method_name(m) for m in paper)}"
           + (" (the same)" if ours == paper else " (they differ)"))
    if c.pairwise:
        txt += "; under the paper's, CRED − " + _pairwise_txt(c, 3)
        if c.worse_than:
            txt += "; significantly below " + ", ".join(method_name(b) for b in c.worse_than)
    return txt + "."


def _paper_comparison(results: dict, n_resamples: int, seed: int) -> list[str]:
    dom = results.get("domain")
    out = ["## Comparison with the paper's Table I", ""]
    if dom not in PAPER_TABLE:
        return out + [f"No paper numbers for domain {dom!r}."]
    it = final_iteration(results)
    out += [f"Paper ({DOMAIN_NAMES[dom]}) vs here (test maps, iteration {it}), mean ± std over (user, map) "
            "values as the paper prints them (descriptive).", "",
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
    parts, meets_all, inside = [], True, []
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
        ci = stats.bootstrap_mean_ci(stats.user_values(results, OURS, met, it)[1], n_resamples, CONFIDENCE, seed)
        inside.append(f"{TABLE_HEADERS[met]} {p:.2f} " + ("inside" if ci.contains(p) else "outside")
                      + f" {_ci(ci)}")
    out.append(("CRED **meets or beats** the paper's numbers on all three metrics" if meets_all else
                "CRED **does not meet** the paper's numbers on every metric")
               + " (means rounded to 2 decimals, higher is better): " + "; ".join(parts) + ".")
    if inside:
        out += ["", "The paper's CRED means against the 95 % bootstrap interval over users here: "
                + "; ".join(inside) + "."]
    return out


def paired_test(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value of the paired values ``a`` and ``b``
    (:func:`credtorch.study.stats.paired_wilcoxon`; the report passes one value per user); ``None`` when it
    cannot be computed (unequal lengths, fewer than 2 pairs, or every difference zero)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return None
    p = stats.paired_wilcoxon(a, b, n_resamples=1).p
    return p if math.isfinite(p) else None


def _user_weights(results: dict) -> dict:
    out: dict = {}
    for r in results.get("runs", []):
        if r.get("true_weights") is not None:
            out.setdefault(stats.unit_of(r), list(r["true_weights"]))
    return out


def _unit_label(u) -> str:
    s, user = u
    return str(user) if s is None else f"{user} (seed {s})"


def _spread(results: dict, alpha: float, n_resamples: int, seed: int, bad: float = -10.0) -> list[str]:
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
    comp = compare_metric(results, "reward_difference_pct", fi, None, alpha, n_resamples, seed)
    out += [f"Reward difference on the test maps at iteration {fi}. *Mean*, *Median*, *Worst*, *Share*: over "
            f"the (user, map) values; the mean is sensitive to a few bad pairs, the median and the share worse "
            f"than {bad:g} % show how typical they are. *CRED − method*: mean over users of the paired "
            "difference of the users' test-map means [95 % bootstrap CI]; *p*: two-sided paired Wilcoxon "
            "signed-rank test over users, raw and Holm-corrected over the baselines (as in Table I).", "",
            "| Method | Mean | Median | Worst | Share < " + f"{bad:g} % | CRED − method | p | Holm p |",
            "|---|---|---|---|---|---|---|---|"]
    vals = {m: metric_values(results, m, "reward_difference_pct", fi) for m in ms}
    for m in ms:
        v = vals[m]
        if not v.size:
            continue
        t = comp.pairwise.get(m)
        if t is None:
            d, p, ph = "–", "–", "–"
        else:
            d = f"{t.mean_diff:+.2f} {_interval(t.diff)}"
            p, ph = ((_p(t.p), _p(t.p_holm)) if math.isfinite(t.p) else (f"not testable ({t.note})", "–"))
        out.append(f"| {method_name(m)} | {v.mean():.2f} | {np.median(v):.2f} | {v.min():.2f} | "
                   f"{(v < bad).mean():.2f} | {d} | {p} | {ph} |")
    weights = _user_weights(results)
    units = [u for u in comp.matrix.units if u in weights]
    if units:
        out += ["", f"Per user (the unit of every test): mean reward difference over the test maps at iteration "
                f"{fi}, and the user's smallest |true weight|: a component near 0 has a sign that a few answers "
                "cannot settle, and on a new map the sign can change the route (a positive weight rewards "
                "detours).", "",
                "| User | True weights | min \\|w_i\\| | " + " | ".join(method_name(m) for m in ms) + " |",
                "|---|---|---|" + "---|" * len(ms)]
        row_of = {u: i for i, u in enumerate(comp.matrix.units)}
        for u in units:
            row = comp.matrix.values[row_of[u]]
            cells = ["–" if not math.isfinite(x) else f"{x:.2f}" for x in row]
            w = weights[u]
            out.append(f"| {_unit_label(u)} | " + ", ".join(f"{x:+.2f}" for x in w)
                       + f" | {min(abs(x) for x in w):.2f} | " + " | ".join(cells) + " |")
    return out


def _feature_names(results: dict, dim: int) -> list[str]:
    from credtorch.envs.gridworld import TERRAINS
    from credtorch.envs.street import STREET_FEATURES

    names = {"gridworld": list(TERRAINS), "street": list(STREET_FEATURES)}.get(results.get("domain"), [])
    return names if len(names) == dim else [f"w{k}" for k in range(dim)]


def _design_space_note(results: dict) -> str:
    """`` Design space of MBP+ED and CRED: NAME.`` when the experiment named one (``--design-space``), else ``""``
    (the domain's default, credtorch.queries.methods.DESIGN_SPACES)."""
    name = (results.get("config") or {}).get("design_space")
    return f" Design space of MBP+ED and CRED: {name} (credtorch/queries/methods.py)." if name else ""


def planning_model_of(results: dict) -> str:
    """The planning model the runs used (``"undiscounted"`` for runs whose config names none: they planned undiscounted)."""
    return str((results.get("config") or {}).get("model", "undiscounted"))


def _identification(results: dict, n_resamples: int, seed: int) -> list[str]:
    """Iteration 0 per test map, and how well each weight is identified at the final iteration: per method
    and feature, the mean over users of ``|mean_k - w_k|`` (the final belief mean against the truth) with a
    95 % bootstrap interval over users, and the share of users whose mean has the true sign."""
    fi = final_iteration(results)
    ms = methods(results)
    out = ["## Iteration 0 per test map, and which weights are learned", ""]
    if fi is None or not ms:
        return out + ["No runs."]
    maps = list(results.get("test_maps", []))
    if maps:
        out += ["Before any query (iteration 0, the prior; the same for every method), per test map, mean over "
                "users (the paper: about 0.90 policy accuracy at iteration 0 on its OSM maps):", "",
                "| Test map | " + " | ".join(TABLE_HEADERS[m] for m in METRICS) + " |",
                "|---|" + "---|" * len(METRICS)]
        for mp in maps:
            vals = [metric_values(results, ms[0], met, 0, [mp]) for met in METRICS]
            out.append(f"| {mp} | " + " | ".join(f"{v.mean():.3f}" if v.size else "–" for v in vals) + " |")
        out.append("")
    rows = []
    for m in ms:
        runs = _runs(results, m)
        errs, signs = [], []
        for r in runs:
            last = _entries(r).get(fi)
            if last is None or "belief_mean" not in last:
                continue
            mean = np.asarray(last["belief_mean"], dtype=np.float64)
            true = np.asarray(r["true_weights"], dtype=np.float64)
            errs.append(np.abs(mean - true))
            signs.append(np.sign(mean) == np.sign(true))
        if errs:
            rows.append((m, np.stack(errs), np.stack(signs)))
    if not rows:
        return out
    names = _feature_names(results, rows[0][1].shape[1])
    out += [f"Final belief mean against the true weights (iteration {fi}): per feature, the mean over users "
            "of |mean_k − w_k| [95 % bootstrap CI over users], and the share of users whose mean has the true "
            "sign.", "",
            "| Method | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for m, e, sg in rows:
        cells = []
        for k in range(e.shape[1]):
            ci = stats.bootstrap_mean_ci(e[:, k], n_resamples=n_resamples, seed=seed)
            cells.append(f"{e[:, k].mean():.3f} {_interval(ci, 3)}, sign {sg[:, k].mean():.2f}")
        out.append(f"| {method_name(m)} | " + " | ".join(cells) + " |")
    return out


def figures_section(results: dict) -> list[str]:
    """What the figures ``cred experiment`` and ``cred report`` write next to ``report.md`` show: lines,
    shaded bands, boxes, units and scales (the same words as the figures' captions)."""
    fi = final_iteration(results)
    its = default_boxplot_iterations(fi) if fi is not None else []
    return ["## Figures", "",
            "- `entropy.png`: belief entropy in nats (the differential entropy of a kernel density estimate of the "
            "belief samples, so it can be negative) per iteration; iteration 0 is the prior. Line: mean over "
            "users; **shaded band: ± 1 standard deviation over users** (ddof 0).",
            f"- `info_gain.png`: information gain in nats of the query chosen at each iteration (from 1); the "
            f"dashed line is ln 2 = {LN2:.3f} nats, the most one binary answer can give. Line: mean over users; "
            "shaded band: ± 1 standard deviation over users, clipped to [0, ln 2].",
            "- `learning_curves.png`: the three metrics on the test maps per iteration, one panel each. Line: "
            "mean over the (user, test map) values; shaded band: ± 1 standard deviation over them; both clipped "
            "to the metric's range (reward difference <= 0 %, policy accuracy and Jaccard in [0, 1]). The reward "
            f"difference is on a symlog scale, linear within ±{REWARD_LINTHRESH:g} % of 0 and logarithmic beyond, "
            "so the prior's large losses do not flatten the later differences.",
            "- `metrics_boxplots.png` (paper Fig. 4): per metric and chosen iteration"
            + (f" (by default {', '.join(map(str, its))})" if its else "") + ", one box per method of the "
            "(user, test map) values: box = quartiles, line = median, triangle = mean, whiskers at 1.5 IQR, dots "
            "= outliers. Top row: every iteration on one linear scale, which iteration 0 (the prior) sets; bottom "
            "row: the later iterations zoomed to the range of their whiskers and means (outliers beyond it are "
            "off the scale, and their number is in the panel's title), the reward difference on the symlog "
            "scale, so the differences between methods after a few answers are visible."]


def hypotheses_report(results: dict, h1_iterations: tuple[int, int] = (1, 10), tol: float = 0.01,
                      reward_tol: float = 0.5, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES,
                      seed: int = 0) -> str:
    """``report.md`` for one domain: whether H1–H3 hold here, with the numbers, plus Table I and a
    comparison with the paper. The unit of every test and interval is the simulated user (``(seed,
    user)``); tests are two-sided paired Wilcoxon signed-rank tests over users, CRED against each
    baseline, Holm-corrected over the baselines; intervals are 95 % percentile bootstraps over users
    (``n_resamples``, ``numpy.random.default_rng(seed)``). See :mod:`credtorch.study.stats`.

    - **H1** (per user: mean information gain over iterations ``h1_iterations``, inclusive) **holds** iff
      CRED's mean is above every baseline's *and* the Holm-corrected paired test against each is
      significant at ``alpha``; **does not hold** iff some baseline is significantly above CRED; otherwise
      **no significant difference**.
    - **H2**: each method's convergence iteration is :func:`convergence_iteration` (tolerance ``tol``) of
      its mean curve over users of test policy accuracy; a bootstrap over users (the same resampled users
      for all methods) gives its 95 % interval and the share of resamples in which CRED converges strictly
      before every baseline. **Holds** iff that share is ``>= 0.95``; **does not hold** iff it is
      ``<= 0.05``; otherwise **no significant difference**. Reward difference (``reward_tol`` percentage
      points) and Jaccard (``tol``) are reported the same way as secondary; a caveat is added when CRED
      converges to a value worse than the best baseline's (by final value).
    - **H3** **holds** iff on all three metrics (final iteration, test maps) CRED's mean is above every
      baseline's and significant against each (Holm, as in Table I); **does not hold** iff some baseline
      is significantly above CRED on some metric; otherwise **no significant difference**.
    - Paper comparison: CRED "meets or beats" a paper number iff its mean, rounded to 2 decimals (as the
      paper prints), is ``>=`` the paper's mean (all metrics are higher-is-better); also whether the
      paper's mean lies in the bootstrap interval over users here.
    - Where the means come from: the prior's (iteration 0) test-map values; per method the mean, median,
      worst value and share below -10 % of the final (user, map) reward differences, with the per-user
      paired difference and test against CRED; and each user's mean over the test maps next to their
      true weights.
    - Figures: what each figure shows (:func:`figures_section`): lines, shaded bands, units, scales.

    Methods missing from the results are skipped; a hypothesis without CRED or without any baseline
    "cannot be assessed"."""
    ms = methods(results)
    fi = final_iteration(results)
    units = stats.all_units(results, ms)
    lines = [f"# CRED report: {domain_name(results)}", "",
             f"Planning model: {planning_model_of(results)} (credtorch/envs/mdp.py). "
             f"Train map: {results.get('train_map', '?')}; test maps: "
             f"{', '.join(results.get('test_maps', [])) or '–'}; final iteration: {fi}; methods: "
             + (", ".join(f"{method_name(m)} ({len(_runs(results, m))} users)" for m in ms) or "none") + "."
             + _design_space_note(results)
             + (" " + note if (note := horizon_note(results)) else ""),
             "",
             f"Statistics: the unit is the simulated user ({len(units)} here); a user's value is their mean over "
             "the test maps (or over iterations, for information gain). Methods are compared paired by user "
             "(a user's runs share their seeds across methods): two-sided Wilcoxon signed-rank tests of CRED "
             "against each baseline with Holm's correction over the baselines, Friedman's test across all "
             f"methods, alpha = {alpha}; intervals are 95 % percentile bootstraps over users ({n_resamples:,} "
             f"resamples, seed {seed}). With n users the smallest possible two-sided Wilcoxon p is 2 / 2^n.",
             ""]
    seeds = (results.get("config") or {}).get("seeds")
    if seeds:
        lines += [f"Seeds {', '.join(str(s) for s in seeds)} pooled: each seed's ten ground-truth users are "
                  "replicates, renumbered one after another; each (seed, user) is its own unit.", ""]
    missing = [m for m in METHOD_ORDER if m not in ms]
    if missing:
        lines += [f"Not run (skipped): {', '.join(method_name(m) for m in missing)}.", ""]
    lines += _h1(results, *h1_iterations, alpha, n_resamples, seed) + [""]
    lines += _h2(results, tol, reward_tol, n_resamples, seed) + [""]
    lines += _h3(results, alpha, n_resamples, seed) + [""]
    lines += ["## Table I (here)", "", results_table(results, alpha=alpha, n_resamples=n_resamples,
                                                     seed=seed).rstrip(), ""]
    lines += _paper_comparison(results, n_resamples, seed) + [""]
    lines += _spread(results, alpha, n_resamples, seed) + [""]
    lines += _identification(results, n_resamples, seed) + [""]
    lines += figures_section(results) + [""]
    return "\n".join(lines)


__all__ = [
    "METHOD_ORDER", "METHOD_NAMES", "METHOD_COLOURS", "METRICS", "METRIC_NAMES", "PAPER_TABLE", "ALPHA",
    "method_name", "method_colour", "methods", "baselines", "iterations", "final_iteration",
    "metric_values", "metric_curve", "log_values", "log_curve", "compare_metric", "entropy_figure",
    "info_gain_figure", "entropy_info_gain_figure", "learning_curve_figure", "default_boxplot_iterations",
    "metric_boxplots", "results_table", "convergence_iteration", "info_gain_summary", "hypotheses_report",
    "paired_test", "figures_section", "zoom_limits", "METRIC_RANGES", "LN2",
]
