"""The Bayesian belief over reward weights ``w`` (paper, Sec. III "Preference learning").

Prior: uniform on the unit ball ``||w||_2 <= 1`` (the paper constrains the norm for uniqueness).
Posterior after answers ``I_1..I_Q`` to queries with ``psi_1..psi_Q``:

    p(w | I_1..Q)  propto  prod_q P(I_q | w) * [||w|| <= 1],

with ``P(I | w)`` the Boltzmann model of :mod:`credtorch.belief.likelihood`: answers ``I = +1`` (A
preferred), ``-1`` (B preferred), and ``0`` ("about equal", the weak-preference model of Biyik et al. 2019,
when the likelihood's ``delta > 0``). The belief is represented
by samples from adaptive Metropolis chains (:mod:`credtorch.belief.mcmc`); each update restarts the chains
from the previous samples (the old posterior is close to the new one), so burn-in stays short.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.errors import CredError
from credtorch.belief.mcmc import AdaptiveMetropolisConfig, MCMCResult, adaptive_metropolis


def sample_unit_ball(n: int, d: int, generator: torch.Generator,
                     dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``n`` points uniform in the ``d``-dimensional unit ball. Shape ``[n, d]``."""
    x = torch.randn(n, d, generator=generator, dtype=dtype)
    x = x / x.norm(dim=1, keepdim=True).clamp_min(1e-12)
    return x * torch.rand(n, 1, generator=generator, dtype=dtype) ** (1.0 / d)


def log_prior(w: torch.Tensor) -> torch.Tensor:
    """Log density (up to a constant) of the uniform prior on the unit ball: ``[N, D] -> [N]``."""
    return torch.where(w.norm(dim=1) <= 1.0, 0.0, float("-inf")).to(w.dtype)


def check_answers(answers: torch.Tensor, likelihood: BoltzmannLikelihood) -> None:
    """Every answer is +1, -1, or 0 with ``likelihood.delta > 0``; else a :class:`CredError`."""
    values = set(torch.as_tensor(answers).view(-1).tolist())
    bad = values - {PREFER_A, PREFER_B, ABOUT_EQUAL}
    if bad:
        raise CredError(f"an answer is +1 (prefer A), -1 (prefer B) or 0 (about equal), not {sorted(bad)[0]!r}")
    if ABOUT_EQUAL in values and not likelihood.allows_equal:
        raise CredError("an 'about equal' answer needs the weak-preference likelihood (delta > 0); this belief "
                        "has delta = 0")


@dataclass(frozen=True, eq=False)
class Belief:
    """Samples ``[N, D]`` of the posterior given the answered queries ``psi`` ``[Q, D]``, ``answers`` ``[Q]``
(float64, each +1, -1 or 0).

    Immutable: :meth:`update` returns a new belief.
    """

    samples: torch.Tensor
    psi: torch.Tensor
    answers: torch.Tensor
    likelihood: BoltzmannLikelihood = BoltzmannLikelihood()
    config: AdaptiveMetropolisConfig = AdaptiveMetropolisConfig()
    diagnostics: dict = field(default_factory=dict)

    @classmethod
    def prior(cls, dim: int, generator: torch.Generator, num_samples: int | None = None,
              likelihood: BoltzmannLikelihood = BoltzmannLikelihood(),
              config: AdaptiveMetropolisConfig = AdaptiveMetropolisConfig()) -> "Belief":
        """The prior, as ``num_samples`` exact uniform draws (default: as many as an update keeps)."""
        n = num_samples or config.num_chains * config.num_steps
        return cls(sample_unit_ball(n, dim, generator), torch.zeros(0, dim, dtype=torch.float64),
                   torch.zeros(0, dtype=torch.float64), likelihood, config)

    @property
    def dim(self) -> int:
        return int(self.samples.shape[1])

    @property
    def num_answers(self) -> int:
        return int(self.answers.shape[0])

    def mean(self) -> torch.Tensor:
        """The posterior mean. Shape ``[D]``."""
        return self.samples.mean(0)

    def std(self) -> torch.Tensor:
        """The posterior standard deviation of each weight (over the samples, ``ddof = 1``). Shape ``[D]``."""
        return self.samples.std(0)

    def log_posterior(self, w: torch.Tensor) -> torch.Tensor:
        """Unnormalised log posterior ``[N, D] -> [N]`` (``-inf`` outside the unit ball)."""
        return log_prior(w) + self.likelihood.log_likelihood(self.psi, self.answers, w)

    def update(self, psi: torch.Tensor, answer: int, generator: torch.Generator) -> "Belief":
        """The posterior after one more answer ``I`` to a query with ``psi`` ``[D]``: ``+1`` (A preferred),
        ``-1`` (B preferred) or ``0`` ("about equal"; needs a likelihood with ``delta > 0``)."""
        return self.update_many(psi.view(1, -1), torch.tensor([float(answer)]), generator)

    def update_many(self, psi: torch.Tensor, answers: torch.Tensor, generator: torch.Generator) -> "Belief":
        """The posterior after several answers: psi ``[Q', D]``, answers ``[Q']`` (each +1, -1 or 0).

        Raises :class:`~credtorch.errors.CredError` for an answer outside {+1, -1, 0}, or an "about equal"
        answer under a likelihood without weak preferences (``delta = 0``: such an answer has probability 0).
        """
        check_answers(answers, self.likelihood)
        psi_all = torch.cat([self.psi, psi.to(torch.float64).view(-1, self.dim)])
        ans_all = torch.cat([self.answers, answers.to(torch.float64).view(-1)])
        nxt = Belief(self.samples, psi_all, ans_all, self.likelihood, self.config)
        result = nxt.sample_posterior(generator)
        return Belief(result.samples, psi_all, ans_all, self.likelihood, self.config,
                      {"acceptance": result.acceptance, "ess": result.ess()})

    def sample_posterior(self, generator: torch.Generator) -> MCMCResult:
        """Run the chains, started from a random subset of the current samples."""
        C = self.config.num_chains
        idx = torch.randint(0, self.samples.shape[0], (C,), generator=generator)
        init = self.samples[idx].clone()
        # a start outside the support (cannot happen for a posterior of this belief) is replaced
        bad = ~torch.isfinite(self.log_posterior(init))
        if bool(bad.any()):
            init[bad] = 0.0
        return adaptive_metropolis(self.log_posterior, init, self.config, generator)
