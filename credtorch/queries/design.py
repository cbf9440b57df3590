"""Environment design (the paper's Algorithm 2): Bayesian optimisation of the environment in which a query
is asked, wrapped around any query generator.

    for t = 1..T:  propose theta_t by GP-UCB;  (A, B) = generator's query in env(theta_t);
                   F_t = information gain of (A, B);  update the GP with (theta_t, F_t)
    return the query of the best theta found

The upper level maximises ``F(theta) = f(A*, B*, theta)``, the information gain of the pair that the
wrapped generator (the lower level) finds in environment ``theta`` (Eq. 3). BoTorch does the BO: a
``SingleTaskGP`` on ``theta`` scaled to the unit cube (outcomes standardised), ``UpperConfidenceBound``
with ``beta = kappa^2`` (BoTorch's UCB is ``mu + sqrt(beta) * sigma``, so this is the paper's
``mu + kappa * sigma``), maximised by ``optimize_acqf``. The first ``num_initial`` environments are a
scrambled Sobol design, scored in one batched planning call.

Design spaces (``theta`` -> environments):

- :class:`~credtorch.envs.design_space.StreetDesignSpace`: the 36 edge features of the 3 x 3 network
  directly (length, travel time, elevation change of each of the 12 streets), within the training
  ranges, as the paper found best (the interface, :class:`~credtorch.envs.design_space.DesignSpace`, and
  the spaces that need no network lie in :mod:`credtorch.envs.design_space`).
- :class:`GridLatentDesignSpace`: the latent space of the grid VAE (:mod:`credtorch.nn.grid_vae`); a
  latent vector decodes to per-cell terrain probabilities, whose argmax is the map. The start and goal
  are those of the training map.

:class:`SurrogateDesign` is CRED's default upper level: a differentiable surrogate of the planner
(:mod:`credtorch.nn.surrogate`) screens hundreds of environments and refines the best by gradient ascent
on the surrogate's information gain; the best few are checked by exact planning, so the query shown is
always exact. :class:`EnvironmentDesign` (BO) stays the upper level of MBP+ED, and of CRED on request.

Randomness: the Sobol seed and BoTorch's own random restarts are seeded from the caller's generator;
BoTorch draws from torch's global generator, so those calls run inside ``torch.random.fork_rng`` and
leave the global state as they found it.
"""

from __future__ import annotations

import copy
import warnings
from abc import abstractmethod
from dataclasses import dataclass

import torch

from credtorch.belief.belief import Belief
from credtorch.core.metrics import evenly_spaced
from credtorch.core.types import Query
from credtorch.envs.design_space import DesignSpace
from credtorch.envs.gridworld import GridWorld
from credtorch.envs.maps import describe_environment
from credtorch.envs.mdp import MDPBatch, TabularMDP
from credtorch.queries.base import QueryGenerator
from credtorch.queries.batch import check_batch_method, check_batch_size, select_batch
from credtorch.queries.information import TIE_ATOL, information_gain, pair_indices
from credtorch.safeio import state_sha256


class LatentBoxSpace(DesignSpace):
    """A box ``[-box, box]^L`` of a decoder's latent space: ``bounds`` ``[2, L]``, and ``source()``, what
    the decoded maps depend on besides ``theta`` (the decoder's weights and whatever else the subclass
    names), which a surrogate checkpoint is checked against."""

    def __init__(self, latent_dim: int, box: float, source: dict) -> None:
        if not box > 0:
            raise ValueError(f"box must be positive, got {box}")
        self.box = float(box)
        L = int(latent_dim)
        self._bounds = torch.tensor([[-self.box] * L, [self.box] * L], dtype=torch.float64)
        self._source = dict(source)

    @property
    def bounds(self) -> torch.Tensor:
        return self._bounds

    def source(self) -> dict:
        return dict(self._source)


class GridLatentDesignSpace(LatentBoxSpace):
    """A box ``[-box, box]^L`` of the grid VAE's latent space; the maps have ``template``'s size, start and
    goal (the paper fixes the goal; a map of another size than the VAE's training maps is decoded at that
    size, :meth:`~credtorch.nn.grid_vae.GridVAE.decode`). ``source()`` names the decoder's weights, the
    start and goal, and the size where it is not the VAE's own."""

    name = "grid_vae_latent"

    def __init__(self, vae, template: GridWorld, box: float = 2.5) -> None:
        # the maps depend on the decoder's weights, the template's endpoints and its size besides theta
        self.shape = tuple(int(n) for n in template.terrain.shape)
        source = {"vae_sha256": state_sha256(vae), "start": list(map(int, template.start)),
                  "goal": list(map(int, template.goal))}
        if self.shape != (vae.config.height, vae.config.width):
            source["shape"] = list(self.shape)
        super().__init__(vae.config.latent_dim, box, source)
        # decoded in float64: the argmax terrain of a cell must not turn on float32 conv kernels
        self.vae, self.template = copy.deepcopy(vae).double().eval(), template

    def environments(self, theta: torch.Tensor) -> list[TabularMDP]:
        with torch.no_grad():
            terrain = self.vae.decode_terrain(theta.to(torch.float64), self.shape).numpy()  # [n, H, W]
        return [GridWorld(f"designed_grid_{i}", t, self.template.start, self.template.goal).to_mdp()
                for i, t in enumerate(terrain)]


@dataclass(frozen=True)
class EnvironmentDesignConfig:
    """``num_initial`` Sobol environments (scored in one batched call), then ``bo_iterations`` GP-UCB steps.

    The GP's fit is the cost and a wider batched initial design is nearly free, so the defaults spend
    the budget on initial environments; the information gain against the budget: ``results/ed_budget/``.
    """

    num_initial: int = 16
    bo_iterations: int = 4
    kappa: float = 2.0
    num_restarts: int = 2
    raw_samples: int = 64
    #: L-BFGS iterations for the GP's hyperparameters and for the acquisition function; the GP starts
    #: from the previous step's hyperparameters, so few are needed.
    fit_maxiter: int = 20
    acqf_maxiter: int = 20
    #: BO's next point is rounded to a grid of ``1 / grid`` of the unit box (the box's width / 1000: 4 mm of
    #: street length, 0.005 of a latent unit). The GP's fit and the acquisition optimiser (L-BFGS in float64)
    #: differ in their last bits between CPUs' vector kernels, and without rounding those bits move the
    #: designed environment and, from there, the whole run; rounded, the two kernels give the same
    #: point unless an optimum lies within those bits of a grid boundary.
    grid: int = 1000


class _Designer(QueryGenerator):
    """What both upper levels share: an ``inner`` generator, a design space, a config; one designed query per
    requested environment; a seeded Sobol start; decoding unit-box points; and the choice of the best
    exact query. ``last_trace`` holds the exact gains of the environments evaluated by the last design."""

    def __init__(self, inner: QueryGenerator, space: DesignSpace, config) -> None:
        self.inner, self.space, self.config = inner, space, config
        self.name = f"{inner.name}-ed"
        self.last_trace: list[float] = []
        self.context: TabularMDP | None = None  # the map the last query was asked for (propose_batch)
        self.note: str | None = None  # why this upper level was chosen, where it is not the method's own

    @property
    def horizon(self):  # the inner generator's: its trajectories are the ones shown, in designed environments
        return self.inner.horizon

    @horizon.setter
    def horizon(self, value) -> None:
        self.inner.horizon = value

    def exact_environments(self) -> int:
        """How many environments each design plans exactly with the inner generator."""
        raise NotImplementedError

    def design_record(self) -> dict:
        """What a run records of its design: ``{"space", "upper_level" ("surrogate" or "bo"), "note"}``."""
        return {"space": self.space.name, "upper_level": "surrogate" if isinstance(self, SurrogateDesign) else "bo",
                "note": self.note}

    def budget(self) -> dict:
        inner = self.inner.budget()
        n = self.exact_environments()
        return {"trajectories": inner["trajectories"] * n, "pairs": inner["pairs"] * n, "environments": n}

    def propose_batch(self, belief: Belief, batch: MDPBatch, rng: torch.Generator) -> list[Query]:
        # the environment is designed, so the given one only fixes how many queries are wanted, and is
        # where a routes diversity rule of the inner generator measures its weights' routes (``context``)
        self.context = batch.mdps[0]
        return [self.design(belief, rng) for _ in range(batch.num_envs)]

    def design(self, belief: Belief, rng: torch.Generator) -> Query | None:
        """One query in an environment designed for ``belief``: the best of :meth:`design_queries`."""
        return self.best(self.design_queries(belief, rng))

    @abstractmethod
    def design_queries(self, belief: Belief, rng: torch.Generator) -> list[Query | None]:
        """The inner generator's query in every environment the design planned exactly (``None`` where an
        environment holds no two different trajectories), in the order they were planned."""

    def propose_many(self, belief: Belief, mdp: TabularMDP, rng: torch.Generator, b: int,
                     method: str = "greedy", at_most: bool = False) -> list[Query]:
        """``b`` queries at once from one design: the candidates are the queries of the environments the
        design planned exactly (:meth:`design_queries`; one per environment, the later of two queries of
        equal environments and routes dropped), scored by their information gain, chosen by ``method``
        (:func:`credtorch.queries.batch.select_batch` on their ``psi``): ``greedy`` asks the best ``b``
        designed environments' queries. A batch larger than the designed queries is a one-line
        :class:`~credtorch.errors.CredError`, or, with ``at_most``, a batch of all of them."""
        check_batch_method(method)
        self.context = mdp
        found = [q for q in self.design_queries(belief, rng) if q is not None]
        unique, seen = [], set()
        for q in found:
            key = (repr(describe_environment(q.env)), repr(q.a.labels()), repr(q.b.labels()))
            if key not in seen:
                seen.add(key)
                unique.append(q)
        if at_most:
            b = min(int(b), len(unique))
            if b == 0:
                return []
        check_batch_size(b, len(unique))
        psi = torch.stack([q.psi.to(torch.float64) for q in unique])
        gains = torch.tensor([gain_of(q) for q in unique], dtype=torch.float64)
        return [unique[k] for k in select_batch(psi, gains, b, method).tolist()]

    def sobol(self, n: int, rng: torch.Generator) -> tuple[int, torch.Tensor]:
        """``(seed, U)``: a seed drawn from ``rng`` and ``n`` scrambled-Sobol points of the unit box from it,
        ``[n, d]`` float64."""
        from botorch.utils.sampling import draw_sobol_samples  # lazy: heavy package botorch, imported only when used

        seed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=rng))
        d = self.space.dim
        unit = torch.stack([torch.zeros(d), torch.ones(d)]).to(torch.float64)
        return seed, draw_sobol_samples(unit, n=n, q=1, seed=seed).squeeze(1)

    def environments(self, u: torch.Tensor) -> MDPBatch:
        """The environments of unit-box points ``u`` ``[n, d]``, as one batch."""
        lo, hi = self.space.bounds
        return MDPBatch.of(self.space.environments(lo + u * (hi - lo)))

    def best(self, queries: list[Query | None]) -> Query | None:
        """The first query within ``TIE_ATOL`` of the best exact gain (gains are float64-exact, see
        :func:`~credtorch.queries.information.most_informative`); records ``last_trace`` (gain 0 for an
        environment without two different trajectories, ``None`` in ``queries``). ``None`` when no
        environment had a query."""
        Y = torch.tensor([gain_of(q) for q in queries], dtype=torch.float64)
        self.last_trace = Y.tolist()
        Y = torch.where(torch.tensor([q is not None for q in queries]), Y, float("-inf"))
        if not torch.isfinite(Y).any():
            return None
        return queries[int((Y >= Y.max() - TIE_ATOL).to(torch.int8).argmax())]


class EnvironmentDesign(_Designer):
    """Algorithm 2 around ``inner``: MBP+ED with :class:`MeanBeliefPolicy`, CRED with :class:`Counterfactual`."""

    def __init__(self, inner: QueryGenerator, space: DesignSpace,
                 config: EnvironmentDesignConfig = EnvironmentDesignConfig()) -> None:
        super().__init__(inner, space, config)

    def exact_environments(self) -> int:
        return self.config.num_initial + self.config.bo_iterations

    def design_queries(self, belief: Belief, rng: torch.Generator) -> list[Query | None]:
        from botorch.acquisition import UpperConfidenceBound  # lazy: heavy package botorch, imported only when used
        from botorch.fit import fit_gpytorch_mll  # lazy: heavy package botorch, imported only when used
        from botorch.models import SingleTaskGP  # lazy: heavy package botorch, imported only when used
        from botorch.optim import optimize_acqf  # lazy: heavy package botorch, imported only when used
        from gpytorch.mlls import ExactMarginalLogLikelihood  # lazy: heavy package gpytorch, imported only when used

        cfg = self.config
        d = self.space.dim
        unit = torch.stack([torch.zeros(d), torch.ones(d)]).to(torch.float64)

        def evaluate(x: torch.Tensor) -> list[Query]:
            return self.inner.propose_batch(belief, self.environments(x), rng)

        seed, X = self.sobol(cfg.num_initial, rng)  # [n0, d]
        queries = evaluate(X)
        Y = torch.tensor([gain_of(q) for q in queries], dtype=torch.float64).view(-1, 1)
        hyper = None
        for t in range(cfg.bo_iterations):
            if float(Y.std()) < 1e-9:  # a flat objective gives the GP nothing to learn: explore
                x_next = torch.rand(1, d, generator=rng, dtype=torch.float64)
            else:
                with torch.random.fork_rng(), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    torch.manual_seed(seed + t + 1)
                    # the GP sees gains rounded to 1e-9 nats: belief samples differ in their last bits
                    # between CPUs' kernels, and so do the gains; rounded, the fit's inputs are the same
                    gp = SingleTaskGP(X, torch.round(Y * 1e9) / 1e9)
                    if hyper is not None:  # warm start (the outcome transform is refitted to the new Y)
                        gp.load_state_dict({k: v for k, v in hyper.items() if "outcome_transform" not in k},
                                           strict=False)
                    fit_gpytorch_mll(ExactMarginalLogLikelihood(gp.likelihood, gp),
                                     optimizer_kwargs={"options": {"maxiter": cfg.fit_maxiter}})
                    hyper = gp.state_dict()
                    ucb = UpperConfidenceBound(gp, beta=cfg.kappa ** 2)
                    x_next, _ = optimize_acqf(ucb, bounds=unit, q=1, num_restarts=cfg.num_restarts,
                                              raw_samples=cfg.raw_samples,
                                              options={"seed": seed + t, "maxiter": cfg.acqf_maxiter})
                x_next = x_next.detach().view(1, d).clamp(0.0, 1.0)
                x_next = torch.round(x_next * cfg.grid) / cfg.grid
            q = evaluate(x_next)[0]
            X = torch.cat([X, x_next])
            Y = torch.cat([Y, torch.tensor([[gain_of(q)]], dtype=torch.float64)])
            queries.append(q)
        return queries


@dataclass(frozen=True)
class SurrogateDesignConfig:
    """Budget of :class:`SurrogateDesign` (chosen by measurement, ``results/design_search/``): ``screen``
    Sobol candidates scored by the surrogate, the best ``starts`` refined by ``steps`` projected Adam steps of
    size ``lr`` (in the unit box); the surrogate's gain uses the first ``surrogate_weights`` of CR's
    counterfactual weights (the most diverse ones: :func:`~credtorch.queries.counterfactual.most_diverse`
    picks them in order) and ``info_samples`` evenly strided belief samples; the best ``exact_checks``
    refined candidates (plus the best ``exact_checks // 2`` unrefined ones) are planned exactly with all of
    CR's weights. ``grid``: as :class:`EnvironmentDesignConfig`."""

    screen: int = 512
    starts: int = 32
    steps: int = 40
    lr: float = 0.05
    surrogate_weights: int = 8
    info_samples: int = 128
    exact_checks: int = 12
    grid: int = 1000


class SurrogateDesign(_Designer):
    """Environment design with a differentiable surrogate of the planner (:mod:`credtorch.nn.surrogate`),
    around counterfactual reasoning (CRED's lower level, Algorithm 1).

    With ``W`` ``[M, D]`` the counterfactual weights that CR draws from the belief, the upper level of Eq. 3
    maximises ``F(theta) = max_{i<j} f(Phi*(theta, w_i), Phi*(theta, w_j))``, the information gain (Eq. 2)
    of the best pair of counterfactual routes in ``env(theta)``. The exact ``F`` is piecewise constant
    (and 0 wherever all counterfactuals take one route), so instead of BO on a few exact evaluations:

    1. ``screen`` scrambled-Sobol points ``u`` of the unit box are scored by the surrogate's
       ``F_hat(u) = max_{i<j<=K} f(Phi_hat(u, w_i) - Phi_hat(u, w_j))`` over the ``K = surrogate_weights``
       most diverse counterfactuals (``info_samples`` belief samples);
    2. the best ``starts`` are refined by projected Adam ascent on ``F_hat`` (gradients through the
       surrogate, which is smooth in ``u``);
    3. the refined points are rounded to the ``1 / grid`` lattice, and the best ``exact_checks`` of them,
       with the best ``exact_checks // 2`` screened ones, are decoded into real environments in which CR is
       run exactly with the same ``W`` (value iteration, gains in float64 on the full sample set);
    4. the best exact query is returned (ties within ``TIE_ATOL``: the first checked).

    Everything runs in float64 and candidates are ranked by gains rounded to 1e-9 nats with a stable sort,
    so the chosen environment does not depend on the CPU's vector kernels.
    """

    def __init__(self, inner, space: DesignSpace, surrogate,
                 config: SurrogateDesignConfig = SurrogateDesignConfig()) -> None:
        if not hasattr(inner, "counterfactual_weights"):
            raise TypeError("SurrogateDesign needs a counterfactual inner generator (CR)")
        super().__init__(inner, space, config)
        self.surrogate = copy.deepcopy(surrogate).double().eval()
        for p in self.surrogate.parameters():
            p.requires_grad_(False)

    def surrogate_gain(self, u: torch.Tensor, weights: torch.Tensor, samples: torch.Tensor,
                       likelihood) -> torch.Tensor:
        """``F_hat``: unit-box points ``[S, d]``, counterfactual weights ``[M, D]``, belief samples
        ``[N, D]`` -> the surrogate's best-pair information gain ``[S]`` (differentiable in ``u``)."""
        phi = self.surrogate.features(u, weights)  # [S, M, D]
        pairs = pair_indices(weights.shape[0])
        psi = phi[:, pairs[:, 0]] - phi[:, pairs[:, 1]]  # [S, P, D]
        S, P, D = psi.shape
        return information_gain(psi.reshape(S * P, D), samples, likelihood).view(S, P).amax(dim=1)

    def exact_environments(self) -> int:
        return self.config.exact_checks + self.config.exact_checks // 2

    def budget(self) -> dict:
        """As :meth:`_Designer.budget`, plus what the surrogate scores: ``surrogate_environments`` (the
        screened Sobol points and the refined starts) of ``surrogate_pairs`` pairs each."""
        cfg = self.config
        k = cfg.surrogate_weights
        return {**super().budget(), "surrogate_environments": cfg.screen + cfg.starts,
                "surrogate_pairs": k * (k - 1) // 2}

    def design_queries(self, belief: Belief, rng: torch.Generator) -> list[Query | None]:
        W, cand = self.candidates(belief, rng)
        return self.inner.queries_for_weights(belief, self.environments(cand), W)

    def candidates(self, belief: Belief, rng: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Steps 1-3: ``(W, cand)``, CR's counterfactual weights ``[M, D]`` and the unit-box points
        ``[exact_checks + exact_checks // 2, d]`` to be checked exactly with them."""
        cfg = self.config
        W = self.inner.counterfactual_weights(belief, rng, getattr(self, "context", None)).to(torch.float64)  # [M, D]
        Ws = W[: cfg.surrogate_weights]  # [K, D], the most diverse first
        samples = evenly_spaced(belief.samples, cfg.info_samples).to(torch.float64)
        like = belief.likelihood
        _, U0 = self.sobol(cfg.screen, rng)  # [screen, d]
        with torch.no_grad():
            order0 = ranked_by_gain(self.surrogate_gain(U0, Ws, samples, like))
        U = U0[order0[: cfg.starts]].clone().requires_grad_(True)
        opt = torch.optim.Adam([U], lr=cfg.lr)
        for _ in range(cfg.steps):
            loss = -self.surrogate_gain(U, Ws, samples, like).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            with torch.no_grad():
                U.clamp_(0.0, 1.0)
        U = torch.round(U.detach() * cfg.grid) / cfg.grid
        with torch.no_grad():
            order = ranked_by_gain(self.surrogate_gain(U, Ws, samples, like))
        return W, torch.cat([U[order[: cfg.exact_checks]], U0[order0[: cfg.exact_checks // 2]]])


def gain_of(query: Query | None) -> float:
    """A designed environment's objective: its query's information gain, 0 where it has no query."""
    return 0.0 if query is None else float(query.info_gain)


def ranked_by_gain(gains: torch.Tensor) -> torch.Tensor:
    """Indices of ``gains`` ``[n]`` by decreasing gain rounded to 1e-9 nats, stable (the first of equals
    first), so that a ranking does not turn on the last bits of the CPU's kernels."""
    return torch.sort(-torch.round(gains * 1e9), stable=True).indices
