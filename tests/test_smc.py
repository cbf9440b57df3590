"""The SMC belief update: systematic resampling, ESS, the grid posterior in 2-D, and agreement with the
adaptive-Metropolis reference at 30 answers in 4-D."""

import math

import pytest
import torch

from credtorch.belief import Belief, BoltzmannLikelihood, SMCConfig
from credtorch.belief.smc import ess_of, systematic_resample
from credtorch.errors import CredError


def test_systematic_resampling_copies_each_particle_floor_or_ceil_of_n_w():
    g = torch.Generator().manual_seed(0)
    w = torch.rand(50, generator=g, dtype=torch.float64) ** 3
    w[7] = 0.0
    log_w = w.log()
    for seed in range(5):
        idx = systematic_resample(log_w, torch.Generator().manual_seed(seed))
        counts = torch.bincount(idx, minlength=50).double()
        expected = 50 * w / w.sum()
        assert int(counts.sum()) == 50 and int(counts[7]) == 0
        assert bool(((counts - expected).abs() < 1 + 1e-9).all())
    a = systematic_resample(log_w, torch.Generator().manual_seed(3))
    assert torch.equal(a, systematic_resample(log_w, torch.Generator().manual_seed(3)))


def test_ess_is_kish():
    w = torch.tensor([0.5, 0.25, 0.25, 0.0], dtype=torch.float64)
    assert ess_of(w.log() + 3.0) == pytest.approx(1 / (0.25 + 0.0625 + 0.0625))
    assert ess_of(torch.zeros(10, dtype=torch.float64)) == pytest.approx(10.0)


def test_smc_config_and_impossible_evidence():
    with pytest.raises(CredError):
        SMCConfig(ess_threshold=0.0)
    with pytest.raises(CredError):
        SMCConfig(move_steps=0)
    lik = BoltzmannLikelihood(delta=0.0)
    g = torch.Generator().manual_seed(1)
    b = Belief.prior(2, g, num_samples=100, likelihood=lik, sampler=SMCConfig())
    same = b.update_many(torch.zeros(0, 2), torch.zeros(0), g)  # no evidence: nothing moves
    assert torch.equal(same.samples, b.samples) and same.particles is None


def grid_posterior(lik, psi, answers, k):
    """Mean ``[2]`` and covariance ``[2, 2]`` of the 2-D posterior on a ``k x k`` grid of the unit disk."""
    axis = torch.linspace(-1, 1, k, dtype=torch.float64)
    pts = torch.cartesian_prod(axis, axis)
    pts = pts[pts.norm(dim=1) <= 1]
    p = torch.softmax(lik.log_likelihood(psi, answers, pts), 0)
    mean = (p[:, None] * pts).sum(0)
    return mean, ((pts - mean).T * p) @ (pts - mean)


@pytest.mark.parametrize("temperature", [1.0, 0.3])
def test_smc_matches_grid_posterior_in_2d(temperature):
    lik = BoltzmannLikelihood(temperature)
    psi = torch.tensor([[1.0, 0.5], [-0.3, 1.2], [2.0, -1.0], [0.5, 0.5]], dtype=torch.float64)
    answers = torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    belief = Belief.prior(2, g, likelihood=lik, sampler=SMCConfig())
    for q in range(4):
        belief = belief.update(psi[q], int(answers[q]), g)
    mean, cov = grid_posterior(lik, psi, answers, 401)
    assert torch.allclose(belief.samples.mean(0), mean, atol=0.02)
    assert torch.allclose(torch.cov(belief.samples.T), cov, atol=0.01)
    assert bool((belief.samples.norm(dim=1) <= 1).all())


def test_smc_agrees_with_adaptive_metropolis_at_30_answers_in_4d():
    """Means and covariances of the two posteriors, their distance against the Monte Carlo error.

    Error model: the AM estimate's standard error is ``sd / sqrt(ESS)`` with its measured ESS (about 2,000);
    SMC's is taken as the same (its replicate spread measured about 3 times smaller); a covariance entry's
    error is ``sqrt((s_ii s_jj + s_ij^2) / ESS)``. Both must agree within 4 combined standard errors."""
    g = torch.Generator().manual_seed(0)
    true_w = torch.tensor([-0.5, 0.3, -0.6, 0.2], dtype=torch.float64)
    psi = torch.randn(30, 4, generator=g, dtype=torch.float64) * 2
    lik = BoltzmannLikelihood()
    answers = torch.tensor([float(lik.sample_answer(psi[i], true_w, g)) for i in range(30)])
    ga = torch.Generator().manual_seed(1)
    am = Belief.prior(4, ga).update_many(psi, answers, ga)
    am = am.update_many(torch.zeros(0, 4), torch.zeros(0), ga)  # a second round from the first's samples
    gs = torch.Generator().manual_seed(2)
    smc = Belief.prior(4, gs, sampler=SMCConfig())
    resampled = 0
    for q in range(30):
        smc = smc.update(psi[q], int(answers[q]), gs)
        resampled += smc.diagnostics["resampled"]
    assert resampled >= 2 and smc.num_answers == 30
    # the moves keep the particles diverse (resampling alone would leave few distinct ones)
    distinct = torch.unique(smc.samples, dim=0).shape[0] / smc.samples.shape[0]
    assert distinct > 0.5, distinct
    ess = min(am.diagnostics["ess"], 2000.0)
    ca, cs = torch.cov(am.samples.T), torch.cov(smc.samples.T)
    sd = ca.diagonal().sqrt()
    se_mean = sd * math.sqrt(2.0 / ess)
    assert bool(((am.mean() - smc.mean()).abs() < 4 * se_mean).all()), (am.mean(), smc.mean(), se_mean)
    se_cov = ((torch.outer(ca.diagonal(), ca.diagonal()) + ca ** 2) * 2.0 / ess).sqrt()
    assert bool(((ca - cs).abs() < 4 * se_cov).all()), (ca, cs, se_cov)
    # a broken SMC (the new answers ignored) is far outside that band
    assert bool(((Belief.prior(4, gs).mean() - am.mean()).abs() > 4 * se_mean).any())


def test_evidence_the_particles_explain_badly_enters_in_stages():
    """Sixty answers at once from the prior leave a plain reweight a few particles' worth of ESS; adaptive
    tempering takes them in over several resample-moves and still matches the grid posterior, with the
    particles diverse."""
    lik = BoltzmannLikelihood()
    g = torch.Generator().manual_seed(3)
    true_w = torch.tensor([0.6, -0.5], dtype=torch.float64)
    psi = torch.randn(60, 2, generator=g, dtype=torch.float64) * 3
    answers = torch.tensor([float(lik.sample_answer(psi[i], true_w, g)) for i in range(60)])
    prior = Belief.prior(2, g, num_samples=5000, sampler=SMCConfig())
    belief = prior.update_many(psi, answers, g)
    d = belief.diagnostics
    assert d["ess_before"] < 500 and d["stages"] >= 2 and d["resampled"], d
    mean, cov = grid_posterior(lik, psi, answers, 801)
    sd = cov.diagonal().sqrt()
    assert bool(((belief.samples.mean(0) - mean).abs() < 0.1 * sd).all()), (belief.samples.mean(0), mean, sd)
    assert torch.allclose(torch.cov(belief.samples.T), cov, rtol=0.25, atol=1e-4)
    assert torch.unique(belief.samples, dim=0).shape[0] > 2500


def test_a_stage_that_would_drop_below_the_threshold_is_cut_by_bisection():
    """Each stage's reweight keeps the ESS at the threshold (to the bisection's precision)."""
    from credtorch.belief.smc import ess_of, smc_update

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2000, 1, generator=g, dtype=torch.float64)
    seen = []

    def ell(w):
        return -200.0 * (w[:, 0] - 0.7) ** 2

    def old(w):  # uniform on [0, 1]
        inside = (w[:, 0] >= 0) & (w[:, 0] <= 1)
        return torch.where(inside, 0.0, float("-inf")).to(w.dtype)

    import credtorch.belief.smc as smc

    real = smc.systematic_resample

    def spy(log_w, generator, n=None):
        seen.append(ess_of(log_w))
        return real(log_w, generator, n)

    smc.systematic_resample = spy
    try:
        _, moved, _, diag = smc_update(x, torch.zeros(2000, dtype=torch.float64), ell, old,
                                       SMCConfig(ess_threshold=0.5), g)
    finally:
        smc.systematic_resample = real
    assert diag["stages"] >= 2
    assert all(abs(e - 1000.0) < 1.0 for e in seen[: diag["stages"]]), seen
    assert abs(float(moved.mean()) - 0.7) < 0.01


def test_a_threshold_of_one_resamples_and_moves_once():
    """No reweight keeps an ESS of N: the whole evidence enters in one resample-move (and the loop ends)."""
    from credtorch.belief.smc import smc_update

    g = torch.Generator().manual_seed(0)
    x = torch.rand(200, 1, generator=g, dtype=torch.float64)

    def ell(w):
        return -20.0 * (w[:, 0] - 0.6) ** 2

    def old(w):
        inside = (w[:, 0] >= 0) & (w[:, 0] <= 1)
        return torch.where(inside, 0.0, float("-inf")).to(w.dtype)

    _, _, log_w, diag = smc_update(x, torch.zeros(200, dtype=torch.float64), ell, old, SMCConfig(ess_threshold=1.0), g)
    assert diag["stages"] == 1 and bool((log_w == 0).all())
