"""Batch queries (credtorch.queries.batch): exact checks of every selection rule on tiny problems, the
generators' propose_many, the loop's rounds and the CLI options."""

import itertools
import math

import pytest
import torch

from credtorch.errors import CredError
from credtorch.queries import batch as B


def _brute_medoids(x, k):
    d = torch.cdist(x, x)
    return min(float(d[:, list(s)].amin(1).sum()) for s in itertools.combinations(range(x.shape[0]), k))


def test_greedy_is_the_b_best_lowest_index_on_ties():
    psi = torch.eye(5, dtype=torch.float64)
    scores = torch.tensor([0.1, 0.5, 0.3, 0.5, 0.2], dtype=torch.float64)
    assert B.select_batch(psi, scores, 3, "greedy").tolist() == [1, 3, 2]


@pytest.mark.parametrize("seed", range(6))
def test_k_medoids_exact_matches_brute_force(seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(8, 3, generator=g, dtype=torch.float64)
    for k in (1, 2, 3, 4):
        got = B.k_medoids(torch.cdist(x, x), k)
        assert len(got) == k
        assert B.medoid_cost(torch.cdist(x, x), got) == pytest.approx(_brute_medoids(x, k), abs=1e-12)


def test_pam_is_a_local_optimum_and_finds_separated_clusters(monkeypatch):
    monkeypatch.setattr(B, "EXACT_MEDOIDS_SUBSETS", 0)  # force PAM
    g = torch.Generator().manual_seed(3)
    x = torch.randn(8, 2, generator=g, dtype=torch.float64)
    d = torch.cdist(x, x)
    got = B.k_medoids(d, 3)
    cost = B.medoid_cost(d, got)
    for a in range(3):
        for h in set(range(8)) - set(got):
            assert B.medoid_cost(d, got[:a] + [h] + got[a + 1:]) >= cost - 1e-12
    centres = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], dtype=torch.float64)
    y = torch.cat([centres + 0.1 * torch.randn(3, 2, generator=g, dtype=torch.float64) for _ in range(2)])
    dy = torch.cdist(y, y)
    assert B.medoid_cost(dy, B.k_medoids(dy, 3)) == pytest.approx(_brute_medoids(y, 3), abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_medoids_rule_uses_the_pool_and_is_optimal_there(seed):
    g = torch.Generator().manual_seed(seed)
    psi = torch.randn(12, 2, generator=g, dtype=torch.float64) ** 3  # heavy tails: outliers
    scores = torch.arange(12, dtype=torch.float64)  # pool of b = 2: the 8 highest, indices 11..4
    got = B.select_batch(psi, scores, 2, "medoids")
    assert set(got.tolist()) <= set(range(4, 12))
    pool = psi[4:]
    d = torch.cdist(pool, pool)
    assert B.medoid_cost(d, [i - 4 for i in got.tolist()]) == pytest.approx(_brute_medoids(pool, 2), abs=1e-12)


def test_medoid_of_a_line_is_its_median():
    # Euclidean k-medoids (not squared): the 1-medoid of 0, 1, 2, 3, 100 is 2 (squared distances: 3)
    x = torch.tensor([[0.0], [1.0], [2.0], [3.0], [100.0]], dtype=torch.float64)
    assert B.k_medoids(torch.cdist(x, x), 1) == [2]
    # b = 1: the pool is the 4 best (0, 1, 2, 3); 1 and 2 tie at cost 4, the first wins
    scores = torch.tensor([5.0, 4.0, 3.0, 2.0, 1.0], dtype=torch.float64)
    assert B.select_batch(x, scores, 1, "medoids").tolist() == [1]


def test_hull_vertices_of_a_square_with_inner_points():
    x = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5], [0.5, 0.0], [1, 1]], dtype=torch.float64)
    assert B.hull_vertices(x).tolist() == [True, True, True, True, False, False, False]


def test_boundary_medoids_only_asks_hull_vertices():
    # a square's corners and 4 inner points, scored so that the pool (4 b = 8) is all of them
    x = torch.tensor([[0, 0], [4, 0], [0, 4], [4, 4], [1, 1], [2, 2], [3, 1], [1, 3]], dtype=torch.float64)
    scores = torch.tensor([1, 2, 3, 4, 8, 7, 6, 5], dtype=torch.float64)
    got = B.select_batch(x, scores, 2, "boundary_medoids")
    assert set(got.tolist()) <= {0, 1, 2, 3}
    corners = x[:4]
    d = torch.cdist(corners, corners)
    assert B.medoid_cost(d, got.tolist()) == pytest.approx(_brute_medoids(corners, 2), abs=1e-12)
    # fewer vertices than b: the best-scoring non-vertices join
    line = torch.tensor([[0.0], [1.0], [2.0], [3.0]], dtype=torch.float64)
    assert sorted(B.select_batch(line, torch.tensor([4.0, 3.0, 2.0, 1.0], dtype=torch.float64), 3,
                                 "boundary_medoids").tolist()) == [0, 1, 3]


def test_successive_elimination_by_hand():
    # points on a line at 0, 1, 1.5, 5, 5.2 with scores 5, 4, 3, 2, 1 (pool = all for b = 2)
    psi = torch.tensor([[0.0], [1.0], [1.5], [5.0], [5.2]], dtype=torch.float64)
    scores = torch.tensor([5.0, 4.0, 3.0, 2.0, 1.0], dtype=torch.float64)
    # closest pairs: (3, 4) at 0.2 -> drop 4; (1, 2) at 0.5 -> drop 2; (0, 1) at 1 -> drop 1; left 0, 3
    assert B.select_batch(psi, scores, 2, "successive_elimination").tolist() == [0, 3]
    # the lower score is dropped even when it comes first in index order
    scores2 = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0], dtype=torch.float64)
    # pool order 4, 3, 2, 1, 0: (4, 3) 0.2 -> drop 3; (2, 1) 0.5 -> drop 1; then (2, 0) 1.5 vs (4, 2) 3.5 -> drop 0
    assert B.select_batch(psi, scores2, 2, "successive_elimination").tolist() == [4, 2]


def _naive_greedy_dpp(L, b):
    chosen = []
    for _ in range(b):
        best, k = -math.inf, None
        for i in range(L.shape[0]):
            if i in chosen:
                continue
            s = chosen + [i]
            det = float(torch.linalg.det(L[s][:, s]))
            if det > best + 1e-12:
                best, k = det, i
        chosen.append(k)
    return chosen


@pytest.mark.parametrize("seed", range(5))
def test_dpp_greedy_matches_determinants_and_enumeration(seed):
    g = torch.Generator().manual_seed(seed)
    psi = torch.randn(7, 3, generator=g, dtype=torch.float64)
    scores = torch.rand(7, generator=g, dtype=torch.float64) + 0.1
    L = B.dpp_kernel(psi, scores)
    for b in (1, 2, 3, 4):
        got = B.select_batch(psi, scores, b, "dpp").tolist()
        assert got == _naive_greedy_dpp(L, b)
        best = max(float(torch.linalg.det(L[list(s)][:, list(s)])) for s in itertools.combinations(range(7), b))
        det = float(torch.linalg.det(L[got][:, got]))
        if b == 1:
            assert det == pytest.approx(best, rel=1e-12)  # greedy MAP is exact for one item
        assert det <= best * (1 + 1e-12)


def test_dpp_kernel_definition():
    psi = torch.tensor([[0.0], [1.0], [3.0]], dtype=torch.float64)
    q = torch.tensor([0.5, 1.0, 3.0], dtype=torch.float64)
    L = B.dpp_kernel(psi, q)
    sigma = 2.0  # median of 1, 3, 2
    assert float(L[0, 2]) == pytest.approx(0.5 * 3.0 * math.exp(-9 / (2 * sigma ** 2)), rel=1e-14)
    assert float(L[2, 2]) == pytest.approx(9.0, rel=1e-14)


def test_dpp_prefers_a_diverse_pair_over_two_near_copies():
    psi = torch.tensor([[0.0, 0.0], [0.01, 0.0], [3.0, 3.0]], dtype=torch.float64)
    scores = torch.tensor([1.0, 0.99, 0.8], dtype=torch.float64)
    assert B.select_batch(psi, scores, 2, "dpp").tolist() == [0, 2]
    assert B.select_batch(psi, scores, 2, "greedy").tolist() == [0, 1]


@pytest.mark.parametrize("method", B.BATCH_METHODS)
def test_every_rule_returns_b_distinct_and_is_deterministic(method):
    g = torch.Generator().manual_seed(7)
    psi = torch.randn(30, 4, generator=g, dtype=torch.float64)
    scores = torch.rand(30, generator=g, dtype=torch.float64)
    a = B.select_batch(psi, scores, 5, method)
    assert a.unique().numel() == 5 and a.tolist() == B.select_batch(psi, scores, 5, method).tolist()


def test_errors_are_one_line():
    psi = torch.eye(3, dtype=torch.float64)
    s = torch.ones(3, dtype=torch.float64)
    for bad in [lambda: B.select_batch(psi, s, 4), lambda: B.select_batch(psi, s, 0),
                lambda: B.select_batch(psi, s, 2, "kmeans")]:
        with pytest.raises(CredError) as e:
            bad()
        assert "\n" not in str(e.value)


def test_batch_information_of_one_question_is_eq2_and_bounded():
    from credtorch.belief.likelihood import BoltzmannLikelihood
    from credtorch.queries.information import information_gain

    g = torch.Generator().manual_seed(0)
    w = torch.randn(500, 3, generator=g, dtype=torch.float64)
    psi = torch.randn(4, 3, generator=g, dtype=torch.float64)
    like = BoltzmannLikelihood()
    assert B.batch_information(psi[:1], w, like) == pytest.approx(float(information_gain(psi[:1], w, like)[0]), abs=1e-12)
    joint = B.batch_information(psi, w, like)
    assert joint <= float(information_gain(psi, w, like).sum()) + 1e-12 and joint <= 4 * math.log(2)
    # the same question twice teaches less than twice its information
    assert B.batch_information(psi[[0, 0]], w, like) < 2 * B.batch_information(psi[:1], w, like)


def test_unique_candidates_drop_equal_routes_and_repeated_pairs():
    f = torch.tensor([[0.0, 1.0], [0.0, 1.0], [2.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    pairs, psi = B.unique_candidates(f)
    # (0, 1) equal routes; (1, 2) and (1, 3) repeat (0, 2) and (0, 3)
    assert pairs.tolist() == [[0, 2], [0, 3], [2, 3]]


# -- generators and the loop --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid():
    from credtorch.envs import load_environment

    return load_environment("arid_highlands").to_mdp()


def _signature(q):
    return tuple(sorted([tuple(q.a.features.tolist()), tuple(q.b.features.tolist())]))


@pytest.mark.parametrize("method", ["greedy", "dpp", "successive_elimination", "medoids"])
def test_cr_propose_many(grid, method):
    from credtorch.belief.belief import Belief
    from credtorch.queries.counterfactual import Counterfactual

    belief = Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0))
    qs = Counterfactual().propose_many(belief, grid, torch.Generator().manual_seed(1), 5, method)
    assert len(qs) == 5 and len({_signature(q) for q in qs}) == 5
    assert all(float(q.psi.abs().max()) > 1e-9 for q in qs)
    if method == "greedy":  # the first of a greedy batch is the single query
        one = Counterfactual().propose(belief, grid, torch.Generator().manual_seed(1))
        assert _signature(qs[0]) == _signature(one)
        assert qs[0].info_gain == pytest.approx(one.info_gain, abs=1e-12)


def test_propose_many_too_large_is_one_line(grid):
    from credtorch.belief.belief import Belief
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig

    belief = Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0))
    cr = Counterfactual(CounterfactualConfig(num_diverse=3))
    with pytest.raises(CredError) as e:
        cr.propose_many(belief, grid, torch.Generator().manual_seed(1), 4)
    assert "\n" not in str(e.value)


def test_rr_and_mbp_propose_many(grid):
    from credtorch.belief.belief import Belief
    from credtorch.queries.mean_belief_policy import MeanBeliefPolicy
    from credtorch.queries.random_rollouts import RandomRollouts, RandomRolloutsConfig

    belief = Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0))
    for gen in (RandomRollouts(RandomRolloutsConfig(pool_size=20)), MeanBeliefPolicy()):
        qs = gen.propose_many(belief, grid, torch.Generator().manual_seed(2), 3, "dpp")
        assert len({_signature(q) for q in qs}) == 3


def test_loop_rounds_record_questions(grid):
    from credtorch.study.experiment import RunSpec, execute_run
    from credtorch.core.users import ground_truth_users

    w = ground_truth_users("gridworld", grid.feature_dim, seed=0)[0]
    res, belief = execute_run(RunSpec("cr", "arid_highlands", tuple(w.tolist()), 2, 0, (), batch=3,
                                      batch_method="dpp", metric_samples=20))
    log = res["log"]
    assert [r.get("questions") for r in log[1:]] == [3, 6]
    assert all(len(r["batch"]) == 3 and len(r["info_gains"]) == 3 for r in log[1:])
    assert belief.num_answers == 6 and res["spec"]["batch"] == 3


def test_run_spec_defaults_read_stored_runs():
    from credtorch.study.experiment import SPEC_DEFAULTS

    assert SPEC_DEFAULTS["batch"] == 1 and SPEC_DEFAULTS["batch_method"] == "greedy"


def test_cli_batch_options(tmp_path, capsys):
    import json

    from credtorch.apps.cli import main

    out = tmp_path / "r"
    assert main(["run", "--method", "cr", "--map", "arid_highlands", "--true-weights=-0.45,0.21,-0.45,0.03",
                 "--iterations", "1", "--batch", "2", "--batch-method", "greedy", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "round   1 (2 questions answered)" in err
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["batch"] == 2 and run["config"]["batch_method"] == "greedy"
    assert main(["run", "--method", "cr", "--map", "arid_highlands", "--true-weights=-0.45,0.21,-0.45,0.03",
                 "--iterations", "1", "--batch-method", "nope", "--out", str(tmp_path / "s")]) == 2
    assert "unknown batch method" in capsys.readouterr().err


def test_at_most_asks_every_pair_when_fewer_than_b(grid):
    from credtorch.belief.belief import Belief
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig

    belief = Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0))
    cr = Counterfactual(CounterfactualConfig(num_diverse=3))
    qs = cr.propose_many(belief, grid, torch.Generator().manual_seed(1), 10, "dpp", at_most=True)
    assert 1 <= len(qs) <= 3 and len({_signature(q) for q in qs}) == len(qs)


def test_environment_design_batch_is_the_best_designed_queries(grid):
    from credtorch.belief.belief import Belief
    from credtorch.queries.counterfactual import Counterfactual
    from credtorch.queries.design import _Designer

    belief = Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0))
    q = Counterfactual().propose_many(belief, grid, torch.Generator().manual_seed(1), 3, "greedy")

    class Fixed(_Designer):  # the queries of 5 "designed" environments: one empty, one planned twice
        def design_queries(self, belief, rng):
            return [q[2], None, q[1], q[2], q[0]]

    d = Fixed(Counterfactual(), None, None)
    got = d.propose_many(belief, grid, torch.Generator(), 2, "greedy")
    assert [g is x for g, x in zip(got, [q[0], q[1]])] == [True, True]  # by gain; q is in decreasing gain
    assert d.design(belief, torch.Generator()) is q[0]
    assert len(d.propose_many(belief, grid, torch.Generator(), 3, "dpp")) == 3
    with pytest.raises(CredError):
        d.propose_many(belief, grid, torch.Generator(), 4)
    assert len(d.propose_many(belief, grid, torch.Generator(), 4, at_most=True)) == 3


def test_experiment_spec_carries_the_batch_to_every_run():
    from credtorch.study.experiment import ExperimentSpec, plan_runs

    spec = ExperimentSpec("gridworld", users=2, iterations=3, methods=("cr", "rr"), batch=5,
                          batch_method="dpp").resolved()
    assert (spec.batch, spec.batch_method) == (5, "dpp")
    _, runs = plan_runs(spec)
    assert {(r.batch, r.batch_method) for r in runs} == {(5, "dpp")}
    for bad in (dict(batch=0), dict(batch_method="kmeans")):
        with pytest.raises(CredError):
            ExperimentSpec("gridworld", users=1, iterations=1, methods=("cr",), **bad).resolved()


@pytest.mark.parametrize("extra,message", [(["--batch", "11"], "at most 10 questions per round"),
                                           (["--batch", "5", "--candidates", "3"], "larger than the 3 pairs")])
def test_a_batch_too_large_is_one_line_and_writes_nothing(tmp_path, capsys, extra, message):
    from credtorch.apps.cli import main

    cmd = ["run", "--method", "cr", "--map", "arid_highlands", "--true-weights=-0.45,0.21,-0.45,0.03",
           "--iterations", "1", "--out", str(tmp_path / "r")]
    if "--candidates" in extra:  # cred experiment has --candidates
        cmd = ["experiment", "--domain", "gridworld", "--methods", "cr", "--users", "1", "--iterations", "1",
               "--out", str(tmp_path / "r")]
    capsys.readouterr()
    assert main(cmd + extra) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "r").exists()


def test_batch_run_asks_exactly_its_budget(grid):
    """A round whose candidates hold fewer than b different pairs asks what it can; the questions it could
    not ask are asked in rounds after the last, so the run asks iterations * b questions: CR with 3
    counterfactual weights has at most 3 pairs a round, so a budget of 2 rounds x 5 is asked in 4 rounds
    (3 + 3 + 3 + 1), the last round asking what is left, each short round noted."""
    from credtorch.belief.belief import Belief
    from credtorch.core.loop import LoopConfig, PreferenceLoop
    from credtorch.core.users import SimulatedUser
    from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig

    cr = Counterfactual(CounterfactualConfig(num_diverse=3))
    loop = PreferenceLoop(cr, grid, torch.Generator().manual_seed(0),
                          LoopConfig(iterations=2, metric_samples=10, batch=5))
    user = SimulatedUser(torch.tensor([-0.45, 0.21, -0.45, 0.03], dtype=torch.float64),
                         generator=torch.Generator().manual_seed(0))
    belief, log = loop.run(user, Belief.prior(grid.feature_dim, torch.Generator().manual_seed(0)))
    sizes = [len(r["batch"]) for r in log[1:]]
    assert sum(sizes) == 10 == belief.num_answers and log[-1]["questions"] == 10
    assert all(1 <= n <= 3 for n in sizes) and len(sizes) > 2 and log[-1]["iteration"] == len(sizes)
    for i, (r, n) in enumerate(zip(log[1:], sizes)):
        wanted = min(5, 10 - sum(sizes[:i]))  # a round asks for what is left of the budget, at most b
        assert (r.get("note") == f"{n} different pairs to ask about, fewer than the batch of {wanted}") == (n < wanted)
