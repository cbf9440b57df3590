"""credtorch.study.stats: per-user values, paired tests, Holm, bootstrap intervals, convergence."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.stats import friedmanchisquare, wilcoxon

from credtorch.study import stats

MAPS = ["m0", "m1"]


def make_results(values, maps=MAPS, iterations=(0, 1), seeds=None):
    """Results dict from ``values[method][user] -> list of per-map values`` (metric ``policy_accuracy``,
    the same at every iteration). ``seeds``: optional list giving each user index a ``seed`` field."""
    runs = []
    for m, per_user in values.items():
        for u, vs in enumerate(per_user):
            mets = {mp: {"policy_accuracy": None if v is None else float(v)} for mp, v in zip(maps, vs)}
            log = [{"iteration": it, "entropy": 1.0, "info_gain": None if it == 0 else 0.5, "metrics": mets}
                   for it in iterations]
            r = {"method": m, "user": u, "true_weights": [0.1, 0.2], "log": log}
            if seeds is not None:
                r["seed"] = seeds[u]
                r["user"] = u % (len(per_user) // len(set(seeds)))
            runs.append(r)
    return {"domain": "gridworld", "train_map": "t", "test_maps": list(maps), "methods": list(values),
            "config": {}, "runs": runs}


# -- Holm --------------------------------------------------------------------------------------------
def test_holm_worked_examples():
    # sorted 0.01, 0.03, 0.04 -> 3*0.01, 2*0.03, 1*0.04 = 0.03, 0.06, 0.04 -> running max 0.03, 0.06, 0.06
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    # m = 4: 4*0.01 = 0.04, 3*0.02 = 0.06, 2*0.04 = 0.08, 1*0.5 = 0.5
    np.testing.assert_allclose(stats.holm([0.04, 0.01, 0.02, 0.5]), [0.08, 0.04, 0.06, 0.5])
    np.testing.assert_allclose(stats.holm([0.3, 0.6]), [0.6, 0.6])  # 2*0.3, max(0.6, 1*0.6)
    np.testing.assert_allclose(stats.holm([0.7, 0.9]), [1.0, 1.0])  # capped at 1
    np.testing.assert_allclose(stats.holm([0.02]), [0.02])
    assert stats.holm([]).size == 0


def test_holm_nan_not_counted():
    out = stats.holm([0.01, math.nan, 0.04])
    assert math.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2]], [0.02, 0.04])  # m = 2
    assert np.all(np.isnan(stats.holm([math.nan, math.nan])))


def test_holm_matches_the_step_down_rejection_rule():
    """Reject H_(1..k) for the largest k with p_(j) <= alpha / (m - j + 1) for every j <= k."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        m = int(rng.integers(1, 8))
        p = rng.random(m) ** 3
        alpha = 0.05
        order = np.argsort(p)
        reject = np.zeros(m, bool)
        for j, i in enumerate(order):
            if p[i] <= alpha / (m - j):
                reject[i] = True
            else:
                break
        adj = stats.holm(p)
        np.testing.assert_array_equal(adj <= alpha, reject)
        assert np.all(adj >= p - 1e-15) and np.all(adj <= 1)


# -- paired tests ------------------------------------------------------------------------------------
def test_wilcoxon_agrees_with_scipy_and_rejects_a_uniformly_better_method():
    rng = np.random.default_rng(1)
    for n in (6, 10, 30, 60):
        a, b = rng.normal(size=n), rng.normal(size=n)
        t = stats.paired_wilcoxon(a, b)
        ref = wilcoxon(a, b)
        assert t.n == n and t.p == pytest.approx(ref.pvalue) and t.statistic == pytest.approx(ref.statistic)
        assert t.mean_diff == pytest.approx(np.mean(a - b))
    a = rng.normal(size=10)
    t = stats.paired_wilcoxon(a + 0.1 + rng.random(10), a)  # better for every one of 10 users
    assert t.p == pytest.approx(2 / 2 ** 10) and t.significant(corrected=False) and t.mean_diff > 0
    t5 = stats.paired_wilcoxon(a[:5] + 1.0, a[:5])  # 5 users: 2 / 2**5 = 0.0625, never significant
    assert t5.p == pytest.approx(0.0625) and not t5.significant(corrected=False)


def test_wilcoxon_degenerate_cases():
    a = np.arange(5.0)
    t = stats.paired_wilcoxon(a, a)
    assert math.isnan(t.p) and t.note == "all differences zero" and not t.significant()
    t = stats.paired_wilcoxon([1.0], [0.0])
    assert math.isnan(t.p) and "fewer than 2" in t.note
    t = stats.paired_wilcoxon([], [])
    assert math.isnan(t.p) and t.n == 0 and math.isnan(t.diff.mean)
    # NaNs drop the pair, not the whole test
    x = np.array([1.0, 2.0, np.nan, 4.0, 5.0, 6.0, 7.0])
    y = np.array([0.0, 0.5, 1.0, np.nan, 3.0, 3.5, 4.2])
    t = stats.paired_wilcoxon(x, y)
    ok = np.isfinite(x) & np.isfinite(y)
    assert t.n == 5 and t.p == pytest.approx(wilcoxon(x[ok], y[ok]).pvalue)
    with pytest.raises(ValueError):
        stats.paired_wilcoxon([1.0, 2.0], [1.0])


def test_friedman_agrees_with_scipy_and_rejects_a_consistent_order():
    rng = np.random.default_rng(2)
    v = rng.normal(size=(12, 4))
    f = stats.friedman(v)
    ref = friedmanchisquare(*v.T)
    assert f.p == pytest.approx(ref.pvalue) and f.statistic == pytest.approx(ref.statistic)
    assert (f.n, f.k) == (12, 4)
    # method 0 > method 1 > method 2 for every one of 10 users: chi2 = 20
    base = rng.normal(size=(10, 1))
    v = np.hstack([base + 2, base + 1, base])
    f = stats.friedman(v)
    assert f.statistic == pytest.approx(20.0) and f.p < 1e-4 and f.significant()
    # incomplete users are dropped
    w = v.copy()
    w[3, 1] = np.nan
    assert stats.friedman(w).n == 9


def test_friedman_degenerate_cases():
    f = stats.friedman(np.ones((5, 2)))
    assert math.isnan(f.p) and "3 methods" in f.note
    f = stats.friedman(np.tile([[1.0], [2.0]], (1, 3)))  # every user tied across methods
    assert math.isnan(f.p) and "tied" in f.note and not f.significant()
    f = stats.friedman(np.array([[1.0, 2.0, 3.0]]))
    assert math.isnan(f.p) and "fewer than 2" in f.note
    f = stats.friedman(np.full((4, 3), np.nan))
    assert math.isnan(f.p) and f.n == 0


# -- bootstrap ---------------------------------------------------------------------------------------
def test_bootstrap_covers_the_mean_shrinks_and_is_reproducible():
    rng = np.random.default_rng(3)
    small, large = rng.normal(1.0, 1.0, 10), rng.normal(1.0, 1.0, 1000)
    a = stats.bootstrap_mean_ci(small, seed=5)
    b = stats.bootstrap_mean_ci(large, seed=5)
    assert a.low < a.mean < a.high and a.mean == pytest.approx(small.mean()) and a.n == 10
    assert b.low < b.mean < b.high
    assert (b.high - b.low) < 0.5 * (a.high - a.low)
    # roughly the normal-theory width 2 * 1.96 * s / sqrt(n) for the large sample
    assert b.high - b.low == pytest.approx(2 * 1.96 * large.std() / math.sqrt(1000), rel=0.1)
    assert stats.bootstrap_mean_ci(small, seed=5) == a
    assert stats.bootstrap_mean_ci(small, seed=6) != a


def test_bootstrap_is_the_percentile_interval_of_resampled_means():
    v = np.array([0.1, 0.5, 0.2, 0.9, 0.4, 0.3])
    ci = stats.bootstrap_mean_ci(v, n_resamples=1000, seed=11)  # one chunk: the same draws as below
    means = v[np.random.default_rng(11).integers(0, v.size, size=(1000, v.size))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    assert (ci.low, ci.high) == pytest.approx((lo, hi))
    ci90 = stats.bootstrap_mean_ci(v, n_resamples=1000, confidence=0.9, seed=11)
    assert ci.low <= ci90.low <= ci90.high <= ci.high


def test_bootstrap_uses_no_global_random_state():
    v = np.arange(8.0)
    np.random.seed(0)
    state = np.random.get_state()[1].copy()
    a = stats.bootstrap_mean_ci(v, seed=1)
    assert np.array_equal(np.random.get_state()[1], state)  # global state untouched
    np.random.seed(123)
    assert stats.bootstrap_mean_ci(v, seed=1) == a  # and not used
    assert stats.bootstrap_mean_ci(v, seed=np.random.default_rng(1)) == a  # a Generator works too


def test_bootstrap_degenerate_cases():
    ci = stats.bootstrap_mean_ci([])
    assert ci.n == 0 and math.isnan(ci.mean) and ci.note == "no values"
    ci = stats.bootstrap_mean_ci([2.0, np.nan])
    assert ci.n == 1 and ci.mean == 2.0 and math.isnan(ci.low) and "fewer than 2" in ci.note
    ci = stats.bootstrap_mean_ci([3.0, 3.0, 3.0])
    assert (ci.low, ci.mean, ci.high) == (3.0, 3.0, 3.0)


def test_bootstrap_difference_resamples_pairs():
    rng = np.random.default_rng(4)
    a = rng.normal(size=20)
    b = a - 1.0 + 0.01 * rng.normal(size=20)  # a - b ~ 1 with tiny spread; a, b themselves vary a lot
    d = stats.bootstrap_mean_diff_ci(a, b, seed=2)
    assert d == stats.bootstrap_mean_ci(a - b, seed=2)
    assert d.high - d.low < 0.02 and d.contains(float(np.mean(a - b)))
    b2 = b.copy()
    b2[0] = np.nan
    assert stats.bootstrap_mean_diff_ci(a, b2, seed=2).n == 19


# -- results.json -> per-user values -----------------------------------------------------------------
def _two_methods(n_users=10, shift=0.05, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.random((n_users, len(MAPS)))
    noise = 0.01 * rng.random((n_users, len(MAPS)))
    return {"cr": base.tolist(), "cred": (base + shift + noise).tolist()}


def test_user_values_are_means_over_maps_and_skip_missing():
    r = make_results({"cred": [[0.5, 0.7], [0.2, None]], "cr": [[0.1, 0.1], [None, None]]})
    us, v = stats.user_values(r, "cred", "policy_accuracy", 1)
    assert us == [(None, 0), (None, 1)]
    np.testing.assert_allclose(v, [0.6, 0.2])
    _, v = stats.user_values(r, "cr", "policy_accuracy", 1)
    assert v[0] == pytest.approx(0.1) and math.isnan(v[1])
    _, v = stats.user_values(r, "cred", "policy_accuracy", 1, maps=["m1"])
    assert v[0] == pytest.approx(0.7) and math.isnan(v[1])
    m = stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1)
    assert m.values.shape == (2, 2) and m.methods == ("cr", "cred")
    np.testing.assert_allclose(m.column("cred"), [0.6, 0.2])
    lm = stats.log_matrix(r, ["cr", "cred"], "info_gain", [0, 1])
    np.testing.assert_allclose(lm.values, 0.5)  # None at iteration 0 skipped


def test_the_user_not_the_user_map_pair_is_the_unit():
    vals = _two_methods()
    r = make_results(vals)
    c = stats.compare_with_reference(stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1), "cred")
    t = c.pairwise["cr"]
    assert t.n == 10  # users, not 10 users x 2 maps
    # duplicating every map's value must not change anything
    dup_maps = MAPS + [m + "_copy" for m in MAPS]
    r2 = make_results({m: [u + u for u in us] for m, us in vals.items()}, maps=dup_maps)
    c2 = stats.compare_with_reference(stats.user_matrix(r2, ["cr", "cred"], "policy_accuracy", 1), "cred")
    t2 = c2.pairwise["cr"]
    assert t2.n == t.n and t2.p == pytest.approx(t.p, rel=1e-12)
    assert (t2.diff.low, t2.diff.high) == pytest.approx((t.diff.low, t.diff.high), rel=1e-12)
    for m in ("cr", "cred"):
        assert (c2.cis[m].mean, c2.cis[m].low, c2.cis[m].high) == pytest.approx(
            (c.cis[m].mean, c.cis[m].low, c.cis[m].high), rel=1e-12)
    # ... whereas a (user, map)-level test would change: it is not what we compute
    a = np.ravel(vals["cred"])
    b = np.ravel(vals["cr"])
    assert wilcoxon(np.r_[a, a], np.r_[b, b]).pvalue != pytest.approx(t.p)
    assert t.p == pytest.approx(wilcoxon(np.mean(vals["cred"], 1), np.mean(vals["cr"], 1)).pvalue)


def test_pooled_seeds_are_separate_units():
    vals = _two_methods(n_users=12)
    # users 0..5 under seed 0 and the same numbers 0..5 under seed 1: twelve units
    r = make_results(vals, seeds=[0] * 6 + [1] * 6)
    assert {(x["seed"], x["user"]) for x in r["runs"]} == {(s, u) for s in (0, 1) for u in range(6)}
    us = stats.all_units(r, ["cr", "cred"])
    assert us == [(0, u) for u in range(6)] + [(1, u) for u in range(6)]
    m = stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1)
    np.testing.assert_allclose(m.column("cred"), np.mean(vals["cred"], axis=1))
    t = stats.paired_wilcoxon(m.column("cred"), m.column("cr"))
    assert t.n == 12 and t.p == pytest.approx(2 / 2 ** 12)


def test_pooled_seeds_through_combine_results():
    from credtorch.study.pooling import combine_results

    a = make_results(_two_methods(n_users=4, seed=1))
    b = make_results(_two_methods(n_users=4, seed=2))
    a["config"], b["config"] = {"seed": 0}, {"seed": 1}
    pooled = combine_results([a, b])
    m = stats.user_matrix(pooled, ["cr", "cred"], "policy_accuracy", 1)
    assert len(m.units) == 8 and len({u[1] for u in m.units}) == 8
    assert {u[0] for u in m.units} == {0, 1}


def test_compare_with_reference_verdicts():
    rng = np.random.default_rng(5)
    base = rng.random((10, 2))
    vals = {"rr": base.tolist(), "cr": (base + 0.02 * rng.random((10, 2))).tolist(),
            "cred": (base + 0.1 + 0.01 * rng.random((10, 2))).tolist()}
    c = stats.compare_with_reference(stats.user_matrix(make_results(vals), list(vals), "policy_accuracy", 1),
                                     "cred")
    assert c.significant_vs_all and c.better_than_all and not c.worse_than
    np.testing.assert_allclose([t.p_holm for t in c.pairwise.values()],
                               stats.holm([t.p for t in c.pairwise.values()]))
    assert c.friedman.significant() and c.friedman.k == 3
    assert all(ci.contains(ci.mean) for ci in c.cis.values())
    # a baseline better for every user: CRED significantly worse than it
    vals["rr"] = (base + 0.5).tolist()
    c = stats.compare_with_reference(stats.user_matrix(make_results(vals), list(vals), "policy_accuracy", 1),
                                     "cred")
    assert c.significant_vs_all and not c.better_than_all and c.worse_than == ("rr",)
    # identical to a baseline: not testable, so not significant vs every baseline
    vals["rr"] = vals["cred"]
    c = stats.compare_with_reference(stats.user_matrix(make_results(vals), list(vals), "policy_accuracy", 1),
                                     "cred")
    assert math.isnan(c.pairwise["rr"].p) and not c.significant_vs_all and not c.worse_than


# -- convergence -------------------------------------------------------------------------------------
def test_convergence_iterations_vectorised_matches_scalar():
    rng = np.random.default_rng(6)
    its = list(range(0, 14, 2))
    curves = np.round(rng.random((300, len(its))), 1)
    got = stats.convergence_iterations(its, curves, tol=0.1)
    want = [stats.convergence_iteration(its, c, tol=0.1) for c in curves]
    np.testing.assert_array_equal(got, want)
    assert stats.convergence_iteration(its, [0.5, 0.99, 1.0, 1.0, 0.95, 1.0, 1.0]) == 10


def test_bootstrap_convergence_shares_and_intervals():
    its = list(range(6))
    n = 8
    fast = np.tile([0.5, 0.9, 1.0, 1.0, 1.0, 1.0], (n, 1))  # converges at 2
    slow = np.tile([0.5, 0.6, 0.7, 0.8, 0.9, 0.9], (n, 1))  # converges at 4
    cb = stats.bootstrap_convergence({"rr": slow, "cred": fast}, its, "cred", n_resamples=500)
    assert cb.point == {"rr": 4, "cred": 2} and cb.n == n
    assert (cb.low["cred"], cb.high["cred"]) == (2, 2) and cb.share_first == 1.0 and cb.share_before == {"rr": 1.0}
    # a tie counts against CRED
    cb = stats.bootstrap_convergence({"rr": fast, "cred": fast}, its, "cred", n_resamples=200)
    assert cb.share_first == 0.0
    # users whose curves step from 0 to 1 at iterations 1, 1, 1, 1, 2, 2, 3, 4: the mean curve converges
    # at the largest step among the resampled users; RR steps at 3 for everyone, so CRED is before RR iff
    # no user with a step at 3 or 4 is drawn: P = (6/8)**8 = 0.100
    steps = [1, 1, 1, 1, 2, 2, 3, 4]
    mixed = np.array([[float(t >= c) for t in its] for c in steps])
    rr = np.array([[float(t >= 3) for t in its]] * n)
    cb = stats.bootstrap_convergence({"rr": rr, "cred": mixed}, its, "cred", n_resamples=4000, seed=1)
    assert cb.point == {"rr": 3, "cred": 4}
    assert (cb.low["cred"], cb.high["cred"]) == (2, 4) and (cb.low["rr"], cb.high["rr"]) == (3, 3)
    assert cb.share_first == cb.share_before["rr"] == pytest.approx(0.75 ** 8, abs=0.02)
    assert cb == stats.bootstrap_convergence({"rr": rr, "cred": mixed}, its, "cred", n_resamples=4000, seed=1)


def test_bootstrap_convergence_degenerate_cases():
    its = [0, 1, 2]
    one = np.array([[0.1, 0.5, 0.5]])
    cb = stats.bootstrap_convergence({"rr": one, "cred": one}, its, "cred")
    assert math.isnan(cb.share_first) and cb.note == "fewer than 2 users" and cb.point["cred"] == 1
    cb = stats.bootstrap_convergence({"cred": np.tile(one, (3, 1))}, its, "cred")
    assert math.isnan(cb.share_first) and "another method" in cb.note
    cb = stats.bootstrap_convergence({"rr": np.full((3, 3), np.nan), "cred": np.ones((3, 3))}, its, "cred")
    assert cb.n == 0 and math.isnan(cb.share_first)


def test_nothing_raises_on_all_nan_or_empty_results():
    r = {"domain": "gridworld", "test_maps": MAPS, "methods": [], "runs": []}
    m = stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1)
    assert m.values.shape == (0, 2)
    c = stats.compare_with_reference(m, "cred")
    assert not c.pairwise and not c.significant_vs_all and math.isnan(c.friedman.p)
    r = make_results({"cr": [[None, None]] * 3, "cred": [[None, None]] * 3})
    c = stats.compare_with_reference(stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1), "cred")
    assert c.cis["cred"].n == 0 and not c.pairwise


def test_results_dict_is_not_modified():
    r = make_results(_two_methods())
    before = copy.deepcopy(r)
    stats.user_matrix(r, ["cr", "cred"], "policy_accuracy", 1)
    stats.user_curves(r, "cred", "policy_accuracy", [0, 1], stats.all_units(r, ["cred"]))
    assert r == before


def test_the_grouped_bootstrap_resamples_units_within_fixed_groups_and_groups_only_when_asked():
    rng = np.random.default_rng(3)
    # constant within each group, different across groups: fixed groups leave nothing to resample
    between = np.repeat(rng.normal(size=(30, 1)), 8, axis=1)
    fixed = stats.bootstrap_grouped_mean_ci(between, resample_groups=False, n_resamples=2000, seed=1)
    assert fixed.low == pytest.approx(fixed.mean) and fixed.high == pytest.approx(fixed.mean)
    nested = stats.bootstrap_grouped_mean_ci(between, resample_groups=True, n_resamples=2000, seed=1)
    assert nested.low < nested.mean - 0.05 and nested.high > nested.mean + 0.05
    # within fixed groups the resampled mean's variance is sum_g var_g / K / G^2 (var with ddof 0):
    # the 95 % interval is about +-1.96 of its square root
    v = rng.gamma(2.0, size=(50, 10)) * rng.uniform(0.5, 2.0, size=(50, 1))
    G, K = v.shape
    sd = float(np.sqrt(v.var(axis=1).sum() / K) / G)
    ci = stats.bootstrap_grouped_mean_ci(v, resample_groups=False, n_resamples=20_000, seed=2)
    assert ci.mean == pytest.approx(v.mean())
    assert (ci.high - ci.low) == pytest.approx(2 * 1.96 * sd, rel=0.05)
    assert ci.low < ci.mean < ci.high and ci.n == G * K
    assert stats.bootstrap_grouped_mean_ci(v, False, n_resamples=500, seed=2) == \
        stats.bootstrap_grouped_mean_ci(v, False, n_resamples=500, seed=2)
    assert np.isnan(stats.bootstrap_grouped_mean_ci(np.ones((1, 1)), True).low)
    with pytest.raises(ValueError):
        stats.bootstrap_grouped_mean_ci(np.ones(4), True)
