"""Answerers: who says which trajectory of a query is preferred. A simulated user here; a person in the
terminal or on a web page implements the same :class:`Answerer` interface.

Simulated users answer by the Boltzmann model (:class:`~credtorch.belief.likelihood.BoltzmannLikelihood`,
the same object the belief uses to infer), with the features of the two trajectories in the environment
the query was shown in. The paper's ground-truth users: the ``K = 10`` K-Means centres of 1,000 weight
vectors drawn uniformly from the unit ball (paper, Sec. VI), seeded.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.errors import CredError
from credtorch.types import Answer, Query


class Answerer(ABC):
    @abstractmethod
    def answer(self, query: Query) -> Answer:
        """``+1`` if trajectory A is preferred, ``-1`` if B is."""


class SimulatedUser(Answerer):
    """A Boltzmann-rational user with true weights ``true_w`` ``[D]``, drawing answers from ``generator``."""

    def __init__(self, true_w: torch.Tensor, generator: torch.Generator,
                 likelihood: BoltzmannLikelihood = BoltzmannLikelihood()) -> None:
        self.true_w = torch.as_tensor(true_w, dtype=torch.float64)
        check_weights(self.true_w, self.true_w.numel())
        self.generator = generator
        self.likelihood = likelihood

    def answer(self, query: Query) -> Answer:
        return Answer(self.likelihood.sample_answer(query.psi, self.true_w, self.generator))


def ground_truth_weights(dim: int, num_users: int = 10, num_candidates: int = 1000,
                         seed: int = 0) -> torch.Tensor:
    """The K-Means centres of ``num_candidates`` uniform unit-ball weights. Shape ``[num_users, dim]``.

    Centres of points in the (convex) ball lie in the ball. Sorted by their first coordinate, then the
    next, so user ``i`` is the same whatever order K-Means found them in.
    """
    from sklearn.cluster import KMeans

    g = torch.Generator().manual_seed(seed)
    pts = sample_unit_ball(num_candidates, dim, g).numpy()
    km = KMeans(n_clusters=num_users, n_init=10, random_state=seed).fit(pts)
    centres = km.cluster_centers_
    order = np.lexsort(centres.T[::-1])
    return torch.from_numpy(centres[order].copy())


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
