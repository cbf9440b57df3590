"""credtorch.study.report on synthetic results dicts (no experiment is run)."""

from __future__ import annotations

import json
import math
import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from credtorch.study import report, stats  # noqa: E402

METHODS = ["rr", "mbp", "mbp-ed", "cr", "cred"]
TEST_MAPS = ["crossroads_pass", "coastal_village"]
TRAIN = "arid_highlands"


def make_results(n_users=3, n_iter=5, methods=METHODS, seed=0, cred_ig_boost=0.5, domain="gridworld",
                 metric_fn=None):
    """Synthetic results: iterations 0..n_iter. CRED is clearly better (fast convergence to ~perfect
    metrics, higher info gain when ``cred_ig_boost > 0``). ``metric_fn(method, user, it, map_index)``
    may override the metrics (returns (reward_diff, accuracy, jaccard))."""
    rng = np.random.default_rng(seed)
    runs = []
    for m in methods:
        good = m == "cred"
        for u in range(n_users):
            log = []
            for it in range(n_iter + 1):
                ig = None if it == 0 else float(1.0 / it + (cred_ig_boost if good else 0.0)
                                                + 0.01 * rng.standard_normal())
                mets = {}
                for k, mp in enumerate([TRAIN] + TEST_MAPS):
                    if metric_fn is not None:
                        rd, acc, jac = metric_fn(m, u, it, k)
                    elif good:
                        p = min(1.0, it / 1.0)
                        rd = -10 * (1 - p) - abs(0.1 * rng.standard_normal())
                        acc = 0.8 + 0.19 * p + 0.005 * rng.random()
                        jac = 0.7 + 0.29 * p + 0.005 * rng.random()
                    else:
                        p = it / n_iter
                        rd = -10 * (1 - 0.5 * p) - abs(rng.standard_normal())
                        acc = 0.8 + 0.1 * p + 0.01 * rng.random()
                        jac = 0.7 + 0.1 * p + 0.02 * rng.random()
                    mets[mp] = {"reward_difference_pct": float(rd), "policy_accuracy": float(acc),
                                "jaccard": float(jac)}
                log.append({"iteration": it, "entropy": float(3.0 - it * (0.4 if good else 0.2)),
                            "info_gain": ig, "env": None if it == 0 else {"latent": [0.0]},
                            "answer": None if it == 0 else 1, "seconds": 0.1, "metrics": mets})
            runs.append({"method": m, "user": u, "true_weights": [0.5, -0.5], "log": log})
    return {"domain": domain, "train_map": TRAIN, "test_maps": TEST_MAPS, "methods": list(methods),
            "config": {"seed": seed}, "runs": runs}


def row(table: str, name: str) -> list[str]:
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == name:
            return cells[1:]
    raise AssertionError(f"no row {name!r} in\n{table}")


N_USERS = 10  # with the user as the unit, 10 users are needed for a paired test to reach p < 0.05 / 4


@pytest.fixture(scope="module")
def results():
    r = make_results(n_users=N_USERS)
    json.loads(json.dumps(r))  # the schema is JSON-serialisable
    return r


def test_figures_render_to_png(results, tmp_path):
    figs = {"entropy": report.entropy_figure(results), "info_gain": report.info_gain_figure(results),
            "fig3": report.entropy_info_gain_figure(results),
            "boxplots": report.metric_boxplots(results),
            "learning": report.learning_curve_figure(results)}
    for name, fig in figs.items():
        path = tmp_path / f"{name}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        assert path.stat().st_size > 10_000, name


def test_curves_have_one_line_per_method_and_colours(results):
    fig = report.entropy_figure(results)
    lines = fig.axes[0].get_lines()
    assert [ln.get_label() for ln in lines] == ["RR", "MBP", "MBP+ED", "CR", "CRED"]
    assert matplotlib.colors.to_hex(lines[-1].get_color()) == "#9467bd"
    np.testing.assert_allclose(lines[-1].get_ydata(), [3.0 - 0.4 * i for i in range(6)])
    plt.close(fig)
    fig = report.info_gain_figure(results)
    assert list(fig.axes[0].get_lines()[0].get_xdata()) == [1, 2, 3, 4, 5]  # no info gain at iteration 0
    plt.close(fig)


def test_boxplots_means_and_iterations(results):
    fig = report.metric_boxplots(results, iterations=[0, 2, 5, 99])  # 99 is not available: dropped
    assert len(fig.axes) == 6  # a row of every iteration, and a row of the later ones zoomed
    ax = fig.axes[1]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "2", "5"]
    assert [t.get_text() for t in fig.axes[4].get_xticklabels()] == ["2", "5"]
    means = [ln for ln in ax.get_lines() if ln.get_marker() == "^"]
    assert len(means) == 3 * 5
    assert len([ln for ln in fig.axes[4].get_lines() if ln.get_marker() == "^"]) == 2 * 5
    assert all(matplotlib.colors.to_hex(ln.get_markerfacecolor()) == "#000000" for ln in means)
    # each mean triangle sits at the mean of the users x test-maps values
    cred_last = report.metric_values(results, "cred", "policy_accuracy", 5)
    assert cred_last.size == N_USERS * 2
    assert any(math.isclose(ln.get_ydata()[0], cred_last.mean()) for ln in means)
    plt.close(fig)
    assert report.default_boxplot_iterations(30) == [0, 5, 10, 15, 20, 25, 30]
    assert report.default_boxplot_iterations(4) == [0, 1, 2, 3, 4]
    assert report.default_boxplot_iterations(12) == [0, 5, 10, 12]


def test_table_rows_bold_and_asterisk(results):
    t = report.results_table(results)
    for name in ["RR", "MBP", "MBP+ED", "CR", "CRED"]:
        row(t, name)
    means, medians = t.split("Median [interquartile range]")
    body = [ln for ln in means.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert len(body) == 1 + 5  # header + one row per method
    body = [ln for ln in medians.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert len(body) == 1 + 5  # and the same for the medians
    cred = row(t, "CRED")
    assert all(c.startswith("**") and c.endswith("**\\*") for c in cred), cred
    for name in ["RR", "MBP", "MBP+ED", "CR"]:
        assert all("**" not in c and "*" not in c for c in row(t, name))
    # cell values are the mean over users [95 % bootstrap CI over users] of each user's test-map mean
    _, v = stats.user_values(results, "cred", "policy_accuracy", 5)
    assert v.size == N_USERS
    ci = stats.bootstrap_mean_ci(v, seed=0)
    assert ci.mean == pytest.approx(report.metric_values(results, "cred", "policy_accuracy", 5).mean())
    assert cred[1] == f"**{ci.mean:.2f} [{ci.low:.2f}, {ci.high:.2f}]**\\*"
    assert "Friedman χ² =" in t and "Holm p = 0.008" in t  # 4 x 2 / 2**10
    assert "anova" not in t.lower()


def test_table_medians_and_interquartile_ranges():
    """The second table gives, per method and metric, the median and the quartiles of the users' values (each
    user's mean over the maps), computed here by hand for five users with known values."""
    vals = [-4.0, -1.0, -3.0, -2.0, -10.0]  # user u's reward difference on both test maps
    r = make_results(n_users=5, metric_fn=lambda m, u, it, k: (vals[u] - (m == "cred"), 0.9, 0.8))
    t = report.results_table(r)
    medians = t.split("Median [interquartile range]")[1]
    # sorted -10, -4, -3, -2, -1: median -3; linear quartiles at positions 1 and 3: -4 and -2
    assert row(medians, "RR")[0] == "-3.00 [-4.00, -2.00]"
    assert row(medians, "CRED")[0] == "-4.00 [-5.00, -3.00]"
    assert row(medians, "RR")[1:] == ["0.90 [0.90, 0.90]", "0.80 [0.80, 0.80]"]
    assert row(t, "RR")[0].strip("*").startswith("-4.00 [")  # the mean is -4, the median -3


def test_no_best_under_a_difference_of_either_sign():
    """The paper's signed difference has no better direction: no cell of it is bold, and the ranking line
    ranks the methods under the other reward differences only."""
    r = make_results(n_users=4)
    for run in r["runs"]:
        for e in run["log"]:
            for mp, m in e["metrics"].items():
                m["paper_reward_difference_signed_pct"] = 5.0 if run["method"] == "cred" else -1.0
                m["paper_reward_difference_pct"] = -abs(m["paper_reward_difference_signed_pct"])
                m["normalised_regret_pct"] = m["reward_difference_pct"]
    t = report.results_table(r)
    header = [c.strip() for c in t.splitlines()[next(i for i, ln in enumerate(t.splitlines())
                                                       if ln.startswith("| Method"))].strip("|").split("|")]
    col = header.index("Paper's Diff., signed (±)") - 1
    assert all("**" not in row(t, m)[col] for m in ("RR", "CRED"))
    assert "**" in row(t, "RR")[header.index("Paper's Diff. in Rewards (↑)") - 1]  # -1 beats -5 there
    line = report.ranking_under_both(r, 5)
    assert "Normalised Regret: CRED >" in line and "signed" not in line.split("; under")[0]


def test_table_constant_values_no_asterisk():
    r = make_results(metric_fn=lambda m, u, it, k: (-1.0, 0.9, 0.8))
    t = report.results_table(r)
    for name in ["RR", "CRED"]:  # all tied best
        assert row(t, name) == ["**-1.00 [-1.00, -1.00]**", "**0.90 [0.90, 0.90]**", "**0.80 [0.80, 0.80]**"]
    assert "\\*" not in "".join(row(t, "CRED"))
    assert "Friedman not testable (all values tied within every user)" in t
    assert "RR +0.00 [+0.00, +0.00], not testable (all differences zero)" in t
    assert "not significant vs every baseline (significant after Holm vs none)" in t
    c = report.compare_metric(r, "jaccard")
    assert not c.significant_vs_all and math.isnan(c.friedman.p) and math.isnan(c.pairwise["rr"].p)


def test_table_asterisk_needs_every_baseline():
    # CRED differs from all baselines but CR, which has the same distribution: no asterisk.
    rng = np.random.default_rng(1)

    def fn(m, u, it, k):
        hi = m in ("cred", "cr")
        return (-1.0 + rng.normal(0, 0.5) + (5 if hi else 0), 0.9 + rng.normal(0, 0.01),
                0.8 + rng.normal(0, 0.01) + (0.1 if hi else 0))

    r = make_results(n_users=N_USERS, metric_fn=fn)
    t = report.results_table(r)
    assert "\\*" not in "".join(row(t, "CRED"))
    c = report.compare_metric(r, "reward_difference_pct")
    assert c.pairwise["rr"].significant() and not c.pairwise["cr"].significant()
    assert not c.significant_vs_all
    assert "significant after Holm vs RR, MBP, MBP+ED)" in t


def test_table_significance_needs_enough_users():
    # CRED better for every user, but with 3 users the smallest Wilcoxon p is 2 / 2**3 = 0.25
    t = report.results_table(make_results(n_users=3))
    assert "\\*" not in "".join(row(t, "CRED")) and "p = 0.250" in t


def test_table_is_reproducible_and_seeded(results):
    assert report.results_table(results) == report.results_table(results)
    assert report.results_table(results, seed=1) != report.results_table(results)
    assert "10,000 resamples, seed 0" in report.results_table(results)


def test_missing_methods_skipped():
    r = make_results(methods=["cr", "cred"])
    t = report.results_table(r)
    means = t.split("Median [interquartile range]")[0]
    assert [ln.split("|")[1].strip() for ln in means.splitlines() if ln.startswith("| ")][1:] == ["CR", "CRED"]
    md = report.hypotheses_report(r)
    assert "Not run (skipped): RR, MBP, MBP+ED" in md
    assert "| RR |" not in md
    fig = report.metric_boxplots(r)
    plt.close(fig)
    only = make_results(methods=["cred"])
    md = report.hypotheses_report(only)
    assert [_verdict(md, h) for h in ("H1", "H2", "H3")] == ["cannot be assessed"] * 3


def _verdict(md: str, h: str) -> str:
    m = re.search(rf"Verdict: {h} \*\*(holds|does not hold|no significant difference|cannot be assessed)\*\*",
                  md)
    assert m, md
    return m.group(1)


def test_hypotheses_hold_when_cred_better(results):
    md = report.hypotheses_report(results)
    assert _verdict(md, "H1") == "holds"
    assert _verdict(md, "H2") == "holds"
    assert _verdict(md, "H3") == "holds"
    assert "## Table I (here)" in md and "Comparison with the paper" in md
    # paper comparison: synthetic CRED has reward diff ~ -0.1 (>= -0.70), accuracy ~0.99 (>= 0.98),
    # Jaccard ~0.99 (>= 0.97)
    assert "CRED **meets or beats** the paper's numbers" in md
    assert "| CRED | -0.70 ± 6.58 |" in md
    assert "anova" not in md.lower()
    assert "strictly first in 100.0 % of 10,000 resamples" in md


def test_hypotheses_with_few_users_are_not_significant():
    md = report.hypotheses_report(make_results(n_users=3))  # CRED better for every user, but n = 3
    assert _verdict(md, "H1") == "no significant difference"
    assert _verdict(md, "H3") == "no significant difference"


def test_h1_fails_when_cred_info_gain_lower():
    r = make_results(n_users=N_USERS, cred_ig_boost=-0.3)
    md = report.hypotheses_report(r)
    assert _verdict(md, "H1") == "does not hold"
    assert "RR (" in md[md.index("Verdict: H1"):].splitlines()[0]
    ig = report.info_gain_summary(r, 1, 10)
    assert ig["cred"].size == N_USERS * 5  # iterations 1..5 exist
    assert ig["cred"].mean() < ig["rr"].mean()


def test_h1_no_significant_difference_when_equal():
    r = make_results(n_users=N_USERS, cred_ig_boost=0.0)  # same info gain up to noise
    assert _verdict(report.hypotheses_report(r), "H1") == "no significant difference"


def test_convergence_iteration_hand_made():
    its = [0, 1, 2, 3, 4, 5, 6]
    assert report.convergence_iteration(its, [0.5, 0.7, 0.9, 0.995, 0.99, 1.0, 1.0]) == 3
    # dips out of the band at 4: converged only from 5
    assert report.convergence_iteration(its, [0.5, 0.99, 1.0, 1.0, 0.95, 1.0, 1.0]) == 5
    assert report.convergence_iteration(its, [1.0] * 7) == 0
    assert report.convergence_iteration(its, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]) == 6
    assert report.convergence_iteration([], []) is None


def test_h2_on_hand_made_curves():
    # accuracy curves (same for every user and map, so every bootstrap resample gives the same answer):
    # CRED converges at 2, RR (the best baseline, final 0.95) at 4.
    curves = {"cred": [0.8, 0.9, 0.99, 1.0, 1.0, 1.0], "rr": [0.8, 0.85, 0.9, 0.93, 0.95, 0.95],
              "cr": [0.8, 0.85, 0.9, 0.92, 0.93, 0.93]}
    fn = lambda m, u, it, k: (-1.0, curves[m][it], 0.9)  # noqa: E731
    md = report.hypotheses_report(make_results(methods=["rr", "cr", "cred"], metric_fn=fn))
    assert _verdict(md, "H2") == "holds"
    assert "Policy accuracy: CRED converges at iteration 2 [2, 2] and strictly first in 100.0 % of 10,000 " \
           "resamples (before RR 100.0 %, CR 100.0 %); best baseline by final value RR (final 0.950, converged " \
           "at 4 [4, 4]), CRED final 1.000." in md
    assert "| CRED | 1.000 | 2 [2, 2] | – |" in md
    # "first" means before *every* baseline: CR converging at 1 (to a low 0.85) makes H2 fail
    curves["cr"] = [0.8, 0.85, 0.85, 0.85, 0.85, 0.85]
    md = report.hypotheses_report(make_results(methods=["rr", "cr", "cred"], metric_fn=fn))
    assert _verdict(md, "H2") == "does not hold"
    assert "(before RR 100.0 %, CR 0.0 %)" in md
    # CRED slower than RR: does not hold
    curves["cred"] = [0.8, 0.9, 0.93, 0.95, 0.97, 1.0]
    md = report.hypotheses_report(make_results(methods=["rr", "cred"], metric_fn=fn))
    assert _verdict(md, "H2") == "does not hold"
    assert "CRED converges at iteration 5 [5, 5] and strictly first in 0.0 %" in md


def test_h2_uncertain_convergence_is_no_significant_difference():
    # CRED's users step up at iteration 1, except user 0 at 5; RR's at 3. The mean curve converges at the
    # latest step among the drawn users: CRED is first iff user 0 is not drawn, P = 0.9**10 = 0.35
    def fn(m, u, it, k):
        step = 3 if m == "rr" else (5 if u == 0 else 1)
        return -1.0, 0.8 + 0.2 * (it >= step), 0.9

    md = report.hypotheses_report(make_results(n_users=N_USERS, methods=["rr", "cred"], metric_fn=fn))
    assert _verdict(md, "H2") == "no significant difference"
    share = float(re.search(r"strictly first in ([0-9.]+) %", md).group(1)) / 100
    assert share == pytest.approx(0.9 ** 10, abs=0.03)


def test_h3_fails_when_cred_worse_on_one_metric():
    rng = np.random.default_rng(3)

    def fn(m, u, it, k):
        good = m == "cred"
        return (-0.1 if good else -5.0 + rng.normal(), 0.99 if good else 0.9 + 0.01 * rng.random(),
                0.5 if good else 0.9 + 0.01 * rng.random())  # CRED worse on Jaccard

    md = report.hypotheses_report(make_results(n_users=N_USERS, metric_fn=fn))
    assert _verdict(md, "H3") == "does not hold"
    assert "significantly below RR, MBP, MBP+ED, CR" in md
    assert "a baseline is significantly above CRED on Jaccard Similarity (↑)" in md
    assert "CRED **does not meet** the paper's numbers" in md


def test_paired_test_known_cases():
    a = np.arange(10, dtype=float)
    assert report.paired_test(a, a) is None  # no differences
    assert report.paired_test(a, a[:5]) is None  # unpaired
    p = report.paired_test(a + 1.0 + 0.01 * a, a)  # every difference positive
    assert p is not None and p < 0.01
    rng = np.random.default_rng(0)
    x = rng.standard_normal(200)
    assert report.paired_test(x, x + 0.01 * rng.standard_normal(200)) > 0.01


def test_spread_section_medians_and_users():
    def metric_fn(m, u, it, k):  # CRED: one very bad (user, map) pair, every other pair perfect
        rd = -300.0 if (m == "cred" and u == 0 and k == 1 and it > 0) else (0.0 if m == "cred" else -2.0)
        return rd, 0.9, 0.9

    res = make_results(n_users=3, metric_fn=metric_fn)
    text = report.hypotheses_report(res)
    section = text[text.index("## Where the means come from"):]
    row = next(line for line in section.splitlines() if line.startswith("| CRED |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "-50.00" and cells[2] == "0.00" and cells[3] == "-300.00"  # mean, median, worst
    assert cells[4] == f"{1 / 6:.2f}"
    user0 = next(line for line in section.splitlines() if line.startswith("| 0 |"))
    assert user0.rstrip(" |").endswith("-150.00")  # CRED's mean over the two test maps for user 0


def test_report_names_pooled_seeds():
    res = make_results(n_users=2)
    assert "pooled" not in report.hypotheses_report(res)
    res["config"] = {**res.get("config", {}), "seeds": [0, 1, 2]}
    assert "Seeds 0, 1, 2 pooled" in report.hypotheses_report(res)


def test_pooled_seeds_with_the_same_user_numbers_are_separate_users():
    a = make_results(n_users=5, seed=1)
    b = make_results(n_users=5, seed=2)
    pooled = {**a, "config": {"seeds": [0, 1]},
              "runs": [{**r, "seed": 0} for r in a["runs"]] + [{**r, "seed": 1} for r in b["runs"]]}
    c = report.compare_metric(pooled, "policy_accuracy")
    assert c.cis["cred"].n == 10 and c.pairwise["rr"].n == 10  # 2 seeds x 5 users, not 5
    assert c.significant_vs_all  # 10 units: CRED better for each, p = 2 / 2**10
    md = report.hypotheses_report(pooled)
    assert "the simulated user (10 here)" in md and "| 4 (seed 1) |" in md


def test_table_one_per_group_of_test_maps():
    """GridWorld runs evaluated on maps of both of Table I's groups get one table per group, each over its
    own maps (a user's value is their mean over the group's maps), the users' routes counted per map; H3
    is judged on the first group and the comparison with the paper on the paper's maps."""
    r = make_results(n_users=4, metric_fn=lambda m, u, it, k: (-1.0 - k, 0.9, 0.8))
    r["test_maps"] = ["coastal_village", "mill_creek"]  # map k = 1, 2 of make_results
    r["config"]["model"] = "route-cost"
    for run in r["runs"]:
        run["true_weights"] = [0.5, -0.2, -0.3, 0.1]
        for e in run["log"]:
            e["metrics"]["mill_creek"] = e["metrics"].pop("coastal_village")
            e["metrics"]["coastal_village"] = e["metrics"].pop("crossroads_pass")
    t = report.table_one(r)
    first, second = t.split("### Table I: the paper's test maps")
    assert first.startswith("### Table I: maps whose users' routes differ (mill_creek)")
    assert "mill_creek 1 distinct routes, " in first and "coastal_village 1 distinct routes, 0/4 users" in second
    assert row(first, "RR")[0] == "**-3.00 [-3.00, -3.00]**" and row(second, "RR")[0] == "**-2.00 [-2.00, -2.00]**"
    md = report.hypotheses_report(r)
    h3 = md.split("## H3")[1].split("##")[0]
    assert "per user the mean over mill_creek." in h3
    assert "the paper's test maps, coastal_village" in md
