"""The active preference loop, as the paper's Sec. III describes it.

    belief = prior
    log(iteration 0)
    for t = 1..iterations:
        query  = generator.propose(belief, training environment)    # RR | MBP | MBP+ED | CR | CRED
        answer = answerer.answer(query)                             # simulated or human
        belief = belief.update(query.psi, answer)                   # psi from the env the query was shown in
                                                                    # (a choice, a ranking: Belief.observe)
        log(iteration t)

:class:`PreferenceLoop` holds the stages (propose, update, record), and :meth:`PreferenceLoop.run` (what
:func:`active_preference_learning` calls) composes them with an :class:`~credtorch.core.users.Answerer` that is
asked for each answer. A person's session (:mod:`credtorch.apps.session`) uses the same stages, with the answer
pushed in when the person gives it (a terminal line, a web request).

Each log record holds the belief entropy, the information gain of the chosen query, a description of
the query's environment, the routes of the query (their states as map labels and their features; a
choice or a ranking of ``K`` also names its type), the answer (+1 A, -1 B, 0 about equal; a choice's index
of the route chosen; a ranking's indices, best first), and (when the true weights are known, i.e. a simulated user) the
three policy metrics on the training map and on every evaluation map.

Random numbers: one ``torch.Generator`` shared by every stage (simulated runs: the stream the experiment's
results were made with), or :class:`RoundSeeds`, an independent generator per round and stage derived
from one seed, so that the belief after ``k`` answers depends on the seed and those answers only: a session
rebuilt from its answer log, or after an undo, has the very same belief and next query.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np
import torch

from credtorch.belief.belief import Belief
from credtorch.belief.evidence import check_answer, query_model
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.core.metrics import belief_entropy, evenly_spaced, policy_metrics, rollout_policy_metrics
from credtorch.core.types import Query, Trajectory
from credtorch.core.users import Answerer
from credtorch.envs.maps import describe_environment
from credtorch.envs.mdp import TabularMDP
from credtorch.errors import CredError
from credtorch.queries.acquisition import query_form
from credtorch.queries.base import QueryGenerator
from credtorch.queries.batch import batch_information


@dataclass(frozen=True)
class LoopConfig:
    """``metric_samples`` belief samples estimate each policy metric (evenly strided through the chains).
    ``batch``: questions asked per round (:meth:`PreferenceLoop.run`), chosen by the rule ``batch_method``
    (:data:`credtorch.queries.batch.BATCH_METHODS`); ``iterations`` counts rounds, and a run's budget is
    ``iterations * batch`` questions: where a round's candidates hold fewer than ``batch`` different pairs,
    the questions it could not ask are asked in rounds after the ``iterations``-th, until the budget is
    asked (the last round asks what is left) or a round has nothing to ask."""

    iterations: int = 30
    metric_samples: int = 100
    batch: int = 1
    batch_method: str = "greedy"


@dataclass(frozen=True)
class RoundSeeds:
    """Independent generators per round and stage from one non-negative ``seed``: stage ``"prior"``
    (iteration 0: the prior's draws), ``"demonstrations"`` (iteration 0: the update by demonstrations that
    start the belief), ``"propose"`` and ``"update"`` of round ``t`` each get
    ``torch.Generator().manual_seed(SeedSequence([seed, t, stage code]))``. Nothing carries over between
    rounds, so replaying ``k`` logged answers gives the same belief as answering them live."""

    seed: int

    STAGES = {"prior": 0, "propose": 1, "update": 2, "demonstrations": 3}

    def generator(self, iteration: int, stage: str) -> torch.Generator:
        code = self.STAGES[stage]
        state = np.random.SeedSequence([int(self.seed), int(iteration), code]).generate_state(1, dtype=np.uint64)
        return torch.Generator().manual_seed(int(state[0]))


def describe_route(traj: Trajectory) -> dict:
    """A route as JSON: ``states`` (map labels: ``[row, col]`` or node ids), ``features`` ``Phi`` (``D``
    numbers), ``reached_goal``."""
    return {"states": traj.labels(), "features": [float(x) for x in traj.features.tolist()],
            "reached_goal": bool(traj.reached_goal)}


def describe_query(query: Query) -> dict:
    """A query as JSON. A pair: routes ``a`` and ``b`` (:func:`describe_route`), its environment
    (:func:`credtorch.envs.maps.describe_environment`) and its information gain (nats). A choice or a
    ranking of ``K``: ``type`` (``"choice"`` or ``"ranking"``), ``routes`` (the ``K`` routes in order),
    ``env`` and ``info_gain``."""
    env, gain = describe_environment(query.env), float(query.info_gain)
    if query.query_type == "pair":
        return {"a": describe_route(query.a), "b": describe_route(query.b), "env": env, "info_gain": gain}
    return {"type": query.query_type, "routes": [describe_route(r) for r in query.routes], "env": env,
            "info_gain": gain}


def query_type_of(description: dict) -> str:
    """The query type of a described query (:func:`describe_query`): ``"pair"`` when it names none."""
    return description.get("type", "pair")


def described_routes(description: dict) -> list[dict]:
    """The routes of a described query, in order: a pair's ``[a, b]``, a choice's or ranking's ``routes``."""
    return list(description["routes"]) if "routes" in description else [description["a"], description["b"]]


def psi_of(description: dict) -> torch.Tensor:
    """``psi = Phi(A) - Phi(B)`` of a described query (:func:`describe_query`), float64. Shape ``[D]``."""
    a = torch.tensor(description["a"]["features"], dtype=torch.float64)
    b = torch.tensor(description["b"]["features"], dtype=torch.float64)
    return a - b


def features_of(description: dict) -> torch.Tensor:
    """``Phi`` of every route of a described query, in order, float64. Shape ``[K, D]``."""
    return torch.tensor([r["features"] for r in described_routes(description)], dtype=torch.float64)


def evidence_of(description: dict, answer, likelihood: BoltzmannLikelihood):
    """The evidence item of ``answer`` to a described choice or ranking (:mod:`credtorch.belief.evidence`):
    :class:`~credtorch.belief.evidence.ChoiceEvidence` (``answer`` the index chosen) or
    :class:`~credtorch.belief.evidence.RankingEvidence` (``answer`` the indices, best first) on the routes'
    features ``[K, D]`` (float64, as described), with the temperature of ``likelihood``."""
    kind = query_type_of(description)
    f = features_of(description)
    return query_model(kind, likelihood).evidence(f, check_answer(kind, f.shape[0], answer))


def answer_json(answer):
    """An answer as a log record holds it: a pair's code or a choice's index (int), a ranking's list."""
    return list(answer) if isinstance(answer, (list, tuple)) else int(answer)


def evaluate_belief(belief: Belief, true_w: torch.Tensor, maps: Mapping[str, TabularMDP],
                    num_samples: int = 100) -> dict[str, dict[str, float]]:
    """The three policy metrics of the belief on each map (on a rollout environment,
    :class:`~credtorch.envs.gym_rollout.RolloutEnvironment`, by its policy: :func:`~credtorch.core.metrics.
    rollout_policy_metrics`)."""
    return {name: (rollout_policy_metrics(mdp, true_w, belief.samples, num_samples)
                   if getattr(mdp, "is_rollout", False)
                   else policy_metrics(mdp, true_w, belief.samples, num_samples)).as_dict()
            for name, mdp in maps.items()}


#: The note of a round in which the generator had no two different trajectories to ask about.
NO_QUERY = "no two different trajectories to ask about"


class PreferenceLoop:
    """The loop's stages for one training map: :meth:`propose`, :meth:`update`, :meth:`record`, and
    :meth:`run`, which composes them with an answerer.

    ``rng``: one generator for every stage, or :class:`RoundSeeds` (module docstring). ``eval_maps``
    (name -> MDP) are scored at each record when ``true_w`` ``[D]`` is given (the training map always is).
    """

    def __init__(self, generator: QueryGenerator, train: TabularMDP, rng: torch.Generator | RoundSeeds,
                 config: LoopConfig = LoopConfig(), eval_maps: Mapping[str, TabularMDP] | None = None,
                 true_w: torch.Tensor | None = None) -> None:
        self.generator = generator
        self.train = train
        self.rng = rng
        self.config = config
        self.maps = dict(eval_maps or {})
        self.maps.setdefault(train.name, train)
        self.true_w = true_w

    def generator_for(self, iteration: int, stage: str) -> torch.Generator:
        """The random generator of ``stage`` ("prior", "propose", "update") of round ``iteration``."""
        return self.rng.generator(iteration, stage) if isinstance(self.rng, RoundSeeds) else self.rng

    def propose(self, belief: Belief, iteration: int) -> Query | None:
        """The query of round ``iteration`` (1-based) given the belief after the answers before it; ``None``
        where the generator has no two different trajectories to show (the round then asks nothing: its
        record has no query, ``info_gain`` 0 and ``note`` :data:`NO_QUERY`)."""
        return self.generator.propose(belief, self.train, self.generator_for(iteration, "propose"))

    def update(self, belief: Belief, psi: torch.Tensor, answer: int, iteration: int) -> Belief:
        """The belief after the answer (+1, -1 or 0) of round ``iteration`` to a query with ``psi`` ``[D]``."""
        return belief.update(psi, answer, self.generator_for(iteration, "update"))

    def learn(self, belief: Belief, description: dict, answer, iteration: int) -> Belief:
        """The belief after ``answer`` of round ``iteration`` to the described query ``description``
        (:func:`describe_query`) of any type: a pair's (+1, -1 or 0) by :meth:`update` with its ``psi``; a
        choice's (the index chosen) or a ranking's (the indices, best first) as an evidence item
        (:func:`evidence_of`) by :meth:`~credtorch.belief.belief.Belief.observe`, from the same round's
        ``"update"`` generator."""
        if query_type_of(description) == "pair":
            return self.update(belief, psi_of(description), answer, iteration)
        return belief.observe(evidence_of(description, answer, belief.likelihood),
                              self.generator_for(iteration, "update"))

    def record(self, iteration: int, belief: Belief, query: dict | None = None, answer: int | None = None,
               seconds: float = 0.0) -> dict:
        """The log record of round ``iteration`` after its answer (iteration 0: the prior, no query).
        ``query`` is the described query (:func:`describe_query`); the record's ``query`` holds its routes (a
        pair's ``a`` and ``b``; a choice's or ranking's ``type`` and ``routes``), its ``answer`` the answer
        (:func:`answer_json`)."""
        rec = {"iteration": iteration, "entropy": belief_entropy(belief.samples),
               "info_gain": None if query is None else float(query["info_gain"]),
               "env": None if query is None else query["env"],
               "query": None if query is None else _routes_of(query),
               "answer": None if answer is None else answer_json(answer),
               "seconds": seconds}
        if self.true_w is not None:
            rec["metrics"] = evaluate_belief(belief, self.true_w, self.maps, self.config.metric_samples)
        rec["belief_mean"] = belief.mean().tolist()
        return rec

    def run(self, answerer: Answerer, belief: Belief, on_iteration: Callable[[dict, Belief], None] | None = None,
            start_iteration: int = 0) -> tuple[Belief, list[dict]]:
        """Rounds ``start_iteration + 1 .. config.iterations`` (and the prior's record when starting at 0);
        the final belief and the records made, each also passed to ``on_iteration`` as it is made. With a
        batch, rounds go on past ``config.iterations`` until the budget of ``iterations * batch`` questions
        is asked (:class:`LoopConfig`)."""
        log: list[dict] = []

        def keep(rec: dict) -> None:
            log.append(rec)
            if on_iteration is not None:
                on_iteration(rec, belief)

        if self.config.batch != 1:
            kind, _ = query_form(self.generator)
            if kind != "pair":
                raise CredError(f"a batch of questions asks pairs; a {kind} is asked one a round (batch 1)")
        if start_iteration == 0:
            keep(self.record(0, belief))
        if self.config.batch != 1:
            budget = self.config.iterations * self.config.batch
            asked = start_iteration * self.config.batch  # a resumed run's rounds asked full batches
            it = start_iteration
            while asked < budget and it < budget:  # each round past the iterations-th asks at least one
                it += 1
                belief, rec = self.run_round(answerer, belief, it, min(self.config.batch, budget - asked))
                keep(rec)
                n = len(rec.get("batch") or [])
                if n == 0 and it >= self.config.iterations:
                    break  # nothing left to ask: the budget cannot be asked
                asked += n
            return belief, log
        for it in range(start_iteration + 1, self.config.iterations + 1):
            t0 = time.perf_counter()
            query = self.propose(belief, it)
            if query is None:  # no two different trajectories to ask about: nothing asked, nothing learned
                rec = self.record(it, belief, seconds=time.perf_counter() - t0)
                rec.update(info_gain=0.0, note=NO_QUERY)
                keep(rec)
                continue
            answer = answerer.answer(query)
            described = describe_query(query)
            if query.query_type == "pair":
                belief = self.update(belief, query.psi, answer.value, it)
            else:
                belief = self.learn(belief, described, answer.value, it)
            keep(self.record(it, belief, described, answer.value, time.perf_counter() - t0))
        return belief, log

    def run_round(self, answerer: Answerer, belief: Belief, iteration: int,
                  b: int | None = None) -> tuple[Belief, dict]:
        """One round of ``b`` (default ``config.batch``) questions: ``b`` queries from :meth:`propose_round`, each
        answered by ``answerer``, then one belief update with all ``b`` answers and the round's record
        (:meth:`learn_round`; a round whose generator has no two different pairs asks nothing, its record's
        ``note`` :data:`NO_QUERY`). Returns the belief after the round and its record."""
        t0 = time.perf_counter()
        b = self.config.batch if b is None else b
        queries = self.propose_round(belief, iteration, b)
        if not queries:  # no two different trajectories to ask about: nothing asked, nothing learned
            rec = self.record(iteration, belief, seconds=time.perf_counter() - t0)
            rec.update(info_gain=0.0, info_gains=[], batch=[], questions=belief.num_answers, note=NO_QUERY)
            return belief, rec
        answers = [int(answerer.answer(q).value) for q in queries]
        psi = torch.stack([q.psi.to(torch.float64) for q in queries])  # [b, D]
        belief, joint = self.update_round(belief, psi, answers, iteration)
        return belief, self.record_round(iteration, belief, [describe_query(q) for q in queries], answers, joint,
                                         time.perf_counter() - t0, b)

    def propose_round(self, belief: Belief, iteration: int, b: int | None = None) -> list[Query]:
        """The ``b`` (default ``config.batch``) pairs of round ``iteration`` (1-based), from the generator's
        :meth:`~credtorch.queries.base.QueryGenerator.propose_many` with the rule ``config.batch_method``:
        fewer when its candidates hold fewer than ``b`` different pairs (all of them), none when they hold
        no two different routes."""
        return self.generator.propose_many(belief, self.train, self.generator_for(iteration, "propose"),
                                           self.config.batch if b is None else b, self.config.batch_method,
                                           at_most=True)

    def update_round(self, belief: Belief, psi: torch.Tensor, answers, iteration: int) -> tuple[Belief, float]:
        """The belief after the answers ``[b]`` (each +1, -1 or 0) of round ``iteration`` to pairs with
        ``psi`` ``[b, D]``, in one update (:meth:`~credtorch.belief.belief.Belief.update_many`, the round's
        ``"update"`` generator), and the batch's joint information
        (:func:`~credtorch.queries.batch.batch_information`, on the belief before the round)."""
        psi = psi.to(torch.float64)
        joint = batch_information(psi, evenly_spaced(belief.samples, BATCH_INFO_SAMPLES), belief.likelihood)
        belief = belief.update_many(psi, torch.tensor([int(a) for a in answers], dtype=torch.float64),
                                    self.generator_for(iteration, "update"))
        return belief, joint

    def record_round(self, iteration: int, belief: Belief, described: list[dict], answers, joint: float,
                     seconds: float = 0.0, b: int | None = None) -> dict:
        """The record of a round of ``b`` described pairs (:func:`describe_query`) and their answers (codes):
        :meth:`record` (the first query as its ``query``) with ``batch`` (every described query with its
        ``answer``), ``info_gains`` (each query's own Eq. 2), ``questions`` (the answers the belief holds
        after the round: those answered so far, this round included), ``info_gain`` the batch's joint
        information ``joint``, and, when fewer than the ``b`` pairs the round asked for (default
        ``config.batch``) were asked, a ``note`` (:func:`fewer_pairs_note`)."""
        answers = [int(a) for a in answers]
        rec = self.record(iteration, belief, described[0], answers[0], seconds)
        rec.update(info_gain=float(joint), info_gains=[float(d["info_gain"]) for d in described],
                   batch=[{**d, "answer": a} for d, a in zip(described, answers)], questions=belief.num_answers)
        b = self.config.batch if b is None else b
        if len(described) < b:
            rec["note"] = fewer_pairs_note(len(described), b)
        return rec

    def learn_round(self, belief: Belief, described: list[dict], answers, iteration: int,
                    seconds: float = 0.0) -> tuple[Belief, dict]:
        """:meth:`update_round` and :meth:`record_round` of round ``iteration`` from its described pairs
        (``psi`` from their features, :func:`psi_of`) and answers (codes): what a person's session does
        with a round, live and in replay."""
        psi = torch.stack([psi_of(d) for d in described])
        belief, joint = self.update_round(belief, psi, answers, iteration)
        return belief, self.record_round(iteration, belief, described, answers, joint, seconds)


def fewer_pairs_note(asked: int, batch: int) -> str:
    """The note of a round whose candidates held only ``asked`` different pairs, fewer than ``batch``."""
    return f"{asked} different pairs to ask about, fewer than the batch of {batch}"


def _routes_of(description: dict) -> dict:
    if "routes" in description:
        return {"type": description["type"], "routes": description["routes"]}
    return {"a": description["a"], "b": description["b"]}


#: Belief samples (evenly strided) that estimate a batch's joint information in a round's record.
BATCH_INFO_SAMPLES = 2000


def active_preference_learning(generator: QueryGenerator, answerer: Answerer, belief: Belief,
                               train: TabularMDP, rng: torch.Generator | RoundSeeds,
                               config: LoopConfig = LoopConfig(),
                               eval_maps: Mapping[str, TabularMDP] | None = None,
                               true_w: torch.Tensor | None = None,
                               on_iteration: Callable[[dict, Belief], None] | None = None,
                               start_iteration: int = 0) -> tuple[Belief, list[dict]]:
    """Run the loop for ``config.iterations`` queries; returns the final belief and the per-iteration log.

    ``eval_maps`` (name -> MDP) are scored each iteration when ``true_w`` is given; ``on_iteration`` sees
    every record as it is made (progress, checkpoints). See :class:`PreferenceLoop`.
    """
    return PreferenceLoop(generator, train, rng, config, eval_maps, true_w).run(
        answerer, belief, on_iteration, start_iteration)
