"""The ``cred`` command end to end, and every kind of bad input a user can cause: one line, exit 2."""

import json

import pytest

from credtorch.apps.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_json_grid(capsys):
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "-0.5,-0.2,-0.6,-0.3", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert set(res) >= {"states", "features", "return", "reached_goal"}
    assert res["states"][0] == [0, 0] and res["states"][-1] == [14, 14] and res["reached_goal"]
    # features count the terrain of each entered cell: one per move
    assert sum(res["features"]) == len(res["states"]) - 1
    w = [-0.5, -0.2, -0.6, -0.3]
    # the JSON states the model it optimised, enough to recompute the return
    model = res["model"]
    assert model["name"] == "route-cost" and model["discount"] == 1.0 and model["horizon"] is None
    assert res["move_costs"] == pytest.approx([model["step_cost"] * 1.0] * (len(res["states"]) - 1))
    assert res["return"] == pytest.approx(sum(a * b for a, b in zip(w, res["features"])) - sum(res["move_costs"])
                                          + model["goal_reward"])
    assert len({tuple(s) for s in res["states"]}) == len(res["states"])  # no state twice


def test_plan_with_zero_weights_takes_a_direct_route(capsys):
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "0,0,0,0", "--json")
    res = json.loads(out)
    assert code == 0 and len(res["states"]) - 1 == 28  # the fewest moves from (0, 0) to (14, 14)
    code, out, err = run(capsys, "plan", "--map", "arid_highlands", "--weights", "0,0,0,0", "--json",
                         "--model", "undiscounted")
    res = json.loads(out)
    assert res["model"] == {"name": "undiscounted", "discount": 1.0, "goal_reward": res["goal_bonus"],
                            "horizon": 56, "step_cost": 0.0}
    assert len(res["states"]) - 1 == 56  # the old model walks back and forth until the horizon runs out


def test_plan_json_street_with_start_and_goal(capsys):
    code, out, _ = run(capsys, "plan", "--map", "street_3x3", "--weights", "-0.3,-0.3,-0.3", "--start", "2",
                       "--goal", "6", "--json")
    assert code == 0
    res = json.loads(out)
    assert res["states"][0] == 2 and res["states"][-1] == 6 and res["reached_goal"]
    code, out, _ = run(capsys, "plan", "--map", "san_francisco", "--weights", "-0.2,-0.5,-0.8", "--json")
    assert code == 0 and all(isinstance(s, int) for s in json.loads(out)["states"])


def test_plan_text_and_grid_start(capsys):
    code, out, _ = run(capsys, "plan", "--map", "coastal_village", "--weights", "0.1,-0.5,-0.5,0.2",
                       "--start", "7,7")
    assert code == 0 and "from (7,7) to (14,14)" in out


def test_maps_list_and_show(capsys, tmp_path):
    code, out, _ = run(capsys, "maps", "list")
    assert code == 0
    for name in ("arid_highlands", "crossroads_pass", "coastal_village", "forest_desert", "street_3x3",
                 "helsinki", "karhula", "san_francisco"):
        assert name in out
    for name, w in (("forest_desert", "-0.4,-0.4,-0.4,-0.4"), ("street_3x3", "-0.5,-0.5,-0.5"),
                    ("helsinki", None)):
        png = tmp_path / f"{name}.png"
        args = ["maps", "show", name, "--out", str(png)] + (["--weights", w] if w else [])
        code, _, err = run(capsys, *args)
        assert code == 0, err
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000


def bad_grid(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return str(path)


GOOD = {"name": "t", "legend": {"b": "brick", "v": "gravel", "s": "sand", "g": "grass"},
        "rows": ["bvs", "gsb", "vvg"]}


@pytest.mark.parametrize("change, message", [
    ({"rows": ["bvx", "gsb", "vvg"]}, "unknown terrain letter 'x'"),
    ({"rows": ["bvs", "gs", "vvg"]}, "ragged rows"),
    ({"start": [5, 0]}, "start [5, 0] is off the 3 x 3 map"),
    ({"goal": [0, -1]}, "goal [0, -1] is off"),
    ({"legend": {"b": "lava"}}, "unknown terrain 'lava'"),
    ({"rows": []}, "'rows' must be a non-empty list"),
    ({"start": "top"}, "'start' must be [row, col]"),
])
def test_bad_grid_maps(capsys, tmp_path, change, message):
    path = bad_grid(tmp_path, "m.json", {**GOOD, **change})
    code, out, err = run(capsys, "plan", "--map", path, "--weights", "-0.1,-0.1,-0.1,-0.1")
    assert code == 2 and out == ""
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_unreachable_goal_and_invalid_json(capsys, tmp_path):
    # a 1 x 3 map whose goal is cut off cannot happen on a grid (every move is allowed), so use a street
    import networkx as nx
    import osmnx as ox

    G = nx.MultiDiGraph(crs="EPSG:4326")
    for n, x in ((1, 0.0), (2, 1.0), (3, 2.0)):
        G.add_node(n, x=x, y=0.0)
    G.add_edge(1, 2, length=10.0, travel_time=1.0)
    G.add_edge(2, 1, length=10.0, travel_time=1.0)
    G.add_edge(3, 2, length=10.0, travel_time=1.0)
    path = tmp_path / "cut.graphml"
    ox.save_graphml(G, path)
    code, _, err = run(capsys, "plan", "--map", str(path), "--weights", "-0.1,-0.1,0", "--start", "1",
                       "--goal", "3")
    assert code == 2 and "cannot be reached" in err and err.count("\n") == 1
    code, _, err = run(capsys, "plan", "--map", bad_grid(tmp_path, "x.json", "{not json"), "--weights", "0,0,0,0")
    assert code == 2 and "not valid JSON" in err


@pytest.mark.parametrize("edge, message", [
    ({"travel_time": 1.0}, "has no 'length'"),
    ({"length": 5.0}, "has no 'travel_time'"),
    ({"length": -5.0, "travel_time": 1.0}, "must be finite and non-negative"),
    ({"length": float("nan"), "travel_time": 1.0}, "must be finite and non-negative"),
])
def test_bad_street_graphs(capsys, tmp_path, edge, message):
    import networkx as nx
    import osmnx as ox

    G = nx.MultiDiGraph(crs="EPSG:4326")
    G.add_node(1, x=0.0, y=0.0)
    G.add_node(2, x=1.0, y=0.0)
    G.add_edge(1, 2, **edge)
    G.add_edge(2, 1, length=3.0, travel_time=1.0)
    path = tmp_path / "bad.graphml"
    ox.save_graphml(G, path)
    code, _, err = run(capsys, "plan", "--map", str(path), "--weights", "-0.1,-0.1,0")
    assert code == 2 and message in err and err.count("\n") == 1


@pytest.mark.parametrize("argv, message", [
    (["plan", "--map", "arid_highlands", "--weights", "-0.5,-0.5"], "need 4 components"),
    (["plan", "--map", "arid_highlands", "--weights", "0.9,0.9,0,0"], "norm <= 1"),
    (["plan", "--map", "arid_highlands", "--weights", "a,b,c,d"], "comma-separated numbers"),
    (["plan", "--map", "arid_highlands", "--weights", "nan,0,0,0"], "finite"),
    (["plan", "--map", "/no/such/map.json", "--weights", "0,0,0,0"], "no such map file"),
    (["plan", "--map", "atlantis", "--weights", "0,0,0,0"], "unknown map 'atlantis'"),
    (["plan", "--map", "arid_highlands", "--weights", "0,0,0,0", "--start", "99,0"], "off the 15 x 15 map"),
    (["plan", "--map", "arid_highlands", "--weights", "0,0,0,0", "--start", "north"], "'row,col'"),
    (["plan", "--map", "san_francisco", "--weights", "0,0,0", "--goal", "12345"], "not a state"),
    (["maps", "show", "arid_highlands", "--out", "/no/such/dir/x.png"], "does not exist"),
    (["maps", "show", "arid_highlands", "--out", "x.txt"], "must end in .png"),
])
def test_bad_arguments(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["plan", "--map", "arid_highlands"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--weights" in err


def test_bench_prints_the_promised_keys(capsys):
    code, out, _ = run(capsys, "bench", "--json", "--quick", "--core-only")
    res = json.loads(out)
    assert code == 0
    assert res["value_iteration"]["grid15_solves_per_s"] > 0
    assert res["mcmc"]["effective_samples_per_s"] > 0
    assert res["information_gain"]["pair_samples_per_s"] > 0
