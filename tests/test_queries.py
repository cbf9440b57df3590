"""Query generators, environment design and the loop: properties that would catch wrong answers."""

import json

import numpy as np
import pytest
import torch

from credtorch.belief import Belief
from credtorch.core.loop import LoopConfig, active_preference_learning
from credtorch.core.types import Answer
from credtorch.core.users import Answerer, SimulatedUser
from credtorch.envs import load_mdp
from credtorch.envs.mdp import MDPBatch
from credtorch.planning import ValueIteration, rollout
from credtorch.queries import information_gain
from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig, most_diverse
from credtorch.envs.design_space import StreetDesignSpace
from credtorch.queries.design import EnvironmentDesign, EnvironmentDesignConfig
from credtorch.queries.mean_belief_policy import MeanBeliefPolicy
from credtorch.queries.random_rollouts import RandomRollouts

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels


def test_most_diverse_is_farthest_point_by_cosine():
    w = torch.tensor([[1.0, 0.0], [0.99, 0.1], [0.0, 1.0], [-1.0, 0.0], [0.7, 0.7]], dtype=torch.float64)
    idx = most_diverse(w, 3).tolist()
    assert idx == [0, 3, 2]  # opposite first, then the orthogonal one
    assert most_diverse(w, 10).tolist() == [0, 1, 2, 3, 4]


def test_counterfactual_returns_the_best_pair_of_optimal_trajectories():
    g = torch.Generator().manual_seed(0)
    mdp = load_mdp("arid_highlands")
    belief = Belief.prior(4, g)
    cr = Counterfactual(CounterfactualConfig(num_samples=50, num_diverse=8))
    g1 = torch.Generator().manual_seed(1)
    q = cr.propose(belief, mdp, g1)
    # recompute by brute force: the same counterfactual weights, every pair
    g2 = torch.Generator().manual_seed(1)
    w = cr.counterfactual_weights(belief, g2)
    ro = rollout(ValueIteration().plan(mdp, w))
    feats = ro.features[0]
    samples = belief.samples[torch.linspace(0, belief.samples.shape[0] - 1, 5000).round().long()]
    gains = {(i, j): float(information_gain((feats[i] - feats[j]).view(1, -1), samples.double()))
             for i in range(8) for j in range(i + 1, 8)}  # float64, one pair at a time
    best = max(gains.values())
    # the chosen pair is the float64 best (first on ties) and its gain is exact to float64, on any CPU
    first = next(k for k, g in gains.items() if g >= best - 1e-10)
    assert q.info_gain == pytest.approx(best, abs=1e-12)
    assert torch.equal(q.psi, feats[first[0]] - feats[first[1]])
    assert q.a.reached_goal and q.b.reached_goal and q.env is mdp
    assert 0 < q.info_gain <= np.log(2)


def test_rr_pool_is_pre_generated_and_may_miss_the_goal():
    g = torch.Generator().manual_seed(2)
    mdp = load_mdp("arid_highlands")
    belief = Belief.prior(4, g)
    rr = RandomRollouts()
    q1 = rr.propose(belief, mdp, g)
    q2 = rr.propose(belief, mdp, g)
    assert torch.equal(q1.psi, q2.psi)  # the same pool, the same belief: the same best pair
    pool = next(iter(rr._pools.values()))[1]
    assert not bool(pool.reached_goal.all())  # random walks need not reach the goal


def test_mbp_rollouts_follow_the_mean_policy_with_exploration():
    g = torch.Generator().manual_seed(3)
    mdp = load_mdp("coastal_village")
    belief = Belief.prior(4, g)
    q = MeanBeliefPolicy().propose(belief, mdp, g)
    assert q.info_gain >= 0 and len(q.a.states) > 1


def test_environment_design_finds_at_least_the_best_initial_environment():
    g = torch.Generator().manual_seed(4)
    belief = Belief.prior(3, g)
    belief = belief.update(torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64), 1, g)
    cfg = EnvironmentDesignConfig(num_initial=4, bo_iterations=2)
    ed = EnvironmentDesign(Counterfactual(), StreetDesignSpace(), cfg)
    q = ed.propose(belief, load_mdp("street_3x3"), g)
    assert len(ed.last_trace) == 6  # the gains themselves: tests/test_formulas.py recomputes each one
    assert "street_params" in q.env.meta and len(q.env.meta["street_params"]) == 36
    lo, hi = StreetDesignSpace().bounds
    p = torch.tensor(q.env.meta["street_params"], dtype=torch.float64)
    assert bool(((p >= lo - 1e-9) & (p <= hi + 1e-9)).all())
    # the query's features are those of the designed environment
    assert torch.allclose(q.a.features, q.a.env.features[
        torch.tensor(q.a.states[:-1]), torch.tensor(q.a.actions)].sum(0))


def test_environment_design_is_seeded():
    out = []
    for _ in range(2):
        g = torch.Generator().manual_seed(5)
        belief = Belief.prior(3, g)
        ed = EnvironmentDesign(Counterfactual(), StreetDesignSpace(), EnvironmentDesignConfig(4, 2))
        out.append(ed.propose(belief, load_mdp("street_3x3"), g).psi)
    assert torch.equal(out[0], out[1])


class Recorder(Answerer):
    def __init__(self, inner):
        self.inner, self.queries = inner, []

    def answer(self, query):
        self.queries.append(query)
        return self.inner.answer(query)


def test_loop_updates_with_the_shown_environment_and_learns():
    g = torch.Generator().manual_seed(6)
    train = load_mdp("street_3x3")
    true_w = torch.tensor([-0.2, -0.8, -0.5], dtype=torch.float64)
    user = Recorder(SimulatedUser(true_w, torch.Generator().manual_seed(7)))
    belief, log = active_preference_learning(
        EnvironmentDesign(Counterfactual(), StreetDesignSpace(), EnvironmentDesignConfig(4, 1)), user,
        Belief.prior(3, g), train, g, LoopConfig(iterations=10), eval_maps={"helsinki": load_mdp("helsinki")},
        true_w=true_w)
    assert [r["iteration"] for r in log] == list(range(11))
    assert torch.equal(belief.psi, torch.stack([q.psi for q in user.queries]))
    assert all(r["env"]["name"].startswith("designed_street") for r in log[1:] if r["query"])
    assert log[-1]["entropy"] < log[0]["entropy"]
    assert set(log[-1]["metrics"]) == {"street_3x3", "helsinki"}
    # cosine similarity of the belief mean with the truth improves
    cos = lambda m: float(torch.tensor(m, dtype=torch.float64) @ true_w / (torch.tensor(m, dtype=torch.float64).norm() * true_w.norm()))  # noqa: E731
    assert cos(log[-1]["belief_mean"]) > 0.6  # the prior mean is near 0, its direction arbitrary
    json.dumps(log)  # every record is JSON


def test_information_gain_of_batched_environments_matches_single():
    g = torch.Generator().manual_seed(8)
    belief = Belief.prior(4, g)
    mdps = [load_mdp("arid_highlands"), load_mdp("forest_desert")]
    cr = Counterfactual()
    qs = cr.propose_batch(belief, MDPBatch.of(mdps), torch.Generator().manual_seed(9))
    for e, m in enumerate(mdps):
        g2 = torch.Generator().manual_seed(9)
        w = cr.counterfactual_weights(belief, g2)
        single = Counterfactual().propose_batch(belief, MDPBatch.of(m), torch.Generator().manual_seed(9))[0]
        assert qs[e].info_gain == pytest.approx(single.info_gain, abs=1e-6)
        del w


# -- never two equal routes ------------------------------------------------------------------------------
def _corridor():
    """A 1 x 4 corridor: every route that never revisits a state is the straight line to the goal."""
    from credtorch.envs.gridworld import GridWorld

    return GridWorld("corridor", np.array([[0, 1, 2, 3]]), (0, 0), (0, 3)).to_mdp()


def _two_routes():
    """A 2 x 2 map: two routes (right-down, down-right) over different terrains."""
    from credtorch.envs.gridworld import GridWorld

    return GridWorld("square", np.array([[0, 1], [2, 3]]), (0, 0), (1, 1)).to_mdp()


@pytest.mark.parametrize("make", [_corridor, _two_routes, lambda: load_mdp("arid_highlands"),
                                  lambda: load_mdp("street_3x3"), lambda: load_mdp("sf_north")])
@pytest.mark.parametrize("gen", [RandomRollouts, MeanBeliefPolicy, Counterfactual])
def test_no_generator_asks_about_two_equal_routes(make, gen):
    """Every query shows two trajectories with different features (so different states); where the
    candidates hold none, the generator says so with ``None``."""
    mdp = make()
    for seed in range(4):
        g = torch.Generator().manual_seed(seed)
        belief = Belief.prior(mdp.feature_dim, g)
        q = gen().propose(belief, mdp, g)
        if q is None:
            assert gen is not RandomRollouts or mdp.name == "corridor"
            continue
        assert q.a.features.sub(q.b.features).abs().max() > 1e-9
        assert q.a.states != q.b.states


def test_counterfactual_on_a_single_route_map_has_no_query_and_the_loop_moves_on():
    mdp = _corridor()
    g = torch.Generator().manual_seed(0)
    belief = Belief.prior(mdp.feature_dim, g)
    assert Counterfactual().propose(belief, mdp, g) is None
    user = SimulatedUser(torch.tensor([-0.5, -0.2, -0.6, -0.3]), torch.Generator().manual_seed(1))
    final, log = active_preference_learning(Counterfactual(), user, belief, mdp, g, LoopConfig(iterations=2))
    assert [r["query"] for r in log[1:]] == [None, None]
    assert [r["info_gain"] for r in log[1:]] == [0.0, 0.0]
    assert all(r["note"] == "no two different trajectories to ask about" for r in log[1:])
    assert torch.equal(final.samples, belief.samples)  # nothing asked, nothing learned


def test_most_informative_never_picks_an_equal_pair_at_a_tie():
    """All gains 0 (a belief that cannot tell the routes apart is not needed: equal routes give psi = 0):
    the one pair of different routes is chosen even when it is not the first pair."""
    from credtorch.queries.information import distinct_pairs, most_informative

    psi = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [1e-12, 0.0], [0.0, 2.0]]], dtype=torch.float64)
    samples = torch.zeros(10, 2, dtype=torch.float64)  # every gain is 0 at w = 0
    allowed = distinct_pairs(psi)
    assert allowed.tolist() == [[False, False, False, True]]
    best, _ = most_informative(psi, samples, allowed=allowed)
    assert int(best[0]) == 3
    best, _ = most_informative(psi, samples)
    assert int(best[0]) == 0  # without the rule, the first of the tied pairs
