"""Query types and evidence: a choice among K, a Plackett-Luce ranking, the weak pair, demonstrations;
each against brute force, and the belief that observes them against a grid posterior in 2-D."""

import itertools
import math

import pytest
import torch

from credtorch.belief import (Belief, BoltzmannLikelihood, ChoiceEvidence, ChoiceModel, DemonstrationEvidence,
                              DemonstrationLikelihood, PairEvidence, PairModel, RankingEvidence, RankingModel,
                              SMCConfig, demonstrations)
from credtorch.belief.evidence import plackett_luce_log_prob
from credtorch.envs.mdp import TabularMDP
from credtorch.errors import CredError
from credtorch.core.types import Trajectory


def weights(n=7, d=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, d, generator=g, dtype=torch.float64) * 0.8


@pytest.mark.parametrize("tau", [1.0, 0.3])
def test_choice_of_two_is_the_pair_bit_for_bit(tau):
    w = weights()
    f = torch.tensor([[1.0, -2.0, 0.5], [0.2, 1.0, -1.5]], dtype=torch.float64)
    pair = BoltzmannLikelihood(tau)
    for choice, answer in ((0, 1.0), (1, -1.0)):
        got = ChoiceEvidence(f, choice, tau).log_likelihood(w)
        want = pair.log_likelihood((f[0] - f[1]).view(1, -1), torch.tensor([answer]), w)
        assert torch.equal(got, want)
        # the general softmax formula agrees with it at K = 2
        general = torch.log_softmax(f @ w.T / tau, dim=0)[choice]
        assert torch.allclose(general, want, atol=1e-13, rtol=0)
    # the query models agree too: ChoiceModel at K = 2 and PairModel
    lp_choice = ChoiceModel(tau).log_probs(f[None], w)
    lp_pair = PairModel(pair).log_probs(f[None], w)
    assert torch.allclose(lp_choice, lp_pair, atol=1e-13, rtol=0)


def test_choice_among_k_is_the_softmax_by_hand():
    w = weights(5, 3)
    f = torch.tensor([[1.0, 0.0, 2.0], [0.0, 1.0, 0.0], [-1.0, 0.5, 0.3], [0.4, 0.4, 0.4]], dtype=torch.float64)
    tau = 0.7
    lp = ChoiceModel(tau).log_probs(f[None], w)[0]  # [N, K]
    for n in range(5):
        r = [math.exp(float(w[n] @ f[k]) / tau) for k in range(4)]
        for k in range(4):
            assert float(lp[n, k].exp()) == pytest.approx(r[k] / sum(r), rel=1e-12)
            assert float(ChoiceEvidence(f, k, tau).log_likelihood(w)[n]) == pytest.approx(math.log(r[k] / sum(r)),
                                                                                          abs=1e-12)


@pytest.mark.parametrize("k", [2, 3, 4])
def test_plackett_luce_by_hand_and_sums_to_one(k):
    w = weights(4, 3, seed=k)
    g = torch.Generator().manual_seed(10 + k)
    f = torch.randn(k, 3, generator=g, dtype=torch.float64)
    tau = 0.5
    total = torch.zeros(4, dtype=torch.float64)
    lp_all = RankingModel(tau).log_probs(f[None], w)[0]  # [N, K!]
    for j, r in enumerate(itertools.permutations(range(k))):
        got = RankingEvidence(f, r, tau).log_likelihood(w)
        for n in range(4):
            u = [float(w[n] @ f[i]) / tau for i in r]
            want = sum(u[i] - math.log(sum(math.exp(x) for x in u[i:])) for i in range(k))
            assert float(got[n]) == pytest.approx(want, abs=1e-12)
        assert torch.allclose(lp_all[:, j], got, atol=1e-13, rtol=0)
        total += got.exp()
    assert torch.allclose(total, torch.ones(4, dtype=torch.float64), atol=1e-12)
    if k == 2:  # a ranking of two is a choice of the first
        assert torch.allclose(RankingEvidence(f, (1, 0), tau).log_likelihood(w),
                              ChoiceEvidence(f, 1, tau).log_likelihood(w), atol=1e-13, rtol=0)


def test_plackett_luce_drops_no_stage():
    u = torch.tensor([[2.0], [1.0], [0.0]], dtype=torch.float64)
    want = (2 - math.log(math.e ** 2 + math.e + 1)) + (1 - math.log(math.e + 1))
    assert float(plackett_luce_log_prob(u)) == pytest.approx(want, abs=1e-14)


def test_weak_pair_is_unchanged():
    lik = BoltzmannLikelihood(0.8, delta=0.4)
    w = weights()
    psi = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    f = torch.stack([psi, torch.zeros(3, dtype=torch.float64)])
    probs = lik.answer_probabilities(psi.view(1, -1), w)[0]  # [N, 3]: +1, -1, 0
    lp = PairModel(lik).log_probs(f[None], w)[0]
    assert torch.allclose(lp.exp(), probs, atol=1e-14, rtol=0)
    for j, a in enumerate((1, -1, 0)):
        assert torch.equal(PairEvidence(psi, a, lik).log_likelihood(w),
                           lik.log_likelihood(psi.view(1, -1), torch.tensor([float(a)]), w))
        assert torch.allclose(PairEvidence(psi, a, lik).log_likelihood(w).exp(), probs[:, j], atol=1e-14, rtol=0)


def test_bad_answers_are_one_line_errors():
    f = torch.zeros(3, 2, dtype=torch.float64)
    for bad in [(0, 0, 1), (0, 1), (0, 1, 3), (0, 1, 2, 2)]:
        with pytest.raises(CredError, match="once"):
            RankingEvidence(f, bad)
    with pytest.raises(CredError, match="K >= 2"):
        ChoiceEvidence(f[:1], 0)
    with pytest.raises(CredError, match="K >= 2"):
        RankingEvidence(f[:1], (0,))
    with pytest.raises(CredError, match="one of the 3"):
        ChoiceEvidence(f, 3)
    with pytest.raises(CredError, match="about equal"):
        PairEvidence(f[0], 0)
    with pytest.raises(CredError):
        ChoiceModel(0.0)
    with pytest.raises(CredError, match="2 trajectories"):
        PairModel().log_probs(torch.zeros(1, 3, 2), torch.zeros(1, 2))


# -- demonstrations ----------------------------------------------------------------------------------

def tiny_mdp(horizon=5):
    """0 -> 1 (f=[1, 0]), 0 -> goal 2 (f=[0, 1]), 0 -> 0 (f=[.5, .5]); 1 -> 0 (f=[0, -1]), 1 -> 2 (f=[1, 1]);
    the goal has a move out (2 -> 0, f=[-1, .3]) that no trajectory takes: a route ends when it enters it."""
    nxt = torch.tensor([[1, 2, 0], [0, 2, 1], [0, 2, 2]])
    valid = torch.tensor([[True, True, True], [True, True, False], [True, False, False]])
    feats = torch.zeros(3, 3, 2, dtype=torch.float64)
    feats[0, 0], feats[0, 1], feats[0, 2] = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), torch.tensor([0.5, 0.5])
    feats[1, 0], feats[1, 1] = torch.tensor([0.0, -1.0]), torch.tensor([1.0, 1.0])
    feats[2, 0] = torch.tensor([-1.0, 0.3])
    return TabularMDP("tiny", nxt, feats, valid, 0, 2, ("x", "y"), ["s0", "s1", "goal"], horizon=horizon)


def all_trajectories(mdp, T):
    """Every valid action sequence from the start that enters the goal within T moves (brute force)."""
    out = []

    def walk(states, actions, phi):
        s = states[-1]
        if s == mdp.goal:
            out.append(Trajectory(tuple(states), tuple(actions), phi, True))
            return
        if len(actions) == T:
            return
        for a in range(mdp.num_actions):
            if bool(mdp.valid[s, a]):
                walk(states + [int(mdp.next_state[s, a])], actions + [a], phi + mdp.features[s, a])

    walk([mdp.start], [], torch.zeros(mdp.feature_dim, dtype=torch.float64))
    return out


@pytest.mark.parametrize("T,tau", [(1, 1.0), (2, 1.0), (5, 1.0), (6, 0.4)])
def test_log_partition_is_the_sum_over_every_trajectory(T, tau):
    mdp = tiny_mdp(horizon=max(T, 1))
    lik = DemonstrationLikelihood(mdp, tau, horizon=T)
    trajs = all_trajectories(mdp, T)
    w = torch.cat([weights(6, 2, seed=3), torch.tensor([[0.0, 0.0], [0.9, -0.1]], dtype=torch.float64)])
    phis = torch.stack([t.features for t in trajs])  # [M, 2]
    brute = torch.logsumexp(phis @ w.T / tau, dim=0)
    assert torch.allclose(lik.log_partition(w), brute, atol=1e-12, rtol=0)
    # at w = 0 every trajectory counts once: Z = the number of trajectories
    assert float(lik.log_partition(torch.zeros(1, 2, dtype=torch.float64))) == pytest.approx(math.log(len(trajs)))
    total = sum(DemonstrationEvidence(t, lik).log_likelihood(w).exp() for t in trajs)
    assert torch.allclose(total, torch.ones(w.shape[0], dtype=torch.float64), atol=1e-12)
    # several demonstrations at once: the sum of their log-likelihoods (one log Z each)
    both = lik.log_likelihood(phis[:2], w)
    assert torch.allclose(both, sum(DemonstrationEvidence(t, lik).log_likelihood(w) for t in trajs[:2]),
                          atol=1e-12, rtol=0)


def test_demonstrations_outside_the_set_are_refused():
    mdp = tiny_mdp()
    lik = DemonstrationLikelihood(mdp, horizon=3)
    z = torch.zeros(2, dtype=torch.float64)
    with pytest.raises(CredError, match="starts at the start"):
        DemonstrationEvidence(Trajectory((1, 2), (1,), z, True), lik)
    with pytest.raises(CredError, match="ends at the goal"):
        DemonstrationEvidence(Trajectory((0, 1), (0,), z, False), lik)
    with pytest.raises(CredError, match="1..3 moves"):
        DemonstrationEvidence(Trajectory((0, 0, 0, 0, 2), (2, 2, 2, 1), z, True), lik)
    with pytest.raises(CredError, match="not a move"):
        DemonstrationEvidence(Trajectory((0, 1, 2), (0, 0), z, True), lik)
    with pytest.raises(CredError, match="goes on"):
        DemonstrationEvidence(Trajectory((0, 2, 0, 2), (1, 0, 1), z, True), lik)
    with pytest.raises(CredError, match="sum of its moves"):
        DemonstrationEvidence(Trajectory((0, 2), (1,), torch.tensor([5.0, 5.0]), True), lik)
    ok = DemonstrationEvidence(Trajectory((0, 1, 2), (0, 1), torch.tensor([2.0, 1.0]), True), lik)
    assert ok.phi.tolist() == [2.0, 1.0]


def test_log_partition_batched_on_a_real_map():
    from credtorch.envs import load_mdp
    from credtorch.planning import ValueIteration, rollout

    mdp = load_mdp("street_3x3")
    lik = DemonstrationLikelihood(mdp, horizon=6)
    w = weights(4, mdp.feature_dim, seed=5) * 0.3
    one_by_one = torch.stack([lik.log_partition(w[i:i + 1])[0] for i in range(4)])
    assert torch.allclose(lik.log_partition(w), one_by_one, atol=1e-12, rtol=0)
    ro = rollout(ValueIteration().plan(mdp, w[:1]))
    traj = ro.trajectory(0, 0)
    if len(traj.actions) <= 6:
        ll = DemonstrationEvidence(traj, lik).log_likelihood(w)
        assert bool((ll < 0).all())


# -- the belief observes every type ----------------------------------------------------------------

def grid_moments(log_lik, k=401):
    axis = torch.linspace(-1, 1, k, dtype=torch.float64)
    pts = torch.cartesian_prod(axis, axis)
    pts = pts[pts.norm(dim=1) <= 1]
    p = torch.softmax(log_lik(pts), 0)
    mean = (p[:, None] * pts).sum(0)
    cov = ((pts - mean).T * p) @ (pts - mean)
    return mean, cov


def mixed_evidence():
    mdp = tiny_mdp(horizon=4)
    f3 = torch.tensor([[1.0, 0.5], [-0.5, 1.0], [0.0, -1.0]], dtype=torch.float64)
    f4 = torch.tensor([[2.0, 0.0], [0.0, 2.0], [-1.0, -1.0], [1.0, -1.0]], dtype=torch.float64)
    demo = Trajectory((0, 1, 2), (0, 1), torch.tensor([2.0, 1.0]), True)
    return [ChoiceEvidence(f3, 0), RankingEvidence(f4, (0, 3, 1, 2), 0.7), *demonstrations([demo], mdp),
            PairEvidence(torch.tensor([1.0, -1.5], dtype=torch.float64), -1)]


@pytest.mark.parametrize("sampler", [None, SMCConfig()])
def test_belief_of_mixed_evidence_matches_the_grid_posterior(sampler):
    items = mixed_evidence()
    g = torch.Generator().manual_seed(0)
    belief = Belief.prior(2, g, sampler=sampler)
    for item in items:  # one at a time, as they come
        belief = belief.observe(item, g)
    belief = belief.update(torch.tensor([0.5, 1.0], dtype=torch.float64), 1, g)  # a pair through the old path
    assert len(belief.evidence) == 4 and belief.num_answers == 1
    kinds = [r["kind"] for r in belief.record()]
    assert kinds == ["pair", "choice", "ranking", "demonstration", "pair"]
    lik = BoltzmannLikelihood()
    psi, ans = torch.tensor([[0.5, 1.0]], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64)
    mean, cov = grid_moments(lambda w: sum(i.log_likelihood(w) for i in items) + lik.log_likelihood(psi, ans, w))
    s = belief.samples
    assert torch.allclose(s.mean(0), mean, atol=0.02)
    assert torch.allclose(torch.cov(s.T), cov, atol=0.01)


def test_log_posterior_sums_every_item():
    items = mixed_evidence()
    g = torch.Generator().manual_seed(1)
    belief = Belief.prior(2, g, num_samples=100).update(torch.tensor([0.5, 1.0]), -1, g).observe(items, g)
    w = weights(9, 2, seed=9) * 0.5
    w = w[w.norm(dim=1) <= 1]
    want = BoltzmannLikelihood().log_likelihood(torch.tensor([[0.5, 1.0]], dtype=torch.float64),
                                                torch.tensor([-1.0], dtype=torch.float64), w)
    want = want + sum(i.log_likelihood(w) for i in items)
    assert torch.allclose(belief.log_posterior(w), want, atol=1e-12, rtol=0)
    with pytest.raises(CredError, match="log_likelihood"):
        belief.observe("not evidence", g)


def test_demonstrations_start_a_belief():
    """Two demonstrations before any query move the belief towards what they show."""
    mdp = tiny_mdp(horizon=4)
    demo = Trajectory((0, 1, 2), (0, 1), torch.tensor([2.0, 1.0]), True)  # x-heavy
    g = torch.Generator().manual_seed(2)
    items = demonstrations([demo, demo], mdp)
    belief = Belief.prior(2, g).observe(items, g)
    mean, _ = grid_moments(lambda w: sum(i.log_likelihood(w) for i in items))
    assert float(mean[0]) > 0.1 and float(belief.mean()[0]) > 0.1
    assert torch.allclose(belief.mean(), mean, atol=0.02)


@pytest.mark.parametrize("sampler", ["am", "smc"])
def test_strong_demonstrations_reach_the_grid_posterior_under_both_samplers(sampler):
    """Forty demonstrations at a low temperature put the posterior far from the prior's samples; each
    sampler's belief after them has the grid posterior's mean and spread (adaptive Metropolis through its
    tempered-SMC start, SMC by its stages)."""
    from credtorch.belief import prior_for

    mdp = tiny_mdp(horizon=4)
    demo = Trajectory((0, 1, 2), (0, 1), torch.tensor([2.0, 1.0]), True)
    items = demonstrations([demo] * 40, mdp, temperature=0.2)
    g = torch.Generator().manual_seed(4)
    belief = prior_for(sampler, 2, g).observe(items, g)
    mean, cov = grid_moments(lambda w: sum(i.log_likelihood(w) for i in items))
    sd = cov.diagonal().sqrt()
    assert bool(((belief.mean() - mean).abs() < 0.15 * sd).all()), (belief.mean(), mean, sd)
    assert bool(((belief.std() - sd).abs() < 0.15 * sd).all()), (belief.std(), sd)


@pytest.mark.parametrize("T,tau", [(4, 1.0), (6, 0.5)])
def test_sampled_demonstrations_have_the_exact_boltzmann_frequencies(T, tau):
    """Sampling from P(xi | w) against every trajectory's exact probability (brute force over the set)."""
    from collections import Counter

    mdp = tiny_mdp(horizon=T)
    lik = DemonstrationLikelihood(mdp, tau)
    w = torch.tensor([0.6, -0.4], dtype=torch.float64)
    every = all_trajectories(mdp, T)
    exact = {(t.states, t.actions): float(lik.log_likelihood(t.features.view(1, -1), w.view(1, -1))[0].exp())
             for t in every}
    assert sum(exact.values()) == pytest.approx(1.0, abs=1e-12)
    n = 20_000
    drawn = lik.sample(w, n, torch.Generator().manual_seed(0))
    counts = Counter((t.states, t.actions) for t in drawn)
    assert set(counts) <= set(exact)
    for key, p in exact.items():
        se = (p * (1 - p) / n) ** 0.5
        assert abs(counts[key] / n - p) < 5 * se + 1e-9, (key, counts[key] / n, p)
    for t in drawn[:50]:  # each is a demonstration of the set, its features the sum of its moves'
        assert torch.allclose(lik.features_of(t), t.features)
    same = lik.sample(w, 30, torch.Generator().manual_seed(1))
    assert [t.actions for t in same] == [t.actions for t in lik.sample(w, 30, torch.Generator().manual_seed(1))]
