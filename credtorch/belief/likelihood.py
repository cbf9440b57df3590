"""The one Boltzmann-rational pairwise preference model (paper, Eq. 1), used to simulate users, to infer
the belief, and to score queries by information gain.

    P(I = +1 | w) = exp(R(A)/tau) / (exp(R(A)/tau) + exp(R(B)/tau)) = sigmoid(w . psi / tau),
    psi = Phi(A) - Phi(B),     P(I = -1 | w) = sigmoid(-w . psi / tau).

The paper's Eq. 1 is the case ``tau = 1`` (the default).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class BoltzmannLikelihood:
    """``temperature`` (``tau`` > 0): lower is a more rational user, higher a noisier one."""

    temperature: float = 1.0

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise ValueError(f"the temperature must be positive, got {self.temperature}")

    def logits(self, psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``w . psi / tau`` for every query and weight: psi ``[Q, D]``, w ``[N, D]`` -> ``[Q, N]``."""
        logits = psi.to(w.dtype) @ w.T
        return logits if self.temperature == 1.0 else logits / self.temperature

    def log_likelihood(self, psi: torch.Tensor, answers: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``sum_q log P(I_q | w)``: psi ``[Q, D]``, answers ``[Q]`` in {+1, -1}, w ``[N, D]`` -> ``[N]``."""
        if psi.shape[0] == 0:
            return w.new_zeros(w.shape[0])
        return F.logsigmoid(answers.to(w.dtype).unsqueeze(1) * self.logits(psi, w)).sum(0)

    def prob_prefer_a(self, psi: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``P(I = +1 | w)``: psi ``[Q, D]``, w ``[N, D]`` -> ``[Q, N]``."""
        return torch.sigmoid(self.logits(psi, w))

    def sample_answer(self, psi: torch.Tensor, w: torch.Tensor, generator: torch.Generator) -> int:
        """One answer ``+1`` or ``-1`` of a user with weights ``w`` ``[D]`` to a query with ``psi`` ``[D]``."""
        p = float(self.prob_prefer_a(psi.view(1, -1), w.view(1, -1).to(torch.float64)))
        return 1 if float(torch.rand((), generator=generator, dtype=torch.float64)) < p else -1
