"""Which acquisition learns the reward best: CR (or CRED) on GridWorld (or the street domain) under each of the
six acquisitions (:data:`credtorch.queries.acquisition.ACQUISITIONS`), the simulated user as the unit.

    python -m evaluate.queries --part acquisitions       # CR, GridWorld, 10 users, 15 answers
    python -m evaluate.queries --part acquisitions --domain street --seeds 0 1 2 --answers 30 --workers 2 --out DIR
    python -m evaluate.queries --part acquisitions --users 3 --answers 5 --out /tmp/acq

Users: the first ``--users`` ground-truth users of each of ``--seeds``, a user being ``(seed, user)``. The
test metrics of a run are means over the first group of the domain's test maps (the maps whose users' routes
differ, :data:`credtorch.queries.methods.TEST_MAP_GROUPS`). Beside them, H1's score: a user's mean
information gain over iterations 1-10.

Two parts, both paired by user, each acquisition against mutual information (the paper's, Eq. 2):

Full runs
    For each user ``u`` of ``ground_truth_users("gridworld", 4, seed)`` (the first ``users``) and each
    acquisition, one run of CR (:func:`credtorch.study.experiment.execute_run`) on the default training map
    (``DEFAULT_TRAIN_MAP``), ``answers`` answers, evaluated on the default test maps after every answer, the
    default horizon and candidate budget. The runs of one user share their seeds
    (:func:`~credtorch.study.experiment.run_seeds`): the user's answer stream and the algorithm's stream are
    the same under every acquisition, so the acquisitions differ only in which pair they pick. Recorded per
    iteration: the three policy metrics (each the mean over the test maps) and the information gain (the
    chosen pair's mutual information on the belief before the answer, whatever the acquisition).
    Compared: each metric at the last iteration, the *AUC* of policy accuracy, the mean of a user's
    policy accuracy over iterations ``1..answers`` (the area under its learning curve divided by its length),
    and H1's information gain (the mean of the chosen pairs' over iterations 1-10).

At the same beliefs
    For each user the beliefs after ``3`` and ``10`` answered random (RR) queries
    (:func:`credtorch.study.compare.random_answer_beliefs`, as ``cred compare-queries``; CR only: CRED's
    candidates are its designed environments'). At each belief one
    set of CR candidates (its ``M`` counterfactual routes on the training map, drawn once with the query seed
    of ``cred compare-queries``, :func:`~credtorch.study.compare.query_seed`); each acquisition picks its pair
    from those same candidates, as it does in a run (:func:`credtorch.queries.base.best_pairs_of_rollouts`).
    Scores of the chosen pair ``psi``:

    (a) ``mutual_information``: its mutual information (Eq. 2, nats, on 5,000 evenly strided belief samples).
        It is what the mutual-information acquisition maximises, so it favours that acquisition by
        construction; the other acquisitions can only tie it.
    (b) ``error_reduction``: ``||m - w*||^2 - E_I ||m_I - w*||^2``, the expected drop of the squared distance
        of the belief's mean ``m`` to the true weights ``w*`` after the simulated answer ``I``. The
        expectation is over ``I = +1, -1`` with the true user's probabilities ``P(I | w*)`` (Eq. 1); the
        posterior mean ``m_I`` reweights the belief's equally weighted samples ``w_n`` by ``P(I | w_n)``
        (importance weights: exact for the sample belief). Positive: the answer is expected to bring the mean
        closer to the truth.

Statistics (:mod:`credtorch.study.stats`, :func:`~credtorch.study.stats.compare_with_reference` with
mutual information as the reference): per metric, 95 % percentile-bootstrap intervals over users (10,000
resamples, seed 0) of each acquisition's mean; two-sided Wilcoxon signed-rank tests of each acquisition
against mutual information paired by user, Holm-corrected over the 5 comparisons of that metric; the mean
paired difference *acquisition - mutual information* with its bootstrap interval (every metric here is
better when larger). A test with every difference zero has ``p = None`` ("all differences zero", as
:func:`~credtorch.study.stats.paired_wilcoxon` has it): not significant. An acquisition "differs" only where
its Holm-adjusted p is below 0.05.

Writes ``acquisitions.json`` (settings, per-user curves and scores, statistics), ``acquisitions.md`` and
``learning_curves.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from credtorch.core.metrics import evenly_spaced
from credtorch.envs.mdp import MDPBatch
from credtorch.core.users import ground_truth_users
from credtorch.planning.horizon import DEFAULT_HORIZON
from credtorch.queries.acquisition import ACQUISITIONS, DEFAULT_ACQUISITION
from credtorch.queries.base import best_pairs_of_rollouts
from credtorch.queries.information import information_gain
from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP, first_test_maps, make_generator
from credtorch.study.compare import compare_seeds, query_seed, random_answer_beliefs, training_map
from credtorch.study.experiment import RunSpec, execute_run
from credtorch.study.stats import (UserMatrix, bootstrap_mean_ci, compare_with_reference, unit_of, user_curves,
                                   user_matrix)

ROOT = Path(__file__).resolve().parents[2]
DOMAIN, METHOD, SEED = "gridworld", "cr", 0
METRICS = ("reward_difference_pct", "policy_accuracy", "jaccard")
#: the compared quantities of the full runs: the metrics at the last iteration, the AUC of policy accuracy, and
#: H1's information gain over iterations 1-10
RUN_SCORES = METRICS + ("policy_accuracy_auc", "info_gain_1_10")
H1_ITERATIONS = 10
BELIEF_SCORES = ("mutual_information", "error_reduction")
BELIEF_ANSWERS = (3, 10)
REFERENCE = DEFAULT_ACQUISITION


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


# -- full runs ---------------------------------------------------------------------------------------
def _one_run(task) -> dict:
    method, train, tests, weights, answers, seed, u, a = task
    torch.set_num_threads(1)
    spec = RunSpec(method, train, tuple(weights), answers, seed, tests, u, acquisition=a)
    t0 = time.perf_counter()
    res, _ = execute_run(spec)
    secs = time.perf_counter() - t0
    log = [{k: e.get(k) for k in ("iteration", "entropy", "info_gain", "answer", "seconds", "metrics")}
           for e in res["log"]]
    return {"method": a, "seed": seed, "user": u, "seconds": secs, "log": log, "budget": res["budget"],
            "horizon": res["horizon"]["rule"]}


def full_runs(users: int, answers: int, acquisitions: Sequence[str], seeds: Sequence[int] = (SEED,),
              domain: str = DOMAIN, method: str = METHOD, workers: int = 1, progress=None) -> dict:
    """The run of ``method`` for every (user, acquisition): ``{"runs": [{"method": acquisition, "seed", "user",
    "log", "seconds"}], "test_maps", "budget", "horizon"}``, the log entries cut to what the study reads
    (iteration, entropy, info_gain, answer, seconds, metrics), in the layout :mod:`credtorch.study.stats`
    reads; on ``workers`` processes."""
    train, tests = DEFAULT_TRAIN_MAP[domain], tuple(DEFAULT_TEST_MAPS[domain])
    dim = training_map(domain)[1].feature_dim
    tasks = [(method, train, tests, ground_truth_users(domain, dim, seed=seed)[u].tolist(), answers, seed, u, a)
             for seed in seeds for u in range(users) for a in acquisitions]
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            runs = list(pool.imap(_one_run, tasks))
    else:
        runs = [_one_run(t) for t in tasks]
    maps = list(first_test_maps(domain))
    if progress is not None:
        for r in runs:
            progress(f"seed {r['seed']} user {r['user']} {r['method']}: {r['seconds']:.1f} s, final policy accuracy "
                     f"{np.mean([r['log'][-1]['metrics'][t]['policy_accuracy'] for t in maps]):.3f}")
    budget, horizon = runs[-1]["budget"], runs[-1]["horizon"]
    for r in runs:
        del r["budget"], r["horizon"]
    return {"runs": runs, "test_maps": list(tests), "train_map": train, "budget": budget, "horizon": horizon,
            "maps": maps}


def run_values(runs: dict, acquisitions: Sequence[str], answers: int) -> dict:
    """Per-user values ``{score: UserMatrix}`` of :data:`RUN_SCORES` (the metrics over ``runs["maps"]``), and
    the per-user curves ``{metric or "info_gain": {acquisition: [[value at iteration 0..answers] per user]}}``."""
    its = list(range(answers + 1))
    maps = runs.get("maps")
    mats = {m: user_matrix(runs, acquisitions, m, answers, maps) for m in METRICS}
    units = list(mats[METRICS[0]].units)
    curves = {m: {a: user_curves(runs, a, m, its, units, maps) for a in acquisitions} for m in METRICS}
    auc = np.column_stack([curves["policy_accuracy"][a][:, 1:].mean(axis=1) for a in acquisitions])
    mats["policy_accuracy_auc"] = UserMatrix(tuple(units), tuple(acquisitions), auc)
    gains = {}
    for a in acquisitions:
        by_unit = {unit_of(r): r for r in runs["runs"] if r["method"] == a}
        gains[a] = np.array([[_gain(by_unit.get(tuple(u)), i) for i in its] for u in units], dtype=float)
    curves["info_gain"] = gains
    h1 = np.column_stack([np.nanmean(gains[a][:, 1:H1_ITERATIONS + 1], axis=1) for a in acquisitions])
    mats["info_gain_1_10"] = UserMatrix(tuple(units), tuple(acquisitions), h1)
    return {"matrices": mats, "curves": curves, "units": units}


def _gain(run: dict | None, iteration: int) -> float:
    """The run's information gain at ``iteration`` (``nan`` at iteration 0, or where it has none)."""
    e = next((e for e in (run or {}).get("log", []) if e["iteration"] == iteration), None)
    g = None if e is None else e.get("info_gain")
    return math.nan if g is None else float(g)


# -- at the same beliefs -----------------------------------------------------------------------------
def error_reduction(samples: torch.Tensor, psi: torch.Tensor, true_w: torch.Tensor, likelihood) -> float:
    """``||m - w*||^2 - E_I ||m_I - w*||^2`` (module docstring, (b)): ``samples`` ``[N, D]`` equally weighted,
    ``psi`` ``[D]``, ``true_w`` ``[D]``; float64. Strict answers ``I = +1, -1``."""
    s = samples.to(torch.float64)
    psi = psi.to(torch.float64).view(1, -1)
    w = true_w.to(torch.float64).view(-1)
    p = likelihood.prob_prefer_a(psi, s)[0]  # [N]: P(I = +1 | w_n)
    p_true = float(likelihood.prob_prefer_a(psi, w.view(1, -1))[0, 0])
    before = float(((s.mean(0) - w) ** 2).sum())
    after = 0.0
    for prob_true, lik in ((p_true, p), (1.0 - p_true, 1.0 - p)):
        m = (lik[:, None] * s).sum(0) / lik.sum()
        after += prob_true * float(((m - w) ** 2).sum())
    return before - after


def same_beliefs(users: int, acquisitions: Sequence[str], belief_answers: Sequence[int] = BELIEF_ANSWERS,
                 seeds: Sequence[int] = (SEED,), domain: str = DOMAIN, progress=None) -> dict:
    """Per answer count, score and acquisition, the per-user scores of the pair each acquisition picks among
    the same CR candidates at the same belief (module docstring): ``{"k": {score: {acquisition: [..]}}}``,
    plus the chosen pairs' ``psi``."""
    env, train = training_map(domain)
    ks = sorted(set(int(k) for k in belief_answers))
    out = {str(k): {**{s: {a: [] for a in acquisitions} for s in BELIEF_SCORES},
                    "psi": {a: [] for a in acquisitions}, "distinct_candidates": []} for k in ks}
    gen = make_generator("cr", domain, env, horizon=DEFAULT_HORIZON)
    for seed, u in [(s_, u_) for s_ in seeds for u_ in range(users)]:
        weights = ground_truth_users(domain, train.feature_dim, seed=seed)
        beliefs = random_answer_beliefs(train, weights[u], seed, u, ks)
        base = compare_seeds(seed, u)[2]
        for k in ks:
            b = beliefs[k]
            ro = gen.candidate_rollouts(b, MDPBatch.of(train), torch.Generator().manual_seed(query_seed(base, k)))
            f = ro.features[0].to(torch.float64)
            samples = evenly_spaced(b.samples, gen.config.info.num_samples).to(torch.float64)
            out[str(k)]["distinct_candidates"].append(len({tuple(r) for r in f.tolist()}))
            for a in acquisitions:
                q = best_pairs_of_rollouts(ro, b, replace(gen.config.info, acquisition=a))[0]
                if q is None:  # every candidate route alike: no pair to ask
                    mi, red, psi = 0.0, 0.0, None
                else:
                    psi = q.psi.to(torch.float64)
                    # one estimate for every acquisition (the same pair gives the same value to the last bit)
                    mi = float(information_gain(psi.view(1, -1), samples, b.likelihood)[0])
                    red = error_reduction(b.samples, psi, weights[u], b.likelihood)
                out[str(k)]["mutual_information"][a].append(mi)
                out[str(k)]["error_reduction"][a].append(red)
                out[str(k)]["psi"][a].append(None if psi is None else psi.tolist())
            if progress is not None:
                progress(f"seed {seed} user {u} k {k}: " + "  ".join(
                    f"{a} {out[str(k)]['mutual_information'][a][-1]:.3f}/{out[str(k)]['error_reduction'][a][-1]:+.4f}"
                    for a in acquisitions))
    return out


# -- statistics --------------------------------------------------------------------------------------
def _ci(ci) -> dict:
    return {"mean": _num(ci.mean), "ci": [_num(ci.low), _num(ci.high)], "n": ci.n}


def paired_statistics(matrix: UserMatrix, reference: str = REFERENCE) -> dict:
    """Bootstrap means of every column of ``matrix`` (units x acquisitions) and each acquisition against
    ``reference`` paired by unit (:func:`~credtorch.study.stats.compare_with_reference`: two-sided Wilcoxon,
    Holm over the comparisons): ``{"means": {acq: {mean, ci, n}}, "vs_reference": {acq: {diff, ci, p, p_holm,
    n, note, significant}}, "friedman": {statistic, p, note}}``. ``diff`` is *acquisition - reference* (the
    helper's ``reference - acquisition`` negated, its interval reflected; the two-sided p is symmetric)."""
    c = compare_with_reference(matrix, reference)
    vs = {}
    for a, t in c.pairwise.items():
        vs[a] = {"diff": _num(-t.mean_diff), "ci": [_num(-t.diff.high), _num(-t.diff.low)], "p": _num(t.p),
                 "p_holm": _num(t.p_holm), "n": t.n, "note": t.note, "significant": t.significant(c.alpha)}
    return {"means": {a: _ci(ci) for a, ci in c.cis.items()}, "vs_reference": vs,
            "friedman": {"statistic": _num(c.friedman.statistic), "p": _num(c.friedman.p), "note": c.friedman.note}}


def _matrix(values: dict, acquisitions: Sequence[str]) -> UserMatrix:
    n = len(values[acquisitions[0]])
    return UserMatrix(tuple(range(n)), tuple(acquisitions), np.array([values[a] for a in acquisitions], dtype=float).T)


# -- the study ---------------------------------------------------------------------------------------
def study(users: int = 10, answers: int = 15, acquisitions: Sequence[str] = tuple(ACQUISITIONS),
          belief_answers: Sequence[int] = BELIEF_ANSWERS, seeds: Sequence[int] = (SEED,), domain: str = DOMAIN,
          method: str = METHOD, workers: int = 1, progress=None) -> dict:
    """Both parts and their statistics (module docstring), as the dict written to ``acquisitions.json``; the
    same-beliefs part for CR only."""
    acquisitions = list(acquisitions)
    seeds = [int(x) for x in seeds]
    if REFERENCE not in acquisitions:
        raise ValueError(f"the acquisitions must include the reference {REFERENCE!r}")
    t0 = time.perf_counter()
    runs = full_runs(users, answers, acquisitions, seeds, domain, method, workers, progress)
    run_s = time.perf_counter() - t0
    vals = run_values(runs, acquisitions, answers)
    beliefs = same_beliefs(users, acquisitions, belief_answers, seeds, domain, progress) if method == "cr" else {}
    units = vals["units"]
    per_user = {s: {a: vals["matrices"][s].column(a).tolist() for a in acquisitions} for s in RUN_SCORES}
    curves = {m: {a: vals["curves"][m][a].tolist() for a in acquisitions} for m in vals["curves"]}
    curve_means = {m: {a: [_ci(bootstrap_mean_ci(vals["curves"][m][a][:, i]))
                           for i in range(answers + 1)] for a in acquisitions} for m in vals["curves"]}
    dim = training_map(domain)[1].feature_dim
    return {
        "settings": {"domain": domain, "method": method, "train_map": runs["train_map"], "test_maps": runs["maps"],
                     "evaluated_maps": runs["test_maps"],
                     "horizon": runs["horizon"], "candidates_per_query": runs["budget"], "users": users,
                     "seeds": seeds, "units": len(units),
                     "user_weights": [ground_truth_users(domain, dim, seed=sd)[:users].tolist() for sd in seeds],
                     "ground_truth": f"ground_truth_users('{domain}', {dim}, seed)[:{users}] for seed in {seeds}",
                     "seed": seeds[0], "answers": answers, "acquisitions": acquisitions, "reference": REFERENCE,
                     "belief_answers": sorted(set(int(k) for k in belief_answers)), "belief_queries": "rr",
                     "threads": 1, "workers": workers, "run_seconds_total": run_s,
                     "metrics": "each the mean over the test maps named here (the first group) of the belief's "
                                "policy metric (Table I): reward difference %, policy accuracy, Jaccard",
                     "policy_accuracy_auc": f"mean of the policy accuracy over iterations 1..{answers}",
                     "info_gain_1_10": f"mean of the chosen pairs' information gain over iterations 1..{H1_ITERATIONS}",
                     "statistics": "per metric: 95 % percentile bootstrap over users (10,000 resamples, seed 0); "
                                   "two-sided Wilcoxon signed-rank of each acquisition against mutual information "
                                   "paired by user, Holm over the comparisons of the metric; diff = acquisition - "
                                   "mutual information"},
        "units": [list(u) for u in units],
        "runs": {"per_user": per_user, "curves": curves, "curve_means": curve_means,
                 "seconds": {a: [r["seconds"] for r in runs["runs"] if r["method"] == a] for a in acquisitions},
                 "tests": {s: paired_statistics(vals["matrices"][s]) for s in RUN_SCORES}},
        "same_beliefs": {k: {"per_user": v, "tests": {s: paired_statistics(_matrix(v[s], acquisitions))
                                                      for s in BELIEF_SCORES}}
                         for k, v in beliefs.items()},
    }


# -- report ------------------------------------------------------------------------------------------
LABELS = {"reward_difference_pct": "reward difference %", "policy_accuracy": "policy accuracy",
          "jaccard": "Jaccard", "policy_accuracy_auc": "policy accuracy AUC",
          "info_gain_1_10": "information gain 1-10 (nats)",
          "mutual_information": "mutual information (nats)", "error_reduction": "error reduction"}


def _fmt(x, digits=3) -> str:
    return "n/a" if x is None else f"{x + 0.0:.{digits}g}"  # + 0.0: no "-0"


def _fmt_p(p) -> str:
    return "n/a" if p is None else (f"{p:.2g}" if p < 0.001 else f"{p:.3f}")


def _cell(d: dict, digits=3, signed=False) -> str:
    f = (lambda x: "n/a" if x is None else f"{x + 0.0:+.{digits}g}") if signed else (lambda x: _fmt(x, digits))
    key = "diff" if "diff" in d else "mean"
    return f"{f(d[key])} [{f(d['ci'][0])}, {f(d['ci'][1])}]"


def _tables(tests: dict, scores: Sequence[str], acquisitions: Sequence[str]) -> list[str]:
    head = "| acquisition | " + " | ".join(LABELS[s] for s in scores) + " |"
    sep = "|---" * (len(scores) + 1) + "|"
    lines = ["Mean over users [95 % bootstrap interval]:", "", head, sep]
    for a in acquisitions:
        lines.append(f"| {a} | " + " | ".join(_cell(tests[s]["means"][a]) for s in scores) + " |")
    lines += ["", "Paired difference acquisition − mutual information [95 % bootstrap interval], "
              "Wilcoxon p (Holm-adjusted p); **bold**: Holm p < 0.05:", "", head, sep]
    for a in acquisitions:
        if a == REFERENCE:
            continue
        cells = []
        for s in scores:
            t = tests[s]["vs_reference"][a]
            c = f"{_cell(t, signed=True)}, p {_fmt_p(t['p'])} ({_fmt_p(t['p_holm'])})"
            cells.append(f"**{c}**" if t["significant"] else c)
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return lines


def findings(res: dict) -> list[str]:
    """Sentences of what holds (Holm p < 0.05) and what does not, with numbers."""
    out = []
    acqs = [a for a in res["settings"]["acquisitions"] if a != REFERENCE]
    rt = res["runs"]["tests"]
    scores = [s for s in RUN_SCORES if s in rt]
    best = {s: max(rt[s]["means"], key=lambda a: rt[s]["means"][a]["mean"]) for s in scores}
    better = [(a, s) for s in scores for a in acqs
              if rt[s]["vs_reference"][a]["significant"] and rt[s]["vs_reference"][a]["diff"] > 0]
    out.append("- Full runs, highest mean: " + "; ".join(f"{LABELS[s]} {a}" for s, a in best.items()) + ". "
               + ("No acquisition is Holm-significantly better than mutual information on any of them."
                  if not better else "Holm-significantly better than mutual information: "
                  + ", ".join(f"{a} on {LABELS[s]}" for a, s in better) + "."))
    for part, tests, scores in [("full runs", res["runs"]["tests"], scores)] + [
            (f"same beliefs after {k} RR answers", v["tests"], BELIEF_SCORES) for k, v in res["same_beliefs"].items()]:
        sig = [(a, s, tests[s]["vs_reference"][a]) for s in scores for a in acqs if tests[s]["vs_reference"][a]["significant"]]
        if not sig:
            out.append(f"- {part[0].upper() + part[1:]}: no acquisition differs from mutual information on any of "
                       f"{', '.join(LABELS[s] for s in scores)} after Holm's correction.")
            continue
        words = "; ".join(f"{a} {'above' if t['diff'] > 0 else 'below'} it on {LABELS[s]} "
                          f"({t['diff']:+.3g} [{t['ci'][0]:+.3g}, {t['ci'][1]:+.3g}], Holm p {_fmt_p(t['p_holm'])})"
                          for a, s, t in sig)
        rest = len(scores) * len(acqs) - len(sig)
        clear = [LABELS[s] for s in scores if not any(t[1] == s for t in sig)]
        out.append(f"- {part[0].upper() + part[1:]}: Holm-significant against mutual information: {words}. "
                   f"The other {rest} comparisons are not significant"
                   + (f" (none on {', '.join(clear)})." if clear else "."))
    return out


def markdown(res: dict) -> str:
    st = res["settings"]
    acqs = st["acquisitions"]
    b = st["candidates_per_query"] or {}
    lines = ["# Which acquisition learns the reward best (`python -m evaluate.queries --part acquisitions`)", "",
             f"{st.get('method', 'cr').upper()} on {st.get('domain', 'gridworld')}: trained on `{st['train_map']}`, "
             f"metrics the mean over {', '.join(f'`{t}`' for t in st['test_maps'])}; horizon `{st['horizon']}`; "
             f"{b.get('trajectories')} candidate trajectories ({b.get('pairs')} candidate pairs) per query; "
             f"{st.get('units', st['users'])} simulated users ({st['ground_truth']}), {st['answers']} answers; "
             f"the runs of one user share their answer and algorithm seeds under every acquisition. "
             f"Policy accuracy AUC: {st['policy_accuracy_auc']}. Statistics: {st['statistics']}. "
             f"Every metric is better when larger (reward difference % is at most 0).", "",
             f"## Full runs: the final iteration ({st['answers']} answers)", ""]
    lines += _tables(res["runs"]["tests"], [s for s in RUN_SCORES if s in res["runs"]["tests"]], acqs)
    fr = res["runs"]["tests"]["policy_accuracy"]["friedman"]
    gains = {a: np.nanmean(np.asarray(res["runs"]["curves"]["info_gain"][a], dtype=float)[:, 1:]) for a in acqs}
    lines += ["", f"Friedman across the {len(acqs)} acquisitions (final policy accuracy): "
              f"p {_fmt_p(fr['p'])}. Mean information gain per answer (the chosen pair's mutual information, "
              f"nats, over users and iterations 1..{st['answers']}): "
              + ", ".join(f"{a} {g:.3f}" for a, g in gains.items()) + ".", "",
              "![policy accuracy per iteration](learning_curves.png)", ""]
    if not res["same_beliefs"]:
        lines += ["## What holds", ""] + findings(res) + [""]
        return "\n".join(lines)
    lines += ["## At the same beliefs", "",
              "At the beliefs after k answered random (RR) queries of each user (as `cred compare-queries`), "
              "each acquisition picks a pair among the same CR candidates. Scores of the chosen pair: its mutual "
              "information (Eq. 2), which **favours mutual information by construction** (it is what that "
              "acquisition maximises), and the error reduction: the expected drop of the squared distance "
              "of the belief's mean to the true weights after the simulated answer (expectation over the "
              "true user's answer probabilities, posterior mean by reweighting the belief's samples).", ""]
    for k, v in res["same_beliefs"].items():
        d = v["per_user"]["distinct_candidates"]
        none = sum(p is None for p in v["per_user"]["psi"][REFERENCE])
        lines += [f"### After {k} answers", "",
                  f"Distinct routes among the {b.get('trajectories')} candidates: mean {np.mean(d):.1f} "
                  f"(min {min(d)}, max {max(d)}) over users"
                  + (f"; for {none} user(s) all candidates are one route, no pair can be asked, and every "
                     "acquisition scores 0 there (a tie)." if none else "."), ""]
        lines += _tables(v["tests"], BELIEF_SCORES, acqs) + [""]
    lines += ["## What holds", ""] + findings(res) + [""]
    return "\n".join(lines)


def figure(res: dict, path: Path) -> None:
    """Policy accuracy per iteration: mean over users with its 95 % bootstrap band, one line per acquisition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for a in res["settings"]["acquisitions"]:
        pts = res["runs"]["curve_means"]["policy_accuracy"][a]
        x = np.arange(len(pts))
        m = np.array([p["mean"] for p in pts], dtype=float)
        lo = np.array([np.nan if p["ci"][0] is None else p["ci"][0] for p in pts], dtype=float)
        hi = np.array([np.nan if p["ci"][1] is None else p["ci"][1] for p in pts], dtype=float)
        (line,) = ax.plot(x, m, label=a, lw=2 if a == REFERENCE else 1.3)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.12)
    st = res["settings"]
    ax.set_xlabel("answers")
    ax.set_ylabel("policy accuracy (mean over test maps)")
    ax.set_title(f"{st.get('method', 'cr').upper()} on {st.get('domain', 'gridworld')}, {st.get('units', st['users'])} "
                 "users: mean and 95 % bootstrap band")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--answers", type=int, default=15)
    p.add_argument("--seeds", type=int, nargs="+", default=[SEED], help="ground-truth user seeds")
    p.add_argument("--domain", choices=("gridworld", "street"), default=DOMAIN)
    p.add_argument("--method", choices=("cr", "cred"), default=METHOD)
    p.add_argument("--workers", type=int, default=1, help="processes for the full runs (one thread each)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "queries" / "acquisitions")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite acquisitions.md and the figure from the stored acquisitions.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    if a.report_only:
        res = json.loads((a.out / "acquisitions.json").read_text())
    else:
        res = study(a.users, a.answers, seeds=a.seeds, domain=a.domain, method=a.method, workers=a.workers,
                    progress=lambda s: print(s, file=sys.stderr, flush=True))
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "acquisitions.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "acquisitions.md").write_text(markdown(res))
    figure(res, a.out / "learning_curves.png")
    print(markdown(res))


if __name__ == "__main__":
    main()
