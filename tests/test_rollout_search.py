"""The search in a copied simulator (credtorch.planning.rollout_search) and the labels built from its plans
(credtorch.nn.rollout_labels): against brute force over every action sequence, and against MO-Gymnasium's
own mountain car."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from credtorch.nn.rollout_labels import plan_labels
from credtorch.planning.rollout_search import RolloutPlan, replay, search


@dataclass(eq=False)
class Ridge:
    """A toy copyable environment: a point on ``[-3, 3]`` with a velocity, actions ``-1 / 0 / +1`` push;
    rewards ``(-1 a move, -|push|, +1 on reaching x >= 2.5)`` and the episode ends there. Its dynamics are
    nonlinear (a dip at 0), so sequences rarely merge."""

    steps: int = 0

    def __post_init__(self):
        self.num_actions, self.reward_dim = 3, 3
        self.key_low, self.key_high = np.array([-3.0, -2.0]), np.array([3.0, 2.0])

    def reset(self):
        s = np.array([-0.4, 0.0])
        return s.copy(), s.copy()

    def step(self, states, actions):
        x, v = states[:, 0], states[:, 1]
        a = np.asarray(actions) - 1
        v = np.clip(v + 0.3 * a - 0.2 * np.sin(2 * x), -2, 2)
        x = np.clip(x + v, -3, 3)
        term = x >= 2.5
        r = np.stack([-np.ones(len(a)), -np.abs(a).astype(float), term.astype(float)], 1)
        self.steps += len(a)
        s = np.stack([x, v], 1)
        return s, s.copy(), r, term


def brute_force(sim, w, horizon):
    """max over every action sequence of ``horizon`` moves (an episode stops where it terminates)."""
    best = -np.inf
    for seq in itertools.product(range(sim.num_actions), repeat=horizon):
        _, _, R, _ = replay(sim, seq)
        best = max(best, float(R.sum(0) @ w))
    return best


@pytest.mark.parametrize("w", [(1.0, 0.0, 0.0), (0.2, 0.3, 0.5), (0.05, 0.05, 0.9), (0.0, 1.0, 0.0)])
def test_search_without_merging_is_brute_force(w):
    """A grid so fine that no two states share a cell: the search is exhaustive, its best w . Phi is brute
    force's, and its plan replays to the features it reports."""
    sim, w = Ridge(), np.asarray(w)
    plan = search(sim, w, horizon=6, resolution=10**6)
    assert float(np.dot(plan.phi, w)) == pytest.approx(brute_force(sim, w, 6), abs=1e-12)
    _, _, R, term = replay(sim, plan.actions)
    np.testing.assert_allclose(R.sum(0), plan.phi, atol=1e-12)
    assert term == plan.terminated


def test_a_coarse_grid_never_beats_brute_force_and_a_finer_one_is_no_worse_here():
    sim, w = Ridge(), np.array([0.3, 0.1, 0.6])
    exact = brute_force(sim, w, 6)
    scores = [float(np.dot(search(sim, w, 6, res).phi, w)) for res in (2, 8, 64, 10**6)]
    assert all(s <= exact + 1e-12 for s in scores)
    assert scores[-1] == pytest.approx(exact)
    assert scores[0] < exact  # merging loses something on this map: the test can tell


def test_labels_follow_the_best_plan_for_each_weight():
    """Following the labelled move from the reset state reproduces, for every weight, the best of the plans
    the labels were built from (states shared by plans pick the better remainder)."""
    sim = Ridge()
    W = np.array([[1.0, 0.0, 0.0], [0.1, 0.1, 0.8], [0.4, 0.5, 0.1], [0.05, 0.9, 0.05]])
    plans = [search(sim, w, 6, 10**6) for w in W]
    data = plan_labels(sim, plans)
    index = {k: i for i, k in enumerate(data.keys)}
    rng = np.random.default_rng(0)
    for w in np.concatenate([W, rng.dirichlet(np.ones(3), 20)]):
        state, _ = sim.reset()
        total = np.zeros(3)
        for _ in range(6):
            i = index.get(state.tobytes())
            if i is None:
                break
            a, _ = data.labels(torch.tensor([i]), torch.tensor(w[None]))
            s, _, r, term = sim.step(state[None], np.array([int(a[0])]))
            total += r[0]
            state = s[0]
            if term[0]:
                break
        assert float(total @ w) == pytest.approx(max(float(np.dot(p.phi, w)) for p in plans), abs=1e-12)


def test_labels_of_a_shared_state_hold_every_plan_through_it():
    sim = Ridge()
    a = RolloutPlan((2, 2, 1), tuple(replay(sim, (2, 2, 1))[2].sum(0)), False)
    b = RolloutPlan((2, 0, 0), tuple(replay(sim, (2, 0, 0))[2].sum(0)), False)
    data = plan_labels(sim, [a, b])
    # s0 and s1 (after the shared first move) are shared; s1, where the plans part, is the one branch state
    # and comes first (the core); then s0 and each plan's third state in the order first passed
    assert len(data) == 4 and data.core == 1
    assert data.keys[1] == sim.reset()[0].tobytes()
    assert sorted(data.first[0][data.first[0] >= 0].tolist()) == [0, 2]  # they part at s1
    assert sorted(data.first[1][data.first[1] >= 0].tolist()) == [2, 2]  # both plans' remainders from s0
    assert (data.first[2] >= 0).sum() == 1 and (data.first[3] >= 0).sum() == 1
    np.testing.assert_allclose(data.phi[1][0].numpy(), a.phi)  # the whole plan's features from s0


mo_gymnasium = pytest.importorskip("mo_gymnasium")


def test_the_array_mountain_car_is_mo_gymnasiums_bit_for_bit():
    from credtorch.envs.mo_rollout import make_mo_env
    from credtorch.planning.rollout_search import ClassicControlSimulator, MountainCarSimulator

    fast = MountainCarSimulator()
    slow = ClassicControlSimulator(lambda: make_mo_env("mo-mountaincar-v0"))
    for seed in range(3):
        actions = np.random.default_rng(seed).integers(0, 3, 200)
        x, y = replay(fast, actions), replay(slow, actions)
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[2], y[2]) and x[3] == y[3]
    # a plan that reaches the goal terminates in both, with the time penalty 0 on the last move
    start = (np.array([0.45, 0.04]), np.array([0.45, 0.04]))
    plan = search(fast, np.array([1.0, 0.0, 0.0]), 20, 10**6, start=start)
    assert plan.terminated and plan.phi[0] == -(len(plan.actions) - 1)
    assert np.array_equal(replay(fast, plan.actions, start)[2], replay(slow, plan.actions, start)[2])


def test_a_plan_from_a_later_state_labels_that_state_and_its_successors():
    """DAgger's plans start where the network left the labels: their states are labelled from there, with
    the features still to come from each."""
    sim = Ridge()
    s1, o1, r1, _ = sim.step(sim.reset()[0][None], np.array([0]))
    start = (s1[0], o1[0])
    plan = search(sim, np.array([0.2, 0.1, 0.7]), 5, 10**6, start=start)
    data = plan_labels(sim, [plan], [start])
    assert data.keys[0] == s1[0].tobytes()
    np.testing.assert_allclose(data.phi[0][0].numpy(), plan.phi)
    _, _, R, _ = replay(sim, plan.actions, start)
    np.testing.assert_allclose(R.sum(0), plan.phi, atol=1e-12)
    assert len(data) == len(R)


def test_front_regret_is_zero_for_the_brute_force_best_and_positive_below_it():
    """The front quality's regret (credtorch.study.front.regrets) against a front of searched plans: 0 for
    each weight's brute-force optimum, (best - got) / (best - worst) for any other episode."""
    from credtorch.study.front import regrets

    sim = Ridge()
    W = np.random.default_rng(1).dirichlet(np.ones(3), 6)
    front = np.array([search(sim, w, 5, 10**6).phi for w in W])
    best = np.array([max(front @ w) for w in W])
    for w, b in zip(W, best):
        assert b == pytest.approx(brute_force(sim, w, 5), abs=1e-12)
    assert np.allclose(regrets(W, front[np.argmax(W @ front.T, axis=1)], front), 0.0)
    lazy = np.tile(replay(sim, (1,) * 5)[2].sum(0), (len(W), 1))  # never push
    v = W @ front.T
    want = (v.max(1) - W @ lazy[0]) / (v.max(1) - v.min(1))
    np.testing.assert_allclose(regrets(W, lazy, front), want)
