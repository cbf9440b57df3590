"""The paper's four metrics (Sec. V-C), each defined here once.

Belief entropy
    Gaussian KDE of the belief samples (Scott's bandwidth, full covariance, as ``scipy.stats.gaussian_kde``)
    evaluated at the centres of a regular grid over the region of ``[-1, 1]^D`` where it has mass; the
    densities are normalised so that ``sum_i p_i dV = 1`` on the grid (kernel mass outside the unit cube
    is dropped), and ``H ~ -sum_i p_i log(p_i) dV`` (the paper's formula, with the sign that makes it an
    entropy).

Reward difference, policy accuracy, Jaccard similarity: expectations over the belief, estimated as the
mean over ``num_samples`` belief samples (MCMC samples carry equal weight). For each sample ``w_est`` the
exact planner gives the optimal policy ``pi_est``; ``pi_gt`` is the optimal policy of the true ``w``.

- ``reward_difference_pct = 100 * (R_est - R_gt) / |R_gt|`` with ``R`` the true weights' return of the
  deterministic rollout from the start under the map's planning model, without the goal reward
  (:func:`credtorch.planning.base.route_returns`: ``sum_t gamma^t (w_true . f_t - c_t)``; ``w_true . Phi``
  under the undiscounted model). It is ``<= 0``: the true policy maximises it among goal-reaching routes.
- ``paper_reward_difference_pct = -|100 * (w_true . Phi_est - w_true . Phi_gt) / |w_true . Phi_gt||``: the
  paper's "difference in rewards" (Sec. V-C) scored with the paper's reward ``R_H(xi) = w . Phi(xi)``
  (Sec. III) of the same two routes, the move cost that every user shares left out. Where the true route
  maximises ``w . Phi`` (the paper's model; the undiscounted model here) the inner difference is ``<= 0``
  and this is exactly the paper's formula. Under ``route-cost`` the true route maximises ``w . Phi`` minus
  the move cost, so a learned route can have *more* ``w . Phi`` (bought with more move cost) and the inner
  difference either sign; the minus absolute value counts a deviation either way against the learned
  reward, keeps "higher is better, 0 at best", and equals the paper's value wherever that is ``<= 0``.
- ``normalised_regret_pct = -100 (O_gt - O_est) / (O_gt - O_worst)``: the regret of the learned route under
  the objective the true route maximises (``O``: ``R`` with the goal reward,
  :func:`credtorch.planning.base.objective_returns`; ``O_gt`` is the optimal value at the start), divided by
  the spread of the true user's objective over the map's routes, ``O_worst`` the lowest ``O`` among the
  map's *reference routes* (the optimal routes of :data:`REFERENCE_WEIGHTS` weights drawn uniformly in the
  unit ball with seed :data:`REFERENCE_SEED`, the same for every user) and the learned routes. It lies in
  ``[-100, 0]`` by construction (no route the planner considers beats ``O_gt``; float rounding clamped),
  and a user whose true return is near 0 cannot set the mean, as it can ``reward_difference_pct``'s (whose
  denominator is ``|R_gt|``). 0 where every route gives the user the same (no spread). On an environment
  that is run (:func:`rollout_policy_metrics`), ``O`` is ``w_true . Phi`` and ``O_gt``, ``O_worst`` the best
  and the worst of the reference front's ``w_true . Phi`` (MO-Gymnasium's ``pareto_front``) and of the
  episodes scored: the regret of the learned weights' policy normalised by the front's range.
- ``paper_reward_difference_signed_pct = 100 (w_true . Phi_est - w_true . Phi_gt) / |w_true . Phi_gt|``: the
  paper's formula literally, without the absolute value (either sign under ``route-cost``).
- ``policy_accuracy``: the fraction of states (all but the goal; every state can reach it) where the
  action of ``pi_est`` is optimal for the true reward. Under a finite horizon the optimal policy depends
  on the moves left; "the optimal action at a state" is that of a route *starting* there, i.e. with the
  full horizon ``T`` left: ``argmax_a Q_T(s, a)``. Ties: ``pi_est`` takes the lowest-index maximiser
  within the planner's tie tolerance (as in rollouts), and its action counts as correct when it is *an*
  optimal action of the true reward, ``Q_T^true(s, a_est) >= max_a Q_T^true(s, a) - tol``, with ``tol``
  the planner's tie tolerance (``1e-9 * goal_bonus``: the metrics plan in float64); equally good actions
  are equally right.
- ``jaccard``: ``|V_est & V_gt| / |V_est | V_gt|`` over the sets of states the two rollouts visit
  (start included).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.envs.mdp import TabularMDP
from credtorch.planning import Planner, ValueIteration, rollout
from credtorch.planning.base import objective_returns, route_returns
from credtorch.planning.value_iteration import ValueIterationPolicy, greedy_actions, tie_tolerance


# -- belief entropy ----------------------------------------------------------------------------------
def grid_points_per_dim(dim: int, max_points: int = 10_000) -> int:
    """The finest grid of at most ``max_points`` points: 100 per axis in 2-D, 21 in 3-D, 10 in 4-D."""
    return max(2, int(math.floor(max_points ** (1.0 / dim) + 1e-9)))


def kde_log_density(samples: torch.Tensor, points: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
    """Gaussian KDE with Scott's rule (``factor = n^(-1/(d+4))``, kernel covariance = factor^2 * sample
    covariance). samples ``[N, D]``, points ``[G, D]`` -> log densities ``[G]``."""
    x = samples.to(torch.float64)
    n, d = x.shape
    factor = n ** (-1.0 / (d + 4))
    cov = torch.cov(x.T).reshape(d, d) * factor ** 2 + 1e-12 * torch.eye(d, dtype=torch.float64)
    L = torch.linalg.cholesky(cov)
    z = torch.linalg.solve_triangular(L, x.T, upper=False).T  # whitened samples [N, D]
    log_norm = -0.5 * d * math.log(2 * math.pi) - torch.log(torch.diagonal(L)).sum() - math.log(n)
    z2 = (z * z).sum(1)  # [N]
    out = torch.empty(points.shape[0], dtype=torch.float64)
    for i in range(0, points.shape[0], chunk):
        p = torch.linalg.solve_triangular(L, points[i:i + chunk].to(torch.float64).T, upper=False).T
        # -0.5 ||p - z||^2 = p.z - 0.5 ||p||^2 - 0.5 ||z||^2, as one matrix product  [G', N]
        e = torch.addmm(-0.5 * z2.unsqueeze(0), p, z.T)
        shift = e.amax(dim=1, keepdim=True)  # log-sum-exp, stable
        e.sub_(shift).exp_()
        out[i:i + chunk] = e.sum(1).log() + shift.squeeze(1) - 0.5 * (p * p).sum(1) + log_norm
    return out


def belief_entropy(samples: torch.Tensor, points_per_dim: int | None = None,
                   max_kde_samples: int = 500) -> float:
    """``H ~ -sum p log p dV`` of the KDE of ``samples`` ``[N, D]`` on a grid (nats).

    The grid covers the part of ``[-1, 1]^D`` where the KDE has mass: per axis, the samples' range
    widened by 4 kernel standard deviations, clipped to ``[-1, 1]``. Outside it the density is below
    ``exp(-8)`` of its peak, so the integral is unchanged, and narrow beliefs are resolved as finely as
    wide ones (a fixed grid over the whole cube could not tell apart beliefs narrower than a cell).
    At most ``max_kde_samples`` evenly strided samples enter the KDE (it costs ``O(N * grid)``).
    """
    n, d = samples.shape
    if n > max_kde_samples:
        samples = samples[torch.linspace(0, n - 1, max_kde_samples).long()]
    x = samples.to(torch.float64)
    k = points_per_dim or grid_points_per_dim(d)
    factor = x.shape[0] ** (-1.0 / (d + 4))
    h = x.std(dim=0) * factor  # kernel standard deviation per axis
    lo = torch.clamp(x.min(0).values - 4 * h, min=-1.0)
    hi = torch.clamp(x.max(0).values + 4 * h, max=1.0)
    hi = torch.maximum(hi, lo + 1e-6)
    step = (hi - lo) / k
    axes = [lo[i] + (torch.arange(k, dtype=torch.float64) + 0.5) * step[i] for i in range(d)]  # cell centres
    grid = torch.cartesian_prod(*axes).reshape(-1, d)
    dV = float(step.prod())
    logp = kde_log_density(x, grid)
    logp = logp - (torch.logsumexp(logp, 0) + math.log(dV))  # normalise: sum p dV = 1
    p = logp.exp()
    return float(-(p * logp).sum() * dV)


# -- metrics of a learned reward on a map ------------------------------------------------------------
@dataclass(frozen=True)
class PolicyMetrics:
    """Expectations over belief samples, and the per-sample values behind them (``[n]`` tensors)."""

    reward_difference_pct: float
    policy_accuracy: float
    jaccard: float
    per_sample: dict
    paper_reward_difference_pct: float = float("nan")
    normalised_regret_pct: float = float("nan")
    paper_reward_difference_signed_pct: float = float("nan")

    def as_dict(self) -> dict[str, float]:
        return {"reward_difference_pct": self.reward_difference_pct, "policy_accuracy": self.policy_accuracy,
                "jaccard": self.jaccard, "paper_reward_difference_pct": self.paper_reward_difference_pct,
                "normalised_regret_pct": self.normalised_regret_pct,
                "paper_reward_difference_signed_pct": self.paper_reward_difference_signed_pct}


#: Weights whose optimal routes are a map's reference routes (``normalised_regret_pct``'s spread), and their
#: seed: uniform in the unit ball, the same for every map and user.
REFERENCE_WEIGHTS = 200
REFERENCE_SEED = 2027
_REFERENCE_ROUTES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def reference_rollouts(mdp: TabularMDP):
    """The optimal routes of the :data:`REFERENCE_WEIGHTS` reference weights on ``mdp`` (exact value
    iteration, float64), computed once per map object."""
    ro = _REFERENCE_ROUTES.get(mdp)
    if ro is None:
        W = sample_unit_ball(REFERENCE_WEIGHTS, mdp.feature_dim, torch.Generator().manual_seed(REFERENCE_SEED))
        ro = rollout(ValueIteration(torch.float64).plan(mdp, W.to(torch.float64)))
        _REFERENCE_ROUTES[mdp] = ro
    return ro


def front_regrets(W, phi, front):
    """``(best - w . Phi) / (best - worst)`` per weight, ``best`` and ``worst`` the front's for that weight
    (:mod:`credtorch.study.front`'s regret, signed: negative where an episode beats the front). ``W``
    ``[n, D]``, ``phi`` ``[n, D]``, ``front`` ``[K, D]`` (numpy) -> ``[n]`` float64."""
    W = np.asarray(W, dtype=np.float64)
    v = W @ np.asarray(front, dtype=np.float64).T
    best, worst = v.max(1), v.min(1)
    return (best - np.einsum("nd,nd->n", W, np.asarray(phi, dtype=np.float64))) / np.maximum(best - worst, 1e-12)


def normalised_regret(R_gt: torch.Tensor, R_est: torch.Tensor, R_worst: torch.Tensor,
                      tol: float = 0.0) -> torch.Tensor:
    """``-100 (R_gt - R_est) / (R_gt - R_worst)`` ``[n]`` (module docstring), 0 where the spread is at most
    ``tol``; rounding outside ``[-100, 0]`` clamped."""
    spread = R_gt - R_worst
    out = torch.where(spread > tol, -100.0 * (R_gt - R_est) / spread.clamp_min(1e-300), torch.zeros_like(R_est))
    return out.clamp(min=-100.0, max=0.0)


@dataclass(frozen=True)
class RouteDiversity:
    """How many different optimal routes a set of weights gives on one map (compares planning models)."""

    distinct: int  # distinct optimal routes (state sequences)
    distinct_simple: int  # of those, the ones that never enter a state twice
    revisit_share: float  # share of the weights whose optimal route enters some state twice
    reach_share: float  # share of the weights whose optimal route reaches the goal
    zero_weight_moves: int  # moves of the optimal route of w = 0
    fewest_moves: int  # fewest moves from the start to the goal
    detours: int = 0  # weights whose optimal route takes more moves than the fewest

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def route_diversity(mdp: TabularMDP, weights: torch.Tensor) -> RouteDiversity:
    """The optimal routes of ``weights`` ``[B, D]`` on ``mdp`` (exact, float64), counted."""
    w = torch.cat([torch.zeros(1, mdp.feature_dim, dtype=torch.float64), weights.to(torch.float64)])
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w))
    routes = [tuple(ro.states[0, b, : int(ro.length[0, b]) + 1].tolist()) for b in range(1, w.shape[0])]
    simple = [len(set(r)) == len(r) for r in routes]
    fewest = int(mdp.hops_to_goal()[mdp.start])
    return RouteDiversity(
        distinct=len(set(routes)), distinct_simple=len({r for r, ok in zip(routes, simple) if ok}),
        revisit_share=1.0 - sum(simple) / len(routes), reach_share=float(ro.reached_goal[0, 1:].double().mean()),
        zero_weight_moves=int(ro.length[0, 0]), fewest_moves=fewest, detours=int((ro.length[0, 1:] > fewest).sum()))


def evenly_spaced(samples: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` samples at even strides through ``samples`` ``[N, D]`` (all of them if ``N <= n``)."""
    N = samples.shape[0]
    if N <= n:
        return samples
    return samples[torch.linspace(0, N - 1, n).round().long()]


def rollout_policy_metrics(env, true_w: torch.Tensor, samples: torch.Tensor,
                           num_samples: int = 100) -> PolicyMetrics:
    """:class:`PolicyMetrics` of belief ``samples`` ``[N, D]`` against ``true_w`` ``[D]`` on a rollout
    environment (:class:`~credtorch.envs.gym_rollout.RolloutEnvironment`, whose episodes its policy for a
    weight runs): reward difference ``100 (w* . Phi(xi_w) - w* . Phi(xi_w*)) / |w* . Phi(xi_w*)|`` averaged
    over ``num_samples`` evenly strided samples ``w``, where ``xi_w`` is the policy's episode for ``w`` (as
    the tabular metric, with the policy in the place of exact planning); the paper's reward difference is
    ``-|.|`` of it (no move cost); policy accuracy and Jaccard count states, which a continuous state does
    not have: NaN; all NaN on an environment without a policy."""
    est = evenly_spaced(samples.to(torch.float64), num_samples)
    if env.policy is None:  # nothing plans for a weight here: no metric is defined
        nan = torch.full((est.shape[0],), float("nan"), dtype=torch.float64)
        return PolicyMetrics(float("nan"), float("nan"), float("nan"),
                             {k: nan for k in ("reward_difference_pct", "policy_accuracy", "jaccard",
                                               "paper_reward_difference_pct", "normalised_regret_pct",
                                               "paper_reward_difference_signed_pct")})
    w = torch.cat([true_w.to(torch.float64).view(1, -1), est])
    phi = torch.stack([env.features_of(ep) for ep in env.policy_episodes(w)])  # [1 + n, D]
    R = phi @ w[0]
    diff = 100.0 * (R[1:] - R[0]) / R[0].abs().clamp_min(1e-9)
    nan = torch.full_like(diff, float("nan"))
    paper = -diff.abs()
    front = getattr(env, "reference_front", None)
    if front is None:
        regret = nan
    else:
        scored = torch.cat([torch.as_tensor(front, dtype=torch.float64) @ w[0], R])
        regret = normalised_regret(scored.max(), R[1:], scored.min())
    return PolicyMetrics(float(diff.mean()), float("nan"), float("nan"),
                         {"reward_difference_pct": diff, "policy_accuracy": nan, "jaccard": nan,
                          "paper_reward_difference_pct": paper, "normalised_regret_pct": regret,
                          "paper_reward_difference_signed_pct": diff}, float(paper.mean()),
                         float(regret.mean()), float(diff.mean()))


def policy_metrics(mdp: TabularMDP, true_w: torch.Tensor, samples: torch.Tensor, num_samples: int = 100,
                   planner: Planner | None = None) -> PolicyMetrics:
    """Reward difference (%), policy accuracy and Jaccard similarity of the belief ``samples`` ``[N, D]``
    against the true weights ``[D]`` on ``mdp``, as defined in the module docstring."""
    planner = planner or ValueIteration(torch.float64)
    est = evenly_spaced(samples.to(torch.float64), num_samples)  # [n, D]
    w = torch.cat([true_w.to(torch.float64).view(1, -1), est])  # [1 + n, D]: the truth first
    policy = planner.plan(mdp, w)
    ro = rollout(policy)
    # reward difference, the true weights' return under the map's model, without the goal reward
    R = route_returns(ro, w[0])[0]  # [1 + n]
    R_gt, R_est = R[0], R[1:]
    diff = 100.0 * (R_est - R_gt) / R_gt.abs().clamp_min(1e-9)
    # the paper's: the true reward w . Phi of the same routes, no move cost, as -|.| (module docstring)
    P = (ro.features[0].to(torch.float64) * w[0]).sum(-1)  # [1 + n]
    signed = 100.0 * (P[1:] - P[0]) / P[0].abs().clamp_min(1e-9)
    paper = -signed.abs()
    # the regret normalised by the spread of the true user's return over the map's routes
    # under the objective the true route maximises (the goal reward included)
    O = objective_returns(ro, w[0])[0]  # [1 + n]
    O_ref = objective_returns(reference_rollouts(mdp), w[0])[0]  # [REFERENCE_WEIGHTS]
    regret = normalised_regret(O[0], O[1:], torch.minimum(O_ref.min(), O[1:].min()),
                               tie_tolerance(torch.float64) * mdp.tie_scale)
    # policy accuracy at full horizon
    if not isinstance(policy, ValueIterationPolicy):
        policy = ValueIteration(torch.float64).plan(mdp, w)
    q = policy.q_values()[0]  # [1 + n, S, A]
    tol = tie_tolerance(q.dtype) * mdp.tie_scale
    a_est = greedy_actions(q[1:], tol)  # [n, S]
    q_true = q[0]  # [S, A]
    ok = q_true.gather(1, a_est.T).T >= q_true.max(dim=1).values.unsqueeze(0) - tol  # [n, S]
    states = torch.ones(mdp.num_states, dtype=torch.bool)
    states[mdp.goal] = False
    acc = ok[:, states].double().mean(1)
    # Jaccard of visited states
    vis = ro.visited(0)  # [1 + n, S]
    inter = (vis[1:] & vis[0]).sum(1).double()
    union = (vis[1:] | vis[0]).sum(1).double()
    jac = inter / union
    return PolicyMetrics(float(diff.mean()), float(acc.mean()), float(jac.mean()),
                         {"reward_difference_pct": diff, "policy_accuracy": acc, "jaccard": jac,
                          "paper_reward_difference_pct": paper, "normalised_regret_pct": regret,
                          "paper_reward_difference_signed_pct": signed}, float(paper.mean()),
                         float(regret.mean()), float(signed.mean()))
