"""evaluate/queries/acquisitions.py: the acquisition study's structure and its paired statistics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.stats import wilcoxon

from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.study.stats import UserMatrix, holm


@pytest.fixture(scope="module")
def acq(script):
    return script("evaluate/queries/acquisitions.py")


@pytest.fixture(scope="module")
def small(acq):
    """2 users, 2 answers, 2 acquisitions; same beliefs after 0 and 1 random answers."""
    return acq.study(users=2, answers=2, acquisitions=("mutual_information", "random"), belief_answers=(0, 1))


def test_structure(acq, small, tmp_path):
    st = small["settings"]
    assert st["users"] == 2 and st["answers"] == 2 and st["method"] == "cr" and st["seed"] == 0
    assert st["acquisitions"] == ["mutual_information", "random"] and st["belief_answers"] == [0, 1]
    assert st["candidates_per_query"]["trajectories"] == 20 and st["horizon"]
    assert small["units"] == [[0, 0], [0, 1]] and st["seeds"] == [0] and st["units"] == 2  # (seed, user)
    assert st["test_maps"] == ["mill_creek", "water_meadows"]  # the first group of the test maps
    r = small["runs"]
    for s in acq.RUN_SCORES:
        assert set(r["per_user"][s]) == {"mutual_information", "random"}
        assert all(len(v) == 2 and all(np.isfinite(v)) for v in r["per_user"][s].values())
        assert set(r["tests"][s]["vs_reference"]) == {"random"}
        assert r["tests"][s]["means"]["random"]["n"] == 2
    for m in acq.METRICS + ("info_gain",):
        for a in st["acquisitions"]:
            assert np.asarray(r["curves"][m][a], dtype=float).shape == (2, 3)  # users x iterations 0..2
    # H1's score: the mean information gain over iterations 1..10 (here 1..2, all there are)
    ig = np.asarray(r["curves"]["info_gain"]["random"], dtype=float)
    assert np.allclose(r["per_user"]["info_gain_1_10"]["random"], ig[:, 1:].mean(1))
    # the final metric is the curve's last point; the AUC the mean of iterations 1..2
    pa = np.asarray(r["curves"]["policy_accuracy"]["random"], dtype=float)
    assert np.allclose(r["per_user"]["policy_accuracy"]["random"], pa[:, -1])
    assert np.allclose(r["per_user"]["policy_accuracy_auc"]["random"], pa[:, 1:].mean(1))
    assert np.isnan(np.asarray(r["curves"]["info_gain"]["random"], dtype=float)[:, 0]).all()
    for k in ("0", "1"):
        b = small["same_beliefs"][k]
        for s in acq.BELIEF_SCORES:
            assert all(len(b["per_user"][s][a]) == 2 for a in st["acquisitions"])
            assert set(b["tests"][s]["vs_reference"]) == {"random"}
    # the whole result is JSON, and the report and figure are written from it
    res = json.loads(json.dumps(small))
    assert "## At the same beliefs" in acq.markdown(res)
    acq.figure(res, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 0


def test_same_candidates_same_first_query(small):
    """Under the prior (0 answers) mutual information's pair has the largest mutual information of the
    candidates: no acquisition's pick has more."""
    b = small["same_beliefs"]["0"]["per_user"]["mutual_information"]
    assert all(r <= m + 1e-9 for r, m in zip(b["random"], b["mutual_information"]))


def test_identical_inputs_give_zero_difference(acq):
    v = np.array([0.1, 0.5, 0.3, 0.9, 0.2])
    t = acq.paired_statistics(UserMatrix(tuple(range(5)), ("mutual_information", "x"), np.column_stack([v, v])))
    x = t["vs_reference"]["x"]
    assert x["diff"] == 0.0 and x["ci"] == [0.0, 0.0]
    assert x["p"] is None and x["note"] == "all differences zero" and not x["significant"]  # not testable
    assert t["means"]["x"] == t["means"]["mutual_information"]


def test_pairs_are_by_user(acq):
    """``x = mi + 0.01`` for every user, the users' levels far apart: paired, every difference is +0.01
    (exact Wilcoxon p = 2 / 2**n); paired wrongly, the differences would change sign."""
    rng = np.random.default_rng(1)
    mi = rng.uniform(0, 10, size=8)
    x = mi + 0.01
    other = mi[::-1].copy()  # a third column: differences of both signs
    t = acq.paired_statistics(UserMatrix(tuple(range(8)), ("mutual_information", "x", "y"),
                                         np.column_stack([mi, x, other])))
    tx = t["vs_reference"]["x"]
    assert tx["diff"] == pytest.approx(0.01) and tx["ci"] == pytest.approx([0.01, 0.01])
    assert tx["p"] == pytest.approx(2 / 2 ** 8) == pytest.approx(wilcoxon(x, mi).pvalue)
    ty = t["vs_reference"]["y"]
    assert ty["p"] == pytest.approx(wilcoxon(other, mi).pvalue)
    # Holm over the two comparisons of the family
    assert [tx["p_holm"], ty["p_holm"]] == pytest.approx(list(holm([tx["p"], ty["p"]])))
    assert tx["p_holm"] == pytest.approx(min(1.0, 2 * tx["p"]))  # the smaller p, doubled
    assert tx["diff"] > 0 and tx["significant"] is (tx["p_holm"] < 0.05)


def test_error_reduction_exact(acq):
    """Two samples, one of them the truth: the expected error after the answer by hand."""
    s = torch.tensor([[0.5, 0.0], [-0.5, 0.0]], dtype=torch.float64)
    w = torch.tensor([0.5, 0.0], dtype=torch.float64)
    psi = torch.tensor([2.0, 0.0], dtype=torch.float64)
    lik = BoltzmannLikelihood()
    p = torch.sigmoid(torch.tensor([1.0, -1.0], dtype=torch.float64))  # P(+1 | each sample)
    pt = float(p[0])
    m_plus = (p[:, None] * s).sum(0) / p.sum()
    m_minus = ((1 - p)[:, None] * s).sum(0) / (1 - p).sum()
    after = pt * float(((m_plus - w) ** 2).sum()) + (1 - pt) * float(((m_minus - w) ** 2).sum())
    assert acq.error_reduction(s, psi, w, lik) == pytest.approx(0.25 - after)
    assert acq.error_reduction(s, torch.zeros(2, dtype=torch.float64), w, lik) == pytest.approx(0.0)


def test_users_of_several_seeds_are_their_own_units(acq):
    """With seeds 0 and 1 a user is (seed, user): user 0 of each seed, the first ground-truth user of that
    seed, paired across acquisitions within its seed."""
    from credtorch.core.users import ground_truth_users

    res = acq.study(users=1, answers=1, acquisitions=("mutual_information", "random"), belief_answers=(0,),
                    seeds=(0, 1))
    assert res["units"] == [[0, 0], [1, 0]]
    assert res["settings"]["user_weights"] == [ground_truth_users("gridworld", 4, seed=s)[:1].tolist() for s in (0, 1)]
    assert all(len(v) == 2 for v in res["runs"]["per_user"]["policy_accuracy"].values())
    assert len(res["same_beliefs"]["0"]["per_user"]["mutual_information"]["random"]) == 2
