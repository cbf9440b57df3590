"""The paper's difference in rewards (credtorch.core.metrics, ``paper_reward_difference_pct``) against a hand
computation: every simple route of a 3 x 3 map enumerated, each weight's optimal route found by brute
force under the route-cost model, and the paper's formula applied to ``w . Phi`` of the two routes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.core.metrics import policy_metrics
from credtorch.envs import GridWorld

pytestmark = pytest.mark.numerics  # results could turn on the CPU's kernels

TERRAIN = np.array([[0, 1, 2], [3, 2, 1], [0, 3, 0]])
KAPPA = 1.05  # route-cost: a move onto terrain k costs 1.05 |one-hot| = 1.05, its reward is w_k


def simple_routes(n: int = 3):
    """Every simple route from (0, 0) to (n-1, n-1) on the n x n grid, as cell lists."""
    out = []

    def go(path):
        r, c = path[-1]
        if (r, c) == (n - 1, n - 1):
            out.append(list(path))
            return
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            q = (r + dr, c + dc)
            if 0 <= q[0] < n and 0 <= q[1] < n and q not in path:
                go(path + [q])

    go([(0, 0)])
    return out


def phi(route) -> np.ndarray:
    """Counts of the terrains entered (the start cell is not entered)."""
    f = np.zeros(4)
    for cell in route[1:]:
        f[TERRAIN[cell]] += 1
    return f


def best_route(w: np.ndarray):
    """The route maximising the route-cost return sum_t (w . f_t - 1.05), by brute force (unique here)."""
    scored = sorted(((float(w @ phi(r)) - KAPPA * (len(r) - 1), i) for i, r in enumerate(simple_routes())),
                    reverse=True)
    assert scored[0][0] - scored[1][0] > 1e-6, "a tie: choose other weights"
    return simple_routes()[scored[0][1]]


@pytest.mark.parametrize("true_w, est_w", [
    ([0.4, 0.0, -0.2, -0.1], [-0.6, -0.5, 0.2, 0.2]),
    ([0.5, 0.0, 0.1, 0.5], [-0.2, 0.4, 0.4, 0.8]),
    ([-0.4, -0.5, 0.3, -0.4], [0.7, -0.4, 0.3, 0.1]),
])
def test_paper_reward_difference_by_hand(true_w, est_w):
    w, e = np.array(true_w), np.array(est_w)
    gt, est = best_route(w), best_route(e)
    assert gt != est
    P_gt, P_est = float(w @ phi(gt)), float(w @ phi(est))
    R_gt, R_est = P_gt - KAPPA * (len(gt) - 1), P_est - KAPPA * (len(est) - 1)
    paper = -abs(100.0 * (P_est - P_gt) / abs(P_gt))
    ours = 100.0 * (R_est - R_gt) / abs(R_gt)
    mdp = GridWorld("tiny", TERRAIN, (0, 0), (2, 2)).to_mdp()
    m = policy_metrics(mdp, torch.tensor(true_w, dtype=torch.float64),
                       torch.tensor([est_w], dtype=torch.float64), num_samples=1)
    assert m.paper_reward_difference_pct == pytest.approx(paper, abs=1e-9)
    assert m.reward_difference_pct == pytest.approx(ours, abs=1e-9)
    assert m.as_dict()["paper_reward_difference_pct"] == m.paper_reward_difference_pct
    # on a grid the learned route here has less true reward: the paper's value, unchanged by -|.|
    assert P_est < P_gt and m.paper_reward_difference_pct == pytest.approx(100.0 * (P_est - P_gt) / abs(P_gt))


def test_a_learned_route_with_more_true_reward_counts_against_it():
    """Under route-cost a learned route can carry more ``w . Phi`` than the true optimum, paying more move
    cost for it. Two routes from state 0 to the goal 2: X, one move with f = (1, 0) (cost 1.05), and Y, two
    moves with f = (0.6, 0.6) each (cost 1.05 * 0.8485 each). True w = (0.5, 0.5): X returns 0.5 - 1.05 =
    -0.55, Y 1.2 - 1.7819 = -0.5819, so X is optimal, yet w . Phi is 1.2 on Y against 0.5 on X. The belief
    sample (0, 0.9) takes Y. The paper's difference: -|100 (1.2 - 0.5) / 0.5| = -140 %; ours:
    100 (-0.5819 + 0.55) / 0.55."""
    from credtorch.envs.mdp import TabularMDP

    nxt = torch.tensor([[2, 1], [2, 1], [2, 2]])
    feats = torch.zeros(3, 2, 2, dtype=torch.float64)
    feats[0, 0] = torch.tensor([1.0, 0.0])
    feats[0, 1] = torch.tensor([0.6, 0.6])
    feats[1, 0] = torch.tensor([0.6, 0.6])
    valid = torch.tensor([[True, True], [True, False], [False, False]])
    mdp = TabularMDP("two_routes", nxt, feats, valid, 0, 2, ("x", "y"), [0, 1, 2])
    m = policy_metrics(mdp, torch.tensor([0.5, 0.5], dtype=torch.float64),
                       torch.tensor([[0.0, 0.9]], dtype=torch.float64), num_samples=1)
    c = 1.05 * float(np.hypot(0.6, 0.6))
    # (a batch keeps features in float32: 0.6 is not exact there)
    assert m.paper_reward_difference_pct == pytest.approx(-140.0, rel=1e-6)
    assert m.reward_difference_pct == pytest.approx(100.0 * ((1.2 - 2 * c) - (0.5 - 1.05)) / 0.55, rel=1e-6)
