"""The Bayesian belief over reward weights ``w`` (paper, Sec. III "Preference learning").

Prior: uniform on the unit ball ``||w||_2 <= 1`` (the paper constrains the norm for uniqueness).
Posterior after answers ``I_1..I_Q`` to queries with ``psi_1..psi_Q``:

    p(w | I_1..Q)  propto  prod_q P(I_q | w) * [||w|| <= 1],

with ``P(I | w)`` the Boltzmann model of :mod:`credtorch.belief.likelihood`: answers ``I = +1`` (A
preferred), ``-1`` (B preferred), and ``0`` ("about equal", the weak-preference model of Biyik et al. 2019,
when the likelihood's ``delta > 0``). The belief is represented
by samples from adaptive Metropolis chains (:mod:`credtorch.belief.mcmc`); each update restarts the chains
from the previous samples (the old posterior is close to the new one), so burn-in stays short.

Evidence of any other type (a choice among ``K``, a ranking, a demonstration, or a pair given as an item:
:mod:`credtorch.belief.evidence`) enters through :meth:`Belief.observe`; the belief keeps every item in
``evidence`` and its log posterior is

    log p(w | evidence)  =  log prior(w) + sum_q log P(I_q | w) + sum_e log P(e | w)     (+ const).

``sampler``: ``None`` (the default) samples each posterior by adaptive Metropolis; an
:class:`~credtorch.belief.smc.SMCConfig` updates it by sequential Monte Carlo instead
(:mod:`credtorch.belief.smc`: reweight the samples by the new evidence, resample-move when the ESS is low).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch

from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.errors import CredError
from credtorch.belief.mcmc import AdaptiveMetropolisConfig, MCMCResult, adaptive_metropolis
from credtorch.belief.evidence import DemonstrationEvidence
from credtorch.belief.smc import SMCConfig, smc_update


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


#: The samplers a run or a session names (``--sampler``): ``"am"``, adaptive Metropolis, each update a fresh
#: sample of the whole posterior (the default); ``"smc"``, sequential Monte Carlo on :data:`SMC_PARTICLES`
#: particles (:mod:`credtorch.belief.smc`), each update a reweight of the particles by the new evidence
#: alone, with resample-moves when their ESS is low.
SAMPLERS = ("am", "smc")
#: SMC's particles: as many as the query generators' information estimates use
#: (:attr:`credtorch.queries.base.InformationConfig.num_samples`).
SMC_PARTICLES = 5000


def check_sampler(name: str) -> str:
    """``name`` if it is one of :data:`SAMPLERS`; else a one-line CredError."""
    if name not in SAMPLERS:
        raise CredError(f"unknown sampler {name!r} (choose from {', '.join(SAMPLERS)})")
    return name


def prior_for(sampler: str, dim: int, generator: torch.Generator,
              likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> "Belief":
    """The prior belief a run or a session starts from under the named sampler (:data:`SAMPLERS`)."""
    if check_sampler(sampler) == "smc":
        return Belief.prior(dim, generator, num_samples=SMC_PARTICLES, likelihood=likelihood, sampler=SMCConfig())
    return Belief.prior(dim, generator, likelihood=likelihood)


@dataclass(frozen=True, eq=False)
class Belief:
    """Samples ``[N, D]`` of the posterior given the answered queries ``psi`` ``[Q, D]``, ``answers`` ``[Q]``
(float64, each +1, -1 or 0).

    Immutable: :meth:`update` and :meth:`observe` return a new belief.

    ``evidence``: the items given to :meth:`observe`, in order (each with ``log_likelihood(w [N, D]) ->
    [N]`` and ``describe() -> dict``). ``sampler``: ``None`` (adaptive Metropolis) or an
    :class:`~credtorch.belief.smc.SMCConfig`. ``particles``: under SMC, the weighted particle set
    ``(x [N, D], log-weights [N])`` whose systematic resample ``samples`` is (``None``: ``samples`` are the
    particles, equally weighted).
    """

    samples: torch.Tensor
    psi: torch.Tensor
    answers: torch.Tensor
    likelihood: BoltzmannLikelihood = BoltzmannLikelihood()
    config: AdaptiveMetropolisConfig = AdaptiveMetropolisConfig()
    diagnostics: dict = field(default_factory=dict)
    evidence: tuple = ()
    sampler: SMCConfig | None = None
    particles: tuple | None = None

    @classmethod
    def prior(cls, dim: int, generator: torch.Generator, num_samples: int | None = None,
              likelihood: BoltzmannLikelihood = BoltzmannLikelihood(),
              config: AdaptiveMetropolisConfig = AdaptiveMetropolisConfig(),
              sampler: SMCConfig | None = None) -> "Belief":
        """The prior, as ``num_samples`` exact uniform draws (default: as many as an update keeps)."""
        n = num_samples or config.num_chains * config.num_steps
        return cls(sample_unit_ball(n, dim, generator), torch.zeros(0, dim, dtype=torch.float64),
                   torch.zeros(0, dtype=torch.float64), likelihood, config, sampler=sampler)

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
        """Unnormalised log posterior ``[N, D] -> [N]`` (``-inf`` outside the unit ball): the prior, the
        pairs' answers and every evidence item's log-likelihood."""
        lp = log_prior(w)
        inside = torch.isfinite(lp)  # the likelihoods are evaluated inside the prior's support only
        if not bool(inside.all()):
            out = lp.clone()
            if bool(inside.any()):
                out[inside] = self.log_posterior(w[inside])
            return out
        lp = lp + self.likelihood.log_likelihood(self.psi, self.answers, w)
        for item in self.evidence:
            lp = lp + item.log_likelihood(w)
        return lp

    def record(self) -> list[dict]:
        """Everything the belief was told, in two parts: the pairs' answers (``kind`` "pair", in order),
        then the evidence items (their ``describe()``, in the order observed)."""
        pairs = [{"kind": "pair", "psi": p.tolist(), "answer": int(a)} for p, a in zip(self.psi, self.answers)]
        return pairs + [item.describe() for item in self.evidence]

    def observe(self, evidence, generator: torch.Generator) -> "Belief":
        """The posterior after one evidence item or a sequence of them (:mod:`credtorch.belief.evidence`:
        a pair's, a choice's or a ranking's answer, a demonstration); they are kept in ``evidence``."""
        items = tuple(evidence) if isinstance(evidence, (list, tuple)) else (evidence,)
        for item in items:
            if not callable(getattr(item, "log_likelihood", None)):
                raise CredError(f"evidence is an item with a log_likelihood, not {type(item).__name__}")
        nxt = replace(self, evidence=self.evidence + items, diagnostics={})
        if self.sampler is not None:
            def new_loglik(w):
                total = w.new_zeros(w.shape[0])
                for item in items:
                    total = total + item.log_likelihood(w)
                return total
            return nxt._smc(new_loglik, self.log_posterior, generator)
        if any(isinstance(item, DemonstrationEvidence) for item in items):
            # chains restarted from the old samples do not reach a posterior this far from them within their
            # burn-in (measured: after two demonstrations on a 15 x 15 map, posterior sds twice the exact
            # ones); so they start from a tempered-SMC bridge to it (credtorch.belief.smc) from an even
            # subset of the old samples
            idx = torch.linspace(0, self.samples.shape[0] - 1, min(SMC_PARTICLES, self.samples.shape[0])).round().long()
            start = self.samples[idx]
            bridged = smc_update(start, torch.zeros(start.shape[0], dtype=torch.float64),
                                 lambda w: sum(item.log_likelihood(w) for item in items), self.log_posterior,
                                 SMCConfig(), generator)[0]
            nxt = replace(nxt, samples=bridged)
        result = nxt.sample_posterior(generator)
        return replace(nxt, samples=result.samples, diagnostics={"acceptance": result.acceptance, "ess": result.ess()})

    def _smc(self, new_loglik, old_log_posterior, generator: torch.Generator) -> "Belief":
        """This belief (its evidence already extended by the evidence of log-likelihood ``new_loglik``)
        updated by SMC from the previous belief's particles and log posterior ``old_log_posterior``."""
        x, log_w = self.particles if self.particles is not None else (
            self.samples, torch.zeros(self.samples.shape[0], dtype=torch.float64))
        samples, x, log_w, diag = smc_update(x, log_w, new_loglik, old_log_posterior, self.sampler, generator)
        particles = None if bool((log_w == 0).all()) and samples is x else (x, log_w)
        return replace(self, samples=samples, particles=particles, diagnostics=diag)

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
        psi_new = psi.to(torch.float64).view(-1, self.dim)
        ans_new = answers.to(torch.float64).view(-1)
        psi_all = torch.cat([self.psi, psi_new])
        ans_all = torch.cat([self.answers, ans_new])
        nxt = Belief(self.samples, psi_all, ans_all, self.likelihood, self.config, {}, self.evidence, self.sampler,
                     self.particles)
        if self.sampler is not None:
            return nxt._smc(lambda w: self.likelihood.log_likelihood(psi_new, ans_new, w), self.log_posterior,
                            generator)
        result = nxt.sample_posterior(generator)
        return Belief(result.samples, psi_all, ans_all, self.likelihood, self.config,
                      {"acceptance": result.acceptance, "ess": result.ess()}, self.evidence, self.sampler)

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
