"""Plan distillation: the weight-conditioned Q-network (:mod:`credtorch.nn.mo_q_network`) trained on a
searching planner's exact labels instead of by temporal differences.

Each training step draws ``batch_size`` labelled states (:class:`credtorch.nn.plan_labels.PlanLabels`; half of
them from the states on the reset state's plans, where every greedy episode runs) and
one weight for each (uniform on the simplex with probability ``1 - edge_share``, else uniform on a random
edge of it, where one objective has weight 0), labels each pair with the best plan from that state for that
weight (first action ``a*``, features from the state on ``G``), and minimises

    |Q(s, a*, w) - G / return_scale|^2 / D  +  hinge * mean_{a != a*} max(0, w . Q(s, a, w) + margin - w . Q(s, a*, w))

The first term makes ``Q(s, a*, w)`` the vector return of the plan the policy follows (the Q of Envelope
Q-learning at its fixed point, on the planner's policy); the second is DQfD's large-margin loss (Hester et
al., "Deep Q-learning from Demonstrations", AAAI 2018) that makes ``a*`` the greedy action ``argmax_a w .
Q(s, a, w)`` by ``margin``. Adam with the gradient norm clipped to ``max_grad_norm``, the learning rate
decayed by cosine to ``lr / 20``.

All randomness comes from one ``torch.Generator`` seeded by ``seed`` (the network's initialisation, the
states and the weights drawn): the same data and seed give the same network on the same machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import lightning as L
import torch
from torch.nn import functional as F

from credtorch.nn.mo_q_network import MOQConfig, WeightConditionedQ
from credtorch.nn.plan_labels import LayoutPlanLabels, PlanLabels


@dataclass(frozen=True)
class DistillConfig:
    """The training's settings (module docstring)."""

    steps: int = 6000
    batch_size: int = 512
    lr: float = 1e-3
    margin: float = 0.01
    hinge: float = 10.0
    edge_share: float = 0.2
    max_grad_norm: float = 1.0
    seed: int = 0
    #: ``Q`` learns the return divided by this (1 for minecart, whose returns are about 1; the time limit for
    #: mountain car, whose time penalty sums to -200): the greedy action does not change with it.
    return_scale: float = 1.0


def draw_weights(gen: torch.Generator, n: int, d: int, edge_share: float) -> torch.Tensor:
    """``n`` weights ``[n, d]`` float32: Dirichlet(1) on the simplex, and with probability ``edge_share``
    on a random edge of it (one objective at 0), from ``gen``."""
    e = -torch.log(torch.rand(n, d, generator=gen).clamp_min(1e-12))  # Exp(1): normalised, Dirichlet(1)
    edge = torch.rand(n, generator=gen) < edge_share
    drop = torch.randint(0, d, (n,), generator=gen)
    e[edge, drop[edge]] = 0.0
    return (e / e.sum(dim=1, keepdim=True)).to(torch.float32)


class _Steps(torch.utils.data.IterableDataset):
    """An endless stream of empty items: the module draws its own batches (one per training step)."""

    def __iter__(self):
        while True:
            yield 0


class PlanDistillation(L.LightningModule):
    """Trains a :class:`WeightConditionedQ` on ``data`` (module docstring)."""

    def __init__(self, data: PlanLabels, net_config: MOQConfig, config: DistillConfig = DistillConfig(),
                 verbose: bool = False) -> None:
        super().__init__()
        self.data, self.cfg, self.verbose = data, config, verbose
        self.gen = torch.Generator().manual_seed(config.seed)
        torch.manual_seed(config.seed)
        self.net = WeightConditionedQ(net_config)
        self.history: list[dict] = []

    def train_dataloader(self):
        return torch.utils.data.DataLoader(_Steps(), batch_size=None)

    def configure_optimizers(self):
        opt = torch.optim.Adam(self.net.parameters(), lr=self.cfg.lr)
        steps = max(1, self.cfg.steps)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda t: 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(t, steps) / steps)))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def loss(self, idx: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(loss, regression term, share of greedy actions that are a*)`` on states ``idx`` and weights
        ``w``."""
        a_star, G = self.data.labels(idx, w)
        return self.loss_of(self.net(self.data.obs[idx], w), a_star, G, w)

    def loss_of(self, q: torch.Tensor, a_star: torch.Tensor, G: torch.Tensor, w: torch.Tensor):
        """The loss (module docstring) of ``Q [B, A, D]`` against labels ``a* [B]``, ``G [B, D]`` under
        weights ``w [B, D]``: ``(loss, regression term, share of greedy actions that are a*)``."""
        B, A, D = q.shape
        ar = torch.arange(B)
        reg = F.mse_loss(q[ar, a_star], (G / self.cfg.return_scale).to(q.dtype))
        s = torch.einsum("bad,bd->ba", q, w)
        s_star = s[ar, a_star]
        other = torch.ones_like(s, dtype=torch.bool)
        other[ar, a_star] = False
        hinge = F.relu(s + self.cfg.margin - s_star[:, None])[other].view(B, A - 1).mean()
        acc = (s.detach().argmax(dim=1) == a_star).float().mean()
        return reg + self.cfg.hinge * hinge, reg, acc

    def training_step(self, batch, batch_idx):
        n, B = len(self.data), self.cfg.batch_size
        idx = torch.randint(0, n, (B,), generator=self.gen)
        if self.data.core:  # half of the batch from the states on the reset state's plans
            idx[: B // 2] = torch.randint(0, self.data.core, (B // 2,), generator=self.gen)
        w = draw_weights(self.gen, self.cfg.batch_size, self.data.phi.shape[2], self.cfg.edge_share)
        loss, reg, acc = self.loss(idx, w)
        if self.verbose and (self.global_step % 1000 == 0):
            print(f"step {self.global_step:6d}  loss {float(loss.detach()):.5f}  regression {float(reg.detach()):.5f}  "
                  f"greedy = label {float(acc):.3f}  states {n}", flush=True)
        return loss


def draw_layouts(gen: torch.Generator, n: int, low: float, high: float, shape: tuple[int, ...]) -> torch.Tensor:
    """``n`` layouts ``[n, *shape]`` float64, each value uniform in ``[low, high]``, from ``gen``."""
    return low + (high - low) * torch.rand(n, *shape, generator=gen, dtype=torch.float64)


class LayoutPlanDistillation(PlanDistillation):
    """:class:`PlanDistillation` of a layout-conditioned network on :class:`~credtorch.nn.plan_labels.
    LayoutPlanLabels`: each state of a batch is labelled under the layout it was visited in (probability
    ``own_share``) or under a layout drawn uniformly from the box ``[low, high]`` (the labels are exact under
    any layout), and the network is given that layout."""

    def __init__(self, data: LayoutPlanLabels, net_config: MOQConfig, config: DistillConfig = DistillConfig(),
                 low: float = 0.0, high: float = 1.0, own_share: float = 0.5, verbose: bool = False) -> None:
        super().__init__(data, net_config, config, verbose)
        self.low, self.high, self.own_share = float(low), float(high), float(own_share)

    def training_step(self, batch, batch_idx):
        n, B = len(self.data), self.cfg.batch_size
        idx = torch.randint(0, n, (B,), generator=self.gen)
        if self.data.core:
            idx[: B // 2] = torch.randint(0, self.data.core, (B // 2,), generator=self.gen)
        w = draw_weights(self.gen, B, 3, self.cfg.edge_share)
        y = draw_layouts(self.gen, B, self.low, self.high, tuple(self.data.layout.shape[1:]))
        own = torch.rand(B, generator=self.gen) < self.own_share
        y = torch.where(own[:, None, None], self.data.layout[idx], y)
        a_star, G = self.data.labels(idx, w, y)
        loss, reg, acc = self.loss_of(self.net(self.data.obs[idx], w, y.reshape(B, -1)), a_star, G, w)
        if self.verbose and (self.global_step % 1000 == 0):
            print(f"step {self.global_step:6d}  loss {float(loss.detach()):.5f}  regression {float(reg.detach()):.5f}  "
                  f"greedy = label {float(acc):.3f}  states {n}", flush=True)
        return loss
