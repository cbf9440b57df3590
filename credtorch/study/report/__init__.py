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

One module per job: :mod:`~credtorch.study.report.data` (reading the results, names), :mod:`~credtorch.study.report.tables`
(Table I), :mod:`~credtorch.study.report.paper` (the paper's numbers), :mod:`~credtorch.study.report.figures` and
:mod:`~credtorch.study.report.verdicts` (the hypotheses and the report). This package gathers their public
functions and constants.
"""

from __future__ import annotations

from credtorch.study.report.data import (ALPHA, DOMAIN_NAMES, METHOD_COLOURS, METHOD_NAMES, METHOD_ORDER, METRICS,
                                         METRIC_DEFINITIONS, METRIC_NAMES, OURS, PAPER_METRIC, TABLE_HEADERS,
                                         baselines, domain_name, final_iteration, iterations, log_curve,
                                         log_values, method_colour, method_name, methods, metric_curve,
                                         metric_values)
from credtorch.study.report.figures import (BAND_TEXT, ITERATION_LABEL, LN2, METRIC_AXIS_LABELS, METRIC_RANGES,
                                            REWARD_LINTHRESH, default_boxplot_iterations, entropy_figure,
                                            entropy_info_gain_figure, figures_section, info_gain_ceiling,
                                            info_gain_figure, learning_curve_figure, metric_boxplots, zoom_limits)
from credtorch.study.report.paper import PAPER_TABLE
from credtorch.study.report.tables import (budget_cell, compare_metric, horizon_note, results_table, route_counts,
                                           table_metrics, table_one)
from credtorch.study.report.verdicts import (hypotheses_report, info_gain_summary, paired_test, planning_model_of,
                                             ranking_under_both)
from credtorch.study.stats import convergence_iteration

__all__ = [
    "METHOD_ORDER", "METHOD_NAMES", "METHOD_COLOURS", "METRICS", "METRIC_NAMES", "PAPER_TABLE", "ALPHA",
    "method_name", "method_colour", "methods", "baselines", "iterations", "final_iteration",
    "metric_values", "metric_curve", "log_values", "log_curve", "compare_metric", "entropy_figure",
    "info_gain_figure", "entropy_info_gain_figure", "learning_curve_figure", "default_boxplot_iterations",
    "metric_boxplots", "results_table", "table_one", "route_counts", "convergence_iteration", "info_gain_summary", "hypotheses_report",
    "paired_test", "figures_section", "zoom_limits", "METRIC_RANGES", "LN2", "info_gain_ceiling",
]
