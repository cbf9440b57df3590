"""APReL's Metropolis-Hastings re-implemented as the speed reference: its likelihood is credtorch's, and its
chain samples the right posterior (a grid posterior on the circle and on the disk, d = 2)."""

import math

import numpy as np
import pytest
import torch

from credtorch.belief import BoltzmannLikelihood
from credtorch.errors import CredError
from credtorch.study.aprel_reference import log_likelihood, metropolis_hastings, pair_slates

PSI = np.array([[1.5, 0.4], [-0.3, 2.0], [2.2, -1.0], [0.8, 1.1], [-1.7, 0.2]])
ANSWERS = np.array([1, 1, 1, -1, -1])


def _log_lik_grid(points: np.ndarray) -> np.ndarray:
    """``sum_q log sigmoid(I_q w . psi_q)`` at each grid point ``[P, 2]``, vectorised independently of the
    module under test."""
    x = (ANSWERS[:, None] * (PSI @ points.T))  # [Q, P]
    return -np.logaddexp(0.0, -x).sum(0)


def test_pair_log_likelihood_is_credtorchs_boltzmann_likelihood():
    slates, responses = pair_slates(PSI, ANSWERS)
    w = np.array([0.3, -0.5])
    for beta in (1.0, 2.5):
        ours = BoltzmannLikelihood(temperature=1 / beta).log_likelihood(
            torch.tensor(PSI), torch.tensor(ANSWERS), torch.tensor(w)[None])
        assert log_likelihood(w, slates, responses, beta) == pytest.approx(float(ours[0]), rel=1e-12)


def test_a_choice_among_three_is_a_softmax():
    slate = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    w = np.array([0.4, -0.2])
    r = slate @ w
    for k in range(3):
        assert log_likelihood(w, [slate], [k]) == pytest.approx(r[k] - math.log(np.exp(r).sum()))


def test_sphere_chain_samples_the_grid_posterior_on_the_circle():
    theta = np.linspace(0, 2 * np.pi, 20_000, endpoint=False)
    pts = np.stack([np.cos(theta), np.sin(theta)], 1)
    lp = _log_lik_grid(pts)
    p = np.exp(lp - lp.max())
    p /= p.sum()
    mean = p @ pts
    slates, responses = pair_slates(PSI, ANSWERS)
    s = metropolis_hastings(slates, responses, np.array([1.0, 0.0]), np.random.default_rng(0),
                            num_samples=4000, burnin=500, thin=4, step=0.4)
    assert s.shape == (4000, 2)
    assert np.allclose(np.linalg.norm(s, axis=1), 1.0)
    assert np.abs(s.mean(0) - mean).max() < 0.05, (s.mean(0), mean)


def test_ball_chain_samples_the_grid_posterior_on_the_disk():
    g = np.linspace(-1, 1, 401)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], 1)
    pts = pts[np.linalg.norm(pts, axis=1) <= 1]
    lp = _log_lik_grid(pts)
    p = np.exp(lp - lp.max())
    p /= p.sum()
    mean = p @ pts
    cov = (pts - mean).T @ ((pts - mean) * p[:, None])
    slates, responses = pair_slates(PSI, ANSWERS)
    s = metropolis_hastings(slates, responses, np.zeros(2), np.random.default_rng(1),
                            num_samples=4000, burnin=500, thin=4, step=0.4, space="ball")
    assert (np.linalg.norm(s, axis=1) <= 1).all()
    assert np.abs(s.mean(0) - mean).max() < 0.05, (s.mean(0), mean)
    assert np.abs(np.cov(s.T) - cov).max() < 0.03, (np.cov(s.T), cov)


def test_same_seed_same_chain_and_apr_el_defaults():
    slates, responses = pair_slates(PSI, ANSWERS)
    a = metropolis_hastings(slates, responses, np.array([0.0, 1.0]), np.random.default_rng(5))
    b = metropolis_hastings(slates, responses, np.array([0.0, 1.0]), np.random.default_rng(5))
    assert a.shape == (100, 2) and np.array_equal(a, b)


def test_bad_settings_are_refused():
    slates, responses = pair_slates(PSI, ANSWERS)
    with pytest.raises(CredError):
        metropolis_hastings(slates, responses, np.zeros(2), np.random.default_rng(0), space="cube")
    with pytest.raises(CredError):
        metropolis_hastings(slates, responses, np.zeros(2), np.random.default_rng(0), thin=0)
    with pytest.raises(CredError):
        pair_slates(PSI, np.array([1, 0, 1, 1, 1]))


def test_bench_updates_only_prints_the_rows_against_apr_el(capsys):
    """``cred bench --query-types --updates-only --quick --json``: every sampler's row and the speed-ups over
    APReL's update (numbers to read, not to assert on)."""
    import json

    from credtorch.apps.cli import main

    assert main(["bench", "--query-types", "--updates-only", "--quick", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["belief_update"]
    for key in ("am_default_ms", "smc_100_ms", "smc_1000_max_ms", "aprel_mh_ms", "smc_100_speedup_vs_aprel_mh",
                "smc_1000_worst_speedup_vs_aprel_mh", "am_default_speedup_vs_aprel_mh"):
        assert rows[key] > 0, key
    assert rows["aprel_mh_samples"] == 100
    assert rows["smc_100_speedup_vs_aprel_mh"] == pytest.approx(rows["aprel_mh_ms"] / rows["smc_100_ms"])
