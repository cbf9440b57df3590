"""evaluate/test_maps/routes.py and the two test maps whose users' routes differ most (``mill_creek``, ``sf_central``).

Definitions (the script's docstring): a weight's optimal route is the state sequence of the rollout of its
exact float64 optimal policy; routes are the same when their state sequences are identical; a route
detours when it takes more moves than ``mdp.hops_to_goal()[mdp.start]``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from credtorch.core.metrics import route_diversity
from credtorch.envs import GridWorld, load_environment

MILL_CREEK = "mill_creek"
SF_CENTRAL = "sf_central"


@pytest.fixture(scope="module")
def tmr(script):
    return script("evaluate/test_maps/routes.py")


def _detour_grid() -> GridWorld:
    """3 x 3, start (0, 0), goal (0, 2); terrain (b brick, v gravel, s sand, g grass)::

        v s g        states 0 1 2
        b b b               3 4 5
        g g g               6 7 8

    The only 2-move route is 0 -> 1 -> 2 (through the sand cell 1). Under ``route-cost`` a move onto
    terrain k costs 1.05 - w_k (every feature vector is one-hot)."""
    terrain = np.array([[1, 2, 3], [0, 0, 0], [3, 3, 3]])
    return GridWorld("detour3", terrain, (0, 0), (0, 2))


# brick lover, sand hater: direct 1.45 + 1.05 = 2.50; around the brick row 3 * 0.15 + 1.05 = 1.50
BRICK = [0.9, 0.0, -0.4, 0.0]
# sand lover: direct 0.55 + 1.05 = 1.60; around 3 * 1.55 + 1.05 = 5.70
SAND = [-0.5, 0.0, 0.5, 0.0]
# mild brick lover: direct 1.05 + 1.05 = 2.10 beats around 3 * 0.75 + 1.05 = 3.30
MILD = [0.3, 0.0, 0.0, 0.0]


def test_routes_and_detours_on_a_hand_made_map(tmr):
    """Every route by hand, state by state, and the counts of the four weights (two of them equal)."""
    mdp = _detour_grid().to_mdp()
    w = torch.tensor([BRICK, SAND, BRICK, MILD], dtype=torch.float64)
    around, direct = (0, 3, 4, 5, 2), (0, 1, 2)
    assert tmr.fewest_moves(mdp) == 2
    assert tmr.optimal_routes(mdp, w) == [around, direct, around, direct]
    c = tmr.count_routes(mdp, w)
    assert c.moves == (4, 2, 4, 2)
    assert (c.weights, c.distinct, c.detouring_weights, c.detouring_distinct, c.fewest_moves) == (4, 2, 2, 1, 2)
    assert route_diversity(mdp, w).distinct == c.distinct  # the library's count agrees


def test_ties_between_shortest_routes_are_one_route_each(tmr):
    """On a 3 x 3 all-grass map (corner to corner) every 4-move route ties for ``w = 0`` and for any
    weights; the planner breaks ties toward the lowest action (up, down, left, right), so every weight
    takes down, down, right, right, and nobody detours."""
    mdp = GridWorld("grass3", np.full((3, 3), 3), (0, 0), (2, 2)).to_mdp()
    w = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.1, -0.3, 0.2, 0.5], [-0.6, 0.2, 0.1, -0.7]], dtype=torch.float64)
    assert tmr.optimal_routes(mdp, w) == [(0, 3, 6, 7, 8)] * 3
    c = tmr.count_routes(mdp, w)
    assert (c.distinct, c.detouring_weights, c.detouring_distinct, c.fewest_moves) == (1, 0, 0, 4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mill_creek_users_detour(tmr, seed):
    """The new grid test map: at least 3 of the 10 ground-truth users' optimal routes are longer than the
    fewest-move route (28 moves) and they take at least 5 distinct routes (measured: seed 0 6 and 9,
    seed 1 5 and 8, seed 2 6 and 8). Seed 0 is the requirement; seeds 1 and 2 hold as well."""
    env = load_environment(MILL_CREEK)
    assert isinstance(env, GridWorld) and env.shape == (15, 15)
    assert (env.start, env.goal) == ((0, 0), (14, 14))
    mdp = env.to_mdp()
    c = tmr.count_routes(mdp, tmr.users(mdp.feature_dim, seed))
    assert c.fewest_moves == 28
    assert c.detouring_weights >= 3
    assert c.distinct >= 5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_table_one_gridworld_groups(tmr, seed):
    """Table I's first GridWorld group holds maps that tell the experiment's users apart: on each of them at
    least 5 of each seed's 10 users detour and the 10 take at least 8 distinct routes; on the paper's three
    test maps (their own group) every user takes a fewest-move route."""
    from credtorch.queries.methods import DEFAULT_TEST_MAPS, TEST_MAP_GROUPS

    (title, apart, paper), (_, ties, paper_ties) = TEST_MAP_GROUPS["gridworld"]
    assert not paper and paper_ties and set(apart) == {MILL_CREEK, "water_meadows"}
    assert set(apart) | set(ties) == set(DEFAULT_TEST_MAPS["gridworld"])
    for name in apart:
        mdp = load_environment(name).to_mdp()
        c = tmr.count_routes(mdp, tmr.users(mdp.feature_dim, seed))
        assert c.detouring_weights >= 5 and c.distinct >= 8, (name, c)
    for name in ties:
        mdp = load_environment(name).to_mdp()
        assert tmr.count_routes(mdp, tmr.users(mdp.feature_dim, seed)).detouring_weights == 0, name


def test_table_one_street_groups(tmr):
    """Table I's first street group: two real maps on which 40 unit-ball users (seed 0) take at least 8
    distinct optimal routes (10 and 9), the bundled graphs of helsinki and sf_central between the endpoints
    the search of evaluate/test_maps/street_features.py chose; the paper's three stay in their own group."""
    from credtorch.envs.maps import LONG_ENDPOINTS
    from credtorch.queries.methods import DEFAULT_TEST_MAPS, TEST_MAP_GROUPS

    (_, apart, paper), (_, papers, is_paper) = TEST_MAP_GROUPS["street"]
    assert not paper and is_paper and papers == ("helsinki", "sf_north", "sf_south")
    assert set(apart) | set(papers) == set(DEFAULT_TEST_MAPS["street"])
    W = tmr.ball_weights(40, 3, 0)
    for name, want in zip(apart, (10, 9)):
        env = load_environment(name)
        assert (env.start, env.goal) == LONG_ENDPOINTS[name]
        assert route_diversity(env.to_mdp(), W).distinct == want >= 8, name


@pytest.mark.slow
def test_long_street_endpoints_are_the_searched_ones(script):
    """The endpoints of sf_central_long are what the documented search returns (the search itself, rerun)."""
    from credtorch.envs.maps import LONG_ENDPOINTS

    sf = script("evaluate/test_maps/street_features.py")
    start, goal, distinct, edges = sf.most_distinct_endpoints("sf_central")
    assert (start, goal) == LONG_ENDPOINTS["sf_central_long"] and (distinct, edges) == (9, 22)


def test_water_meadows_one_fewest_move_route():
    """water_meadows runs from the middle of the west edge to the middle of the east edge: its only
    fewest-move route is the straight road of row 7 (14 moves), so the optimal route of w = 0 is that road
    and any other route detours; a sand lover keeps to it (sand ford, then it is the shortest), a brick
    lover leaves it for the brick yard and the quay (2 extra moves each)."""
    env = load_environment("water_meadows")
    assert isinstance(env, GridWorld) and env.shape == (15, 15)
    assert (env.start, env.goal) == ((7, 0), (7, 14))
    mdp = env.to_mdp()
    assert int(mdp.hops_to_goal()[mdp.start]) == 14
    from credtorch.planning import ValueIteration, rollout

    w = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.6, -0.2, -0.3, -0.3]], dtype=torch.float64)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    road = [7 * 15 + c for c in range(15)]
    assert ro.states[0, 0, :15].tolist() == road and int(ro.length[0, 0]) == 14
    brick = ro.states[0, 1, : int(ro.length[0, 1]) + 1].tolist()
    assert int(ro.length[0, 1]) > 14 and {6 * 15 + 5, 8 * 15 + 11} <= set(brick)


def test_sf_central_loads_and_ball_weights_take_many_routes(tmr):
    """The new street test map: a piece of the San Francisco graph with raster elevation, mixed road
    classes and speeds; 200 unit-ball weights (seed 0) take at least 8 distinct optimal routes (9)."""
    env = load_environment(SF_CENTRAL)
    G = env.graph
    assert G.graph["elevation_source"] == "sf_downtown_dem.tif"
    assert G.graph["center_point"] == "37.7950000,-122.4030000"
    assert len({float(d["speed_kph"]) for _, _, d in G.edges(data=True)}) >= 4
    mdp = env.to_mdp()
    assert mdp.feature_dim == 3 and 150 <= mdp.num_states <= 350
    w = tmr.ball_weights(200, 3, 0)
    assert route_diversity(mdp, w).distinct >= 8


def test_script_writes_the_tables(tmr, tmp_path):
    """``main`` on one map file and one seed writes routes.json and a markdown row for it."""
    path = tmp_path / "detour3.json"
    path.write_text(json.dumps(_detour_grid().to_json()))
    assert tmr.main(["--maps", str(path), "--seeds", "0", "--weights", "20", "--out", str(tmp_path / "out")]) == 0
    data = json.loads((tmp_path / "out" / "routes.json").read_text())
    (row,) = data["rows"]
    assert row["map"] == "detour3" and row["fewest_moves"] == 2 and row["states"] == 9
    assert sum(m > 2 for m in row["seeds"]["0"]["user_moves"]) == row["seeds"]["0"]["detouring_users"]
    assert "| detour3 | gridworld | 9 | 2 |" in (tmp_path / "out" / "routes.md").read_text()
