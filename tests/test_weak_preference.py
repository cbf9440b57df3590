"""The weak-preference ("about equal") likelihood of Biyik et al. 2019 and the simulated users that use it."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from credtorch.belief import ABOUT_EQUAL, Belief, BoltzmannLikelihood
from credtorch.core.types import Answer, Query, Trajectory
from credtorch.core.users import SimulatedUser, with_equal_band
from credtorch.errors import CredError

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


@pytest.mark.parametrize("delta", [0.0, 0.3, 2.0])
@pytest.mark.parametrize("tau", [0.5, 1.0, 3.0])
def test_answer_probabilities_sum_to_one(delta, tau):
    g = torch.Generator().manual_seed(0)
    psi = torch.randn(6, 3, generator=g, dtype=torch.float64) * 3
    w = torch.randn(40, 3, generator=g, dtype=torch.float64)
    p = BoltzmannLikelihood(tau, delta).answer_probabilities(psi, w)  # [Q, N, 3]
    assert p.shape == (6, 40, 3)
    assert torch.allclose(p.sum(-1), torch.ones(6, 40, dtype=torch.float64), atol=1e-12)
    assert bool((p >= 0).all())
    if delta == 0:
        assert bool((p[..., 2] == 0).all())
    else:
        assert bool((p[..., 2] > 0).all())


def test_probabilities_by_hand():
    """Biyik et al. 2019, Eq. 3, at x = w.psi = 0.7, delta = 0.5, tau = 1 and tau = 2."""
    w, psi = torch.tensor([[1.0]], dtype=torch.float64), torch.tensor([[0.7]], dtype=torch.float64)
    for tau in (1.0, 2.0):
        pa, pb, pe = BoltzmannLikelihood(tau, 0.5).answer_probabilities(psi, w)[0, 0].tolist()
        assert pa == pytest.approx(_sigmoid((0.7 - 0.5) / tau), abs=1e-14)
        assert pb == pytest.approx(_sigmoid((-0.7 - 0.5) / tau), abs=1e-14)
        u, v = math.exp((0.5 - 0.7) / tau), math.exp((0.5 + 0.7) / tau)
        assert pe == pytest.approx((math.exp(2 * 0.5 / tau) - 1) / ((1 + u) * (1 + v)), abs=1e-14)
    # at x = 0 the "about equal" probability is tanh(delta / (2 tau))
    pe0 = float(BoltzmannLikelihood(1.0, 1.0).answer_probabilities(psi * 0, w)[0, 0, 2])
    assert pe0 == pytest.approx(math.tanh(0.5), abs=1e-14)


def test_log_likelihood_is_the_sum_of_log_answer_probabilities():
    g = torch.Generator().manual_seed(1)
    psi = torch.randn(7, 2, generator=g, dtype=torch.float64) * 2
    answers = torch.tensor([1.0, -1.0, 0.0, 0.0, 1.0, -1.0, 0.0], dtype=torch.float64)
    w = torch.randn(30, 2, generator=g, dtype=torch.float64) * 0.5
    for delta in (0.05, 0.7, 30.0):  # 30: log(exp(60) - 1) computed without overflow
        lik = BoltzmannLikelihood(1.5, delta)
        p = lik.answer_probabilities(psi, w)  # [Q, N, 3]
        index = torch.tensor([{1.0: 0, -1.0: 1, 0.0: 2}[a] for a in answers.tolist()])
        expected = p[torch.arange(7), :, index].log().sum(0)  # [N]
        assert torch.allclose(lik.log_likelihood(psi, answers, w), expected, atol=1e-9)


def test_delta_zero_is_the_strict_model():
    """Without "about equal" answers the likelihood is the paper's Eq. 1, bit for bit, and a small delta
    tends to it."""
    g = torch.Generator().manual_seed(2)
    psi = torch.randn(5, 4, generator=g, dtype=torch.float64)
    w = torch.randn(20, 4, generator=g, dtype=torch.float64)
    answers = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0], dtype=torch.float64)
    for tau in (1.0, 0.4):
        strict = F.logsigmoid(answers.unsqueeze(1) * (psi @ w.T) / tau).sum(0)
        assert torch.equal(BoltzmannLikelihood(tau).log_likelihood(psi, answers, w), strict)
        assert torch.equal(BoltzmannLikelihood(tau, 0.0).log_likelihood(psi, answers, w), strict)
        assert torch.allclose(BoltzmannLikelihood(tau, 1e-9).log_likelihood(psi, answers, w), strict, atol=1e-7)
    # an "about equal" answer has probability 0 under the strict model
    assert bool(torch.isneginf(BoltzmannLikelihood().log_likelihood(psi[:1], torch.zeros(1), w)).all())


def test_strict_user_draws_the_same_answers_as_before():
    """The default simulated user (no equal band) answers +1 exactly when u < sigmoid(w.psi / tau): the
    stream every committed result was made with."""
    lik = BoltzmannLikelihood(2.0)
    w = torch.tensor([0.3, -0.6], dtype=torch.float64)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    for k in range(200):
        psi = torch.tensor([math.sin(k), 3 * math.cos(k)], dtype=torch.float64)
        u = float(torch.rand((), generator=g2, dtype=torch.float64))
        assert lik.sample_answer(psi, w, g1) == (1 if u < _sigmoid(float(w @ psi) / 2.0) else -1)


def test_sampled_answers_follow_the_probabilities():
    lik = BoltzmannLikelihood(1.0, 0.8)
    w = torch.tensor([0.5, -0.5], dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    n = 6000
    for psi in (torch.tensor([0.4, 0.2]), torch.tensor([3.0, 0.0]), torch.tensor([-1.0, 1.0])):
        psi = psi.to(torch.float64)
        p = lik.answer_probabilities(psi.view(1, -1), w.view(1, -1))[0, 0]  # [3]: +1, -1, 0
        draws = [lik.sample_answer(psi, w, g) for _ in range(n)]
        for code, prob in zip((1, -1, 0), p.tolist()):
            freq = draws.count(code) / n
            assert abs(freq - prob) < 4 * math.sqrt(prob * (1 - prob) / n) + 1e-3, (psi, code, freq, prob)


def _grid_posterior_moments(lik: BoltzmannLikelihood, psi, answers, grid):
    ll = lik.log_likelihood(psi, answers, grid)  # [G]
    post = torch.exp(ll - ll.max())
    post = post / post.sum()
    w = grid[:, 0]
    mean = float((post * w).sum())
    cdf = post.cumsum(0)
    quantiles = [float(w[int(torch.searchsorted(cdf, torch.tensor(q, dtype=torch.float64)))]) for q in (0.1, 0.5, 0.9)]
    return mean, quantiles


def test_posterior_with_equal_answers_matches_a_grid_1d():
    """1-D toy: uniform prior on [-1, 1], a strict answer and two "about equal" answers; the MCMC belief's
    mean and quantiles match the posterior computed on a fine grid (and not the one without the equal
    answers, so the check has power)."""
    lik = BoltzmannLikelihood(0.5, 0.6)
    psi = torch.tensor([[2.0], [3.0], [-1.5]], dtype=torch.float64)
    answers = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    grid = torch.linspace(-1, 1, 8001, dtype=torch.float64).view(-1, 1)
    mean, quantiles = _grid_posterior_moments(lik, psi, answers, grid)
    g = torch.Generator().manual_seed(0)
    belief = Belief.prior(1, g, likelihood=lik).update_many(psi, answers, g)
    s = belief.samples[:, 0]
    assert float(s.mean()) == pytest.approx(mean, abs=0.02)
    for q, expected in zip((0.1, 0.5, 0.9), quantiles):
        assert float(torch.quantile(s, q)) == pytest.approx(expected, abs=0.03)
    # power: ignoring the equal answers gives a clearly different posterior
    mean_strict, _ = _grid_posterior_moments(lik, psi[:1], answers[:1], grid)
    assert abs(mean_strict - mean) > 0.1


def test_posterior_with_equal_answers_matches_a_grid_2d():
    """2-D toy on the unit disc: the belief mean matches the grid posterior's mean."""
    lik = BoltzmannLikelihood(1.0, 0.4)
    psi = torch.tensor([[2.0, 0.5], [1.0, -2.0], [-0.5, 3.0]], dtype=torch.float64)
    answers = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    xs = torch.linspace(-1, 1, 401, dtype=torch.float64)
    grid = torch.cartesian_prod(xs, xs)
    grid = grid[grid.norm(dim=1) <= 1.0]
    ll = lik.log_likelihood(psi, answers, grid)
    post = torch.exp(ll - ll.max())
    mean = (post[:, None] * grid).sum(0) / post.sum()
    g = torch.Generator().manual_seed(1)
    belief = Belief.prior(2, g, likelihood=lik).update_many(psi, answers, g)
    assert torch.allclose(belief.mean(), mean, atol=0.02), (belief.mean(), mean)


def test_belief_accepts_a_b_equal_and_refuses_the_rest():
    g = torch.Generator().manual_seed(0)
    psi = torch.tensor([1.0, -1.0], dtype=torch.float64)
    weak = Belief.prior(2, g, num_samples=200, likelihood=BoltzmannLikelihood(delta=0.5))
    for answer in (1, -1, 0):
        assert weak.update(psi, answer, g).num_answers == 1
    strict = Belief.prior(2, g, num_samples=200)
    with pytest.raises(CredError, match="about equal"):
        strict.update(psi, 0, g)
    with pytest.raises(CredError, match="not 2"):
        weak.update(psi, 2, g)


def test_likelihood_and_band_are_checked():
    with pytest.raises(ValueError):
        BoltzmannLikelihood(1.0, -0.1)
    with pytest.raises(CredError):
        with_equal_band(BoltzmannLikelihood(), -1.0)
    with pytest.raises(CredError):
        with_equal_band(BoltzmannLikelihood(), float("nan"))
    assert with_equal_band(BoltzmannLikelihood(2.0), 0.3) == BoltzmannLikelihood(2.0, 0.3)
    user = SimulatedUser(torch.tensor([0.1, 0.2]), torch.Generator(), equal_band=0.7)
    assert user.likelihood.delta == 0.7
    assert SimulatedUser(torch.tensor([0.1, 0.2]), torch.Generator()).likelihood.delta == 0.0


def _query(psi_a, psi_b) -> Query:
    from credtorch.envs import load_environment

    mdp = load_environment("arid_highlands").to_mdp()
    a = Trajectory((0, 1), (3,), torch.tensor(psi_a, dtype=torch.float64), False, mdp)
    b = Trajectory((0, 15), (1,), torch.tensor(psi_b, dtype=torch.float64), False, mdp)
    return Query(a, b, mdp)


def test_simulated_user_answers_about_equal_within_its_band():
    """Two routes of the same reward: a user with a wide band mostly says "about equal" (P = tanh(2) = 0.96),
    and one without a band never does."""
    q = _query([1.0, 2.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0])  # psi = (-1, 1, 0, 0), w . psi = 0 below
    w = torch.tensor([0.3, 0.3, -0.2, 0.1])
    banded = SimulatedUser(w, torch.Generator().manual_seed(0), equal_band=4.0)
    answers = [banded.answer(q).value for _ in range(400)]
    assert answers.count(ABOUT_EQUAL) / 400 == pytest.approx(math.tanh(2.0), abs=0.05)
    plain = SimulatedUser(w, torch.Generator().manual_seed(0))
    assert ABOUT_EQUAL not in [plain.answer(q).value for _ in range(400)]


def test_loop_with_an_equal_band_user_learns_from_equal_answers():
    """The loop runs with a banded simulated user, its belief infers with the same likelihood, and the log
    keeps the equal answers and both routes of every query."""
    from credtorch.belief.mcmc import AdaptiveMetropolisConfig
    from credtorch.envs import load_environment
    from credtorch.core.loop import LoopConfig, active_preference_learning
    from credtorch.queries.methods import make_generator

    env = load_environment("street_3x3")
    train = env.to_mdp()
    lik = BoltzmannLikelihood(delta=3.0)
    g = torch.Generator().manual_seed(0)
    user = SimulatedUser(torch.tensor([-0.3, -0.3, -0.1]), torch.Generator().manual_seed(1), lik)
    belief = Belief.prior(3, g, likelihood=lik, config=AdaptiveMetropolisConfig(num_chains=200))
    belief, log = active_preference_learning(make_generator("mbp", "street", env), user, belief, train, g,
                                             LoopConfig(iterations=6))
    assert ABOUT_EQUAL in [rec["answer"] for rec in log[1:]]
    assert belief.answers.tolist() == [float(rec["answer"]) for rec in log[1:]]
    for rec in log[1:]:
        for side in ("a", "b"):
            assert len(rec["query"][side]["features"]) == 3 and rec["query"][side]["states"][0] == 0
