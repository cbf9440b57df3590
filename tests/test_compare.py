"""``cred compare-queries``: every method's query scored on the same beliefs (credtorch.study.compare)."""

import json

import numpy as np
import pytest
import torch

from credtorch.apps.cli import main
from credtorch.core.metrics import evenly_spaced
from credtorch.core.users import ground_truth_weights
from credtorch.errors import CredError
from credtorch.queries.information import information_gain
from credtorch.queries.methods import METHODS
from credtorch.study.compare import (ask, compare_queries, compare_seeds, query_seed, random_answer_beliefs,
                               training_map)

CHEAP = ("rr", "mbp", "cr")


@pytest.fixture(scope="module")
def street_result():
    """Every method at the beliefs after 1 answer of users 0 and 1 (street: the cheap domain)."""
    torch_state, np_state = torch.get_rng_state(), np.random.get_state()
    res = compare_queries("street", answers=(1,), users=2, seed=0)
    # no global random state read or changed
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], np_state[1])
    return res


@pytest.mark.slow  # the module fixture runs every method, CRED and MBP+ED included (~10-30 s)
def test_same_seed_same_gains(street_result):
    again = compare_queries("street", answers=(1,), users=2, seed=0, methods=CHEAP)
    # the same gains, and a method's gain does not depend on which other methods ran beside it
    for m in CHEAP:
        assert again["users"]["1"][m] == street_result["users"]["1"][m]
    other = compare_queries("street", answers=(1,), users=1, seed=1, methods=("cr",))
    assert other["users"]["1"]["cr"][0] != street_result["users"]["1"]["cr"][0]


def test_same_seed_same_gains_cheap():
    a = compare_queries("street", answers=(1,), users=1, seed=0, methods=("cr",))
    b = compare_queries("street", answers=(1,), users=1, seed=0, methods=("cr",))
    assert a["users"] == b["users"] and a["tests"] == b["tests"] == {"1": {}}


def test_beliefs_continue_one_answer_stream():
    env, train = training_map("street")
    w = ground_truth_weights(train.feature_dim, 10, seed=0)[0]
    b = random_answer_beliefs(train, w, 0, 0, [2, 1, 0])
    assert set(b) == {0, 1, 2}
    assert [b[k].num_answers for k in (0, 1, 2)] == [0, 1, 2]
    assert torch.equal(b[2].psi[:1], b[1].psi) and torch.equal(b[2].answers[:1], b[1].answers)


@pytest.mark.slow  # the module fixture runs every method, CRED and MBP+ED included (~10-30 s)
def test_every_query_is_scored_by_the_same_information_gain(street_result):
    """Each method's recorded gain is its query's information gain (Eq. 2) on the same belief samples."""
    env, train = training_map("street")
    w = ground_truth_weights(train.feature_dim, 10, seed=0)[1]
    belief = random_answer_beliefs(train, w, 0, 1, [1])[1]
    samples = evenly_spaced(belief.samples, 5000).to(torch.float64)
    seed = query_seed(compare_seeds(0, 1)[2], 1)
    for m in METHODS:
        q, seconds = ask(m, "street", env, train, belief, seed)
        assert seconds >= 0.0
        assert q.info_gain == street_result["users"]["1"][m][1]  # what compare_queries recorded for user 1
        again = float(information_gain(q.psi.view(1, -1).to(torch.float64), samples, belief.likelihood)[0])
        assert again == pytest.approx(q.info_gain, abs=1e-9), m
        assert 0.0 <= again <= np.log(2) + 1e-12


def _check_schema(res, answers, methods, users):
    assert set(res) >= {"answers", "users", "tests"}
    keys = [str(k) for k in answers]
    assert list(res["answers"]) == keys and list(res["users"]) == keys and list(res["tests"]) == keys
    for k in keys:
        assert list(res["answers"][k]) == list(methods)
        for m in methods:
            cell = res["answers"][k][m]
            assert set(cell) == {"info_gain", "seconds"}
            gains = res["users"][k][m]
            assert len(gains) == users and all(isinstance(g, float) for g in gains)
            assert cell["info_gain"] == pytest.approx(np.mean(gains))
        if "cred" in methods:
            assert set(res["tests"][k]) == set(methods) - {"cred"}
            for t in res["tests"][k].values():
                assert set(t) >= {"p", "p_holm", "mean_diff", "ci"} and len(t["ci"]) == 2
        else:
            assert res["tests"][k] == {}
    json.dumps(res, allow_nan=False)  # strict JSON: a test that cannot be computed is null, not NaN


@pytest.mark.slow  # the module fixture runs every method, CRED and MBP+ED included (~10-30 s)
def test_json_schema(street_result):
    _check_schema(street_result, [1], METHODS, 2)
    t = street_result["tests"]["1"]["cr"]
    d = np.array(street_result["users"]["1"]["cred"]) - np.array(street_result["users"]["1"]["cr"])
    assert t["mean_diff"] == pytest.approx(d.mean())
    assert t["p"] is None or t["p_holm"] >= t["p"]


def test_cli_json_and_table(capsys):
    code = main(["compare-queries", "--domain", "street", "--answers", "1", "0", "--users", "1",
                 "--methods", "cr", "rr", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    _check_schema(json.loads(out), [0, 1], ("rr", "cr"), 1)
    code = main(["compare-queries", "--domain", "street", "--answers", "0", "--users", "1", "--methods", "cr"])
    out, err = capsys.readouterr()
    assert code == 0 and "| CR |" in out


@pytest.mark.parametrize("argv, message", [
    (["--domain", "street", "--users", "0"], "--users must lie in 1..10"),
    (["--domain", "street", "--users", "11"], "--users must lie in 1..10"),
    (["--domain", "street", "--answers", "3", "-1"], "--answers must lie in 0..1,000, got -1"),
    (["--domain", "street", "--methods", "xx"], "unknown method 'xx'"),
    (["--domain", "street", "--seed", "0", "0"], "--seed values must be distinct"),
    (["--domain", "street", "--seed", "0", "-1"], "--seed must lie in 0..2,147,483,647, got -1"),
    (["--domain", "moon"], "invalid choice: 'moon'"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, message):
    try:
        code = main(["compare-queries", *argv])
    except SystemExit as e:  # argparse's usage errors (an unknown --domain choice)
        code = e.code
    out, err = capsys.readouterr()
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err and out == ""


def test_several_seeds_pool_their_users(capsys):
    """``--seed 0 1``: each seed's users are its own single-seed run's, concatenated in seed order, and
    the means and paired tests run over all of them; one seed is today's result unchanged."""
    from credtorch.study.compare import paired_tests, pool_seeds

    kw = dict(answers=(1,), users=2, methods=("rr", "cr", "cred"))
    a, b = compare_queries("street", seed=0, **kw), compare_queries("street", seed=1, **kw)
    assert pool_seeds([a]) is a
    code = main(["compare-queries", "--domain", "street", "--answers", "1", "--users", "2", "--methods", "rr",
                 "cr", "cred", "--seed", "0", "1", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    pooled = json.loads(out)
    assert pooled["config"]["seeds"] == [0, 1] and "seed" not in pooled["config"]
    assert pooled["config"]["units"] == [[0, 0], [0, 1], [1, 0], [1, 1]]
    for m in ("rr", "cr", "cred"):
        v = a["users"]["1"][m] + b["users"]["1"][m]
        assert pooled["users"]["1"][m] == v
        assert pooled["answers"]["1"][m]["info_gain"] == pytest.approx(np.mean(v))
    assert pooled["tests"]["1"] == json.loads(json.dumps(paired_tests({m: pooled["users"]["1"][m]
                                                                        for m in ("rr", "cr", "cred")})))
    assert pooled["tests"]["1"]["rr"]["n"] == 4 and set(pooled["tests"]["1"]) == {"rr", "cr"}
    code = main(["compare-queries", "--domain", "street", "--answers", "1", "--users", "1", "--methods", "cr",
                 "--seed", "0", "1"])
    out, err = capsys.readouterr()
    assert code == 0 and "seeds 0, 1: 2 users" in out
    with pytest.raises(CredError, match="same domain"):
        pool_seeds([a, compare_queries("street", seed=1, answers=(1,), users=1, methods=("rr", "cr"))])
