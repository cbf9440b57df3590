"""Tests that catch wrong formulas.

Each test checks a documented formula against a value computed another way: by hand on a tiny case, by
brute force, or from a known bound. Each was written to kill a deliberate mistake that the rest of the
suite let through; ``python -m evaluate.mutation`` applies those mistakes one at a time and records which
test kills each.
"""

import math

import numpy as np
import pytest
import torch

from credtorch.belief import Belief, BoltzmannLikelihood, sample_unit_ball
from credtorch.core.metrics import policy_metrics
from credtorch.core.types import Query, Trajectory
from credtorch.envs import GridWorld, load_mdp
from credtorch.envs.mdp import DISCOUNT, ROUTE_COST_DELTA
from credtorch.planning import ValueIteration, rollout
from credtorch.queries import information_gain
from tests.conftest import ball_weights

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


# -- the three policy metrics on a map small enough to solve by hand --------------------------------------
def two_by_two() -> GridWorld:
    """Start (0, 0), goal (1, 1). Two simple routes: right over brick then down onto sand (states 0, 1, 3),
    or down onto grass then right onto sand (states 0, 2, 3)."""
    return GridWorld("two_by_two", np.array([[0, 0], [3, 2]]), (0, 0), (1, 1))


W_TRUE = torch.tensor([0.5, 0.0, 0.2, -0.5], dtype=torch.float64)  # likes brick, dislikes grass
W_EST = torch.tensor([-0.5, 0.0, 0.2, 0.5], dtype=torch.float64)  # likes grass: takes the other route


def test_metrics_by_hand_route_cost():
    """route-cost: each move costs kappa = 1.05 (one-hot features). The truth goes over brick:
    R_gt = 0.5 + 0.2 - 2 kappa = -1.4; the estimate over grass: R_est = -0.5 + 0.2 - 2 kappa = -2.4.
    reward difference = 100 (R_est - R_gt) / |R_gt| = -100 / 1.4; Jaccard {0,1,3} vs {0,2,3} = 2 / 4;
    policy accuracy: wrong at the start only (states 1 and 2 step straight onto the goal) = 2 / 3."""
    mdp = two_by_two().to_mdp()
    kappa = 1.0 + ROUTE_COST_DELTA
    r_gt, r_est = 0.5 + 0.2 - 2 * kappa, -0.5 + 0.2 - 2 * kappa
    m = policy_metrics(mdp, W_TRUE, W_EST.view(1, -1))
    assert m.reward_difference_pct == pytest.approx(100 * (r_est - r_gt) / abs(r_gt), abs=1e-9)
    assert m.reward_difference_pct == pytest.approx(-100 / 1.4, abs=1e-9)
    assert m.jaccard == pytest.approx(0.5, abs=1e-12)
    assert m.policy_accuracy == pytest.approx(2 / 3, abs=1e-12)


def test_metrics_by_hand_discounted():
    """discounted: no move cost, the second move's reward is discounted by gamma:
    R_gt = 0.5 + gamma 0.2, R_est = -0.5 + gamma 0.2; their difference is -1."""
    mdp = two_by_two().to_mdp().with_model("discounted")
    g = DISCOUNT
    r_gt, r_est = 0.5 + g * 0.2, -0.5 + g * 0.2
    m = policy_metrics(mdp, W_TRUE, W_EST.view(1, -1))
    assert m.reward_difference_pct == pytest.approx(100 * (r_est - r_gt) / abs(r_gt), abs=1e-9)
    assert m.jaccard == pytest.approx(0.5, abs=1e-12)
    # a belief of the truth and of the estimate: the mean of the per-sample values
    m2 = policy_metrics(mdp, W_TRUE, torch.stack([W_TRUE, W_EST]))
    assert m2.jaccard == pytest.approx(0.75, abs=1e-12)
    assert m2.reward_difference_pct == pytest.approx(50 * (r_est - r_gt) / abs(r_gt), abs=1e-9)


def test_reward_difference_and_jaccard_match_the_routes_on_a_real_map():
    """On a bundled map: recompute R and the visited sets from the rolled-out routes themselves (their
    moves' true rewards minus move costs; the set of their states)."""
    mdp = load_mdp("arid_highlands")
    w = torch.tensor([-0.6, 0.1, -0.2, 0.4], dtype=torch.float64)
    est = ball_weights(6, 4, seed=21)
    m = policy_metrics(mdp, w, est, num_samples=6)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, torch.cat([w.view(1, -1), est])))

    def route(b):
        n = int(ro.length[0, b])
        return ro.states[0, b, : n + 1].tolist(), ro.actions[0, b, :n].tolist()

    def true_return(b):
        states, actions = route(b)
        return sum(float(mdp.features[s, a] @ w) - float(mdp.move_cost[s, a]) for s, a in zip(states, actions))

    r_gt, v_gt = true_return(0), set(route(0)[0])
    assert r_gt < 0  # route-cost: every move costs more than any weight can repay
    for b in range(1, 7):
        v = set(route(b)[0])
        assert float(m.per_sample["jaccard"][b - 1]) == pytest.approx(len(v & v_gt) / len(v | v_gt), abs=1e-12)
        expected = 100 * (true_return(b) - r_gt) / abs(r_gt)
        assert float(m.per_sample["reward_difference_pct"][b - 1]) == pytest.approx(expected, abs=1e-9)
    assert float(m.per_sample["jaccard"].min()) < 1.0  # the check was not vacuous


# -- policy accuracy at the full horizon, by brute force over routes ---------------------------------------
def brute_force_q(mdp, w: np.ndarray) -> np.ndarray:
    """``Q_T(s, a)``: the best return of a goal-reaching route that starts in ``s`` with ``a`` and takes at
    most ``T`` (the horizon) moves, goal reward included (``gamma^(n-1) B``), by enumerating every route.
    ``-inf`` for invalid actions. Shape ``[S, A]``."""
    nxt, val = mdp.next_state.tolist(), mdp.valid.tolist()
    r = (mdp.features.numpy() @ w - mdp.move_cost.numpy()).tolist()
    gamma, B, T = mdp.model.discount, mdp.goal_bonus, mdp.horizon
    S, A = mdp.num_states, mdp.num_actions

    def best(s, t, ret):  # best return from state s after t moves with return ret so far
        out = -math.inf
        for a in range(A):
            if val[s][a]:
                s2, ret2 = nxt[s][a], ret + gamma ** t * r[s][a]
                if s2 == mdp.goal:
                    out = max(out, ret2 + gamma ** t * B)
                elif t + 1 < T:
                    out = max(out, best(s2, t + 1, ret2))
        return out

    q = np.full((S, A), -math.inf)
    for s in range(S):
        if s == mdp.goal:
            continue
        for a in range(A):
            if val[s][a]:
                s2 = nxt[s][a]
                q[s, a] = r[s][a] + B if s2 == mdp.goal else (r[s][a] + gamma * best(s2, 0, 0.0) if T > 1 else -math.inf)
    return q


@pytest.mark.parametrize("model", ["undiscounted", "discounted"])
def test_policy_accuracy_is_judged_at_the_full_horizon(tiny_grid, model):
    """Under a finite horizon the optimal action depends on the moves left; the metric is defined with the
    full horizon ``T`` left (``argmax_a Q_T``). Recomputed by enumerating every route of the tiny grid."""
    mdp = tiny_grid.to_mdp().with_model(model)
    w = torch.tensor([0.3, -0.5, 0.6, -0.2], dtype=torch.float64)
    est = torch.cat([ball_weights(5, 4, seed=31), torch.tensor([[0.9, 0.0, -0.1, 0.3]], dtype=torch.float64)])
    m = policy_metrics(mdp, w, est, num_samples=len(est))
    tol = 1e-9 * mdp.goal_bonus
    q_true = brute_force_q(mdp, w.numpy())
    states = [s for s in range(mdp.num_states) if s != mdp.goal]
    for b in range(len(est)):
        q_est = brute_force_q(mdp, est[b].numpy())
        right = 0
        for s in states:
            a_est = int(np.argmax(q_est[s] >= q_est[s].max() - tol))  # lowest index within the tolerance
            right += q_true[s, a_est] >= q_true[s].max() - tol
        assert float(m.per_sample["policy_accuracy"][b]) == pytest.approx(right / len(states), abs=1e-12), b
    assert float(m.per_sample["policy_accuracy"].min()) < 1.0  # not vacuous


# -- MBP: the mean-belief policy with epsilon-greedy exploration ---------------------------------------------
def test_mbp_explores_with_probability_epsilon(monkeypatch):
    """Every step of every MBP rollout takes the mean policy's action with probability
    ``1 - eps + eps / (valid actions)``: a uniformly random valid action replaces it with probability eps."""
    import credtorch.queries.mean_belief_policy as mbp_mod
    from credtorch.queries.mean_belief_policy import MeanBeliefPolicy

    captured = {}
    original = mbp_mod.best_pairs_of_rollouts

    def spy(ro, belief, info):
        captured["ro"] = ro
        return original(ro, belief, info)

    monkeypatch.setattr(mbp_mod, "best_pairs_of_rollouts", spy)
    g = torch.Generator().manual_seed(3)
    mdp = load_mdp("coastal_village")
    belief = Belief.prior(4, g)
    gen = MeanBeliefPolicy()
    eps = gen.config.epsilon
    assert eps == 0.25  # the paper's value
    q = gen.propose(belief, mdp, g)
    ro = captured["ro"]
    assert ro.actions.shape[1] == gen.config.num_rollouts
    greedy = ValueIteration().plan(mdp, belief.mean().view(1, -1))
    match = expected = n = 0
    for b in range(ro.actions.shape[1]):
        for t in range(int(ro.length[0, b])):
            s, a = int(ro.states[0, b, t]), int(ro.actions[0, b, t])
            assert bool(mdp.valid[s, a])
            ga = int(greedy.act(torch.tensor([[s]]), torch.tensor([mdp.horizon - t]))[0, 0])
            match += a == ga
            expected += 1 - eps + eps / int(mdp.valid[s].sum())
            n += 1
    assert n > 200
    assert match / n == pytest.approx(expected / n, abs=0.05)  # ~0.82 here; 1.0 without exploration
    assert q.info_gain > 0 and not torch.equal(q.a.features, q.b.features)


# -- the likelihood ---------------------------------------------------------------------------------------------
def test_likelihood_temperature_by_hand():
    """P(A | w) = exp(R(A)/tau) / (exp(R(A)/tau) + exp(R(B)/tau)), P(B | w) its complement."""
    w = torch.tensor([[0.3, -0.2], [-0.7, 0.1]], dtype=torch.float64)
    phi_a, phi_b = torch.tensor([2.0, 1.0]), torch.tensor([1.0, 3.0])
    psi = (phi_a - phi_b).double().view(1, -1)
    for tau in (0.5, 2.0):
        lik = BoltzmannLikelihood(tau)
        for n in range(2):
            ra, rb = float(w[n] @ phi_a.double()), float(w[n] @ phi_b.double())
            p = math.exp(ra / tau) / (math.exp(ra / tau) + math.exp(rb / tau))
            assert float(lik.prob_prefer_a(psi, w)[0, n]) == pytest.approx(p, abs=1e-12)
            ll = lik.log_likelihood(psi.repeat(2, 1), torch.tensor([1.0, -1.0]), w)[n]
            assert float(ll) == pytest.approx(math.log(p) + math.log(1 - p), abs=1e-12)


def test_simulated_user_prefers_the_better_trajectory():
    """A user whose weights make A much better answers +1 with probability sigmoid(w . psi) ~ 0.95."""
    from credtorch.core.users import SimulatedUser

    mdp = two_by_two().to_mdp()
    f_a, f_b = torch.tensor([3.0, 0, 0, 0], dtype=torch.float64), torch.zeros(4, dtype=torch.float64)
    q = Query(Trajectory((0,), (), f_a, False, mdp), Trajectory((0,), (), f_b, False, mdp), mdp)
    w = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    user = SimulatedUser(w, torch.Generator().manual_seed(0))
    freq = np.mean([user.answer(q).value == 1 for _ in range(4000)])
    assert freq == pytest.approx(1 / (1 + math.exp(-3.0)), abs=0.02)
    # at temperature 3 the same user is much noisier: sigmoid(1)
    noisy = SimulatedUser(w, torch.Generator().manual_seed(1), BoltzmannLikelihood(3.0))
    freq = np.mean([noisy.answer(q).value == 1 for _ in range(4000)])
    assert freq == pytest.approx(1 / (1 + math.exp(-1.0)), abs=0.03)


def test_ground_truth_users_are_k_means_centres():
    """Lloyd's fixed point: each centre is the mean of the candidate weights nearest to it, the candidates
    being ``num_candidates`` uniform draws from the unit ball (so the centres are spread through the ball,
    not concentrated on a few candidates)."""
    from credtorch.core.users import ground_truth_weights

    gt = ground_truth_weights(3, num_users=5, num_candidates=400, seed=2)
    pts = sample_unit_ball(400, 3, torch.Generator().manual_seed(2))
    nearest = torch.cdist(pts, gt).argmin(1)
    assert set(nearest.tolist()) == set(range(5))  # every centre has a cell
    for k in range(5):
        assert torch.allclose(gt[k], pts[nearest == k].mean(0), atol=1e-4), k
    # the within-cluster sum of squares is far below that of the first candidates used as centres
    wcss = lambda c: float(torch.cdist(pts, c).min(1).values.pow(2).sum())  # noqa: E731
    assert wcss(gt) < wcss(pts[:5])
    # sorted by the first coordinate (ties: the next)
    assert gt[:, 0].tolist() == sorted(gt[:, 0].tolist())


# -- information gain ----------------------------------------------------------------------------------------
def test_information_gain_by_hand():
    """Two equally weighted samples with answer probabilities p1, p2:
    I = h((p1 + p2) / 2) - (h(p1) + h(p2)) / 2 (binary entropy h, nats)."""
    h = lambda p: -p * math.log(p) - (1 - p) * math.log(1 - p)  # noqa: E731
    samples = torch.tensor([[0.8, 0.1], [-0.4, 0.5]], dtype=torch.float64)
    psi = torch.tensor([[1.5, -0.5], [0.2, 2.0]], dtype=torch.float64)
    for tau in (1.0, 0.5):
        ig = information_gain(psi, samples, BoltzmannLikelihood(tau))
        for q in range(2):
            p1, p2 = (1 / (1 + math.exp(-float(samples[n] @ psi[q]) / tau)) for n in range(2))
            assert float(ig[q]) == pytest.approx(h((p1 + p2) / 2) - (h(p1) + h(p2)) / 2, abs=1e-12)
    # a belief of one point learns nothing; two opposite points told apart for sure learn one bit
    assert float(information_gain(psi[:1], samples[:1])) == pytest.approx(0.0, abs=1e-12)
    far = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=torch.float64)
    assert float(information_gain(torch.tensor([[200.0, 0.0]]), far)) == pytest.approx(math.log(2), abs=1e-9)


# -- counterfactual selection ------------------------------------------------------------------------------
def test_counterfactual_weights_cover_every_direction_of_the_belief():
    """A belief split evenly among four directions (e1, -e1, e2, -e2, slightly jittered): the M = 4 most
    diverse of N = 100 draws (Algorithm 1, step 2) hold one of each; any 4 draws would rarely."""
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig

    g = torch.Generator().manual_seed(0)
    dirs = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], dtype=torch.float64)
    samples = 0.8 * dirs.repeat(250, 1) + 0.01 * torch.randn(1000, 2, generator=g, dtype=torch.float64)
    belief = Belief(samples, torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, dtype=torch.float64))
    cr = Counterfactual(CounterfactualConfig(num_samples=100, num_diverse=4))
    for seed in range(5):
        w = cr.counterfactual_weights(belief, torch.Generator().manual_seed(seed))
        assert w.shape == (4, 2)
        assert sorted(int((dirs @ x).argmax()) for x in w) == [0, 1, 2, 3], seed
        # each is one of the belief's samples
        assert all(bool((samples == x).all(1).any()) for x in w)


def test_batched_queries_are_each_environments_own_best_pair():
    """CR in two environments at once: each query is the float64-best pair of that environment's own
    rollouts (every pair scored one at a time)."""
    from credtorch.envs.mdp import MDPBatch
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig

    g = torch.Generator().manual_seed(8)
    belief = Belief.prior(4, g)
    mdps = [load_mdp("arid_highlands"), load_mdp("forest_desert")]
    cr = Counterfactual(CounterfactualConfig(num_samples=50, num_diverse=8))
    qs = cr.propose_batch(belief, MDPBatch.of(mdps), torch.Generator().manual_seed(9))
    w = cr.counterfactual_weights(belief, torch.Generator().manual_seed(9))
    samples = belief.samples[torch.linspace(0, belief.samples.shape[0] - 1, 5000).round().long()]
    for e, m in enumerate(mdps):
        feats = rollout(ValueIteration().plan(m, w)).features[0]
        gains = {(i, j): float(information_gain((feats[i] - feats[j]).view(1, -1), samples))
                 for i in range(8) for j in range(i + 1, 8)}
        best = max(gains.values())
        first = next(k for k, v in gains.items() if v >= best - 1e-10)
        assert qs[e].info_gain == pytest.approx(best, abs=1e-12)
        assert torch.equal(qs[e].psi, feats[first[0]] - feats[first[1]])
        assert qs[e].env is m


# -- environment design ------------------------------------------------------------------------------------
class _Recording:
    """Wraps a query generator and keeps, for each call, the generator state it started from and the
    environments it was shown."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []
        self.name = inner.name

    def propose_batch(self, belief, batch, rng):
        self.calls.append((rng.get_state(), list(batch.mdps)))
        return self.inner.propose_batch(belief, batch, rng)


def test_environment_design_gains_recomputed_independently():
    """Replaces the check ``q.info_gain == max(ed.last_trace)`` (true by construction). Every evaluated
    environment is rebuilt from its street parameters; CR's information gain in it is recomputed from the
    belief by scoring every pair of the counterfactual routes one at a time (float64). The trace must hold
    those gains, and the designed query must be the best of them: at least as informative as every Sobol
    initial environment, and asked in the environment that achieved it."""
    from credtorch.envs import StreetGrid
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig
    from credtorch.envs.design_space import StreetDesignSpace
    from credtorch.queries.design import EnvironmentDesign, EnvironmentDesignConfig

    g = torch.Generator().manual_seed(4)
    belief = Belief.prior(3, g)
    belief = belief.update(torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64), 1, g)
    cfg = EnvironmentDesignConfig(num_initial=4, bo_iterations=2)
    inner = Counterfactual(CounterfactualConfig(num_samples=50, num_diverse=8))
    rec = _Recording(inner)
    ed = EnvironmentDesign(rec, StreetDesignSpace(), cfg)
    q = ed.propose(belief, load_mdp("street_3x3"), g)
    lo, hi = (b.numpy() for b in StreetDesignSpace().bounds)
    samples = belief.samples[torch.linspace(0, belief.samples.shape[0] - 1, 5000).round().long()]
    gains, params = [], []
    for state, envs in rec.calls:
        w = inner.counterfactual_weights(belief, torch.Generator().set_state(state))
        for env in envs:
            p = np.asarray(env.meta["street_params"])
            assert ((p >= lo - 1e-9) & (p <= hi + 1e-9)).all()
            mdp = StreetGrid("rebuilt", p).to_mdp()
            feats = rollout(ValueIteration().plan(mdp, w)).features[0]
            pair_gains = [float(information_gain((feats[i] - feats[j]).view(1, -1), samples))
                          for i in range(8) for j in range(i + 1, 8)]
            gains.append(max(pair_gains))
            params.append(p)
    assert len(gains) == len(ed.last_trace) == 6
    assert np.allclose(gains, ed.last_trace, atol=1e-9)
    best = int(np.argmax(np.asarray(gains) >= max(gains) - 1e-10))
    assert q.info_gain == pytest.approx(max(gains), abs=1e-9)
    assert all(q.info_gain >= x - 1e-9 for x in gains[: cfg.num_initial])  # every Sobol initial point
    assert np.allclose(q.env.meta["street_params"], params[best], atol=0)
    assert max(gains) - min(gains) > 1e-6  # the environments really differ in gain
    # the designed parameters span the box: the Sobol points are spread over it, not over part of it
    P = np.stack(params[: cfg.num_initial])
    assert ((P - lo) / (hi - lo)).max() > 0.7 and ((P - lo) / (hi - lo)).min() < 0.3


# -- the planning model ------------------------------------------------------------------------------------
def test_goal_rewards_by_hand(tiny_grid):
    """The tiny grid: one-hot features (c_max = 1), goal eccentricity e = 4."""
    base = tiny_grid.to_mdp()
    kappa = 1.0 + ROUTE_COST_DELTA
    assert base.goal_bonus == pytest.approx((kappa + 1) * 1.0 * 4 + 1)
    assert torch.allclose(base.move_cost[base.valid], torch.full((int(base.valid.sum()),), kappa,
                                                                  dtype=torch.float64))
    disc = base.with_model("discounted")
    T = 8
    assert disc.horizon == T and float(disc.move_cost.abs().max()) == 0.0
    assert disc.goal_bonus == pytest.approx(2 * 1.0 / ((1 - DISCOUNT) * DISCOUNT ** T) + 1)
    und = base.with_model("undiscounted")
    assert und.horizon == T and und.goal_bonus == pytest.approx(2 * T * 1.0 + 1)


def test_discounted_returns_by_hand():
    """A 1 x 4 corridor, moves onto brick, gravel, sand (the goal): return = w0 + gamma w1 + gamma^2 w2
    (+ gamma^2 B for entering the goal), the rollout's return without the goal reward = the first part."""
    from credtorch.planning.base import route_returns

    mdp = GridWorld("corridor", np.array([[3, 0, 1, 2]]), (0, 0), (0, 3)).to_mdp().with_model("discounted")
    w = torch.tensor([[-0.3, 0.4, -0.2, 0.0]], dtype=torch.float64)
    policy = ValueIteration(torch.float64).plan(mdp, w)
    ro = rollout(policy)
    g = DISCOUNT
    assert ro.states[0, 0, :4].tolist() == [0, 1, 2, 3]
    expected = -0.3 + g * 0.4 + g ** 2 * -0.2
    assert float(route_returns(ro, w[0])[0, 0]) == pytest.approx(expected, abs=1e-12)
    assert float(policy.optimal_return()[0, 0]) == pytest.approx(expected + g ** 2 * mdp.goal_bonus, abs=1e-9)
