"""The report's figures: entropy and information-gain curves, learning curves and box plots of the
metrics (matplotlib ``Figure`` objects, Agg backend), and the markdown section that lists them."""

from __future__ import annotations

import math
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # headless
from matplotlib import cbook  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FixedLocator, FuncFormatter  # noqa: E402
import numpy as np  # noqa: E402

from credtorch.study.report.data import (  # noqa: E402
    METRIC_NAMES, METRICS, _all_iterations, domain_name, final_iteration, iterations, log_curve, method_colour,
    method_name, methods, metric_curve, metric_values)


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


def info_gain_ceiling(results: dict) -> tuple[float, str]:
    """``(nats, text)``: the most information one answer can give, ``ln`` of the number of answers of the
    results' query form (``config["query_type"]``, ``config["k"]``; results stored before these settings
    asked pairs): a pair ``ln 2``, a choice among K ``ln K``, a ranking of K ``ln K!``."""
    config = results.get("config", {})
    query_type, k = config.get("query_type", "pair"), int(config.get("k", 2))
    if query_type == "choice":
        return math.log(k), f"ln {k}"
    if query_type == "ranking":
        return math.lgamma(k + 1), f"ln {k}!"
    return LN2, "ln 2"


def _info_gain_ceiling(ax, results: dict) -> plt.Line2D:
    """The ceiling of the information gain of one answer (:func:`info_gain_ceiling`), as a dashed line; y
    from 0 to it."""
    top, text = info_gain_ceiling(results)
    line = ax.axhline(top, color="black", ls="--", lw=1, label=f"{text} = {top:.3f} nats\n(the most one answer "
                                                               "can give)")
    ax.set_ylim(0.0, top * 1.08)
    return line


def _curve_figure(results: dict, key: str, ylabel: str, title: str) -> Figure:
    """One Fig. 3 panel: per method, the mean over users of log ``key`` per iteration as a line and
    ± one std (``ddof=0``) over users as a shaded band (clipped to ``[0, ceiling]`` for information gain,
    whose ceiling, :func:`info_gain_ceiling`, is drawn)."""
    fig, ax = plt.subplots(figsize=(7.6, 4.4))
    clip = (0.0, info_gain_ceiling(results)[0]) if key == "info_gain" else (-math.inf, math.inf)
    _band_panel(ax, results, lambda m: log_curve(results, m, key), ylabel, clip)
    if key == "info_gain":
        _info_gain_ceiling(ax, results)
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
    mean over users as a line and ± one std over users as a band clipped to ``[0, ceiling]``, with the
    ceiling of one answer drawn (:func:`info_gain_ceiling`: ``ln 2`` for the paper's pairs; paper Fig. 3,
    right)."""
    return _curve_figure(results, "info_gain", "Information gain (nats)", "information gain of the chosen query")


def entropy_info_gain_figure(results: dict) -> Figure:
    """Both Fig. 3 panels side by side: entropy (left), information gain (right); see
    :func:`entropy_figure` and :func:`info_gain_figure`."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.4))
    _band_panel(a, results, lambda m: log_curve(results, m, "entropy"), "Belief entropy (nats)")
    _band_panel(b, results, lambda m: log_curve(results, m, "info_gain"), "Information gain (nats)",
                (0.0, info_gain_ceiling(results)[0]))
    ceiling = _info_gain_ceiling(b, results)
    b.legend(handles=[ceiling], fontsize=8, loc="upper right")
    a.set_title("Belief entropy")
    b.set_title("Information gain of the chosen query")
    fig.suptitle(f"{domain_name(results)} (line: mean over users; {BAND_TEXT})")
    _legend_below(fig, methods(results))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def _symlog_axis(ax) -> None:
    """A symlog y scale, linear within :data:`REWARD_LINTHRESH` of 0, ticks written as plain numbers."""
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


def figures_section(results: dict) -> list[str]:
    """What the figures ``cred experiment`` and ``cred report`` write next to ``report.md`` show: lines,
    shaded bands, boxes, units and scales (the same words as the figures' captions)."""
    fi = final_iteration(results)
    its = default_boxplot_iterations(fi) if fi is not None else []
    top, ceiling = info_gain_ceiling(results)
    return ["## Figures", "",
            "- `entropy.png`: belief entropy in nats (the differential entropy of a kernel density estimate of the "
            "belief samples, so it can be negative) per iteration; iteration 0 is the prior. Line: mean over "
            "users; **shaded band: ± 1 standard deviation over users** (ddof 0).",
            f"- `info_gain.png`: information gain in nats of the query chosen at each iteration (from 1); the "
            f"dashed line is {ceiling} = {top:.3f} nats, the most one answer can give. Line: mean over users; "
            f"shaded band: ± 1 standard deviation over users, clipped to [0, {ceiling}].",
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
