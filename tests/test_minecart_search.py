"""The minecart search, its labels and the front measures: checked against brute force and by hand."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

pytest.importorskip("mo_gymnasium")

from credtorch.planning.minecart_search import (  # noqa: E402
    ACCEL, DRIVE_MOVES, MINE, MinecartSimulator, best_plan, drive, front_gap, plan_matrix, reference_plans,
    replay, rollout)
from credtorch.study.front import hypervolume, random_simplex, regrets, summarise  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    return MinecartSimulator()


@pytest.fixture(scope="module")
def plans():
    return list(reference_plans())


def test_a_snapshot_continues_exactly_as_the_environment_does(sim):
    """The simulator is copyable: restoring a snapshot and stepping gives what the uninterrupted
    environment gives, move for move."""
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 6, 60)
    sim.reset()
    ref, snaps = [], []
    for a in actions:
        snaps.append(sim.snapshot())
        r, term = sim.step(int(a))
        ref.append((r.copy(), term, sim.snapshot()))
        if term:
            break
    for t in (0, 7, len(ref) - 1):
        sim.restore(snaps[t])
        for k, a in enumerate(actions[t:len(ref)]):
            r, term = sim.step(int(a))
            assert np.array_equal(r, ref[t + k][0]) and term == ref[t + k][1]
            assert np.array_equal(sim.snapshot()[0], ref[t + k][2][0])


def test_every_plan_replays_in_a_fresh_environment_to_its_features(plans):
    for p in plans:
        again = replay(p.actions)
        assert again.phi == p.phi
    # a plan that stops short of home is refused
    with pytest.raises(ValueError):
        replay(plans[0].actions[:-3])


def test_the_plans_weakly_dominate_every_attainable_front_point(plans, sim):
    """Nine of the ten points of MO-Gymnasium's reference front are weakly dominated by a plan; the tenth,
    (0, 0, -0.26), is not attainable (no episode burns 0.26 or less: brute force below)."""
    front = np.asarray(sim.u.pareto_front(gamma=1.0))
    gap = front_gap(plans, front)
    attainable = ~np.isclose(front, [0.0, 0.0, -0.26]).all(axis=1)
    assert (gap[attainable] >= -1e-6).all()  # float32 rewards summed
    assert gap[~attainable] == pytest.approx(-0.04)


def _cheapest_return_by_brute_force(sim, max_moves: int, max_fuel: float):
    """Every move sequence of at most ``max_moves`` moves (at most one ACCELERATE, as any sequence cheaper
    than two accelerations and two more moves must be) that ends the episode: the least fuel burnt."""
    s0 = sim.reset()
    best = [np.inf]

    def dfs(s, fuel, depth, acc):
        for a in DRIVE_MOVES:
            if a == ACCEL and acc:
                continue
            f = fuel + sim.fuel[a]
            if f > max_fuel + 1e-9 or depth >= max_moves:
                continue
            sim.restore(s)
            _, term = sim.step(a)
            if term:
                best[0] = min(best[0], f)
                continue
            dfs(sim.snapshot(), f, depth + 1, acc or a == ACCEL)

    dfs(s0, 0.0, 0, False)
    return best[0]


@pytest.mark.slow
def test_no_trip_without_ore_is_as_cheap_as_the_front_says(plans, sim):
    """Brute force over every sequence of up to 8 moves: none brings the cart home for 0.26 fuel or less (a
    longer one burns at least 0.28), so the front's (0, 0, -0.26) is out of reach; the search's trip burns
    0.30."""
    assert _cheapest_return_by_brute_force(sim, 8, 0.26) == np.inf
    empty = [p for p in plans if p.mine < 0]
    assert len(empty) == 1 and empty[0].phi[2] == pytest.approx(-0.30)


def test_a_drive_finds_the_brute_force_optimum_to_a_mine(sim):
    """A* to a stop at mine 0 against exhaustive search of every sequence of its length."""
    s0 = sim.reset()

    def at_mine0(s, term):
        near, d = sim.nearest_mine(s[0])
        return not term and s[1] < 0.001 and near == 0 and d <= sim.mine_radius

    (fuel, moves, _), = drive(sim, s0, at_mine0, sim.mine_pos[0], sim.mine_radius, True, 1.0, 3)
    best = np.inf
    n = len(moves)
    for seq in itertools.product((1, 2, 5), repeat=n - 2):  # ACCEL first, BRAKE last, steering between
        full = (ACCEL, *seq, 4)
        sim.restore(s0)
        f = 0.0
        for a in full:
            r, _ = sim.step(a)
            f -= r[2]
        if at_mine0(sim.snapshot(), False):
            best = min(best, f)
    assert fuel == pytest.approx(best) and fuel == pytest.approx(0.26)


def test_best_plan_is_the_argmax_of_the_scalarised_features(plans):
    P = plan_matrix(plans)
    for w in random_simplex(20, 3, seed=1):
        assert np.dot(best_plan(plans, w).phi, w) == pytest.approx((P @ w).max())
    # a heavy first ore goes to mine 0 and fills the cart
    p = best_plan(plans, [0.9, 0.05, 0.05])
    assert p.mine == 0 and p.mines == 2 and p.phi[0] == pytest.approx(1.5)
    assert p.actions.count(MINE) == 2


def test_rollout_sums_what_the_simulator_pays(sim, plans):
    phi, states, term = rollout(sim, sim.reset(), plans[0].actions)
    assert term and len(states) == len(plans[0].actions)
    assert np.allclose(phi, plans[0].phi)


def test_hypervolume_counts_unit_cells_on_integer_points():
    rng = np.random.default_rng(0)
    for _ in range(5):
        P = rng.integers(1, 5, size=(6, 3))
        cells = sum(1 for c in itertools.product(range(5), repeat=3)
                    if any(all(c[i] + 1 <= p[i] for i in range(3)) for p in P))
        assert hypervolume(P, [0, 0, 0]) == pytest.approx(cells)
    assert hypervolume([[1.0, 2.0]], [0.0, 0.0]) == pytest.approx(2.0)
    assert hypervolume([[-1.0, 2.0]], [0.0, 0.0]) == 0.0


def test_regret_is_relative_to_the_front_s_range_for_the_weight():
    front = np.array([[1.0, 0.0], [0.0, 1.0]])
    W = np.array([[0.75, 0.25]])
    # best 0.75, worst 0.25: a return of 0.70 is 10 % of the range below the best
    assert regrets(W, np.array([[0.7 / 0.75, 0.0]]), front)[0] == pytest.approx(0.1)
    s = summarise(W, np.array([[1.0, 0.0]]), [True], front, (-1.0, -1.0))
    assert s["within_1pct"] == 1 and s["median_regret_pct"] == pytest.approx(0.0)
    assert s["expected_utility"] == pytest.approx(0.75) and s["hypervolume"] == pytest.approx(2.0)


def test_quality_weights_are_random_not_a_lattice():
    W = random_simplex(100, 3)
    assert W.shape == (100, 3) and np.allclose(W.sum(1), 1.0) and (W > 0).all()
    assert len(np.unique(np.round(W, 6), axis=0)) == 100
    assert np.array_equal(W, random_simplex(100, 3))


def test_labels_are_the_best_plan_of_each_weight(sim, plans):
    from credtorch.nn.plan_labels import PlanLabels, label_state, state_key

    s0 = sim.reset()
    row, new = label_state(sim, s0, arrivals=6)
    assert [a[0] for a, _ in new] == row[1]
    data = PlanLabels.build([row], [state_key(s0)])
    W = torch.from_numpy(random_simplex(16, 3, seed=3))
    a, G = data.labels(torch.zeros(16, dtype=torch.long), W)
    P = plan_matrix(plans)
    for w, g, first in zip(W.numpy(), G.numpy(), a.tolist()):
        assert np.dot(g, w) == pytest.approx((P @ w).max())
        assert first == best_plan(plans, w).actions[0]


def test_the_search_policy_follows_its_plans_and_reaches_the_attainable_best(sim, plans):
    """The search policy (a new search at every state, with the remainders of the plans found before) is a
    function of state and weight, and for every weight it is as good as the best reset-state plan."""
    from credtorch.nn.plan_labels import Continuations, expert_tree, off_states, state_key

    c = Continuations()
    c.seed(sim, plans)
    W = random_simplex(12, 3, seed=5)
    states, rows, phi, done = expert_tree(sim, W, c)
    assert done.all() and len(states) == len(rows) == len({state_key(s) for s in states})
    P = plan_matrix(plans)
    got = np.einsum("nd,nd->n", W, phi)
    assert np.allclose(got, (W @ P.T).max(1), atol=1e-6)
    off = off_states(sim, states[:3], {state_key(s) for s in states})
    assert off and not ({state_key(s) for s in off} & {state_key(s) for s in states})


def test_cred_bench_mo_front_refuses_a_missing_baselines_file(tmp_path, capsys):
    from credtorch.apps.cli import main

    assert main(["bench", "--mo-front", "--baselines", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file" in err[0]


def test_the_front_table_prints_one_row_per_method():
    from credtorch.study.mo_front_bench import front_table_markdown

    row = {"method": "x", "within_1pct": 3, "within_1pct_of_attainable": 4, "median_regret_pct": 1.0,
           "expected_utility": 0.5, "hypervolume": 9.0, "terminated": 7, "steps": 1200, "seconds": 2.5}
    md = front_table_markdown({"rows": [row, {**row, "method": "y", "steps": None, "seconds": None}]})
    lines = md.strip().splitlines()
    assert len(lines) == 4 and lines[2].startswith("| x | 3 | 4 | 1.00 | 0.5000 | 9.0 | 7 | 1,200 | 2.5 |")
    assert lines[3].endswith("| - | - |")
