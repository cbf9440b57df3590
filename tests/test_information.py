"""Mutual information (Eq. 2): bounds, zero for identical trajectories, brute-force agreement."""

import math

import pytest
import torch

from credtorch.belief import BoltzmannLikelihood, sample_unit_ball
from credtorch.queries import best_pair, information_gain, pair_indices

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def test_bounds_and_identical_trajectories():
    g = torch.Generator().manual_seed(0)
    samples = sample_unit_ball(3000, 4, g)
    psi = torch.randn(500, 4, generator=g, dtype=torch.float64) * torch.logspace(-2, 3, 500).view(-1, 1)
    psi[:10] = 0.0
    ig = information_gain(psi, samples)
    assert bool((ig >= 0).all()) and bool((ig <= math.log(2) + 1e-12).all())
    assert torch.allclose(ig[:10], torch.zeros(10, dtype=torch.float64), atol=1e-12)
    # a huge query that splits the belief in half is worth (almost) one bit
    half = information_gain(torch.tensor([[1e4, 0, 0, 0]], dtype=torch.float64), samples)
    assert float(half) > math.log(2) - 0.01


def test_matches_entropy_difference_computed_directly():
    """H(w) - E_I H(w | I) on a discrete belief equals the estimator."""
    g = torch.Generator().manual_seed(1)
    samples = sample_unit_ball(50, 3, g)
    lik = BoltzmannLikelihood(0.5)
    psi = torch.randn(7, 3, generator=g, dtype=torch.float64)
    prior = torch.full((50,), 1 / 50, dtype=torch.float64)
    ent = lambda p: float(-(p * p.log()).sum())  # noqa: E731
    for q in range(7):
        pa = lik.prob_prefer_a(psi[q:q + 1], samples)[0]  # [N]
        expected = ent(prior)
        for pi in (pa, 1 - pa):
            marginal = float((prior * pi).sum())
            expected -= marginal * ent(prior * pi / marginal)
        got = float(information_gain(psi[q:q + 1], samples, lik))
        assert abs(got - expected) < 1e-10


def test_best_pair_picks_the_maximum():
    g = torch.Generator().manual_seed(2)
    feats = torch.randn(6, 4, generator=g, dtype=torch.float64)
    samples = sample_unit_ball(2000, 4, g)
    i, j, gain, gains = best_pair(feats, samples)
    assert gains.shape == (15,) and pair_indices(6).shape == (15, 2)
    assert gain == float(gains.max()) and i < j
    assert abs(float(information_gain((feats[i] - feats[j]).view(1, -1), samples)) - gain) < 1e-12


def test_information_gain_in_blocks_is_the_gain_of_each_row(monkeypatch):
    """Blocks of queries change the memory, not the gains (each row is its own computation)."""
    import credtorch.queries.information as info

    g = torch.Generator().manual_seed(0)
    psi = torch.randn(1000, 4, generator=g, dtype=torch.float64) * 3
    samples = torch.randn(700, 4, generator=g, dtype=torch.float64) * 0.4
    whole = info.information_gain(psi, samples)
    monkeypatch.setattr(info, "BLOCK_ELEMENTS", 700 * 37)  # blocks of 37 queries, the last one shorter
    blocked = info.information_gain(psi, samples)
    assert blocked.shape == whole.shape and torch.allclose(blocked, whole, rtol=0, atol=1e-12)
    assert int(info.most_informative(psi[None], samples)[0]) == int(whole.argmax())
