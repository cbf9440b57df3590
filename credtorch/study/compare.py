"""Every method's query scored on the same beliefs (``cred compare-queries``).

In the experiment each method asks its queries at the belief that *its own* earlier answers produced, so a
method that has learned more faces a narrower belief, where every query is worth less: comparing the
information gains of the experiment's runs (hypothesis H1) mixes how good a method's query is with how far
its run has got. This study removes the second part: the beliefs are fixed first, the same for every
method, and then each method asks one query at each of them.

Definitions
    - *Users*: the first ``users`` of the ten ground-truth users of ``seed``
      (:func:`credtorch.core.users.ground_truth_weights` ``(D, 10, seed=seed)``, as the experiment has them).
    - *Belief after k answers*: the prior (:meth:`Belief.prior`), updated with the user's simulated answers
      (:class:`SimulatedUser`) to ``k`` RANDOM queries: the RR generator (:class:`RandomRollouts`, one pool
      of random rollouts of at most ``T`` moves under :data:`BELIEF_HORIZON` on the training map, as in an
      RR run, whatever horizon the methods are compared under) proposes each query on the training map
      (``DEFAULT_TRAIN_MAP[domain]``, planning model ``model``). There is one answer stream per user: the
      belief after 10 answers is the belief after 3 answers with 7 more, not a new run. Random queries are
      used so that no method under comparison chose the beliefs.
    - *A method's query at a belief*: ``make_generator(method, domain, env).propose(belief, train, g)``
      with a fresh generator whose trajectories are capped at the compared ``horizon``, and ``g`` a fresh ``torch.Generator`` whose seed is the same for every method
      (common random numbers), so the methods differ only in how they choose.
    - *Information gain*: :attr:`Query.info_gain`, the mutual information between the answer and the weights
      (paper, Eq. 2; :func:`credtorch.queries.information.information_gain`) in nats, float64, estimated on
      the same 5,000 evenly strided samples of the same belief for every method (MBP+ED and CRED ask in a
      designed environment, the others in the training map; the gain is of the query as it would be asked).
    - *Seconds*: wall time of the ``propose`` call (generator construction, e.g. loading the grid VAE, is
      not counted; the BoTorch import is done before the first timed call).

Seeds (no global random state is read or changed): ``SeedSequence([seed, user]).generate_state(3)`` gives
the user's answer stream, the belief's stream (RR pool and MCMC) and the base of the query seeds; the
query seed at ``k`` answers is ``SeedSequence([base, k]).generate_state(1)[0]``. The same ``seed`` gives
the same gains (and everything but the seconds). Several seeds (``--seed 0 1 2``, :func:`pool_seeds`) give
``users`` users per seed, each seed's users the ones that seed's experiment has, pooled as units.

Statistics (:mod:`credtorch.study.stats`, the user is the unit): per ``k``, CRED against each other method,
paired by user: :func:`~credtorch.study.stats.paired_wilcoxon` (two-sided; with 5 users the smallest possible p
is 0.0625), Holm-corrected over the baselines (:func:`~credtorch.study.stats.holm`), with the mean difference
CRED - baseline and its 95 % percentile-bootstrap interval over users. ``nan`` (not computable, e.g. one
user) is written as ``None``.

Result shape (keys of ``answers``/``users``/``tests`` are the answer counts as strings, in increasing order)::

    {"domain", "config": {train_map, model, seed, users, answers, methods, reference},
     # several seeds (:func:`pool_seeds`): "seeds" in place of "seed", and "units": [[seed, user], ...]
     "answers": {"3": {"rr": {"info_gain": mean over users, "seconds": mean over users}, ...}, ...},
     "users":   {"3": {"rr": [gain of user 0, gain of user 1, ...], ...}, ...},
     "seconds": {"3": {"rr": [seconds of user 0, ...], ...}, ...},
     "tests":   {"3": {"rr": {"p", "p_holm", "mean_diff", "ci": [lo, hi], "n", "note"}, ...}, ...}}
"""

from __future__ import annotations

import math
import sys
import time
from typing import Sequence

import numpy as np
import torch

from credtorch.belief.belief import Belief
from credtorch.core.users import SimulatedUser, ground_truth_weights
from credtorch.envs import load_environment
from credtorch.errors import CredError
from credtorch.limits import check_count
from credtorch.planning.horizon import DEFAULT_HORIZON, parse_horizon
from credtorch.queries.design import gain_of
from credtorch.queries.methods import DEFAULT_TRAIN_MAP, DISPLAY_NAMES, DOMAINS, METHODS, make_generator
from credtorch.queries.random_rollouts import RandomRollouts
from credtorch.study.stats import UserMatrix, bootstrap_mean_ci, compare_with_reference

#: The horizon of the random (RR) queries that make the compared beliefs, whatever horizon the methods
#: are compared under, so that comparisons under several horizons share their beliefs.
BELIEF_HORIZON = DEFAULT_HORIZON

REFERENCE = "cred"
MAX_USERS = 10  # the ground truth has ten users


def compare_seeds(seed: int, user: int) -> tuple[int, int, int]:
    """Seeds of the user's answers, of the belief (RR pool and MCMC), and the base of the query seeds."""
    a, b, c = np.random.SeedSequence([seed, user]).generate_state(3)
    return int(a), int(b), int(c)


def query_seed(base: int, answers: int) -> int:
    """The seed of every method's query generator at the belief after ``answers`` answers."""
    return int(np.random.SeedSequence([base, answers]).generate_state(1)[0])


def check_arguments(domain: str, answers: Sequence[int], users: int, seed: int,
                    methods: Sequence[str]) -> tuple[list[int], list[str]]:
    """The sorted distinct answer counts and the methods in :data:`METHODS` order; bad input is a
    :class:`CredError`."""
    if domain not in DOMAINS:
        raise CredError(f"unknown domain {domain!r} (choose from {', '.join(DOMAINS)})")
    if not 1 <= int(users) <= MAX_USERS:
        raise CredError(f"--users must lie in 1..{MAX_USERS} (the ground truth has {MAX_USERS} users), got {users}")

    check_count("--seed", seed)
    ks = [check_count("--answers", k) for k in answers]
    if not ks:
        raise CredError("--answers needs at least one count")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise CredError(f"unknown method {unknown[0]!r} (choose from {', '.join(METHODS)})")
    if not methods:
        raise CredError("no methods to compare")
    return sorted(set(ks)), [m for m in METHODS if m in methods]


def training_map(domain: str, model: str = "route-cost"):
    """``(environment, MDP)`` of the domain's training map under ``model``."""
    env = load_environment(DEFAULT_TRAIN_MAP[domain])
    return env, env.to_mdp().with_model(model)


def random_answer_beliefs(train, true_w: torch.Tensor, seed: int, user: int,
                          answers: Sequence[int]) -> dict[int, Belief]:
    """The user's beliefs after each count in ``answers`` of answered RR queries on ``train``: one answer
    stream, cut at each count (``{k: Belief}``; ``k = 0`` is the prior)."""
    seed_answers, seed_belief, _ = compare_seeds(seed, user)
    answerer = SimulatedUser(true_w, torch.Generator().manual_seed(seed_answers))
    rng = torch.Generator().manual_seed(seed_belief)
    belief = Belief.prior(train.feature_dim, rng)
    rr = RandomRollouts().with_horizon(BELIEF_HORIZON)
    out: dict[int, Belief] = {}
    wanted = set(int(k) for k in answers)
    for k in range(max(wanted) + 1):
        if k in wanted:
            out[k] = belief
        if k == max(wanted):
            break
        q = rr.propose(belief, train, rng)
        if q is None:
            raise CredError(f"{train.name}: random walks hold no two different trajectories to ask about")
        belief = belief.update(q.psi, answerer.answer(q).value, rng)
    return out


def ask(method: str, domain: str, env, train, belief: Belief, seed: int, horizon: str = DEFAULT_HORIZON):
    """``(query, seconds)``: one query of a freshly built ``method`` at ``belief``, generator seeded ``seed``,
    its trajectories capped at ``horizon``'s ``T``. ``method`` is a name of :data:`METHODS`, or a
    :class:`~credtorch.queries.base.QueryGenerator` factory ``(domain, env, horizon) -> generator`` (a
    variant of one, e.g. another candidate budget)."""
    gen = make_generator(method, domain, env, horizon=horizon) if isinstance(method, str) else method(domain, env, horizon)
    g = torch.Generator().manual_seed(int(seed))
    t0 = time.perf_counter()
    q = gen.propose(belief, train, g)
    return q, time.perf_counter() - t0


def ask_budget(method, domain: str, env, horizon: str) -> dict:
    """The candidate budget of a method or variant (:meth:`~credtorch.queries.base.QueryGenerator.budget`)."""
    gen = make_generator(method, domain, env, horizon=horizon) if isinstance(method, str) else method(domain, env, horizon)
    return gen.budget()


def _none_if_nan(x: float):
    x = float(x)
    return x if math.isfinite(x) else None


def paired_tests(gains: dict[str, list[float]], reference: str = REFERENCE) -> dict[str, dict]:
    """``reference`` against every other method of ``gains`` (per-user lists in user order), paired over
    users, Holm over the baselines (:func:`credtorch.study.stats.compare_with_reference`)."""
    if reference not in gains:
        return {}
    methods = tuple(gains)
    n = len(gains[reference])
    matrix = UserMatrix(tuple(range(n)), methods, np.array([gains[m] for m in methods], dtype=float).T)
    tests = compare_with_reference(matrix, reference).pairwise
    return {m: {"p": _none_if_nan(t.p), "p_holm": _none_if_nan(t.p_holm),
                "mean_diff": _none_if_nan(t.mean_diff),
                "ci": [_none_if_nan(t.diff.low), _none_if_nan(t.diff.high)],
                "n": t.n, "note": t.note}
            for m, t in tests.items()}


def compare_queries(domain: str, answers: Sequence[int] = (3, 10), users: int = 5, seed: int = 0,
                    methods: Sequence[str] = METHODS, model: str = "route-cost",
                    progress=None, horizon: str = DEFAULT_HORIZON, variants: dict | None = None) -> dict:
    """Every method's one query at the same beliefs; the dict described in the module docstring.

    ``horizon``: the trajectory horizon rule of every method's query (:mod:`credtorch.planning.horizon`); the
    beliefs do not depend on it (their random queries are walks of :data:`BELIEF_HORIZON`), so runs under
    several horizons compare at the same beliefs. ``variants``: more rows, ``{name: factory}`` with
    ``factory(domain, env, horizon) -> QueryGenerator`` (e.g. RR with a smaller pool). ``progress(user, k,
    method)``, if given, is called before each query (for a progress line).
    """
    ks, methods = check_arguments(domain, answers, users, seed, methods)
    rule = parse_horizon(horizon)
    variants = dict(variants or {})
    env, train = training_map(domain, model)
    rule.moves(train)  # a horizon the goal cannot be reached in: one line, before the first query
    weights = ground_truth_weights(train.feature_dim, 10, seed=int(seed))[: int(users)]
    if any(m in ("mbp-ed", "cred") for m in methods):  # import BoTorch before the first timed call
        import botorch.models  # noqa: F401  # lazy: heavy package botorch, imported only when used
        import botorch.optim  # noqa: F401  # lazy: heavy package botorch, imported only when used
    rows = list(methods) + list(variants)
    makers = {**{m: m for m in methods}, **variants}
    gains = {k: {m: [] for m in rows} for k in ks}
    secs = {k: {m: [] for m in rows} for k in ks}
    for u in range(int(users)):
        beliefs = random_answer_beliefs(train, weights[u], int(seed), u, ks)
        base = compare_seeds(int(seed), u)[2]
        for k in ks:
            for m in rows:
                if progress is not None:
                    progress(u, k, m)
                q, s = ask(makers[m], domain, env, train, beliefs[k], query_seed(base, k), rule.rule)
                gains[k][m].append(gain_of(q))  # 0 where the method has no two different trajectories
                secs[k][m].append(float(s))
    return {
        "domain": domain,
        "config": {"train_map": train.name, "model": model, "seed": int(seed), "users": int(users),
                   "answers": ks, "methods": rows, "reference": REFERENCE, "belief_queries": "rr",
                   "horizon": {"rule": rule.rule, "moves": {train.name: rule.moves(train)}},
                   "belief_horizon": BELIEF_HORIZON,
                   "budget": {m: ask_budget(makers[m], domain, env, rule.rule) for m in rows}},
        "answers": {str(k): {m: {"info_gain": float(np.mean(gains[k][m])), "seconds": float(np.mean(secs[k][m]))}
                             for m in rows} for k in ks},
        "users": {str(k): gains[k] for k in ks},
        "seconds": {str(k): secs[k] for k in ks},
        "tests": {str(k): paired_tests(gains[k]) for k in ks},
    }


def compare_queries_pooled(domain: str, answers: Sequence[int], users: int, seeds: Sequence[int],
                           label: str = "", **kwargs) -> dict:
    """:func:`compare_queries` for each of ``seeds`` (its other arguments ``kwargs``), pooled by
    :func:`pool_seeds`; with a ``label``, a progress line on stderr (``label: seed S user U k K method``)."""
    def run(s: int) -> dict:
        progress = None if not label else (
            lambda u, k, m: sys.stderr.write(f"\r{label}: seed {s} user {u} k {k} {m:12}"))
        return compare_queries(domain, answers, users, s, progress=progress, **kwargs)

    out = pool_seeds([run(s) for s in seeds])
    if label:
        sys.stderr.write("\n")
    return out


def check_distinct_seeds(seeds: Sequence[int]) -> list[int]:
    """``seeds`` as a list; a repeated seed (its users would count twice) is a :class:`CredError`."""
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise CredError(f"--seed values must be distinct, got {seeds}")
    return seeds


def pool_seeds(results: Sequence[dict]) -> dict:
    """One result from the results of several seeds (each :func:`compare_queries`'s dict, same domain,
    model, answer counts and methods, distinct seeds): the users of every seed, in seed order, are the
    units, so means, intervals and the paired tests run over all of them. ``config`` gets ``seeds`` (in
    place of ``seed``) and ``units`` (``[seed, user]`` of each position in the per-user lists);
    ``config["users"]`` stays the users per seed. One result is returned unchanged."""
    if len(results) == 1:
        return results[0]
    first = results[0]
    same = ("train_map", "model", "answers", "methods", "users", "horizon")
    for r in results[1:]:
        if r["domain"] != first["domain"] or any(r["config"][key] != first["config"][key] for key in same):
            raise CredError("compare-queries results pool only with the same domain, model, answers, methods "
                            "and users")
    seeds = check_distinct_seeds([int(r["config"]["seed"]) for r in results])
    ks, methods = list(first["users"]), first["config"]["methods"]
    gains = {k: {m: [g for r in results for g in r["users"][k][m]] for m in methods} for k in ks}
    secs = {k: {m: [t for r in results for t in r["seconds"][k][m]] for m in methods} for k in ks}
    config = {key: v for key, v in first["config"].items() if key != "seed"}
    config["seeds"] = seeds
    config["units"] = [[s, u] for s in seeds for u in range(int(first["config"]["users"]))]
    return {
        "domain": first["domain"],
        "config": config,
        "answers": {k: {m: {"info_gain": float(np.mean(gains[k][m])), "seconds": float(np.mean(secs[k][m]))}
                        for m in methods} for k in ks},
        "users": gains,
        "seconds": secs,
        "tests": {k: paired_tests(gains[k]) for k in ks},
    }


def _fmt_p(p) -> str:
    return "–" if p is None else f"{p:.3g}"


def markdown_table(result: dict, with_ci: bool = True) -> str:
    """Method, mean information gain at each answer count (with the 95 % bootstrap interval over users),
    mean seconds per query, and CRED - baseline: mean difference, paired Wilcoxon p and Holm p."""
    ks = list(result["answers"])
    methods = result["config"]["methods"]
    head = ["method"] + [f"info gain after {k} answers" for k in ks] + ["seconds / query"]
    for k in ks:
        head += [f"CRED − method at {k} (p, Holm p)"]
    c = result["config"]
    seeds = (f"seed {c['seed']}" if "seed" in c else
             f"seeds {', '.join(map(str, c['seeds']))}: {len(c['units'])} users")
    lines = [f"{result['domain']}: information gain (nats) of each method's query at the same beliefs "
             f"(users 0-{c['users'] - 1} of {seeds}, beliefs after "
             f"k answered random (RR) queries on {result['config']['train_map']}); mean over users"
             + (" [95 % bootstrap CI]" if with_ci else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells = [DISPLAY_NAMES.get(m, m)]
        for k in ks:
            mean = result["answers"][k][m]["info_gain"]
            if with_ci:
                ci = bootstrap_mean_ci(result["users"][k][m])
                band = f" [{ci.low:.3f}, {ci.high:.3f}]" if math.isfinite(ci.low) else ""
            else:
                band = ""
            cells.append(f"{mean:.3f}{band}")
        sec = np.mean([result["answers"][k][m]["seconds"] for k in ks])
        cells.append(f"{sec:.2f}")
        for k in ks:
            t = result["tests"].get(k, {}).get(m)
            if t is None:
                cells.append("–")
            else:
                d = "–" if t["mean_diff"] is None else f"{t['mean_diff']:+.3f}"
                cells.append(f"{d} (p {_fmt_p(t['p'])}, Holm {_fmt_p(t['p_holm'])})")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("p: two-sided paired Wilcoxon signed-rank over users; Holm over the baselines at each k.")
    return "\n".join(lines) + "\n"
