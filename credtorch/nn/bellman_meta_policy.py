"""The Bellman meta-policy (``arch="bellman"``): message passing on the directed multigraph of a
``route-cost`` MDP with ``min`` aggregation, the shape of a Bellman-Ford update; the street network (PyTorch
Geometric on the multigraph), and a GridWorld network too (run densely on the action table). What it
predicts: :mod:`credtorch.nn.meta_policy`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn
from torch.nn import functional as F
from torch.utils.checkpoint import checkpoint

from credtorch.planning.problem import Problem

if TYPE_CHECKING:
    from credtorch.nn.meta_policy_config import MetaPolicyConfig


def _bellman_conv(hidden: int, edge_dim: int) -> nn.Module:
    """A PyG ``MessagePassing`` layer with ``min`` aggregation whose message along an edge is
    ``MLP([h_j, e])``, ``j`` the edge's source in ``edge_index`` (here: the edge's head)."""
    from torch_geometric.nn import MessagePassing  # lazy: optional package torch_geometric

    class BellmanConv(MessagePassing):
        def __init__(self) -> None:
            super().__init__(aggr="min", flow="source_to_target")
            self.mlp = nn.Sequential(nn.Linear(hidden + edge_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden))

        def forward(self, h: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
            return self.propagate(edge_index, h=h, edge_attr=edge_attr)

        def message(self, h_j: Tensor, edge_attr: Tensor) -> Tensor:
            return self.mlp(torch.cat([h_j, edge_attr], -1))

    return BellmanConv()


class _BellmanStep(nn.Module):
    """One message-passing step: edge ``u -> v`` sends ``m = MLP([h_v, e_uv])`` to its tail ``u``; ``u``
    takes the ``min`` over its out-edges and updates ``h_u += MLP([h_u, min m])``."""

    def __init__(self, hidden: int, edge_dim: int) -> None:
        super().__init__()
        self.conv = _bellman_conv(hidden, edge_dim)
        self.upd = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, hidden))

    def forward(self, h: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
        agg = self.conv(h, edge_index, edge_attr)
        return h + self.upd(torch.cat([h, agg], -1))

    def edge_term(self, edge_attr: Tensor) -> Tensor:
        """The edge's part of the message MLP's first layer, ``W_e e + b``, which no step changes:
        ``[..., edge_dim]`` -> ``[..., hidden]``."""
        lin = self.conv.mlp[0]
        return edge_attr @ lin.weight[:, lin.weight.shape[1] - edge_attr.shape[-1]:].T + lin.bias

    def dense(self, h: Tensor, next_state: Tensor, invalid: Tensor, edge_term: Tensor) -> Tensor:
        """The same step on a dense action table (:meth:`forward` to rounding: the first layer
        ``W [h_j, e] + b`` is split into ``W_h h_j + (W_e e + b)``). ``h`` ``[N, S, C]``; ``next_state``
        ``[N, S * A]`` long; ``invalid`` ``[N, S, A, 1]`` bool; ``edge_term`` ``[N, S, A, C]``
        (:meth:`edge_term`). A state without valid actions aggregates 0, as PyG's ``min`` over no message."""
        N, S, C = h.shape
        A = edge_term.shape[2]
        hj = h @ self.conv.mlp[0].weight[:, :C].T  # W_h h, then gathered at each move's head
        g = hj.gather(1, next_state.unsqueeze(-1).expand(N, S * A, C)).view(N, S, A, C)
        m = self.conv.mlp[2](self.conv.mlp[1](g + edge_term)).masked_fill(invalid, float("inf")).amin(2)
        m = m.masked_fill(invalid.all(2), 0.0)
        return h + self.upd(torch.cat([h, m], -1))


class BellmanMetaPolicy(nn.Module):
    """``rho(state; w)`` on the directed multigraph of any ``route-cost`` MDP (street graphs, grids) of
    any size.

    Node inputs (3): goal indicator, ``hops / max hops``, ``log(1 + hops)``. Edge inputs (``2 D + 2``): the
    move's cost under ``w`` and its move cost ``c`` divided by ``cbar``, its features ``f`` (street: already
    on the training network's scale, :mod:`credtorch.envs.street`; grid: the entered cell's terrain
    one-hot), and ``w``. :meth:`steps` shared :class:`_BellmanStep` s (``extra`` more when asked: training
    draws them, so that the state becomes a fixed point of the step and more steps than needed change
    little), then a linear head and softplus. Street maps run on the disjoint union of the ``E * B``
    graphs with PyG (batching by offsets); grids run the same step densely (:meth:`_BellmanStep.dense`, map
    by map, weights in chunks of at most ``CHUNK_EDGES`` moves, which bounds the memory of planning), with
    activation checkpointing of each step while training, so that the backward pass keeps only ``h``
    (``n x S x C``) per step instead of every activation of the step. On one thread the two paths take
    the same time for a training batch of four 24 x 24 maps (3.3 s).
    """

    #: Dense path: at most this many (weight, state, action) moves go through one step at once.
    CHUNK_EDGES = 1 << 21

    def __init__(self, config: MetaPolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        D, h = len(c.feature_names), c.hidden
        self.node_in = nn.Linear(3, h)
        self.step = _BellmanStep(h, 2 * D + 2)
        self.head = nn.Linear(h, 1)

    def runs_dense(self) -> bool:
        """Whether :meth:`forward` runs the dense path (grids) or PyG (street graphs)."""
        return self.config.domain == "gridworld"

    @staticmethod
    def _node_inputs(problem: Problem) -> Tensor:
        """Node inputs ``[E, S, 3]`` float64 (class docstring)."""
        E, S = problem.hops.shape
        hops = problem.hops.double()  # [E, S]
        hmax = hops.amax(1, keepdim=True).clamp_min(1)
        goal = torch.zeros(E, S, dtype=torch.float64)
        goal[torch.arange(E), problem.batch.goal] = 1.0
        return torch.stack([goal, hops.clamp_min(0) / hmax, torch.log1p(hops.clamp_min(0))], -1)

    @staticmethod
    def _edge_inputs(cost: Tensor, move_cost: Tensor, features: Tensor, weights: Tensor, cbar: Tensor) -> Tensor:
        """Edge inputs ``[..., 2 D + 2]`` float32 of moves given by their cost under ``w``, move cost and
        ``cbar`` (each ``[...]``), features and ``w`` (each ``[..., D]``): the class docstring's list, the one
        definition both paths use."""
        return torch.cat([(cost / cbar).unsqueeze(-1), (move_cost / cbar).unsqueeze(-1), features, weights],
                         -1).float()

    def graph(self, problem: Problem) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The disjoint union of the ``E * B`` graphs: node inputs ``[E * B * S, 3]``, ``edge_index``
        ``[2, M]`` (row 0 the edge's head, row 1 its tail: messages flow head -> tail), edge inputs
        ``[M, 2 D + 2]``, and the flat index of every valid (e, b, s, a) ``[M]``."""
        batch = problem.batch
        E, B, S, A = problem.cost.shape
        node = self._node_inputs(problem).unsqueeze(1).expand(E, B, S, 3).reshape(-1, 3)
        valid = batch.valid.unsqueeze(1).expand(E, B, S, A)
        e_i, b_i, s_i, a_i = valid.nonzero(as_tuple=True)
        base = (e_i * B + b_i) * S
        tail = base + s_i
        head = base + batch.next_state[e_i, s_i, a_i]
        attr = self._edge_inputs(problem.cost[e_i, b_i, s_i, a_i], batch.move_cost[e_i, s_i, a_i],
                                 batch.features[e_i, s_i, a_i], problem.weights[e_i, b_i], problem.cbar[e_i, b_i])
        flat = ((e_i * B + b_i) * S + s_i) * A + a_i
        return node.float(), torch.stack([head, tail]), attr, flat

    def steps(self, problem: Problem) -> Tensor:
        """Message-passing steps of each map of ``problem`` (:class:`MetaPolicyConfig`): ``[E]`` long,
        ``max(iterations, H_e + hop_margin)`` with ``H_e`` the most hops to the goal in map ``e``, or
        ``iterations`` for every map when ``hop_margin < 0``."""
        c = self.config
        E = problem.cost.shape[0]
        if c.hop_margin < 0:
            return torch.full((E,), c.iterations, dtype=torch.long)
        return (problem.hops.amax(1) + c.hop_margin).clamp_min(c.iterations)

    def forward(self, problem: Problem, extra: int = 0, per_map: bool = True) -> Tensor:
        """``rho`` of every state, ``[E, B, S]`` float32, after :meth:`steps` ``+ extra`` steps.

        ``per_map``: each map's graphs stop at their own step count (a map's values do not depend on the
        other maps of the batch: the graphs are disjoint and a stopped graph is left as it is); ``False``:
        every graph runs the batch's largest count, as training does (the shipped checkpoints were
        trained so, and the surplus steps are what ``extra`` teaches the network to bear)."""
        E, B, S, A = problem.cost.shape
        T = self.steps(problem) + extra  # [E]
        total = int(T.max())
        if not per_map:
            T = torch.full_like(T, total)
        if self.runs_dense():
            return self._forward_dense(problem, T)
        x, edge_index, attr, _ = self.graph(problem)
        h = self.node_in(x)
        node_T = T.repeat_interleave(B * S).unsqueeze(1)  # [E * B * S, 1], node order (e, b, s)
        for t in range(total):
            nxt = self.step(h, edge_index, attr)
            h = nxt if bool((node_T > t).all()) else torch.where(node_T > t, nxt, h)
        return (F.softplus(self.head(h)).squeeze(-1) + 1e-3).view(E, B, S)

    def _forward_dense(self, problem: Problem, T: Tensor) -> Tensor:
        """:meth:`forward` on the dense action tables, map by map and in chunks of weights (``T`` ``[E]``:
        each map's step count)."""
        E, B, S, A = problem.cost.shape
        batch = problem.batch
        node = self._node_inputs(problem)
        D = batch.features.shape[-1]
        out = []
        remat = torch.is_grad_enabled() and self.training
        chunk = max(1, self.CHUNK_EDGES // (S * A))
        for e in range(E):
            nxt_e = batch.next_state[e].reshape(1, S * A)
            valid_e = batch.valid[e]  # [S, A]
            inv_e = (~valid_e).view(1, S, A, 1)
            rows = []
            for i in range(0, B, chunk):
                n = min(chunk, B - i)
                h = self.node_in(node[e].float()).unsqueeze(0).expand(n, S, -1)
                cost = torch.where(valid_e, problem.cost[e, i:i + n], 0.0)  # [n, S, A]; invalid moves: 0
                attr = self._edge_inputs(cost, batch.move_cost[e].expand(n, S, A),
                                         batch.features[e].expand(n, S, A, D),
                                         problem.weights[e, i:i + n, None, None, :].expand(n, S, A, D),
                                         problem.cbar[e, i:i + n, None, None].expand(n, S, A))
                et = self.step.edge_term(attr * valid_e.view(1, S, A, 1))  # [n, S, A, C]
                nxt, inv = nxt_e.expand(n, -1), inv_e.expand(n, -1, -1, -1)
                for _ in range(int(T[e])):
                    h = (checkpoint(self.step.dense, h, nxt, inv, et, use_reentrant=False) if remat
                         else self.step.dense(h, nxt, inv, et))
                rows.append(F.softplus(self.head(h)).squeeze(-1) + 1e-3)
            out.append(torch.cat(rows))
        return torch.stack(out)
