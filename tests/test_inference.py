"""TOST equivalence and iterations to the ground truth (credtorch.study.inference), against independent
computations and hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as st

from credtorch.study.inference import compare_iterations_to_truth, iterations_to_truth, tost_paired


def test_tost_is_two_one_sided_t_tests():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.normal(0.5, 1, 30), rng.normal(0.45, 1, 30)
        margin = float(rng.uniform(0.1, 1.0))
        e = tost_paired(a, b, margin)
        d = a - b
        lo = st.ttest_1samp(d + margin, 0.0, alternative="greater").pvalue  # H01: mean <= -margin
        hi = st.ttest_1samp(d - margin, 0.0, alternative="less").pvalue  # H02: mean >= +margin
        assert e.p_lower == pytest.approx(lo, rel=1e-9) and e.p_upper == pytest.approx(hi, rel=1e-9)
        assert e.p == pytest.approx(max(lo, hi))
        # it rejects exactly where the 1 - 2 alpha interval lies inside the margins
        assert e.equivalent == (-margin < e.low and e.high < margin)
        assert e.mean_diff == pytest.approx(d.mean())


def test_tost_tells_level_from_not_significant():
    rng = np.random.default_rng(1)
    base = rng.normal(0.0, 1.0, 30)
    close = base + rng.normal(0.0, 0.01, 30)  # tight pairs: level within 0.02
    assert tost_paired(base, close, 0.02).equivalent
    noisy = base + rng.normal(0.0, 1.0, 30)  # no significant difference, but no evidence of equivalence
    assert st.wilcoxon(base, noisy).pvalue > 0.05 and not tost_paired(base, noisy, 0.02).equivalent
    assert not tost_paired(base, base + 0.05, 0.02).equivalent  # a constant shift beyond the margin
    assert tost_paired(base, base + 0.01, 0.02).equivalent  # and one inside it
    with pytest.raises(ValueError):
        tost_paired([1.0], [1.0], 0.1)
    with pytest.raises(ValueError):
        tost_paired([1.0, 2.0], [1.0, 2.0], 0.0)


def test_iterations_to_truth_is_the_first_from_which_the_curve_stays_above():
    its = [0, 5, 10, 15, 20]
    assert iterations_to_truth(its, [0.1, 0.9, 0.7, 0.95, 0.96], 0.9) == 15  # dipped at 10
    assert iterations_to_truth(its, [0.91, 0.95, 0.92, 0.93, 0.99], 0.9) == 0
    assert iterations_to_truth(its, [0.1, 0.95, 0.96, 0.97, 0.85], 0.9) is None  # censored at the budget
    assert iterations_to_truth(its, [0.1, 0.95, float("nan"), 0.97, 0.98], 0.9) == 15
    assert iterations_to_truth([], [], 0.9) is None


def test_censored_users_count_after_the_budget():
    c = compare_iterations_to_truth([5, 10, None, 15, 5, 10], [10, 20, 25, None, 20, 30], budget=30)
    assert (c.reached_a, c.reached_b) == (5, 5)
    assert c.median_a == np.median([5, 10, 31, 15, 5, 10]) and c.median_b == np.median([10, 20, 25, 31, 20, 30])
    assert c.mean_diff == pytest.approx(np.mean(np.array([5, 10, 31, 15, 5, 10]) - [10, 20, 25, 31, 20, 30]))
    same = compare_iterations_to_truth([5, None], [5, None], budget=30)
    assert np.isnan(same.p)


def test_holm_over_a_family_of_metrics_adjusts_every_test_together():
    """Two metrics of two baselines each: Holm over the four p-values, not within each metric."""
    from credtorch.study import stats

    rng = np.random.default_rng(4)
    ref = rng.normal(0.0, 1.0, 20)
    cols = {"ref": ref, "b1": ref - 0.5 + rng.normal(0, 0.3, 20), "b2": ref + rng.normal(0, 1.0, 20)}
    matrix = stats.UserMatrix(tuple(range(20)), ("ref", "b1", "b2"), np.stack([cols[m] for m in ("ref", "b1", "b2")], 1))
    one = stats.compare_with_reference(matrix, "ref", n_resamples=200)
    fam = stats.holm_over_family({"m1": one, "m2": one})
    raw = [one.pairwise[m].p for m in ("b1", "b2")] * 2
    want = stats.holm(raw)
    got = [fam[met].pairwise[m].p_holm for met in ("m1", "m2") for m in ("b1", "b2")]
    assert np.allclose(got, want)
    assert all(g >= one.pairwise[m].p_holm - 1e-15 for g, m in zip(got, ["b1", "b2"] * 2))
