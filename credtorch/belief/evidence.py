"""Query types and evidence beyond the pair: what a person may tell about ``w``, each as a likelihood.

Every model here is Boltzmann-rational in the reward ``R(xi) = w . Phi(xi)`` with temperature ``tau``
(the pair's :class:`~credtorch.belief.likelihood.BoltzmannLikelihood` is the case of two options). With
``u_k = w . Phi_k / tau`` the utility of option ``k`` of a query with features ``Phi`` ``[K, D]``:

Pair (``PairModel``; ``K = 2``, answers ``+1`` A, ``-1`` B and, when ``delta > 0``, ``0`` "about equal")
    the existing model of :mod:`credtorch.belief.likelihood`, strict (the paper's Eq. 1) or weak (Biyik et
    al. 2019, Eq. 3), unchanged.

Choice among ``K >= 2`` (``ChoiceModel``; answer: the index ``k`` chosen)
    ``P(k | w) = exp(u_k) / sum_j exp(u_j)`` (Luce's choice axiom with logit utilities; APReL's
    ``PreferenceQuery`` with a slate of ``K``, Biyik et al. 2019). At ``K = 2`` it is the pair's Eq. 1:
    ``P(0 | w) = sigmoid(w . (Phi_0 - Phi_1) / tau)``, and the code computes it as exactly that (the pair's
    own :meth:`~credtorch.belief.likelihood.BoltzmannLikelihood.log_likelihood`), so the two agree bit
    for bit.

Full ranking of ``K >= 2`` (``RankingModel``; answer: a permutation ``r`` of ``0..K-1``, best first)
    Plackett-Luce (Plackett 1975, Luce 1959; APReL's ``FullRankingQuery``):
    ``P(r | w) = prod_{i=0}^{K-2} exp(u_{r_i}) / sum_{j >= i} exp(u_{r_j})``: the best is chosen among
    all ``K``, the second among the remaining ``K - 1``, and so on. At ``K = 2`` it is the choice model.

Demonstration (``DemonstrationLikelihood``; evidence, never asked as a query)
    ``P(xi | w) = exp(w . Phi(xi) / tau) / Z(w)``, ``Z(w) = sum_{xi' in T} exp(w . Phi(xi') / tau)``
    (Boltzmann-rational demonstrations; Ziebart et al. 2008 for the maximum-entropy path distribution).
    The set ``T`` is every trajectory the planner's MDP can produce that a demonstration can be: every
    sequence of valid actions ``(s_0 = start, a_0, s_1, ..., s_n)`` with ``s_{t+1} = next_state[s_t,
    a_t]``, ``1 <= n <= T`` moves (``T`` the horizon, default the map's ``mdp.horizon``), ``s_n = goal``
    and ``s_t != goal`` for ``t < n`` (the goal is absorbing: a route ends when it enters it); states
    other than the goal may be revisited. Two action sequences are two trajectories even where they visit
    the same states. ``log Z(w)`` is computed exactly, for a batch of weights, by the backward
    log-sum-exp recursion over the number of moves left (:meth:`DemonstrationLikelihood.log_partition`).
    Only ``w . Phi / tau`` enters: the planner's known move cost and goal reward are not part of it.

Evidence items (:class:`PairEvidence`, :class:`ChoiceEvidence`, :class:`RankingEvidence`,
:class:`DemonstrationEvidence`) hold one observation each and give its log-likelihood ``[N]`` for weights
``[N, D]``: :meth:`credtorch.belief.belief.Belief.observe` adds them to the posterior, whose log density
sums every item's log-likelihood. Query models (``PairModel``, ``ChoiceModel``, ``RankingModel``)
enumerate a query's answers and their log-probabilities, for the acquisition functions of
:mod:`credtorch.queries.acquisition`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.core.types import MAX_QUERY_OPTIONS, QUERY_TYPES, Trajectory
from credtorch.errors import CredError

#: The most options of a ranking query whose answers are enumerated (``K!`` rankings: 720 at ``K = 6``):
#: the most any query shows (:data:`credtorch.core.types.MAX_QUERY_OPTIONS`).
MAX_RANKING_OPTIONS = MAX_QUERY_OPTIONS


def _check_temperature(tau: float) -> None:
    if not (tau > 0 and math.isfinite(tau)):
        raise CredError(f"the temperature must be positive and finite, got {tau}")


def _features(features: torch.Tensor, what: str) -> torch.Tensor:
    """Features of one query's options ``[K, D]`` (K >= 2), float64; a one-line CredError otherwise."""
    f = torch.as_tensor(features)
    if f.ndim != 2:
        raise CredError(f"{what}: the options' features have shape [K, D], got {tuple(f.shape)}")
    if f.shape[0] < 2:
        raise CredError(f"{what}: a query shows K >= 2 trajectories, got K = {f.shape[0]}")
    return f.to(torch.float64)


def _utilities(features: torch.Tensor, w: torch.Tensor, tau: float) -> torch.Tensor:
    """``u = Phi . w / tau``: features ``[..., K, D]``, w ``[N, D]`` -> ``[..., K, N]``."""
    u = features.to(w.dtype) @ w.T
    return u if tau == 1.0 else u / tau


def plackett_luce_log_prob(u: torch.Tensor) -> torch.Tensor:
    """``log P(r | w)`` of utilities already in ranked order: ``u`` ``[..., K, N]`` (``u[..., i, :]`` the
    utility of the ``i``-th ranked option) -> ``[..., N]``:
    ``sum_{i < K-1} u_i - logsumexp_{j >= i} u_j`` (the last term, ``i = K - 1``, is 0)."""
    tail = torch.logcumsumexp(u.flip(-2), dim=-2).flip(-2)  # [..., K, N]: logsumexp of u_i..u_{K-1}
    return (u - tail)[..., :-1, :].sum(-2)


def check_ranking(ranking, k: int) -> tuple[int, ...]:
    """``ranking`` as a tuple: a permutation of ``0..k-1`` (every option once, best first); a one-line
    CredError for one that repeats or omits an option."""
    r = tuple(int(x) for x in ranking)
    if sorted(r) != list(range(k)):
        outside = [x for x in r if not 0 <= x < k]
        repeated = sorted({x for x in r if r.count(x) > 1})
        missing = sorted(set(range(k)) - set(r))
        why = (f"names {outside[0]}, not one of 0..{k - 1}" if outside else f"repeats {repeated[0]}" if repeated
               else f"omits {missing[0]}")
        raise CredError(f"a ranking lists each of the {k} trajectories once, best first; {list(r)} {why}")
    return r


# -- query models: answers enumerated -----------------------------------------------------------------

@dataclass(frozen=True)
class PairModel:
    """The pair (``K = 2``) under ``likelihood`` (strict, or weak with ``delta > 0``). Answers, in order:
    ``+1`` (A = option 0), ``-1`` (B = option 1), and ``0`` when ``delta > 0``."""

    likelihood: BoltzmannLikelihood = BoltzmannLikelihood()
    name: str = "pair"

    def answers(self, k: int = 2) -> list:
        self.check_options(k)
        return [PREFER_A, PREFER_B] + ([ABOUT_EQUAL] if self.likelihood.allows_equal else [])

    def check_options(self, k: int) -> None:
        if k != 2:
            raise CredError(f"a pair query shows 2 trajectories, not {k}")

    def log_probs(self, features: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``log P(answer | w)`` of every answer of :meth:`answers`: features ``[P, 2, D]``, w ``[N, D]`` ->
        ``[P, N, R]`` (R = 2, or 3 with "about equal"; the last axis log-sums to 0)."""
        self.check_options(int(features.shape[1]))
        lik = self.likelihood
        lo = lik.logits(features[:, 0] - features[:, 1], w)  # [P, N]
        if not lik.allows_equal:
            return torch.stack([F.logsigmoid(lo), F.logsigmoid(-lo)], dim=-1)
        d = lik.delta / lik.temperature
        la, lb = F.logsigmoid(lo - d), F.logsigmoid(-lo - d)
        return torch.stack([la, lb, lik._log_equal_constant() + la + lb], dim=-1)

    def evidence(self, features: torch.Tensor, answer) -> "PairEvidence":
        f = _features(features, "a pair query")
        self.check_options(f.shape[0])
        return PairEvidence(f[0] - f[1], int(answer), self.likelihood)


@dataclass(frozen=True)
class ChoiceModel:
    """A choice among ``K >= 2`` (softmax of ``w . Phi_k / tau``). Answers: ``0..K-1``."""

    temperature: float = 1.0
    name: str = "choice"

    def __post_init__(self) -> None:
        _check_temperature(self.temperature)

    def check_options(self, k: int) -> None:
        if k < 2:
            raise CredError(f"a choice query shows K >= 2 trajectories, got K = {k}")

    def answers(self, k: int) -> list:
        self.check_options(k)
        return list(range(k))

    def log_probs(self, features: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """features ``[P, K, D]``, w ``[N, D]`` -> ``[P, N, K]``: ``log_softmax_k(u_k)``."""
        self.check_options(int(features.shape[1]))
        return torch.log_softmax(_utilities(features, w, self.temperature), dim=-2).transpose(-1, -2)

    def evidence(self, features: torch.Tensor, answer) -> "ChoiceEvidence":
        return ChoiceEvidence(features, int(answer), self.temperature)


@dataclass(frozen=True)
class RankingModel:
    """A full ranking of ``K >= 2`` (Plackett-Luce). Answers: the ``K!`` permutations of ``0..K-1`` in
    :func:`itertools.permutations` order (``K <=`` :data:`MAX_RANKING_OPTIONS`)."""

    temperature: float = 1.0
    name: str = "ranking"

    def __post_init__(self) -> None:
        _check_temperature(self.temperature)

    def check_options(self, k: int) -> None:
        if k < 2:
            raise CredError(f"a ranking query shows K >= 2 trajectories, got K = {k}")
        if k > MAX_RANKING_OPTIONS:
            raise CredError(f"a ranking query's answers are enumerated for K <= {MAX_RANKING_OPTIONS}, got K = {k}")

    def answers(self, k: int) -> list:
        self.check_options(k)
        return list(itertools.permutations(range(k)))

    def log_probs(self, features: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """features ``[P, K, D]``, w ``[N, D]`` -> ``[P, N, K!]``: Plackett-Luce of every ranking."""
        k = int(features.shape[1])
        perms = self.answers(k)  # R rankings of K
        u = _utilities(features, w, self.temperature)  # [P, K, N]
        # log P(r) = sum_{i < K-1} u_{r_i} - logsumexp_{j >= i} u_{r_j}: each suffix's logsumexp is that of a
        # set of options, computed once per set (2^K - 1 of them) rather than once per ranking and place
        sets = {}
        for r in perms:
            for i in range(k - 1):
                sets.setdefault(frozenset(r[i:]), len(sets))
        lse = torch.stack([torch.logsumexp(u[:, sorted(m)], dim=1) for m in sets], dim=1)  # [P, M, N]
        first = torch.tensor([list(r[:-1]) for r in perms])  # [R, K-1]
        tails = torch.tensor([[sets[frozenset(r[i:])] for i in range(k - 1)] for r in perms])  # [R, K-1]
        out = u[:, first[:, 0]] - lse[:, tails[:, 0]]  # [P, R, N]
        for i in range(1, k - 1):
            out = out + (u[:, first[:, i]] - lse[:, tails[:, i]])
        return out.transpose(-1, -2)  # [P, R, N] -> [P, N, R]

    def evidence(self, features: torch.Tensor, answer) -> "RankingEvidence":
        return RankingEvidence(features, tuple(answer), self.temperature)


def query_model(name: str, likelihood: BoltzmannLikelihood = BoltzmannLikelihood()):
    """The query model ``name`` of :data:`QUERY_TYPES` with the temperature (and, for the pair, the
    weak-preference ``delta``) of ``likelihood``; a one-line CredError for another name."""
    if name == "pair":
        return PairModel(likelihood)
    if name == "choice":
        return ChoiceModel(likelihood.temperature)
    if name == "ranking":
        return RankingModel(likelihood.temperature)
    raise CredError(f"unknown query type {name!r} (choose from {', '.join(QUERY_TYPES)})")


def check_answer(query_type: str, k: int, answer):
    """The answer to a query of type ``query_type`` with ``k`` trajectories in its canonical form, or a
    one-line CredError for an answer of another type or out of range: a pair's ``+1`` / ``-1`` / ``0``
    (int); a choice's index ``0..k-1`` (int); a ranking's permutation of ``0..k-1``, best first (tuple)."""
    def is_int(x) -> bool:
        return isinstance(x, int) and not isinstance(x, bool)

    if query_type == "pair":
        if not is_int(answer) or answer not in (PREFER_A, PREFER_B, ABOUT_EQUAL):
            raise CredError(f"a pair's answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {answer!r}")
        return int(answer)
    if query_type == "choice":
        if not is_int(answer):
            raise CredError(f"a choice's answer is the index of one of the {k} trajectories (0..{k - 1}), "
                            f"not {answer!r}")
        if not 0 <= answer < k:
            raise CredError(f"a choice names one of the {k} trajectories shown (0..{k - 1}), not {answer}")
        return int(answer)
    if query_type == "ranking":
        if not isinstance(answer, (list, tuple)) or not all(is_int(x) for x in answer):
            raise CredError(f"a ranking's answer is a list of the {k} trajectories' indices (0..{k - 1}), best "
                            f"first, not {answer!r}")
        return check_ranking(answer, k)
    raise CredError(f"unknown query type {query_type!r} (choose from {', '.join(QUERY_TYPES)})")


# -- evidence items -----------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PairEvidence:
    """A pair's answer as an evidence item: ``psi = Phi(A) - Phi(B)`` ``[D]``, ``answer`` +1, -1 or 0."""

    psi: torch.Tensor
    answer: int
    likelihood: BoltzmannLikelihood = BoltzmannLikelihood()
    kind: str = "pair"

    def __post_init__(self) -> None:
        if self.answer not in (PREFER_A, PREFER_B, ABOUT_EQUAL):
            raise CredError(f"an answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {self.answer!r}")
        if self.answer == ABOUT_EQUAL and not self.likelihood.allows_equal:
            raise CredError("an 'about equal' answer needs the weak-preference likelihood (delta > 0)")

    def log_likelihood(self, w: torch.Tensor) -> torch.Tensor:
        """``log P(answer | w)``: w ``[N, D]`` -> ``[N]``."""
        psi = self.psi.to(torch.float64).view(1, -1)
        return self.likelihood.log_likelihood(psi, torch.tensor([float(self.answer)], dtype=torch.float64), w)

    def describe(self) -> dict:
        return {"kind": self.kind, "psi": self.psi.tolist(), "answer": self.answer,
                "temperature": self.likelihood.temperature, "delta": self.likelihood.delta}


@dataclass(frozen=True, eq=False)
class ChoiceEvidence:
    """The option ``choice`` picked among features ``[K, D]`` (``K >= 2``)."""

    features: torch.Tensor
    choice: int
    temperature: float = 1.0
    kind: str = "choice"

    def __post_init__(self) -> None:
        f = _features(self.features, "a choice")
        _check_temperature(self.temperature)
        if not 0 <= self.choice < f.shape[0]:
            raise CredError(f"a choice names one of the {f.shape[0]} trajectories shown (0..{f.shape[0] - 1}), "
                            f"not {self.choice}")
        object.__setattr__(self, "features", f)

    def log_likelihood(self, w: torch.Tensor) -> torch.Tensor:
        """``log softmax_k(w . Phi_k / tau)[choice]``: w ``[N, D]`` -> ``[N]``; at ``K = 2`` the pair's Eq. 1
        computed by the pair's own likelihood (bit-identical)."""
        f = self.features
        if f.shape[0] == 2:
            answer = PREFER_A if self.choice == 0 else PREFER_B
            return BoltzmannLikelihood(self.temperature).log_likelihood(
                (f[0] - f[1]).view(1, -1), torch.tensor([float(answer)], dtype=torch.float64), w)
        return torch.log_softmax(_utilities(f, w, self.temperature), dim=0)[self.choice]

    def describe(self) -> dict:
        return {"kind": self.kind, "features": self.features.tolist(), "choice": self.choice,
                "temperature": self.temperature}


@dataclass(frozen=True, eq=False)
class RankingEvidence:
    """A full ranking (best first) of the options with features ``[K, D]``; Plackett-Luce."""

    features: torch.Tensor
    ranking: tuple
    temperature: float = 1.0
    kind: str = "ranking"

    def __post_init__(self) -> None:
        f = _features(self.features, "a ranking")
        _check_temperature(self.temperature)
        object.__setattr__(self, "ranking", check_ranking(self.ranking, f.shape[0]))
        object.__setattr__(self, "features", f)

    def log_likelihood(self, w: torch.Tensor) -> torch.Tensor:
        """Plackett-Luce ``log P(ranking | w)``: w ``[N, D]`` -> ``[N]``."""
        u = _utilities(self.features[list(self.ranking)], w, self.temperature)  # [K, N], ranked order
        return plackett_luce_log_prob(u)

    def describe(self) -> dict:
        return {"kind": self.kind, "features": self.features.tolist(), "ranking": list(self.ranking),
                "temperature": self.temperature}


@dataclass(frozen=True, eq=False)
class DemonstrationLikelihood:
    """Boltzmann-rational demonstrations in ``mdp`` (module docstring: the trajectory set ``T``):
    ``log P(xi | w) = w . Phi(xi) / tau - log Z(w)``. ``horizon``: the most moves ``T`` (``None``: the
    map's ``mdp.horizon``)."""

    mdp: object
    temperature: float = 1.0
    horizon: int | None = None

    def __post_init__(self) -> None:
        _check_temperature(self.temperature)
        T = self.mdp.horizon if self.horizon is None else int(self.horizon)
        if T < 1:
            raise CredError(f"a demonstration's horizon is at least 1 move, got {T}")
        object.__setattr__(self, "horizon", T)

    def log_partition(self, w: torch.Tensor) -> torch.Tensor:
        """``log Z(w)`` exactly: w ``[N, D]`` -> ``[N]`` (``-inf`` where no trajectory of ``T`` exists).

        Backward recursion over ``t`` moves left, ``V_t(s) = log`` of the sum of ``exp(w . Phi / tau)``
        over the action sequences from ``s`` that enter the goal within ``t`` moves (and not before their
        end): ``V_t(goal) = 0`` (the empty continuation: the route has ended), ``V_0(s) = -inf`` for
        ``s != goal``, and ``V_t(s) = logsumexp_{a valid} [w . f(s, a) / tau + V_{t-1}(next(s, a))]``. Then
        ``log Z = V_T(start)`` (a start at the goal would count only the empty route: refused). Cost
        ``O(T S A N)``, batched over the ``N`` weights."""
        m = self.mdp
        if m.start == m.goal:
            raise CredError(f"{m.name}: the start is the goal, so a demonstration has no moves")
        u = _utilities(m.features, w, self.temperature)  # [S, A, N]
        # the same recursion in exp space, rescaled every move, where no route's weight can leave float64's
        # range (|u| * T <= 300); the log-space recursion for the other weights
        reach = torch.where(m.valid.unsqueeze(-1), u.abs(), 0.0).amax(dim=(0, 1)) * self.horizon  # [N]
        fast = reach <= 300.0
        out = torch.empty(w.shape[0], dtype=w.dtype)
        if bool(fast.any()):
            out[fast] = self._log_partition_scaled(u[..., fast])
        if not bool(fast.all()):
            out[~fast] = self._log_partition_log_space(u[..., ~fast])
        return out

    def _log_partition_log_space(self, u: torch.Tensor) -> torch.Tensor:
        """``log Z`` by the log-space recursion of :meth:`log_partition`: u ``[S, A, N]`` -> ``[N]``."""
        m = self.mdp
        u = torch.where(m.valid.unsqueeze(-1), u, float("-inf"))
        S, N = m.num_states, u.shape[-1]
        is_goal = torch.zeros(S, 1, dtype=torch.bool)
        is_goal[m.goal] = True
        v = torch.where(is_goal, 0.0, float("-inf")).to(u.dtype).expand(S, N).clone()  # V_0
        for _ in range(self.horizon):
            v = torch.where(is_goal, v, torch.logsumexp(u + v[m.next_state], dim=1))
        return v[m.start]

    def _log_partition_scaled(self, u: torch.Tensor) -> torch.Tensor:
        """``log Z`` by the recursion in exp space over the map's valid moves (edges), ``z_t = exp(V_t) /
        c_t``, rescaled by its largest entry every move (``log c_t`` accumulated): u ``[S, A, N]`` -> ``[N]``.
        Exact where no route's weight leaves float64's range (the caller's ``|u| T <= 300``)."""
        m = self.mdp
        src, act = m.valid.nonzero(as_tuple=True)
        keep = src != m.goal  # the goal's value stays: the route has ended
        src, act = src[keep], act[keep]
        dst = m.next_state[src, act]
        e = u[src, act].exp()  # [E, N]
        S, N = m.num_states, u.shape[-1]
        z = torch.zeros(S, N, dtype=u.dtype)
        z[m.goal] = 1.0
        log_c = torch.zeros(N, dtype=u.dtype)
        for _ in range(self.horizon):
            nz = torch.zeros(S, N, dtype=u.dtype).index_add_(0, src, e * z[dst])
            nz[m.goal] = z[m.goal]
            c = nz.amax(dim=0)
            z = nz / c
            log_c = log_c + c.log()
        return z[m.start].log() + log_c

    def sample(self, w: torch.Tensor, n: int, generator: torch.Generator) -> list:
        """``n`` demonstrations of a Boltzmann-rational demonstrator with weights ``w`` ``[D]``, drawn exactly
        from ``P(xi | w) = exp(w . Phi(xi) / tau) / Z(w)`` over the set ``T`` (:meth:`log_partition`).

        Forward sampling on the backward recursion's values: from a state ``s`` (not the goal) with ``t``
        moves left, move ``a`` with probability ``exp(w . f(s, a) / tau + V_{t-1}(next(s, a)) - V_t(s))``,
        stop on entering the goal. The product of these over a route is its ``P(xi | w)``. Each move is one
        ``torch.multinomial`` draw from ``generator``. Returns :class:`~credtorch.core.types.Trajectory`
        objects of the map."""
        m = self.mdp
        if m.start == m.goal:
            raise CredError(f"{m.name}: the start is the goal, so a demonstration has no moves")
        w = torch.as_tensor(w, dtype=torch.float64).view(1, -1)
        u = torch.where(m.valid, _utilities(m.features, w, self.temperature)[..., 0], float("-inf"))  # [S, A]
        S = m.num_states
        is_goal = torch.zeros(S, dtype=torch.bool)
        is_goal[m.goal] = True
        v = [torch.where(is_goal, 0.0, float("-inf")).to(torch.float64)]  # V_0 .. V_T, each [S]
        for _ in range(self.horizon):
            v.append(torch.where(is_goal, v[-1], torch.logsumexp(u + v[-1][m.next_state], dim=1)))
        if not bool(torch.isfinite(v[-1][m.start])):
            raise CredError(f"{m.name}: no route reaches the goal within {self.horizon} moves")
        out = []
        for _ in range(int(n)):
            s, t = int(m.start), self.horizon
            states, actions = [s], []
            phi = torch.zeros(m.feature_dim, dtype=torch.float64)
            while s != m.goal:
                logits = u[s] + v[t - 1][m.next_state[s]]  # [A]
                a = int(torch.multinomial(torch.softmax(logits, 0), 1, generator=generator))
                phi = phi + m.features[s, a].to(torch.float64)
                s, t = int(m.next_state[s, a]), t - 1
                states.append(s)
                actions.append(a)
            out.append(Trajectory(tuple(states), tuple(actions), phi, True, m))
        return out

    def features_of(self, trajectory) -> torch.Tensor:
        """``Phi(xi)`` ``[D]`` (float64) of a trajectory of the set ``T``; a one-line CredError for one that
        is not in it (another start, an invalid or wrong move, passing the goal, not ending there, longer
        than the horizon)."""
        m = self.mdp
        states, actions = list(trajectory.states), list(trajectory.actions)
        n = len(actions)
        if states[0] != m.start:
            raise CredError(f"a demonstration starts at the start {m.state_labels[m.start]!r}")
        if not 1 <= n <= self.horizon:
            raise CredError(f"a demonstration takes 1..{self.horizon} moves, this one {n}")
        phi = torch.zeros(m.feature_dim, dtype=torch.float64)
        for t, (s, a) in enumerate(zip(states[:-1], actions)):
            if s == m.goal:
                raise CredError("a demonstration ends when it enters the goal; this one goes on")
            if not (0 <= a < m.num_actions and bool(m.valid[s, a])) or int(m.next_state[s, a]) != states[t + 1]:
                raise CredError(f"a demonstration's move {t} ({a} from {m.state_labels[s]!r}) is not a move "
                                "of this map")
            phi = phi + m.features[s, a].to(torch.float64)
        if states[-1] != m.goal:
            raise CredError("a demonstration ends at the goal")
        given = getattr(trajectory, "features", None)
        if given is not None and not torch.allclose(given.to(torch.float64), phi, atol=1e-9, rtol=1e-9):
            raise CredError("a demonstration's features are not the sum of its moves' features")
        return phi

    def log_likelihood(self, phi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``sum_j w . Phi_j / tau - M log Z(w)`` of ``M`` demonstrations ``phi`` ``[M, D]``: w ``[N, D]`` ->
        ``[N]``."""
        u = _utilities(phi.view(-1, phi.shape[-1]), w, self.temperature)  # [M, N]
        return u.sum(0) - phi.view(-1, phi.shape[-1]).shape[0] * self.log_partition(w)


@dataclass(frozen=True, eq=False)
class DemonstrationEvidence:
    """One demonstration (a :class:`~credtorch.core.types.Trajectory` of the set ``T`` of ``likelihood``'s map)."""

    trajectory: object
    likelihood: DemonstrationLikelihood
    kind: str = "demonstration"
    phi: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "phi", self.likelihood.features_of(self.trajectory))

    def log_likelihood(self, w: torch.Tensor) -> torch.Tensor:
        """``w . Phi(xi) / tau - log Z(w)``: w ``[N, D]`` -> ``[N]``."""
        return self.likelihood.log_likelihood(self.phi.view(1, -1), w)

    def describe(self) -> dict:
        return {"kind": self.kind, "states": list(self.trajectory.states), "actions": list(self.trajectory.actions),
                "features": self.phi.tolist(), "map": getattr(self.likelihood.mdp, "name", ""),
                "temperature": self.likelihood.temperature, "horizon": self.likelihood.horizon}


def demonstrations(trajectories, mdp, temperature: float = 1.0, horizon: int | None = None) -> list:
    """:class:`DemonstrationEvidence` of each trajectory in ``mdp`` (one shared likelihood)."""
    lik = DemonstrationLikelihood(mdp, temperature, horizon)
    return [DemonstrationEvidence(t, lik) for t in trajectories]
