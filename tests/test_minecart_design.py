"""Minecart's design space (the mines' yields), its exact front, the layout-conditioned labels and network,
and environment design through rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("mo_gymnasium")

from credtorch.envs.minecart_design import (MINES, ORES, YIELD_RANGE, MinecartYieldSpace, default_yields,  # noqa: E402
                                            delivered, make_designed, map_name)
from credtorch.errors import CredError  # noqa: E402
from credtorch.planning.minecart_search import (MAX_MINES, MinecartSimulator, candidate_plans,  # noqa: E402
                                                plan_matrix, plans_from)


def _replay(env, actions) -> tuple[np.ndarray, bool]:
    env.reset(seed=0)
    total, term = np.zeros(3), False
    for a in actions:
        _, r, term, trunc, _ = env.step(int(a))
        total += np.asarray(r, dtype=np.float64)
        if term or trunc:
            break
    return total, bool(term)


@pytest.fixture(scope="module")
def layouts():
    rng = np.random.default_rng(11)
    return [rng.uniform(*YIELD_RANGE, size=(MINES, ORES)) for _ in range(2)]


@pytest.fixture(scope="module")
def reset_plans():
    sim = MinecartSimulator()
    return plans_from(sim, sim.reset(), arrivals=3, every_load=True)


def test_default_yields_are_the_deterministic_configuration():
    y = default_yields()
    assert y.shape == (MINES, ORES)
    assert y.tolist() == [[0.2, 0.0], [0.15, 0.1], [0.2, 0.2], [0.1, 0.15], [0.0, 0.2]]
    assert map_name(y).startswith("mo:minecart-deterministic-v0 yields 0.2,0,0.15")


def test_plans_for_every_load_do_not_depend_on_the_yields(reset_plans, layouts):
    """The same moves and fuel come out of a designed simulator; every mine has 1..MAX_MINES MINE counts."""
    sim = MinecartSimulator(make_designed(layouts[0]))
    other = plans_from(sim, sim.reset(), arrivals=3, every_load=True)
    assert [p[0] for p in other] == [p[0] for p in reset_plans]
    assert np.allclose([p[1][2] for p in other], [p[1][2] for p in reset_plans], atol=1e-9)
    for m in range(MINES):
        assert sorted(j for _, _, mm, j in reset_plans if mm == m) == list(range(1, MAX_MINES + 1))


def test_designed_yields_change_the_ore_a_plan_delivers_as_delivered_says(reset_plans, layouts):
    """Every plan replayed in MO-Gymnasium with designed mines sells what :func:`delivered` computes, and
    its fuel does not move; scaling a mine's yields scales an uncapped trip's ore."""
    for y in layouts:
        env = make_designed(y)
        for actions, phi, m, j in reset_plans[::3]:
            got, term = _replay(env, actions)
            assert term
            want = np.zeros(2) if m < 0 else delivered(torch.zeros(2), torch.tensor(y[m]), torch.tensor(j)).numpy()
            assert np.allclose(got[:2], want, atol=1e-6)
            assert got[2] == pytest.approx(phi[2], abs=1e-6)
        env.close()
    # one MINE action (4 frames) at mine 0 with yields (0.05, 0.1): 0.2 and 0.4, under the capacity
    plan = next(a for a, _, m, j in reset_plans if m == 0 and j == 1)
    y = default_yields()
    y[0] = (0.05, 0.1)
    got, _ = _replay(make_designed(y), plan)
    assert got[:2] == pytest.approx([0.2, 0.4], abs=1e-6)
    y[0] = (0.1, 0.2)
    got, _ = _replay(make_designed(y), plan)
    assert got[:2] == pytest.approx([0.4, 0.8], abs=1e-6)


def test_delivered_caps_at_the_capacity_in_proportion():
    load = delivered(torch.tensor([1.0, 0.0]), torch.tensor([0.2, 0.2]), torch.tensor(1))
    # frames: +0.4 -> 1.4, then 0.1 room: the yield scaled by 0.1 / 0.4
    assert load.tolist() == pytest.approx([1.25, 0.25])
    assert float(load.sum()) == pytest.approx(1.5)
    empty = delivered(torch.tensor([0.3, 0.2], dtype=torch.float64), torch.zeros(2), torch.tensor(5))
    assert empty.tolist() == [0.3, 0.2]


def test_exact_front_matches_each_layouts_own_search(layouts):
    """The reset state's yield-independent plans under a layout's yields give every weight the best return
    that a search in that designed layout itself finds (its plans stop mining when the load stops growing;
    the best over them for each weight), and on the default layout the search's replayed plans."""
    from credtorch.learned.minecart_design import exact_front
    from credtorch.study.front import random_simplex

    W = random_simplex(30, 3, seed=5)
    for y in layouts[:1] + [default_yields()]:
        sim = MinecartSimulator(make_designed(y))
        own = np.stack([phi for _, phi, _, _ in plans_from(sim, sim.reset(), arrivals=6)])  # its own search
        front = exact_front(y)
        assert np.allclose((W @ front.T).max(1), (W @ own.T).max(1), atol=1e-6)
    replayed = plan_matrix(candidate_plans())
    assert np.allclose((W @ exact_front(default_yields()).T).max(1), (W @ replayed.T).max(1), atol=1e-6)


def test_layout_labels_are_the_best_plan_under_each_layout(layouts):
    from credtorch.nn.plan_labels import (LayoutPlanLabels, fill_tables, layout_expert, layout_rows,
                                          plan_remainders, state_key, table_phi)
    from credtorch.learned.minecart_design import exact_front
    from credtorch.study.front import regrets

    sims = [MinecartSimulator(make_designed(y)) for y in layouts]
    base = MinecartSimulator()
    tables: dict = {}
    W = np.array([[0.98, 0.01, 0.01], [0.01, 0.98, 0.01], [0.3, 0.3, 0.4]])
    extras = plan_remainders(base, plans_from(base, base.reset(), arrivals=6, every_load=True))
    visited, phi, done = layout_expert(sims, layouts, W, tables, lambda st: fill_tables(base, st, tables, 3, extras))
    assert done.all()
    for l, y in enumerate(layouts):  # the search policy reaches each layout's exact optimum
        assert np.all(regrets(W, phi[l], exact_front(y)) <= 1e-6)
    items = visited[:12]
    data = LayoutPlanLabels.build(layout_rows(sims, items, tables), [(state_key(s), l) for l, s in items],
                                  [layouts[l] for l, _ in items])
    idx = torch.arange(len(data))
    w = torch.tensor([[0.2, 0.5, 0.3]] * len(data), dtype=torch.float64)
    y = torch.as_tensor(np.stack([layouts[1]] * len(data)))
    a, G = data.labels(idx, w, y)
    for i, (l, s) in enumerate(items):
        from credtorch.planning.minecart_search import motion_key

        t = tables[motion_key(s)]
        P = table_phi(s[3], layouts[1], t)
        k = int(np.argmax(P @ w[0].numpy()))
        assert int(a[i]) == t[0][k]
        assert np.allclose(G[i].numpy(), P[k])


def test_layout_network_needs_its_layout_and_acts_greedily():
    from credtorch.nn.mo_q_network import MOQConfig, WeightConditionedQ

    torch.manual_seed(0)
    cfg = MOQConfig(7, 6, 3, 32, 2, layout_items=MINES, layout_item_dim=ORES,
                    item_features=tuple((0.1 * i, 0.2) for i in range(MINES)), layout_scale=0.25, layout_width=16)
    net = WeightConditionedQ(cfg)
    obs, w = torch.rand(4, 7), torch.full((4, 3), 1 / 3)
    y1, y2 = torch.zeros(4, 10), torch.full((4, 10), 0.2)
    with pytest.raises(ValueError):
        net(obs, w)
    q1, q2 = net(obs, w, y1), net(obs, w, y2)
    assert q1.shape == (4, 6, 3) and not torch.allclose(q1, q2)
    want = torch.einsum("nad,nd->na", q2.double(), w.double()).argmax(1)
    assert torch.equal(net.act(obs, w, y2), want)
    assert torch.equal(net.act(obs, w, y2[:1]), want)  # one layout for the batch


def test_design_space_checks_its_box():
    space = MinecartYieldSpace(lambda y: y)
    assert space.dim == 10 and space.bounds[1].tolist() == [YIELD_RANGE[1]] * 10
    assert space.environments(torch.full((2, 10), 0.1))[0].shape == (MINES, ORES)
    with pytest.raises(CredError):
        space.environments(torch.full((1, 10), 0.3))


def test_delivered_is_the_environments_sequential_rule():
    """``mine()`` once per frame, the yield scaled to the room left where it would overflow, from any load
    within the capacity (MO-Gymnasium's ``Minecart.mine``)."""
    def sequential(load, y, n, capacity=1.5, frames=4):
        load = load.clone()
        for _ in range(n * frames):
            room, total = capacity - load.sum(), y.sum()
            load = load + (y * room / total if total > room else y)
        return load

    g = torch.Generator().manual_seed(3)
    for _ in range(300):
        load = torch.rand(2, generator=g, dtype=torch.float64) * 0.75
        y = torch.rand(2, generator=g, dtype=torch.float64) * YIELD_RANGE[1]
        if torch.rand(1, generator=g) < 0.2:
            y[0] = 0.0
        n = int(torch.randint(0, MAX_MINES + 1, (1,), generator=g))
        assert torch.allclose(delivered(load, y, torch.tensor(n)), sequential(load, y, n), atol=1e-12)


# -- the shipped layout-conditioned policy, and design through it --------------------------------------
DOMAIN = "mo:minecart-deterministic-v0"


def test_the_check_refuses_a_policy_that_does_not_serve_the_layout():
    from credtorch.envs.gym_rollout import RolloutEnvironment
    from credtorch.learned.minecart_design import exact_front, serves

    y = default_yields()
    idle = RolloutEnvironment(map_name(y), lambda: make_designed(y), ("ore 1", "ore 2", "fuel"), 50,
                              policy=lambda obs, w: torch.full((obs.shape[0],), 5), reference_front=exact_front(y))
    assert not serves(idle, np.array([[0.4, 0.4, 0.2]]))  # never leaves the base


def _designer(method: str):
    from credtorch.envs.registry import get_domain
    from credtorch.queries.design import EnvironmentDesignConfig
    from credtorch.queries.methods import make_generator

    env = get_domain(DOMAIN).load()
    gen = make_generator(method, DOMAIN, env)
    gen.config = EnvironmentDesignConfig(num_initial=3, bo_iterations=0)
    if hasattr(gen.inner, "config") and hasattr(gen.inner.config, "num_diverse"):
        from dataclasses import replace

        gen.inner.config = replace(gen.inner.config, num_samples=20, num_diverse=4)
    return env, gen


@pytest.mark.slow
def test_a_designed_map_is_shown_only_once_checked_else_the_loop_s_map():
    from credtorch.belief.belief import Belief

    env, gen = _designer("cred")
    belief = Belief.prior(3, torch.Generator().manual_seed(0), num_samples=400)
    gen.space.check = lambda e, W: False
    q = gen.propose(belief, env, torch.Generator().manual_seed(1))
    assert q.env.name == DOMAIN and gen.gate_log[-1] == {"checked": 3, "rejected": 3, "fallback": True}
    asked = []
    gen.space.check = lambda e, W: (asked.append(e.name), len(asked) == 2)[1]
    q = gen.propose(belief, env, torch.Generator().manual_seed(1))
    assert q.env.name == asked[1] and q.env.name.startswith(DOMAIN + " yields ")
    assert gen.gate_log[-1] == {"checked": 2, "rejected": 1, "fallback": False}
    assert gen.design_record()["gate"] == {"designs": 2, "checked": 5, "rejected": 4, "fallbacks": 1}


@pytest.mark.slow
def test_the_shipped_layout_policy_s_recorded_quality_is_what_it_does():
    from credtorch.learned.minecart_design import layout_net
    from credtorch.study.front import layout_quality

    net, doc = layout_net()
    q = layout_quality(net, layouts=2)  # the first two of the recorded quality layouts
    assert q["within_1pct_per_layout"] == doc["quality"]["within_1pct_per_layout"][:2]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["mbp-ed", "cred"])
def test_cred_run_designs_minecart(method, tmp_path, capsys):
    from credtorch.apps.cli import main

    out = tmp_path / "run"
    code = main(["run", "--map", DOMAIN, "--method", method, "--iterations", "1", "--true-weights", "0.5,0.3,0.2",
                 "--seed", "0", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    import json

    rec = json.loads((out / "run.json").read_text())["log"][1]
    assert rec["info_gain"] > 0 and rec["query"]["a"]["features"] != rec["query"]["b"]["features"]
    assert rec["env"]["name"].startswith(DOMAIN)


def test_design_methods_are_refused_in_one_line_where_no_space_exists(capsys):
    from credtorch.apps.cli import main

    assert main(["run", "--map", "mo:mo-mountaincar-v0", "--method", "cred", "--true-weights", "0.5,0.3,0.2",
                 "--out", "/tmp/never_written_run", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1


def test_reused_environments_run_as_fresh_ones(layouts):
    """Designed maps share one pool of environments: a map's episodes after another layout used the pool are
    the episodes of environments made fresh for it (same moves, same rewards, same ending)."""
    from credtorch.envs.minecart_design import DesignedMaker
    from credtorch.learned.minecart_design import designed_environment

    w = torch.tensor([[0.2, 0.7, 0.1], [0.6, 0.3, 0.1], [0.1, 0.1, 0.8]], dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    DesignedMaker.pool.idle.clear()
    fresh = designed_environment(layouts[0], checked=False).policy_episodes(w, 0.3, gen)
    DesignedMaker.pool.idle.clear()
    designed_environment(layouts[1], checked=False).policy_episodes(w)  # leaves its environments in the pool
    assert DesignedMaker.pool.idle
    again = designed_environment(layouts[0], checked=False)
    for _ in range(2):  # the map's second run reuses the environments of its first
        reused = again.policy_episodes(w, 0.3, torch.Generator().manual_seed(3))
        for a, b in zip(fresh, reused):
            assert np.array_equal(a.actions, b.actions) and np.array_equal(a.rewards, b.rewards)
            assert np.array_equal(a.observations, b.observations) and a.terminated == b.terminated
