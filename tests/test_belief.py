"""The belief: adaptive Metropolis against a posterior computed on a fine grid, ESS, determinism."""

import math

import pytest
import torch

from credtorch.belief import (AdaptiveMetropolisConfig, Belief, BoltzmannLikelihood, adaptive_metropolis,
                              effective_sample_size, sample_unit_ball)

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def grid_posterior(psi, answers, likelihood, k=401):
    axis = torch.linspace(-1, 1, k, dtype=torch.float64)
    pts = torch.cartesian_prod(axis, axis)
    inside = pts.norm(dim=1) <= 1
    pts = pts[inside]
    logp = likelihood.log_likelihood(psi, answers, pts)
    p = torch.softmax(logp, 0)
    return pts, p


@pytest.mark.parametrize("temperature", [1.0, 0.3])
def test_mcmc_matches_grid_posterior_in_2d(temperature):
    lik = BoltzmannLikelihood(temperature)
    psi = torch.tensor([[1.0, 0.5], [-0.3, 1.2], [2.0, -1.0], [0.5, 0.5]], dtype=torch.float64)
    answers = torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    belief = Belief.prior(2, g, likelihood=lik).update_many(psi, answers, g)
    # a second round of chains from the first's samples, as in the loop
    belief = belief.update_many(torch.zeros(0, 2), torch.zeros(0), g)
    pts, p = grid_posterior(psi, answers, lik)
    mean = (p[:, None] * pts).sum(0)
    cov = ((pts - mean).T * p) @ (pts - mean)
    s = belief.samples
    assert torch.allclose(s.mean(0), mean, atol=0.02)
    assert torch.allclose(torch.cov(s.T), cov, atol=0.01)
    # probability of a few regions
    for direction in ([1.0, 0.0], [0.0, 1.0], [0.7, -0.7]):
        d = torch.tensor(direction, dtype=torch.float64)
        assert float((s @ d > 0).double().mean()) == pytest.approx(float(p[(pts @ d) > 0].sum()), abs=0.02)
    assert bool((s.norm(dim=1) <= 1).all())


def test_prior_samples_are_uniform_in_the_ball():
    g = torch.Generator().manual_seed(1)
    s = sample_unit_ball(200_000, 3, g)
    assert bool((s.norm(dim=1) <= 1).all())
    # P(||w|| <= r) = r^d for the uniform ball
    for r in (0.5, 0.8):
        assert float((s.norm(dim=1) <= r).double().mean()) == pytest.approx(r ** 3, abs=0.005)


def test_effective_sample_size_of_independent_and_correlated_chains():
    g = torch.Generator().manual_seed(2)
    iid = torch.randn(8, 1000, 2, generator=g, dtype=torch.float64)
    ess = effective_sample_size(iid)
    assert bool((ess > 6000).all()) and bool((ess < 10000).all())
    # AR(1) with rho = 0.9: ESS ~ n (1 - rho) / (1 + rho)
    x = torch.zeros(8, 4000, 1, dtype=torch.float64)
    eps = torch.randn(8, 4000, 1, generator=g, dtype=torch.float64)
    for t in range(1, 4000):
        x[:, t] = 0.9 * x[:, t - 1] + eps[:, t]
    expected = 8 * 4000 * 0.1 / 1.9
    assert float(effective_sample_size(x)[0]) == pytest.approx(expected, rel=0.25)


def test_adaptive_metropolis_on_a_gaussian():
    g = torch.Generator().manual_seed(3)
    cov = torch.tensor([[1.0, 0.8], [0.8, 1.0]], dtype=torch.float64)
    prec = torch.linalg.inv(cov)
    res = adaptive_metropolis(lambda x: -0.5 * ((x @ prec) * x).sum(1), torch.randn(200, 2, generator=g,
                              dtype=torch.float64), AdaptiveMetropolisConfig(num_chains=200, burn_in=100,
                              num_steps=300), g)
    assert torch.allclose(torch.cov(res.samples.T), cov, atol=0.08)
    assert 0.15 < res.acceptance < 0.5  # near the optimal scaling's 0.35 for d = 2


def test_same_seed_same_belief():
    psi = torch.tensor([[1.0, -2.0, 0.5, 0.0]], dtype=torch.float64)
    runs = []
    for _ in range(2):
        g = torch.Generator().manual_seed(4)
        runs.append(Belief.prior(4, g).update(psi[0], 1, g).samples)
    assert torch.equal(runs[0], runs[1])


def test_likelihood_is_eq_1():
    lik = BoltzmannLikelihood()
    w = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    phi_a, phi_b = torch.tensor([2.0, 1.0]), torch.tensor([1.0, 3.0])
    ra, rb = float(w[0] @ phi_a.double()), float(w[0] @ phi_b.double())
    expected = math.exp(ra) / (math.exp(ra) + math.exp(rb))
    psi = (phi_a - phi_b).double().view(1, -1)
    assert float(lik.prob_prefer_a(psi, w)) == pytest.approx(expected)
    assert float(lik.log_likelihood(psi, torch.tensor([-1.0]), w).exp()) == pytest.approx(1 - expected)
