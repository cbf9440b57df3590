"""The query-generator interface: propose the pair of trajectories to ask about.

A generator sees the current belief and one or more environments and returns, per environment, the
:class:`~credtorch.core.types.Query` it would ask there with its information gain (Eq. 2). Batching over
environments lets environment design (:mod:`credtorch.queries.design`) score many candidate environments
in one planning call.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from credtorch.belief.belief import Belief
from credtorch.belief.evidence import query_model
from credtorch.core.metrics import evenly_spaced
from credtorch.core.types import Query
from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.errors import CredError
from credtorch.planning.base import Rollouts
from credtorch.planning.horizon import Horizon, parse_horizon
from credtorch.queries.acquisition import acquisition_generator, best_pairs_by_acquisition, best_query_among, mutual_information
from credtorch.queries.batch import batch_of_rollouts, check_batch_method
from credtorch.queries.information import distinct_pairs, most_informative, pair_indices


@dataclass(frozen=True)
class InformationConfig:
    """``num_samples``: belief samples (evenly strided) that estimate the information gain of a pair;
    ``acquisition``: how the pair is chosen, a name of :data:`credtorch.queries.acquisition.ACQUISITIONS`
    (the default, mutual information, is the paper's Eq. 2 and takes the fast path below); ``query_type``
    and ``k``: the kind of query asked (a pair, or a choice or ranking of ``k`` trajectories)."""

    num_samples: int = 5000
    acquisition: str = "mutual_information"
    #: what the generator asks: ``"pair"`` (the paper's), or a ``"choice"`` or ``"ranking"`` of ``k``
    #: trajectories (:func:`best_queries_of_rollouts`; set with
    #: :func:`credtorch.queries.acquisition.with_query_type`)
    query_type: str = "pair"
    k: int = 2


class QueryGenerator(ABC):
    """Proposes queries: ``propose(belief, mdp, rng)``, or one per environment of a batch.

    ``horizon``: the trajectory horizon rule (:mod:`credtorch.planning.horizon`) that caps every trajectory
    the generator shows, in every environment it asks in; set it with :meth:`with_horizon`.
    """

    name: str = "generator"
    horizon: Horizon = Horizon()

    def with_horizon(self, horizon: "Horizon | str") -> "QueryGenerator":
        """Set the trajectory horizon (a rule or its text) and return ``self``."""
        self.horizon = parse_horizon(horizon)
        return self

    def budget(self) -> dict:
        """The candidates scored per query: ``{"trajectories", "pairs", "environments"}`` (trajectories and
        pairs scored by exact planning and the information gain, summed over the environments)."""
        return {}

    @abstractmethod
    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query | None]:
        """The query of each environment of ``batch``; ``None`` for an environment in which the generator's
        candidates hold no two different trajectories (no query is ever two equal routes)."""

    @staticmethod
    def as_batch(mdp):
        """What :meth:`propose_batch` and :meth:`candidate_rollouts` take for one map: ``MDPBatch.of(mdp)``
        (a generator of run environments, :mod:`credtorch.queries.rollout_methods`, takes its own)."""
        return MDPBatch.of(mdp)

    def propose(self, belief: Belief, mdp: TabularMDP | MDPBatch, rng: torch.Generator) -> Query | None:
        """The query in ``mdp``, or ``None`` where the candidates hold no two different trajectories."""
        return self.propose_batch(belief, self.as_batch(mdp), rng)[0]

    def candidate_rollouts(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> Rollouts:
        """The trajectories whose pairs the generator scores in each environment of ``batch`` (features
        ``[E, B, D]``), drawing from ``rng`` exactly what :meth:`propose_batch` draws."""
        raise CredError(f"the generator {self.name!r} does not propose batches of queries")

    def propose_many(self, belief: Belief, mdp: TabularMDP, rng: torch.Generator, b: int,
                     method: str = "greedy", at_most: bool = False) -> list[Query]:
        """``b`` queries to ask at once in ``mdp``, chosen among the pairs of :meth:`candidate_rollouts` by
        the batch rule ``method`` (:data:`credtorch.queries.batch.BATCH_METHODS`;
        :func:`credtorch.queries.batch.batch_of_rollouts`): never two equal routes in a query, never a
        pair twice. A batch larger than the candidate pairs is a one-line :class:`CredError`, or, with
        ``at_most``, a batch of all of them (none: ``[]``)."""
        check_batch_method(method)
        ro = self.candidate_rollouts(belief, self.as_batch(mdp), rng)
        return batch_of_rollouts(ro, belief, self.config.info, b, method, at_most)


def candidate_budget(trajectories: int, environments: int = 1) -> dict:
    """``{"trajectories", "pairs", "environments"}`` of a generator that scores every pair of
    ``trajectories`` rollouts in each of ``environments`` environments."""
    return {"trajectories": trajectories * environments,
            "pairs": trajectories * (trajectories - 1) // 2 * environments, "environments": environments}


def best_pairs_of_rollouts(ro: Rollouts, belief: Belief, info: InformationConfig) -> list[Query | None]:
    """For each environment, the most informative pair among its ``B`` rollouts (first best on ties), of
    the pairs whose two trajectories differ (:func:`~credtorch.queries.information.distinct_pairs`: not
    the same features, so not the same states); ``None`` for an environment where all rollouts are alike.

    One information-gain call for every pair of every environment: ``[E * B (B - 1) / 2]`` pairs, in
    float32, with the near-best pairs recomputed in float64 (:func:`most_informative`), so the chosen pair
    and its reported gain do not turn on float32 rounding. Under an ``info`` that asks a choice or a
    ranking, the best such query instead (:func:`best_queries_of_rollouts`).
    """
    if info.query_type != "pair":
        return best_queries_of_rollouts(ro, belief, info)
    if info.acquisition != "mutual_information":
        return best_pairs_by_acquisition(ro, belief, info)
    E, B, D = ro.features.shape
    pairs = pair_indices(B)  # [P, 2]
    psi = ro.features[:, pairs[:, 0]] - ro.features[:, pairs[:, 1]]  # [E, P, D]
    samples = evenly_spaced(belief.samples, info.num_samples)
    distinct = distinct_pairs(psi)  # [E, P]
    best, gains = most_informative(psi, samples, belief.likelihood, distinct)  # [E], [E, P]: decided in float64
    out: list[Query | None] = []
    for e in range(E):
        k = int(best[e])
        if not bool(distinct[e, k]):
            out.append(None)
            continue
        i, j = int(pairs[k, 0]), int(pairs[k, 1])
        out.append(Query(ro.trajectory(e, i), ro.trajectory(e, j), ro.batch.mdps[e], float(gains[e, k])))
    return out


#: The most (candidate query, answer) pairs :func:`best_queries_of_rollouts` scores for one query: ``C(M, K)``
#: sets of ``K`` of ``M`` trajectories times the query type's answers (``K`` for a choice, ``K!`` for a
#: ranking), each on every belief sample.
MAX_SCORED_ANSWERS = 20_000


def distinct_trajectories(features: torch.Tensor) -> list[int]:
    """Indices of the trajectories with features ``[M, D]`` that differ from every earlier one (in order,
    the first of equals kept; equal as :func:`~credtorch.queries.information.distinct_pairs` says)."""
    kept: list[int] = []
    for i in range(features.shape[0]):
        if not kept or bool(distinct_pairs(features[kept] - features[i]).all()):
            kept.append(i)
    return kept


def scored_pool(m: int, query_type: str, k: int) -> int:
    """How many of ``m`` distinct candidate trajectories :func:`best_queries_of_rollouts` scores: all of
    them, or the first ``m'`` (the largest with ``C(m', k) * answers <=`` :data:`MAX_SCORED_ANSWERS`)."""
    answers = math.factorial(k) if query_type == "ranking" else k
    while m > k and math.comb(m, k) * answers > MAX_SCORED_ANSWERS:
        m -= 1
    return m


def best_queries_of_rollouts(ro: Rollouts, belief: Belief, info: InformationConfig) -> list[Query | None]:
    """For each environment, the best query of type ``info.query_type`` (``"choice"`` or ``"ranking"``) of
    ``K = info.k`` of its ``B`` rollouts by ``info.acquisition``
    (:func:`~credtorch.queries.acquisition.best_query_among`, which decides in float64 with a tolerance): the
    candidate queries are the ``K``-subsets of the rollouts that differ from one another
    (:func:`distinct_trajectories`; of the first :func:`scored_pool` of them where the subsets' answers exceed
    :data:`MAX_SCORED_ANSWERS`), their routes in rollout order. ``None`` for an environment with fewer than
    ``K`` different trajectories. The query's ``info_gain`` is its mutual information (Eq. 2 with the query
    type's answers), whatever the acquisition. ``B < K`` is a one-line :class:`CredError`."""
    E, B, D = ro.features.shape
    k, query_type = int(info.k), info.query_type
    if B < k:
        raise CredError(f"a {query_type} of K = {k} trajectories needs at least {k} candidates; the generator has "
                        f"{B} (lower --k, or raise --candidates)")
    samples = evenly_spaced(belief.samples, info.num_samples).to(torch.float64)
    gen = acquisition_generator(belief) if info.acquisition in ("thompson", "random") else None
    model = query_model(query_type, belief.likelihood)
    out: list[Query | None] = []
    for e in range(E):
        f = ro.features[e].to(torch.float64)  # [B, D]
        kept = distinct_trajectories(f)
        if len(kept) < k:
            out.append(None)
            continue
        kept = kept[:scored_pool(len(kept), query_type, k)]
        chosen, score, _ = best_query_among(f[kept], samples, k, query_type, info.acquisition, belief.likelihood,
                                            gen)
        idx = [kept[i] for i in chosen]
        gain = score if info.acquisition == "mutual_information" else float(
            mutual_information(f[idx].unsqueeze(0), samples, model)[0])
        out.append(Query.of([ro.trajectory(e, i) for i in idx], ro.batch.mdps[e], gain, query_type))
    return out
