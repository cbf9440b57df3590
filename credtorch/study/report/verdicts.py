"""The hypotheses H1-H3 judged on the results, the ranking under both reward differences, the spread over
users, the identification of the true weights, and the report that joins them (with the paper's numbers
and the figures' section)."""

from __future__ import annotations

import math

import numpy as np

from credtorch.envs.gridworld import TERRAINS
from credtorch.envs.street import STREET_FEATURES
from credtorch.study import stats
from credtorch.study.report.data import (ALPHA, METHOD_ORDER, METRICS, OURS, PAPER_METRIC, TABLE_HEADERS,
                                         baselines, domain_name, _entries, final_iteration, _g, iterations,
                                         log_values, method_name, methods, metric_values, _p, primary_maps, _runs)
from credtorch.study.report.figures import figures_section
from credtorch.study.report.truth import equivalence_section, h2_to_truth_section, test_map_section
from credtorch.study.report.paper import _paper_comparison
from credtorch.study.report.tables import (_ci, compare_metric, _friedman_txt, horizon_note, _interval,
                                           _pairwise_txt, route_counts, table_metrics, table_one)
from credtorch.study.stats import CONFIDENCE, N_RESAMPLES, Comparison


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
    maps = primary_maps(results)
    boots = {met: stats.bootstrap_convergence({m: stats.user_curves(results, m, met, its, units, maps) for m in ms},
                                              its, OURS, tols[met], n_resamples, CONFIDENCE, seed)
             for met in METRICS}
    order = ("policy_accuracy", "reward_difference_pct", "jaccard")
    out = ["## H2: CRED learns accurate rewards in fewer iterations", "",
           f"Curves: per iteration, the mean over users of each user's mean over {_where(results, maps)}. "
           "*Converged at* "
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
    maps = primary_maps(results)
    # H3 rests on every baseline on every metric: Holm over that whole family
    comps = stats.holm_over_family({met: compare_metric(results, met, it, maps, alpha, n_resamples, seed)
                                    for met in METRICS})
    k = len(baselines(results))
    out = ["## H3: CRED's rewards generalize better to the test maps", "",
           f"Final iteration {it}; per user the mean over {_where(results, maps)}. CRED − baseline: mean "
           f"paired difference over users [95 % bootstrap CI]; two-sided paired Wilcoxon signed-rank over "
           f"users, Holm-corrected over the whole family the verdict rests on ({k} baselines × {len(METRICS)} "
           f"metrics = {k * len(METRICS)} comparisons; Table I corrects within each metric), alpha = {alpha}.",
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
        out += ["", ranking_under_both(results, it, alpha, n_resamples, seed, maps)]
    return out


#: The one-signed reward differences (:mod:`credtorch.core.metrics`; the paper's signed formula, of either sign,
#: ranks nothing): the ranking of the methods is checked under each of them that the runs recorded.
REWARD_DIFFERENCES: tuple[str, ...] = ("reward_difference_pct", PAPER_METRIC, "normalised_regret_pct")


def ranking_under_both(results: dict, iteration: int, alpha: float = ALPHA, n_resamples: int = N_RESAMPLES,
                       seed: int = 0, maps=None) -> str:
    """One line: the methods ranked by their mean under each reward difference the runs recorded
    (:data:`REWARD_DIFFERENCES`, :data:`METRIC_DEFINITIONS`) on ``maps`` (default the test maps), whether the
    rankings agree, and CRED against each baseline under the paper's and under the normalised regret (paired,
    Holm over the baselines)."""
    recorded = [met for met in REWARD_DIFFERENCES if met in table_metrics(results)]
    ranks = {}
    for met in recorded:
        c = compare_metric(results, met, iteration, maps, alpha, n_resamples, seed)
        ranks[met] = (sorted((m for m in methods(results) if c.cis[m].n), key=lambda m: -c.cis[m].mean), c)
    orders = [r[0] for r in ranks.values()]
    txt = ("Ranking (best first) by " + "; by ".join(
        f"{TABLE_HEADERS[met].replace(' (↑)', '')}: {' > '.join(method_name(m) for m in ranks[met][0])}"
        for met in recorded)
        + (" (the same under each)" if all(o == orders[0] for o in orders) else " (they differ)"))
    for met in (PAPER_METRIC, "normalised_regret_pct"):
        if met in ranks and ranks[met][1].pairwise:
            c = ranks[met][1]
            txt += f"; under {TABLE_HEADERS[met].replace(' (↑)', '')}, CRED − " + _pairwise_txt(c, 3)
            if c.worse_than:
                txt += "; significantly below " + ", ".join(method_name(b) for b in c.worse_than)
    return txt + "."


def _where(results: dict, maps) -> str:
    """``"the test maps"`` or ``"mill_creek, water_meadows"``."""
    return "the test maps" if maps is None or list(maps) == list(results.get("test_maps", [])) else ", ".join(maps)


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
    names = {"gridworld": list(TERRAINS), "street": list(STREET_FEATURES)}.get(results.get("domain"), [])
    return names if len(names) == dim else [f"w{k}" for k in range(dim)]


def _design_space_note(results: dict) -> str:
    """`` Design space of MBP+ED and CRED: NAME.`` when the experiment named one (``--design-space``), else ``""``
    (the domain's default, credtorch.queries.methods.DESIGN_SPACES)."""
    name = (results.get("config") or {}).get("design_space")
    return f" Design space of MBP+ED and CRED: {name} (credtorch/queries/methods.py)." if name else ""


def _query_type_note(results: dict) -> str:
    """`` Every query asked a ranking of K trajectories.`` (or a choice among K) when the experiment asked one
    (``--query-type``), else ``""`` (pairs, the paper's)."""
    config = results.get("config") or {}
    query_type, k = config.get("query_type", "pair"), config.get("k", 2)
    if query_type == "choice":
        return f" Every query asked a choice among {k} trajectories (--query-type choice --k {k})."
    if query_type == "ranking":
        return f" Every query asked a ranking of {k} trajectories, best first (--query-type ranking --k {k})."
    return ""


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
             + _design_space_note(results) + _query_type_note(results)
             + (" " + note if (note := horizon_note(results)) else ""),
             "",
             f"Statistics: the unit is the simulated user ({len(units)} here); a user's value is their mean over "
             f"the test maps of a group (H2 and H3: {_where(results, primary_maps(results))}; or over iterations, "
             "for information gain). Methods are compared paired by user "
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
    lines += h2_to_truth_section(results, alpha) + [""]
    lines += _h3(results, alpha, n_resamples, seed) + [""]
    counts = route_counts(results)  # the users' routes on every test map, for Table I and its section
    lines += ["## Table I (here)", "", table_one(results, alpha=alpha, n_resamples=n_resamples, seed=seed,
                                                 counts=counts).rstrip(), ""]
    lines += test_map_section(results, counts) + [""]
    lines += equivalence_section(results, table_metrics(results), maps=primary_maps(results), alpha=alpha) + [""]
    lines += _paper_comparison(results, n_resamples, seed) + [""]
    lines += _spread(results, alpha, n_resamples, seed) + [""]
    lines += _identification(results, n_resamples, seed) + [""]
    lines += figures_section(results) + [""]
    return "\n".join(lines)
