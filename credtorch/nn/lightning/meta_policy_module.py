"""Training of the meta-policies (:mod:`credtorch.nn.meta_policy`) by distillation from exact value iteration.

Batches come from :func:`credtorch.nn.meta_policy_data.collate`: maps, weights ``[E, K, D]``, the exact
cost-to-go ``D*`` ``[E, K, S]`` and the optimal-action mask ``[E, K, S, A]``. The loss, averaged over every
state that is not the goal and can reach it, is

    loss = mean (log rho - log rho*)^2  +  action_weight * mean -log sum_{a optimal} softmax_a(-(cost(s, a)
           + D(next(s, a))) / (temperature * cbar))

with ``rho* = D* / (hops * cbar)``: a relative error of the cost-to-go (every map size and cost scale
weighs the same), and a cross-entropy that puts the greedy policy's probability on the optimal actions
(the quantity the planner is judged by: action agreement); with ``far_weight = p > 0`` both averages weigh
each state by ``hops^p`` (normalised to mean 1). Logged per split: ``loss``, ``value`` (the
first term), ``action`` (the second), ``agreement`` (share of states whose greedy action with the exact
one-step cost is optimal). The envelope network (``route_weight > 0``) adds ``route_weight * route``:
its chosen route summary against the optimal route's features (:func:`distillation_terms`), a
successor-feature target with ``D`` (4 numbers per state on a grid instead of 1).

``train_lookahead = L > 0`` moves the action term (and the logged ``agreement``) to the policy the planner
actually runs with ``lookahead = L``: ``D`` in the cross-entropy is ``T^L D``, ``L`` exact Bellman updates of
the network's cost-to-go, differentiated through (:func:`lookahead_cost_to_go`; the minimum's gradient
goes to each state's minimising successor, so it reaches the network's values where the ``L``-move
minimising paths end, the values the lookahead cannot correct). It trains the network for its use behind
the lookahead rather than for lookahead 0 (differentiating through the planner, as value-iteration
networks and TreeQN train their planning layers); ``agreement0`` logs lookahead 0's agreement.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import Tensor

from credtorch.nn.envelope_meta_policy import EnvelopeMetaPolicy
from credtorch.nn.grid_meta_policy import GridMetaPolicy
from credtorch.nn.meta_policy import MetaPolicyConfig, build_meta_policy
from credtorch.planning.problem import Problem


def lookahead_cost_to_go(problem: Problem, D: Tensor, valid: Tensor, steps: int) -> Tensor:
    """``steps`` exact Bellman updates ``D <- min_a cost(s, a) + D(next(s, a))`` of a cost-to-go ``D``
    ``[E, K, S]`` in ``D``'s dtype, differentiable (the planner's lookahead,
    :meth:`~credtorch.planning.problem.Problem.bellman`, with autograd): the gradient reaches the network's
    value at the end of each state's ``steps``-move minimising path. The goal stays 0; states that are not
    the goal and cannot reach it (``hops < 0``, padding) keep ``D``. ``valid`` ``[E, K, S, A]``."""
    if steps <= 0:
        return D
    E, K, S, A = problem.cost.shape
    nxt = problem.batch.next_state.reshape(E, 1, S * A).expand(E, K, S * A)
    cost = problem.cost.to(D.dtype).masked_fill(~valid, 0.0)
    big = torch.finfo(D.dtype).max / 4  # an invalid action never wins a minimum, and no inf reaches autograd
    hops = problem.hops.unsqueeze(1).expand(E, K, S)
    for _ in range(steps):
        step = (cost + D.gather(2, nxt).view(E, K, S, A)).masked_fill(~valid, big).amin(-1)
        D = torch.where(hops > 0, step, torch.where(hops == 0, torch.zeros_like(D), D))
    return D


def distillation_terms(net: torch.nn.Module, batch, temperature: float, extra: int = 0,
                       lookahead: int = 0, far_weight: float = 0.0) -> dict[str, Tensor]:
    """The loss terms and the agreement of one batch (module docstring); ``extra`` message-passing steps
    beyond the Bellman network's own (the U-Net has none). ``route`` (envelope network only, else 0): the
    squared error of the chosen component's counts per hop against the optimal route's features over
    ``hops``, summed over features, averaged over states. ``lookahead`` (``L``): the action term and
    ``agreement`` are those of the greedy policy after ``L`` exact Bellman updates of the network's
    cost-to-go (:func:`lookahead_cost_to_go`), the policy the planner runs with ``lookahead=L``;
    ``agreement0`` is always lookahead 0's. ``far_weight`` (``p``): the value and action terms weigh each
    state by ``hops^p``, normalised to mean 1 over the batch's states (0: every state the same; the
    agreements are never weighted): far states, whose actions a relative error of the cost-to-go decides
    worst, count more."""
    mdps, w, D_star, opt, psi = batch
    problem = Problem.of(mdps, w)
    E, K, S, A = problem.cost.shape
    hops = problem.hops.unsqueeze(1).expand(E, K, S)
    states = (hops > 0) & torch.isfinite(D_star)
    route = torch.zeros(())
    # Bellman network: every map of the batch runs the batch's largest step count (+ extra), as the shipped
    # street network was trained; planning runs each map its own count
    if isinstance(net, EnvelopeMetaPolicy):
        rho, chosen = net(problem, routes=True)  # [E, K, S], [E, K, S, D]
        target = psi / hops.clamp_min(1).unsqueeze(-1).float()
        route = (chosen - target).pow(2).sum(-1)[states].mean()
    elif isinstance(net, GridMetaPolicy):
        rho = net(problem)
    else:
        rho = net(problem, extra, per_map=False)  # [E, K, S]
    scale = problem.scale.float()
    target = (D_star / problem.scale).float()
    # each counted state's weight (1 unless far_weight); the states are picked before anything is weighed:
    # padding and unreachable states hold nan, whose gradients would be nan too
    weight = 1.0
    if far_weight:
        weight = hops[states].clamp_min(1).float().pow(far_weight)
        weight = weight / weight.mean()
    value = ((rho.log() - target.clamp_min(1e-6).log())[states].pow(2) * weight).mean()
    D_hat = torch.where(hops > 0, rho * torch.where(states, scale, 0.0), 0.0)  # finite everywhere
    nxt = mdps.next_state.reshape(E, 1, S * A).expand(E, K, S * A)
    valid = mdps.valid.unsqueeze(1).expand(E, K, S, A)
    good = opt & valid
    cost = problem.cost.float().masked_fill(~valid, 0.0)

    def q(D: Tensor) -> Tensor:
        """``cost(s, a) + D(next(s, a))`` ``[E, K, S, A]``: what the greedy policy of ``D`` minimises."""
        return cost + D.gather(2, nxt).view(E, K, S, A)

    def agreement(total: Tensor) -> Tensor:
        with torch.no_grad():
            chosen = total.masked_fill(~valid, float("inf")).argmin(-1, keepdim=True)
            return good.gather(-1, chosen).squeeze(-1)[states].float().mean()

    total0 = q(D_hat)
    total = total0 if lookahead <= 0 else q(lookahead_cost_to_go(problem, D_hat, valid, lookahead))
    logits = (-total / (temperature * problem.cbar.float()[..., None, None])).masked_fill(~valid, -1e9)
    action = -(logits.log_softmax(-1).masked_fill(~good, -1e9).logsumexp(-1)[states] * weight).mean()
    agree0 = agreement(total0)
    agree = agree0 if lookahead <= 0 else agreement(total)
    return {"value": value, "action": action, "route": route, "agreement": agree, "agreement0": agree0}


class MetaPolicyModule(L.LightningModule):
    """Owns a meta-policy network (built from its config dict) and trains it with AdamW on the loss above,
    the learning rate cosine-annealed over the planned steps."""

    def __init__(self, config: dict[str, Any], lr: float = 2e-3, weight_decay: float = 1e-5,
                 action_weight: float = 1.0, temperature: float = 0.05, extra_iterations: int = 0,
                 seed: int = 0, route_weight: float = 0.0, train_lookahead: int = 0, far_weight: float = 0.0) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.net = build_meta_policy(MetaPolicyConfig.from_dict(config))
        # Bellman network only: each training batch runs 0..extra_iterations more steps than the network's own,
        # drawn from this generator (validation runs the network's own steps)
        self._extra_rng = torch.Generator().manual_seed(seed)

    def _step(self, batch, split: str) -> Tensor:
        extra = 0
        if split == "train" and self.hparams.extra_iterations > 0:
            extra = int(torch.randint(0, self.hparams.extra_iterations + 1, (1,), generator=self._extra_rng))
        t = distillation_terms(self.net, batch, self.hparams.temperature, extra,
                               lookahead=self.hparams.train_lookahead, far_weight=self.hparams.far_weight)
        loss = t["value"] + self.hparams.action_weight * t["action"] + self.hparams.route_weight * t["route"]
        n = int(batch[1].shape[0])
        self.log(f"{split}/loss", loss, batch_size=n, prog_bar=split == "val")
        for k in ("value", "action", "route", "agreement", "agreement0"):
            self.log(f"{split}/{k}", t[k], batch_size=n, prog_bar=k == "agreement")
        return loss

    def transfer_batch_to_device(self, batch, device, dataloader_idx: int):
        """Batches hold an :class:`~credtorch.envs.mdp.MDPBatch` (a frozen dataclass Lightning cannot walk):
        training runs on the CPU, where the batch already is."""
        if torch.device(device).type != "cpu":
            raise ValueError("meta-policy training runs on the CPU")
        return batch

    def training_step(self, batch, batch_idx: int) -> Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch, batch_idx: int) -> Tensor:
        return self._step(batch, "val")

    def configure_optimizers(self):
        opt = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        steps = max(1, int(self.trainer.estimated_stepping_batches))
        return {"optimizer": opt,
                "lr_scheduler": {"scheduler": torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps),
                                 "interval": "step"}}
