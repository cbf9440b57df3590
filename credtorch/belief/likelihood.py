"""The one Boltzmann-rational pairwise preference model (paper, Eq. 1), with the weak-preference ("about
equal") answers of Biyik et al. 2019, used to simulate users, to infer the belief, and to score queries by
information gain.

Strict answers (the paper's Eq. 1; ``delta = 0``, the default). An answer is ``I = +1`` (A preferred) or
``I = -1`` (B preferred):

    P(I = +1 | w) = exp(R(A)/tau) / (exp(R(A)/tau) + exp(R(B)/tau)) = sigmoid(w . psi / tau),
    psi = Phi(A) - Phi(B),     P(I = -1 | w) = sigmoid(-w . psi / tau).

The paper's Eq. 1 is the case ``tau = 1`` (the default).

Weak preferences (``delta > 0``). The person may also answer ``I = 0``, "about equal". With ``x = w . psi``
the reward difference and ``delta`` the smallest difference the person tells apart (in reward units), the
model of Biyik, Palan, Landolfi, Losey and Sadigh, "Asking Easy Questions: A User-Friendly Approach to
Active Reward Learning" (CoRL 2019, Eq. 3), as APReL's ``SoftmaxUser`` implements it for a
``WeakComparisonQuery``, is

    P(I = +1 | w) = sigmoid((x - delta) / tau),
    P(I = -1 | w) = sigmoid((-x - delta) / tau),
    P(I =  0 | w) = 1 - P(+1) - P(-1) = (exp(2 delta / tau) - 1) P(+1) P(-1).

(The last identity: with ``u = exp((delta - x)/tau)``, ``v = exp((delta + x)/tau)``, ``(1 + u)(1 + v) - (1 + u)
- (1 + v) = uv - 1 = exp(2 delta / tau) - 1``.) The three probabilities sum to 1; "about equal" is most
likely when ``x = 0`` (``P(0) = tanh(delta / (2 tau))`` there) and a strict answer then says ``x > delta``
rather than ``x > 0``. Biyik et al. and APReL put ``delta`` on the logit scale (after the rationality
coefficient); here it is a threshold on the reward difference, so the two agree at ``tau = 1``. With
``delta = 0`` the model *is* the strict one: ``P(0) = 0`` and the other two are Eq. 1 (the code takes the
strict path then, whose bits are those of Eq. 1 alone).

Information gain (:mod:`credtorch.queries.information`) scores queries with the binary answer model
(:meth:`BoltzmannLikelihood.logits`) whatever ``delta``: that only affects which query is asked, never the
correctness of the posterior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

#: Answer codes: ``I = +1`` prefers A, ``-1`` prefers B, ``0`` "about equal" (weak preference).
PREFER_A, PREFER_B, ABOUT_EQUAL = 1, -1, 0


@dataclass(frozen=True)
class BoltzmannLikelihood:
    """``temperature`` (``tau`` > 0): lower is a more rational user, higher a noisier one. ``delta`` (>= 0,
    in reward units): the weak-preference threshold of Biyik et al. 2019 (module docstring); 0 = strict
    answers only (the paper's Eq. 1)."""

    temperature: float = 1.0
    delta: float = 0.0

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise ValueError(f"the temperature must be positive, got {self.temperature}")
        if not (self.delta >= 0 and math.isfinite(self.delta)):
            raise ValueError(f"the weak-preference threshold delta must be finite and >= 0, got {self.delta}")

    @property
    def allows_equal(self) -> bool:
        """Whether "about equal" answers have positive probability (``delta > 0``)."""
        return self.delta > 0

    def logits(self, psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``w . psi / tau`` for every query and weight: psi ``[Q, D]``, w ``[N, D]`` -> ``[Q, N]``."""
        logits = psi.to(w.dtype) @ w.T
        return logits if self.temperature == 1.0 else logits / self.temperature

    def _log_equal_constant(self) -> float:
        """``log(exp(2 delta / tau) - 1)``, stable for small and large ``delta / tau``."""
        d2 = 2.0 * self.delta / self.temperature
        return d2 + math.log(-math.expm1(-d2))

    def log_likelihood(self, psi: torch.Tensor, answers: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``sum_q log P(I_q | w)``: psi ``[Q, D]``, answers ``[Q]`` in {+1, -1} (and 0 when ``delta > 0``),
        w ``[N, D]`` -> ``[N]``. An "about equal" answer under ``delta = 0`` has probability 0 (``-inf``)."""
        if psi.shape[0] == 0:
            return w.new_zeros(w.shape[0])
        if self.delta == 0:  # the strict model, Eq. 1 (an answer 0 would give logsigmoid(0): refused below)
            if bool((answers == ABOUT_EQUAL).any()):
                return w.new_full((w.shape[0],), float("-inf"))
            return F.logsigmoid(answers.to(w.dtype).unsqueeze(1) * self.logits(psi, w)).sum(0)
        d = self.delta / self.temperature
        equal = answers == ABOUT_EQUAL  # [Q]
        total = w.new_zeros(w.shape[0])
        if bool((~equal).any()):  # log sigmoid(I x / tau - delta / tau)
            strict = answers[~equal].to(w.dtype).unsqueeze(1) * self.logits(psi[~equal], w)  # [Q', N]
            total = total + F.logsigmoid(strict - d).sum(0)
        if bool(equal.any()):  # log(e^(2d) - 1) + log sigmoid(l - d) + log sigmoid(-l - d)
            lo = self.logits(psi[equal], w)  # [Q'', N]
            total = total + (self._log_equal_constant() + F.logsigmoid(lo - d) + F.logsigmoid(-lo - d)).sum(0)
        return total

    def prob_prefer_a(self, psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``P(I = +1 | w)``: psi ``[Q, D]``, w ``[N, D]`` -> ``[Q, N]``."""
        if self.delta == 0:
            return torch.sigmoid(self.logits(psi, w))
        return torch.sigmoid(self.logits(psi, w) - self.delta / self.temperature)

    def answer_probabilities(self, psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``(P(I = +1), P(I = -1), P(I = 0))`` given ``w``: psi ``[Q, D]``, w ``[N, D]`` -> ``[Q, N, 3]``
        (the last axis sums to 1)."""
        lo = self.logits(psi, w)  # [Q, N]
        d = self.delta / self.temperature
        pa, pb = torch.sigmoid(lo - d), torch.sigmoid(-lo - d)
        if self.delta == 0:
            return torch.stack([pa, pb, torch.zeros_like(pa)], dim=-1)
        pe = torch.exp(self._log_equal_constant() + F.logsigmoid(lo - d) + F.logsigmoid(-lo - d))
        return torch.stack([pa, pb, pe], dim=-1)

    def sample_answer(self, psi: torch.Tensor, w: torch.Tensor, generator: torch.Generator) -> int:
        """One answer of a user with weights ``w`` ``[D]`` to a query with ``psi`` ``[D]``: ``+1`` or
        ``-1``, or ``0`` ("about equal") when ``delta > 0``. One uniform draw from ``generator`` either way:
        ``+1`` below ``P(+1)``, ``-1`` below ``P(+1) + P(-1)``, else ``0``."""
        if self.delta == 0:
            p = float(self.prob_prefer_a(psi.view(1, -1), w.view(1, -1).to(torch.float64)))
            return 1 if float(torch.rand((), generator=generator, dtype=torch.float64)) < p else -1
        probs = self.answer_probabilities(psi.view(1, -1), w.view(1, -1).to(torch.float64))[0, 0]  # [3]
        u = float(torch.rand((), generator=generator, dtype=torch.float64))
        if u < float(probs[0]):
            return PREFER_A
        return PREFER_B if u < float(probs[0] + probs[1]) else ABOUT_EQUAL
