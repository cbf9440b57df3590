"""Table I from the results: per method and metric the mean over users with its bootstrap interval, and
the paired tests against CRED; the text forms of intervals and tests the other sections use too."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from credtorch.core.metrics import route_diversity
from credtorch.envs.maps import load_environment
from credtorch.errors import CredError
from credtorch.study import stats
from credtorch.study.report.data import (ALPHA, EITHER_SIGN, EXTRA_METRICS, METRIC_DEFINITIONS, METRICS, OURS, TABLE_HEADERS,
                                         domain_name, final_iteration, _g, map_groups, _maps, method_name, methods,
                                         _p)
from credtorch.study.stats import CONFIDENCE, N_RESAMPLES, BootstrapCI, Comparison, PairedTest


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
def _median_iqr(values: np.ndarray, digits: int = 2) -> str:
    """``median [q1, q3]`` of the finite ``values`` (numpy's linear quantiles); "–" without values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "–"
    q1, med, q3 = np.quantile(v, [0.25, 0.5, 0.75])
    return f"{med:.{digits}f} [{q1:.{digits}f}, {q3:.{digits}f}]"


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
    """Table I's columns: :data:`METRICS`, and those of :data:`EXTRA_METRICS` that any run recorded."""
    recorded = {k for r in results.get("runs", []) for rec in r.get("log", [])[-1:]
                for m in (rec.get("metrics") or {}).values() for k in (m or {})}
    return METRICS + tuple(m for m in EXTRA_METRICS if m in recorded)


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
    "higher is better", then those of :data:`EXTRA_METRICS` (the paper's difference in rewards, the
    normalised regret, the paper's signed; where recorded) and the candidates each method scored per query
    (:func:`budget_cell`, where the runs recorded them). Each cell is ``mean [low, high]``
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
        best[met] = max(means) if means and met not in EITHER_SIGN else None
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
    lines += ["", "Median [interquartile range] over users of the same values:", "",
              "| Method | " + " | ".join(TABLE_HEADERS[m] for m in cols) + " |", "|---|" + "---|" * len(cols)]
    for m in ms:
        lines.append(f"| {method_name(m)} | " + " | ".join(_median_iqr(comps[met].matrix.column(m)) for met in cols)
                     + " |")
    lines.append("")
    k = len([m for m in ms if m != OURS])
    lines.append(f"Bold: best mean (none under a difference of either sign, ±). \\*: CRED differs significantly from every baseline: two-sided paired "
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


# -- the test maps: do they tell the users apart? ------------------------------------------------------
def route_counts(results: dict, maps: Sequence[str] | None = None) -> dict[str, object]:
    """Per test map (default: every test map of the runs), the optimal routes of the runs' users' true
    weights: ``(distinct routes, users whose route detours, users)`` by
    :func:`credtorch.core.metrics.route_diversity` (exact value iteration under the runs' planning model;
    a route detours when it takes more moves than the map's fewest-move route), or a string saying why
    the map cannot be counted here. ``{}`` when the runs hold no true weights."""
    weights = {}
    for r in results.get("runs", []):
        if r.get("true_weights") is not None:
            weights.setdefault((r.get("seed"), r.get("user")), r["true_weights"])
    if not weights:
        return {}
    model = str((results.get("config") or {}).get("model", "undiscounted"))
    W = torch.tensor(list(weights.values()), dtype=torch.float64)
    out: dict[str, object] = {}
    for name in _maps(results, maps):
        try:
            mdp = load_environment(name).to_mdp()
        except (CredError, OSError) as e:  # a map missing here
            out[name] = str(e)
            continue
        if getattr(mdp, "is_rollout", False):
            out[name] = "run, not compiled"
        elif mdp.feature_dim != W.shape[1]:
            out[name] = f"the runs' weights have {W.shape[1]} features, the map {mdp.feature_dim}"
        else:
            div = route_diversity(mdp.with_model(model), W)
            out[name] = (div.distinct, div.detours, len(weights))
    return out


def route_count_text(counts: dict[str, object], maps: Sequence[str]) -> str:
    """``"mill_creek 25 routes, 19/30 users detour; ..."`` for ``maps`` of :func:`route_counts`."""
    parts = []
    for m in maps:
        c = counts.get(m)
        if isinstance(c, tuple):
            parts.append(f"{m} {c[0]} distinct routes, {c[1]}/{c[2]} users detour")
        elif c is not None:
            parts.append(f"{m} – ({c})")
    return "; ".join(parts)


def table_one(results: dict, iteration: int | None = None, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES,
              seed: int = 0, counts: dict | None = None) -> str:
    """Table I for each group of test maps the runs evaluated (:func:`~credtorch.study.report.data.map_groups`):
    a heading with the group's title, the users' distinct optimal routes and detours on each of its maps
    (:func:`route_counts`), and :func:`results_table` over the group's maps (a user's value is their mean
    over them); ``counts``: :func:`route_counts` where the caller has them."""
    groups = map_groups(results)
    if not groups:
        return results_table(results, iteration, None, alpha, n_resamples, seed)
    counts = route_counts(results) if counts is None else counts
    parts = []
    for title, maps, _ in groups:
        parts.append(f"### Table I: {title} ({', '.join(maps)})")
        parts.append("")
        text = route_count_text(counts, maps)
        if text:
            parts += [f"The users' optimal routes on each map (their true weights, exact planning): {text}.", ""]
        parts.append(results_table(results, iteration, maps, alpha, n_resamples, seed).rstrip())
        parts.append("")
    return "\n".join(parts)
