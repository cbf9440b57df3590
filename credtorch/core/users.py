"""Answerers: who says which trajectory of a query is preferred. A simulated user here, behind the
:class:`Answerer` interface the loop pulls answers from; a person answers through a session
(:mod:`credtorch.apps.session`: ``cred ask`` in a terminal, ``cred serve`` on a web page), which pushes each
answer into the same loop stages (:class:`credtorch.core.loop.PreferenceLoop`) when it comes.

Simulated users answer by the Boltzmann model (:class:`~credtorch.belief.likelihood.BoltzmannLikelihood`,
the same object the belief uses to infer), with the features of the two trajectories in the environment
the query was shown in. With an ``equal_band`` (``delta`` > 0, in reward units) they also answer "about
equal", by the weak-preference model of Biyik et al. 2019 (see the likelihood module); the default, no
band, is the paper's strict user. The paper's ground-truth
users: the ``K = 10`` K-Means centres of 1,000 weight vectors drawn uniformly from the unit ball (paper,
Sec. VI), seeded.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import replace

import numpy as np
import torch
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from credtorch.belief.belief import sample_unit_ball
from credtorch.belief.evidence import query_model
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.core.types import Answer, Query
from credtorch.envs.registry import RESERVED, get_domain
from credtorch.errors import CredError


class Answerer(ABC):
    @abstractmethod
    def answer(self, query: Query) -> Answer:
        """A pair: ``+1`` if trajectory A is preferred, ``-1`` if B is, ``0`` if they are about equal. A
        choice: the index of the route chosen; a ranking: the indices, best first (:class:`Answer`)."""


class SimulatedUser(Answerer):
    """A Boltzmann-rational user with true weights ``true_w`` ``[D]``, drawing answers from ``generator``.

    ``equal_band`` (``delta`` >= 0, reward units): answer "about equal" by the weak-preference model with
    this threshold; ``None`` keeps ``likelihood.delta`` (0 by default: strict answers). Infer with the same
    likelihood (:attr:`likelihood`), so that the model that simulates is the model that infers.
    """

    def __init__(self, true_w: torch.Tensor, generator: torch.Generator,
                 likelihood: BoltzmannLikelihood = BoltzmannLikelihood(),
                 equal_band: float | None = None) -> None:
        self.true_w = torch.as_tensor(true_w, dtype=torch.float64)
        check_weights(self.true_w, self.true_w.numel())
        self.generator = generator
        if equal_band is not None:
            likelihood = with_equal_band(likelihood, equal_band)
        self.likelihood = likelihood

    def answer(self, query: Query) -> Answer:
        """A pair's answer drawn from :meth:`~credtorch.belief.likelihood.BoltzmannLikelihood.sample_answer`;
        a choice's or a ranking's drawn from its query model's ``P(answer | true_w)``
        (:func:`~credtorch.belief.evidence.query_model`: softmax over ``w . Phi_k / tau``, Plackett-Luce) by
        one ``torch.multinomial`` draw from :attr:`generator`."""
        if query.query_type == "pair":
            return Answer(self.likelihood.sample_answer(query.psi, self.true_w, self.generator))

        model = query_model(query.query_type, self.likelihood)
        lp = model.log_probs(query.features.to(torch.float64).unsqueeze(0), self.true_w.view(1, -1))  # [1, 1, R]
        r = int(torch.multinomial(lp.view(-1).exp(), 1, generator=self.generator))
        return Answer(model.answers(query.k)[r], query.query_type)


def with_equal_band(likelihood: BoltzmannLikelihood, equal_band: float) -> BoltzmannLikelihood:
    """``likelihood`` with the weak-preference threshold ``delta = equal_band``; a :class:`CredError` for a
    negative or non-finite band (it comes from the command line)."""
    if not (math.isfinite(equal_band) and equal_band >= 0):
        raise CredError(f"the equal band must be a finite number >= 0, got {equal_band}")
    return replace(likelihood, delta=float(equal_band))


def ground_truth_weights(dim: int, num_users: int = 10, num_candidates: int = 1000,
                         seed: int = 0) -> torch.Tensor:
    """The K-Means centres of ``num_candidates`` uniform unit-ball weights. Shape ``[num_users, dim]``.

    Centres of points in the (convex) ball lie in the ball. Sorted by their first coordinate, then the
    next, so user ``i`` is the same whatever order K-Means found them in. K-Means runs on one OpenMP
    thread: its sums are otherwise split over as many threads as torch has (``torch.set_num_threads``),
    which moves the last bits of the centres (GridWorld's user 0 of seed 0: -0.4503355854599572 on one
    thread, -0.45033558545995717 on two), and a run planned with other weights does not resume a stored
    one. The stored runs' users are the one-thread centres.
    """
    g = torch.Generator().manual_seed(seed)
    pts = sample_unit_ball(num_candidates, dim, g).numpy()
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=num_users, n_init=10, random_state=seed).fit(pts)
    centres = km.cluster_centers_
    order = np.lexsort(centres.T[::-1])
    return torch.from_numpy(centres[order].copy())


def ground_truth_users(domain: str, dim: int, seed: int, num_users: int = 10) -> torch.Tensor:
    """The ground-truth users' weights ``[num_users, dim]``: :func:`ground_truth_weights`
    (K-Means centres of 1,000 uniform unit-ball weights), or for a domain registered with
    ``positive_weights`` the K-Means centres of the same draws folded into the positive orthant
    (``|w|`` coordinate-wise; the centres of points in the convex positive part of the ball lie in it),
    sorted in the same way."""
    d = get_domain(domain) if domain not in RESERVED else None
    if d is None or not d.positive_weights:
        return ground_truth_weights(dim, num_users=num_users, seed=seed)
    g = torch.Generator().manual_seed(seed)
    pts = sample_unit_ball(1000, dim, g).abs().numpy()
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=num_users, n_init=10, random_state=seed).fit(pts)
    centres = km.cluster_centers_
    return torch.from_numpy(centres[np.lexsort(centres.T[::-1])].copy())


def check_weights(w: torch.Tensor, dim: int) -> torch.Tensor:
    """A weight vector of ``dim`` finite components with ``||w|| <= 1``, else a :class:`CredError`."""
    w = torch.as_tensor(w, dtype=torch.float64).reshape(-1)
    if w.numel() != dim:
        raise CredError(f"the weights need {dim} components for this map, got {w.numel()}")
    if not bool(torch.isfinite(w).all()):
        raise CredError("the weights must be finite numbers")
    n = float(w.norm())
    if n > 1.0 + 1e-9:
        raise CredError(f"the weights must have norm <= 1 (the belief lives in the unit ball), got {n:.4g}")
    return w
