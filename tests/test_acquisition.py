"""Acquisition functions against brute force on tiny problems (every answer enumerated by hand)."""

import itertools
import math

import pytest
import torch

from credtorch.belief import (Belief, BoltzmannLikelihood, ChoiceModel, PairModel, RankingModel,
                              sample_unit_ball)
from credtorch.errors import CredError
from credtorch.queries import best_pair, information_gain
from credtorch.queries.acquisition import (ACQUISITIONS, best_pairs_by_acquisition, best_query, best_query_among,
                                           candidate_queries, get_acquisition, with_acquisition)
from credtorch.queries.base import InformationConfig, best_pairs_of_rollouts

MODELS = {"pair": PairModel(BoltzmannLikelihood(0.6)), "weak": PairModel(BoltzmannLikelihood(0.6, delta=0.3)),
          "choice3": ChoiceModel(0.6), "ranking3": RankingModel(0.6)}


def problem(model_key, P=5, N=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    k = 2 if model_key in ("pair", "weak") else 3
    feats = torch.randn(P, k, 3, generator=g, dtype=torch.float64) * 1.5
    samples = sample_unit_ball(N, 3, g)
    return feats, samples, MODELS[model_key]


def answer_probs_by_hand(model, f, w):
    """P(answer | w) for every enumerated answer, from the definitions, one number at a time."""
    tau = model.likelihood.temperature if isinstance(model, PairModel) else model.temperature
    u = [float(w @ fk) / tau for fk in f]
    if isinstance(model, PairModel):
        x, d = u[0] - u[1], model.likelihood.delta / tau
        pa, pb = 1 / (1 + math.exp(-(x - d))), 1 / (1 + math.exp(-(-x - d)))
        return [pa, pb] + ([1 - pa - pb] if model.likelihood.allows_equal else [])
    if isinstance(model, ChoiceModel):
        z = sum(math.exp(x) for x in u)
        return [math.exp(x) / z for x in u]
    out = []
    for r in itertools.permutations(range(len(u))):
        p = 1.0
        for i in range(len(u)):
            p *= math.exp(u[r[i]]) / sum(math.exp(u[r[j]]) for j in range(i, len(u)))
        out.append(p)
    return out


@pytest.mark.parametrize("key", list(MODELS))
def test_mutual_information_is_the_entropy_drop_of_a_discrete_belief(key):
    feats, samples, model = problem(key)
    got = get_acquisition("mutual_information")(feats, samples, model)
    N = samples.shape[0]
    ent = lambda p: -sum(x * math.log(x) for x in p if x > 0)  # noqa: E731
    for q in range(feats.shape[0]):
        probs = [answer_probs_by_hand(model, feats[q], samples[n]) for n in range(N)]  # [N][R]
        want = ent([1 / N] * N)
        for r in range(len(probs[0])):
            marginal = sum(probs[n][r] for n in range(N)) / N
            post = [probs[n][r] / N / marginal for n in range(N)]
            want -= marginal * ent(post)
        assert float(got[q]) == pytest.approx(want, abs=1e-10)


def test_mutual_information_of_the_strict_pair_is_information_gain():
    feats, samples, model = problem("pair", P=30, N=500)
    got = get_acquisition("mutual_information")(feats, samples, model)
    want = information_gain(feats[:, 0] - feats[:, 1], samples, model.likelihood)
    assert torch.allclose(got, want, atol=1e-12, rtol=0)


@pytest.mark.parametrize("key", list(MODELS))
def test_volume_removal_and_disagreement_by_hand(key):
    feats, samples, model = problem(key, seed=1)
    vr = get_acquisition("volume_removal")(feats, samples, model)
    dis = get_acquisition("disagreement")(feats, samples, model)
    N = samples.shape[0]
    for q in range(feats.shape[0]):
        probs = [answer_probs_by_hand(model, feats[q], samples[n]) for n in range(N)]
        R = len(probs[0])
        pbar = [sum(probs[n][r] for n in range(N)) / N for r in range(R)]
        # expected removed volume: answer r (probability pbar_r) removes the fraction 1 - pbar_r
        assert float(vr[q]) == pytest.approx(sum(pbar[r] * (1 - pbar[r]) for r in range(R)), abs=1e-12)
        votes = [max(range(R), key=lambda r: probs[n][r]) for n in range(N)]
        differ = sum(votes[a] != votes[b] for a in range(N) for b in range(N)) / N ** 2
        assert float(dis[q]) == pytest.approx(differ, abs=1e-12)


def test_max_regret_by_brute_force_over_pairs_of_samples():
    feats, samples, model = problem("pair", P=8, N=30, seed=2)
    feats[0, 1] = feats[0, 0] + torch.tensor([5.0, 5.0, 5.0], dtype=torch.float64)  # nearly everyone agrees
    got = get_acquisition("max_regret")(feats, samples, model)
    for q in range(8):
        best = 0.0
        for i in range(30):
            for j in range(30):
                ra_i, rb_i = float(samples[i] @ feats[q, 0]), float(samples[i] @ feats[q, 1])
                ra_j, rb_j = float(samples[j] @ feats[q, 0]), float(samples[j] @ feats[q, 1])
                if ra_i > rb_i and rb_j > ra_j:  # A optimal for w_i, B for w_j
                    best = max(best, (ra_i - rb_i) + (rb_j - ra_j))
        assert float(got[q]) == pytest.approx(best, abs=1e-12)
    # samples that all order the pair the same way: no regret
    agree = samples.abs() * torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64) + 1e-3
    one_way = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
    assert float(get_acquisition("max_regret")(one_way, agree, model)[0]) == 0.0
    # the same regret whatever the temperature or "about equal" answers
    assert torch.equal(got, get_acquisition("max_regret")(feats, samples, MODELS["weak"]))


@pytest.mark.parametrize("key", ["pair", "choice3", "ranking3"])
def test_thompson_is_the_best_assignment_of_one_draw(key):
    feats, samples, model = problem(key, P=6, N=50, seed=3)
    K = feats.shape[1]
    got = get_acquisition("thompson")(feats, samples, model, torch.Generator().manual_seed(7))
    idx = torch.randint(0, 50, (K,), generator=torch.Generator().manual_seed(7))
    for q in range(6):
        want = max(sum(float(samples[idx[k]] @ feats[q, perm[k]]) for k in range(K))
                   for perm in itertools.permutations(range(K)))
        assert float(got[q]) == pytest.approx(want, abs=1e-12)


def test_thompson_asks_the_draws_best_trajectories():
    g = torch.Generator().manual_seed(4)
    traj = torch.randn(8, 3, generator=g, dtype=torch.float64)
    samples = sample_unit_ball(100, 3, g)
    idx = torch.randint(0, 100, (2,), generator=torch.Generator().manual_seed(11))
    favourites = {int((traj @ samples[i]).argmax()) for i in idx}
    chosen, _, _ = best_query_among(traj, samples, 2, "pair", "thompson", generator=torch.Generator().manual_seed(11))
    if len(favourites) == 2:
        assert set(chosen) == favourites
    else:
        assert favourites <= set(chosen)


def test_random_is_reproducible():
    feats, samples, model = problem("choice3")
    a = get_acquisition("random")(feats, samples, model, torch.Generator().manual_seed(5))
    b = get_acquisition("random")(feats, samples, model, torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and bool(((a >= 0) & (a < 1)).all())


def test_what_does_not_apply_is_a_one_line_error():
    feats, samples, _ = problem("choice3")
    for key in ("choice3", "ranking3"):
        with pytest.raises(CredError, match="does not apply to a (choice|ranking) query"):
            get_acquisition("max_regret")(feats, samples, MODELS[key])
    with pytest.raises(CredError, match="unknown acquisition"):
        get_acquisition("entropy")
    with pytest.raises(CredError, match="torch.Generator"):
        get_acquisition("thompson")(feats, samples, MODELS["choice3"])
    with pytest.raises(CredError, match="K >= 2"):
        get_acquisition("mutual_information")(feats[:, :1], samples, MODELS["choice3"])
    with pytest.raises(CredError, match="2 trajectories"):
        get_acquisition("mutual_information")(feats, samples, MODELS["pair"])
    with pytest.raises(CredError, match="K >= 2"):
        candidate_queries(5, 1)
    for name, acq in ACQUISITIONS.items():  # every message is one line
        try:
            acq(feats, samples, MODELS["ranking3"], torch.Generator())
        except CredError as e:
            assert "\n" not in str(e) and name == "max_regret"


def test_ties_go_to_the_lowest_index_and_sets_are_lexicographic():
    feats, samples, model = problem("choice3", P=4)
    feats[2] = feats[0]
    feats[3] = feats[0]
    scores = get_acquisition("mutual_information")(feats, samples, model)
    feats[1] = feats[0] * 0.0  # the worst: every answer equally likely, MI 0
    best, scores = best_query(feats, samples, model)
    assert best == 0 and float(scores[1]) == pytest.approx(0.0, abs=1e-15)
    assert candidate_queries(4, 3).tolist() == [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]


def test_best_query_among_pairs_is_best_pair():
    g = torch.Generator().manual_seed(6)
    traj = torch.randn(7, 4, generator=g, dtype=torch.float64)
    samples = sample_unit_ball(2000, 4, g)
    i, j, gain, gains = best_pair(traj, samples)
    chosen, score, scores = best_query_among(traj, samples, 2)
    assert chosen == (i, j) and score == pytest.approx(gain, abs=1e-12)
    assert torch.allclose(scores, gains, atol=1e-6)
    # a choice among three and a ranking of three are scored over all C(7, 3) sets
    for qt in ("choice", "ranking"):
        chosen, score, scores = best_query_among(traj, samples, 3, qt)
        assert scores.shape == (35,) and score == float(scores.max()) and len(set(chosen)) == 3


def test_generators_take_a_named_acquisition():
    from credtorch.envs import load_mdp
    from credtorch.envs.mdp import MDPBatch
    from credtorch.queries.methods import make_generator
    from credtorch.planning.base import RandomPolicy, rollout

    mdp = load_mdp("street_3x3")
    g = torch.Generator().manual_seed(8)
    belief = Belief.prior(mdp.feature_dim, g, num_samples=2000)
    ro = rollout(RandomPolicy(MDPBatch.of(mdp), 12, torch.Generator().manual_seed(9)))
    fast = best_pairs_of_rollouts(ro, belief, InformationConfig())[0]
    slow = best_pairs_by_acquisition(ro, belief, InformationConfig(acquisition="mutual_information"))[0]
    assert torch.equal(fast.psi, slow.psi) and fast.info_gain == pytest.approx(slow.info_gain, abs=1e-12)
    for name in ACQUISITIONS:
        q1 = best_pairs_of_rollouts(ro, belief, InformationConfig(acquisition=name))[0]
        q2 = best_pairs_of_rollouts(ro, belief, InformationConfig(acquisition=name))[0]
        assert torch.equal(q1.psi, q2.psi)  # the same belief gives the same query, random ones too
        assert bool((q1.psi.abs() > 0).any()) and 0 <= q1.info_gain <= math.log(2)
    gen = make_generator("cr", "street", acquisition="volume_removal")
    assert gen.config.info.acquisition == "volume_removal" and gen.acquisition == "volume_removal"
    assert gen.propose(belief, mdp, g) is not None
    assert make_generator("rr", "street").config.info.acquisition == "mutual_information"
    with pytest.raises(CredError, match="unknown acquisition"):
        make_generator("rr", "street", acquisition="nope")
    with pytest.raises(CredError, match="does not score pairs"):
        with_acquisition(object(), "random")


def test_cred_run_and_experiment_take_an_acquisition(tmp_path, capsys):
    """--acquisition on cred run is recorded in run.json and decides the pairs; a bad name is one line, exit 2;
    an experiment's runs carry it."""
    import json

    from credtorch.apps.cli import main
    from credtorch.study.experiment import ExperimentSpec, plan_runs

    args = ["run", "--map", "arid_highlands", "--method", "cr", "--true-weights", "-0.5,-0.2,-0.6,-0.3",
            "--iterations", "2", "--quiet", "--test-map", "mill_creek"]
    logs = {}
    for name in ("mutual_information", "volume_removal"):
        assert main(args + ["--out", str(tmp_path / name), "--acquisition", name]) == 0
        run = json.loads((tmp_path / name / "run.json").read_text())
        assert run["config"]["acquisition"] == name
        logs[name] = [r["query"] for r in run["log"][1:]]
    assert logs["mutual_information"] != logs["volume_removal"]
    capsys.readouterr()
    assert main(args + ["--out", str(tmp_path / "bad"), "--acquisition", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown acquisition 'nope'" in err and not (tmp_path / "bad").exists()
    _, runs = plan_runs(ExperimentSpec("gridworld", users=1, acquisition="thompson").resolved())
    assert {r.acquisition for r in runs} == {"thompson"}
