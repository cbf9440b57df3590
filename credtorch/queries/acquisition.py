"""Acquisition functions: how good a query is, from the belief's samples, for every query type.

Each acquisition is a function ``(features [P, K, D], samples [N, D], model, generator) -> scores [P]``
(float64; higher is better): ``features[p]`` are the ``K`` trajectories of candidate query ``p``, ``model``
a query model of :mod:`credtorch.belief.evidence` (``PairModel``, ``ChoiceModel``, ``RankingModel``)
that enumerates the query's answers ``r = 1..R`` and gives ``log P(r | w)``. With ``p_nr = P(r | w_n)``
and ``pbar_r = (1/N) sum_n p_nr`` (the answer's predictive probability):

``mutual_information`` (the paper's Eq. 2, the default; Biyik et al. 2019, APReL's ``mutual_information``)
    ``I(r; w) = H(pbar) - (1/N) sum_n H(p_n)``, in nats, ``H(p) = -sum_r p_r log p_r``; the answers are
    enumerated (2 or 3 for a pair, ``K`` for a choice, ``K!`` rankings). For the strict pair it is
    :func:`credtorch.queries.information.information_gain`.
``volume_removal`` (Sadigh, Dragan, Sastry and Seshia 2017; APReL's ``volume_removal``)
    the expected removed volume of the unnormalised belief, ``E_r[1 - pbar_r] = 1 - sum_r pbar_r^2``
    (APReL returns ``sum_r pbar_r^2`` and minimises it; the same query wins). It has trivial maximisers
    (two equal trajectories: every answer equally likely, Biyik et al. 2019): generators never ask pairs of
    equal trajectories, but it still favours near-equal ones.
``disagreement`` (query by committee, Seung, Opper and Sompolinsky 1992)
    every sample votes for its most likely answer ``v_n = argmax_r p_nr`` (first on ties); with the vote
    shares ``q_r``, the probability that two samples drawn with replacement vote differently,
    ``1 - sum_r q_r^2``. (APReL's ``disagreement``, after Katz et al. 2019, scores a pair of *weights* to plan
    from; this one scores a query of given trajectories, so it needs no planner.)
``max_regret`` (Wilde, Kulic and Smith 2020, difference form; pairs only)
    with the reward difference ``x_n = w_n . (Phi_A - Phi_B)``, Wilde et al.'s pair regret
    ``r(w_i, w_j) = [R_i(A) - R_i(B)] + [R_j(B) - R_j(A)]`` of two weights of which A is optimal for
    ``w_i`` and B for ``w_j``, maximised over the belief's samples:
    ``max_{n: x_n > 0} x_n + max_{m: x_m < 0} (-x_m)``, and 0 when the samples all order the pair the same
    way. (APReL's ``regret`` uses the ratio form, which needs positive rewards.)
``thompson`` (Thompson sampling; double Thompson sampling for duels, Wu and Liu 2016)
    one draw of ``K`` samples ``w_1..w_K`` (uniform with replacement, from ``generator``); a query's score
    is ``max_pi sum_k w_k . Phi_{pi(k)}`` over the assignments ``pi`` of its trajectories to the draws,
    which is largest for the query of every draw's best trajectory (when they differ).
``random``
    ``U[0, 1)`` per query, from ``generator``.

Which applies where: every acquisition to the pair (strict and weak), the choice and the ranking, except
``max_regret`` (pairs only); any other combination is a one-line :class:`~credtorch.errors.CredError`.
Demonstrations are evidence, not queries: no acquisition scores them.

Decisions (:func:`best_query`) are made in float64; scores within :data:`~credtorch.queries.information.TIE_ATOL`
of the best are a tie, won by the lowest index.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from credtorch.belief.evidence import MAX_RANKING_OPTIONS, PairModel, query_model
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.core.metrics import evenly_spaced
from credtorch.core.types import Query, check_query_form
from credtorch.errors import CredError
from credtorch.queries.information import TIE_ATOL, distinct_pairs, information_gain, pair_indices

#: Elements of one ``[P, N, R]`` chunk: candidate queries are scored in chunks of at most this size.
CHUNK_ELEMENTS = 1 << 22
DEFAULT_ACQUISITION = "mutual_information"


def _chunks(P: int, per_query: int):
    step = max(1, CHUNK_ELEMENTS // max(1, per_query))
    for s in range(0, P, step):
        yield slice(s, min(P, s + step))


def _answer_probs(features, samples, model):
    """``(log p [P, N, R], p [P, N, R])`` in float64."""
    lp = model.log_probs(features.to(torch.float64), samples.to(torch.float64))
    return lp, lp.exp()


def _per_chunk(fn: Callable) -> Callable:
    """Score ``[P, K, D]`` queries chunk by chunk (memory ``O(chunk * N * R)``)."""
    def scored(features, samples, model, generator=None):
        P, K = features.shape[0], features.shape[1]
        R = len(model.answers(K))
        out = torch.empty(P, dtype=torch.float64)
        for sl in _chunks(P, samples.shape[0] * R):
            out[sl] = fn(features[sl], samples, model)
        return out
    scored.__doc__ = fn.__doc__
    return scored


@_per_chunk
def mutual_information(features, samples, model):
    """``H(pbar) - mean_n H(p_n)`` (module docstring): ``[P, K, D], [N, D] -> [P]``."""
    lp, p = _answer_probs(features, samples, model)
    cond = -torch.where(p > 0, p * lp, 0.0).sum(-1).mean(1)  # [P]
    pbar = p.mean(1)  # [P, R]
    marginal = -torch.xlogy(pbar, pbar).sum(-1)
    return (marginal - cond).clamp_min(0.0)


@_per_chunk
def volume_removal(features, samples, model):
    """``1 - sum_r pbar_r^2`` (module docstring): ``[P, K, D], [N, D] -> [P]``."""
    _, p = _answer_probs(features, samples, model)
    return 1.0 - (p.mean(1) ** 2).sum(-1)


@_per_chunk
def disagreement(features, samples, model):
    """``1 - sum_r q_r^2`` of the samples' votes (module docstring): ``[P, K, D], [N, D] -> [P]``."""
    lp, _ = _answer_probs(features, samples, model)
    R = lp.shape[-1]
    votes = torch.nn.functional.one_hot(lp.argmax(-1), R).to(torch.float64)  # [P, N, R]; first on ties
    return 1.0 - (votes.mean(1) ** 2).sum(-1)


def max_regret(features, samples, model, generator=None):
    """``max_{x_n > 0} x_n + max_{x_m < 0} (-x_m)``, ``x = w . (Phi_A - Phi_B)`` (module docstring); 0 when
    no sample or every sample prefers one side: ``[P, 2, D], [N, D] -> [P]``."""
    x = (features[:, 0] - features[:, 1]).to(torch.float64) @ samples.to(torch.float64).T  # [P, N]
    up = x.clamp_min(0.0).amax(1)
    down = (-x).clamp_min(0.0).amax(1)
    return torch.where((up > 0) & (down > 0), up + down, 0.0)


def thompson(features, samples, model, generator=None):
    """``max_pi sum_k w_k . Phi_{pi(k)}`` for one draw ``w_1..w_K`` (module docstring): ``[P, K, D], [N, D]
    -> [P]``."""
    P, K, _ = features.shape
    if K > MAX_RANKING_OPTIONS:
        raise CredError(f"thompson sampling enumerates the assignments of K <= {MAX_RANKING_OPTIONS} "
                        f"trajectories, got K = {K}")
    idx = torch.randint(0, samples.shape[0], (K,), generator=generator)
    r = features.to(torch.float64) @ samples[idx].to(torch.float64).T  # [P, K options, K draws]
    perms = torch.tensor(list(itertools.permutations(range(K))))  # [R, K]: perm[k] = option of draw k
    draws = torch.arange(K)
    return r[:, perms, draws].sum(-1).amax(-1)  # r[:, perm[k], k] summed over k, best assignment


def random(features, samples, model, generator=None):
    """``U[0, 1)`` per query: ``[P, K, D] -> [P]``."""
    return torch.rand(features.shape[0], generator=generator, dtype=torch.float64)


@dataclass(frozen=True)
class Acquisition:
    """A named acquisition: ``fn`` (module docstring), the query types it applies to, whether it draws
    random numbers (then a ``generator`` is required)."""

    name: str
    fn: Callable
    applies_to: tuple[str, ...]
    needs_generator: bool = False

    def check(self, model) -> None:
        if model.name not in self.applies_to:
            raise CredError(f"the acquisition {self.name!r} does not apply to a {model.name} query "
                            f"(it applies to: {', '.join(self.applies_to)})")

    def __call__(self, features: torch.Tensor, samples: torch.Tensor, model,
                 generator: torch.Generator | None = None) -> torch.Tensor:
        """Scores ``[P]`` float64 of candidate queries ``features`` ``[P, K, D]`` given ``samples`` ``[N, D]``."""
        self.check(model)
        if features.ndim != 3:
            raise CredError(f"candidate queries' features have shape [P, K, D], got {tuple(features.shape)}")
        model.answers(int(features.shape[1]))  # K checked by the query type
        if self.needs_generator and generator is None:
            raise CredError(f"the acquisition {self.name!r} draws random numbers: give it a torch.Generator")
        return self.fn(features, samples, model, generator)


ALL_TYPES = ("pair", "choice", "ranking")
#: The acquisitions by name.
ACQUISITIONS: dict[str, Acquisition] = {a.name: a for a in [
    Acquisition("mutual_information", mutual_information, ALL_TYPES),
    Acquisition("volume_removal", volume_removal, ALL_TYPES),
    Acquisition("disagreement", disagreement, ALL_TYPES),
    Acquisition("max_regret", max_regret, ("pair",)),
    Acquisition("thompson", thompson, ALL_TYPES, needs_generator=True),
    Acquisition("random", random, ALL_TYPES, needs_generator=True),
]}


def get_acquisition(name: str) -> Acquisition:
    """The acquisition ``name`` of :data:`ACQUISITIONS`; a one-line CredError for another."""
    try:
        return ACQUISITIONS[name]
    except KeyError:
        raise CredError(f"unknown acquisition {name!r} (choose from {', '.join(ACQUISITIONS)})") from None


def candidate_queries(m: int, k: int) -> torch.Tensor:
    """Every set of ``k`` of ``m`` trajectories, as indices ``[C(m, k), k]`` in lexicographic order (for
    ``k = 2`` the order of :func:`~credtorch.queries.information.pair_indices`)."""
    if k < 2:
        raise CredError(f"a query shows K >= 2 trajectories, got K = {k}")
    if m < k:
        raise CredError(f"a query of {k} trajectories needs at least {k} candidates, got {m}")
    return torch.tensor(list(itertools.combinations(range(m), k)), dtype=torch.long).view(-1, k)


def best_query(features: torch.Tensor, samples: torch.Tensor, model, acquisition: str = DEFAULT_ACQUISITION,
               generator: torch.Generator | None = None,
               allowed: torch.Tensor | None = None) -> tuple[int, torch.Tensor]:
    """The best of ``P`` candidate queries ``features`` ``[P, K, D]``: ``(index, scores [P] float64)``. Scores
    within :data:`TIE_ATOL` of the best allowed are a tie, won by the lowest index; ``allowed`` ``[P]``
    bool restricts the choice (none allowed: index 0)."""
    scores = get_acquisition(acquisition)(features, samples, model, generator)
    masked = scores if allowed is None else torch.where(allowed, scores, float("-inf"))
    near = masked >= masked.max() - TIE_ATOL
    return int(near.to(torch.int8).argmax()), scores


def best_query_among(features: torch.Tensor, samples: torch.Tensor, k: int = 2, query_type: str = "pair",
                     acquisition: str = DEFAULT_ACQUISITION,
                     likelihood: BoltzmannLikelihood = BoltzmannLikelihood(),
                     generator: torch.Generator | None = None) -> tuple[tuple[int, ...], float, torch.Tensor]:
    """The best query of ``k`` of ``M`` trajectories ``features`` ``[M, D]`` of type ``query_type``
    (:data:`~credtorch.core.types.QUERY_TYPES`) by ``acquisition``: ``(trajectory indices, score,
    scores [C(M, k)])`` in :func:`candidate_queries` order; sets holding two trajectories with the same
    features are never chosen."""
    model = query_model(query_type, likelihood)
    sets = candidate_queries(features.shape[0], k)
    f = features[sets]  # [C, k, D]
    i, j = torch.triu_indices(k, k, 1)
    allowed = distinct_pairs(f[:, i] - f[:, j]).all(dim=1)
    best, scores = best_query(f, samples, model, acquisition, generator, allowed)
    return tuple(int(x) for x in sets[best]), float(scores[best]), scores


# -- generators -----------------------------------------------------------------------------------------

def acquisition_generator(belief) -> torch.Generator:
    """The generator a query generator's random acquisition (``thompson``, ``random``) draws from when it is
    not given one: seeded by the belief (the bits of its first sample and its number of answers and evidence
    items), so the same belief always gives the same query and every update gives a new draw."""
    bits = belief.samples[0].to(torch.float64).contiguous().view(torch.int64).tolist()
    seed = np.random.SeedSequence([int(b) & 0xFFFFFFFFFFFFFFFF for b in bits]
                                  + [belief.num_answers, len(belief.evidence)])
    return torch.Generator().manual_seed(int(seed.generate_state(1, dtype=np.uint64)[0]))


def best_pairs_by_acquisition(ro, belief, info) -> list:
    """:func:`~credtorch.queries.base.best_pairs_of_rollouts` under ``info.acquisition`` other than mutual
    information: for each environment the best pair of its ``B`` rollouts (pairs of two different
    trajectories only) by the acquisition, in float64 on ``info.num_samples`` samples. The query's
    ``info_gain`` is still its mutual information (Eq. 2), so that runs stay comparable."""
    E, B, D = ro.features.shape
    pairs = pair_indices(B)
    samples = evenly_spaced(belief.samples, info.num_samples).to(torch.float64)
    model = PairModel(belief.likelihood)
    gen = acquisition_generator(belief)
    out = []
    for e in range(E):
        f = ro.features[e][pairs].to(torch.float64)  # [P, 2, D]
        distinct = distinct_pairs(f[:, 0] - f[:, 1])
        k, _ = best_query(f, samples, model, info.acquisition, gen, distinct)
        if not bool(distinct[k]):
            out.append(None)
            continue
        i, j = int(pairs[k, 0]), int(pairs[k, 1])
        gain = float(information_gain((f[k, 0] - f[k, 1]).view(1, -1), samples, belief.likelihood))
        out.append(Query(ro.trajectory(e, i), ro.trajectory(e, j), ro.batch.mdps[e], gain))
    return out


def check_acquisition(name: str, query_type: str = "pair") -> str:
    """``name`` if it is an acquisition of :data:`ACQUISITIONS` that applies to queries of ``query_type``
    (pairs: what every generator asks unless told otherwise), else a one-line
    :class:`~credtorch.errors.CredError` listing them."""
    get_acquisition(name).check(PairModel() if query_type == "pair" else query_model(query_type))
    return name


def with_query_type(gen, query_type: str, k: int):
    """``gen`` asking queries of type ``query_type`` of ``k`` trajectories
    (:func:`~credtorch.core.types.check_query_form`; the generators RR, MBP, CR, also inside MBP+ED and
    CRED): each query is the best ``k``-subset of the generator's own candidate trajectories
    (:func:`~credtorch.queries.base.best_queries_of_rollouts`), and environment design ranks environments
    by that query's mutual information. ``"pair"`` leaves ``gen`` as it is. A one-line CredError for a form
    the loop cannot ask, an acquisition that does not apply to it, or ``k`` above the generator's candidate
    trajectories per environment. Returns ``gen``."""
    query_type, k = check_query_form(query_type, k)
    if query_type == "pair":
        return gen
    target = getattr(gen, "inner", gen)
    config = getattr(target, "config", None)
    if config is None or not hasattr(config, "info"):
        raise CredError(f"the generator {getattr(gen, 'name', type(gen).__name__)!r} does not score candidate "
                        "trajectories; it asks pairs only")
    check_acquisition(config.info.acquisition, query_type)
    have = target.budget().get("trajectories")
    if have is not None and have < k:
        raise CredError(f"a {query_type} of K = {k} trajectories needs at least {k} candidates; "
                        f"{getattr(gen, 'name', 'the generator')} has {have} (lower --k, or raise --candidates)")
    target.config = replace(config, info=replace(config.info, query_type=query_type, k=k))
    return gen


def with_acquisition(gen, name: str):
    """``gen`` choosing its pairs by the acquisition ``name`` (:data:`ACQUISITIONS`; the generators RR, MBP,
    CR, also inside MBP+ED and CRED, whose configs hold an ``info``); environment design still ranks
    environments by their best pair's mutual information. Returns ``gen``."""
    check_acquisition(name)
    target = getattr(gen, "inner", gen)
    config = getattr(target, "config", None)
    if config is None or not hasattr(config, "info"):
        raise CredError(f"the generator {getattr(gen, 'name', type(gen).__name__)!r} does not score pairs; "
                        "it takes no acquisition")
    target.config = replace(config, info=replace(config.info, acquisition=name))
    gen.acquisition = name
    return gen


def query_form(gen) -> tuple[str, int]:
    """``(query type, K)`` that ``gen`` asks (:func:`with_query_type`): ``("pair", 2)`` unless set."""
    info = getattr(getattr(getattr(gen, "inner", gen), "config", None), "info", None)
    return (getattr(info, "query_type", "pair"), int(getattr(info, "k", 2)))
