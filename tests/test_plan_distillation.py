"""Plan distillation's loss and weights, on hand-made labels; and the shipped minecart policy's served
actions against the argmax of w . Q computed here."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from credtorch.nn.lightning.plan_distillation import DistillConfig, PlanDistillation, draw_weights
from credtorch.nn.mo_q_network import MOQConfig, WeightConditionedQ, serve_weights
from credtorch.nn.plan_labels import PlanLabels


def two_state_labels() -> PlanLabels:
    """Two states, two plans each: plan 0 (first action 1) worth (1, 0), plan 1 (first action 2) worth (0, 1);
    at the second state a single plan (first action 0) worth (0.5, 0.5)."""
    obs = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    first = torch.tensor([[1, 2], [0, -1]])
    phi = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[0.5, 0.5], [0.0, 0.0]]], dtype=torch.float64)
    return PlanLabels(obs, first, phi, [0, 1])


def test_labels_are_the_argmax_plan_and_padding_never_wins():
    data = two_state_labels()
    w = torch.tensor([[0.8, 0.2], [0.2, 0.8], [0.9, 0.1], [0.1, 0.9]])
    a, G = data.labels(torch.tensor([0, 0, 1, 1]), w)
    assert a.tolist() == [1, 2, 0, 0]
    assert G.tolist() == [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.5, 0.5]]


def test_the_loss_is_the_regression_and_the_margin_hinge():
    data = two_state_labels()
    m = PlanDistillation(data, MOQConfig(2, 3, 2, 8, 1), DistillConfig(margin=0.1, hinge=2.0))
    idx, w = torch.tensor([0, 1]), torch.tensor([[0.8, 0.2], [0.3, 0.7]])
    with torch.no_grad():
        loss, reg, acc = m.loss(idx, w)
        q = m.net(data.obs[idx], w)
    a_star = torch.tensor([1, 0])
    G = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    want_reg = ((q[torch.arange(2), a_star] - G) ** 2).mean()
    s = torch.einsum("bad,bd->ba", q, w)
    hinge = torch.stack([torch.relu(s[b, a] + 0.1 - s[b, a_star[b]]) for b in range(2) for a in range(3)
                         if a != a_star[b]]).mean()
    assert float(reg) == pytest.approx(float(want_reg), rel=1e-6)
    assert float(loss) == pytest.approx(float(want_reg + 2.0 * hinge), rel=1e-6)
    assert float(acc) == float((s.argmax(1) == a_star).float().mean())


def test_drawn_weights_lie_on_the_simplex_some_on_its_edges():
    g = torch.Generator().manual_seed(0)
    W = draw_weights(g, 4000, 3, 0.2)
    assert torch.allclose(W.sum(1), torch.ones(4000)) and (W >= 0).all()
    edge = (W == 0).any(1).float().mean()
    assert 0.15 < float(edge) < 0.25
    assert torch.equal(W, draw_weights(torch.Generator().manual_seed(0), 4000, 3, 0.2))


def test_training_fits_the_labels_and_the_same_seed_gives_the_same_network():
    import lightning as L

    data = two_state_labels()
    nets = []
    for _ in range(2):
        m = PlanDistillation(data, MOQConfig(2, 3, 2, 32, 2), DistillConfig(steps=300, batch_size=64, lr=3e-3))
        L.Trainer(max_steps=300, accelerator="cpu", logger=False, enable_checkpointing=False,
                  enable_progress_bar=False, enable_model_summary=False, deterministic=True).fit(m)
        nets.append(m.net.eval())
    for p, q in zip(nets[0].parameters(), nets[1].parameters()):
        assert torch.equal(p, q)
    w = torch.tensor([[0.9, 0.1], [0.1, 0.9]])
    assert nets[0].act(data.obs[[0, 0]], w).tolist() == [1, 2]


def test_the_observation_is_standardised_by_the_config():
    cfg = MOQConfig(2, 3, 2, 8, 1, obs_shift=(1.0, 2.0), obs_scale=(2.0, 4.0))
    net = WeightConditionedQ(cfg)
    plain = WeightConditionedQ(MOQConfig(2, 3, 2, 8, 1))
    plain.load_state_dict(net.state_dict())
    obs, w = torch.tensor([[3.0, 6.0]]), torch.tensor([[0.5, 0.5]])
    assert torch.allclose(net(obs, w), plain(torch.tensor([[1.0, 1.0]]), w))


@pytest.mark.slow
def test_the_shipped_minecart_policy_serves_the_argmax_of_w_dot_q():
    pytest.importorskip("mo_gymnasium")
    from credtorch.learned.mo_domains import policy_of, shipped_meta_policy
    from credtorch.study.front import random_simplex

    net, _ = shipped_meta_policy("minecart-deterministic-v0")
    W = torch.from_numpy(random_simplex(50, 3, seed=9))
    obs = torch.zeros(50, 7)
    obs[:, 3:5] = 2 ** -0.5  # the reset state: at the base, heading 45 degrees
    served = policy_of(net)(obs, W)
    ws = serve_weights(W)
    q = net(obs, ws).double()
    by_hand = torch.stack([max(range(6), key=lambda a: float(q[i, a] @ ws[i].double())) * torch.ones((), dtype=torch.long)
                           for i in range(50)])
    assert torch.equal(served, by_hand)
    np.testing.assert_array_equal(served.numpy(), by_hand.numpy())
