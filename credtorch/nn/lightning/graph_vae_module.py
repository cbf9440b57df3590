"""Training of the :class:`~credtorch.nn.graph_vae.GraphVAE`: loss, metrics and optimiser.

The loss is the negative evidence lower bound of a beta-VAE, per graph, averaged over the batch::

    loss = recon + beta_t * KL(N(mu, diag(exp(logvar))) || N(0, I))
    recon = sum_{i >= min_nodes} BCE(node_logit_i, node exists)
          + sum_{pairs i < j of existing nodes} BCE(edge_logit_ij, edge exists)
          + 1/2 sum_{existing nodes} ||node_feat_i - target_i||^2        (x, y, elevation, scaled)
          + 1/2 sum_{existing edges} ||edge_feat_ij - target_ij||^2      (log length, log time, standardised)

the Bernoulli log-likelihoods of the graph's structure and unit-variance Gaussian log-likelihoods (up to
constants) of its standardised features, in the fixed canonical node order (no graph matching, see
:mod:`credtorch.nn.graph_vae`). Edge logits are scored only on pairs whose two nodes exist (a pair with an
absent node is never decoded as an edge). ``beta_t`` ramps linearly from 0 to ``beta`` over the first
``kl_warmup_steps`` optimiser steps. The reparametrisation noise comes from the module's own
``torch.Generator`` (seeded by ``seed``), never from torch's global one.
"""

from __future__ import annotations

import copy
from typing import Any, Sequence

import lightning as L
import networkx as nx
import torch
from torch import Tensor
from torch.nn import functional as F

from credtorch.nn.graph_vae import GraphVAE, GraphVAEConfig, piece_to_data
from credtorch.nn.graph_vae_data import StreetPiece


class GraphVAEModule(L.LightningModule):
    """Owns a :class:`GraphVAE` (built from its config) and trains it with Adam on the loss above.

    Batches are PyG ``Batch`` objects of :func:`credtorch.nn.graph_vae.piece_to_data` graphs. Logged:
    ``{train,val}/loss``, ``/recon``, ``/kl``, ``/edge_acc`` (edge existence on the pairs of existing
    nodes, ``val`` decodes ``z = mu``). ``save_hyperparameters`` stores the config as a plain dict.

    Args:
        config: the network's sizes and normalisation (a :class:`GraphVAEConfig` or its ``to_dict()``).
        beta: weight of the KL term.
        lr: Adam learning rate.
        kl_warmup_steps: steps over which the KL weight ramps from 0 to ``beta``.
        cosine: anneal the learning rate to 0 along a cosine over the trainer's planned steps.
        seed: seeds the generator of the reparametrisation noise.
    """

    def __init__(self, config: GraphVAEConfig | dict[str, Any] = GraphVAEConfig(), beta: float = 1.0,
                 lr: float = 2e-3, kl_warmup_steps: int = 0, cosine: bool = True, seed: int = 0) -> None:
        super().__init__()
        if isinstance(config, dict):
            config = GraphVAEConfig.from_dict(config)
        if beta < 0 or lr <= 0 or kl_warmup_steps < 0:
            raise ValueError(f"need beta >= 0, lr > 0, kl_warmup_steps >= 0; got {beta}, {lr}, "
                             f"{kl_warmup_steps}")
        self.save_hyperparameters({"config": config.to_dict(), "beta": float(beta), "lr": float(lr),
                                   "kl_warmup_steps": int(kl_warmup_steps), "cosine": bool(cosine),
                                   "seed": int(seed)})
        self.vae = GraphVAE(config)
        self.noise = torch.Generator().manual_seed(int(seed))

    # -- loss and metrics ------------------------------------------------------------------------------
    def kl_weight(self) -> float:
        """``beta_t`` at the current global step."""
        beta, warm = self.hparams.beta, self.hparams.kl_warmup_steps
        return beta if warm == 0 else beta * min(1.0, self.global_step / warm)

    def losses(self, batch, kl_weight: float | None = None) -> dict[str, Tensor]:
        """Loss terms and edge accuracy on a batch (sampled ``z`` in training mode)."""
        c = self.vae.config
        eps = None
        if self.vae.training:
            B = int(batch.num_graphs)
            eps = torch.randn(B, c.latent_dim, generator=self.noise)  # [B, L]
        out, mu, logvar = self.vae(batch, eps)
        B = mu.shape[0]
        node_mask, pair_mask = batch.node_mask, batch.pair_mask  # [B, N], [B, P]
        adj = batch.adj  # [B, P]
        free = ~self.vae.always  # [N]: nodes whose existence is decoded
        node_bce = F.binary_cross_entropy_with_logits(out["node_logit"][:, free], node_mask[:, free].float(),
                                                      reduction="sum")
        edge_bce = (F.binary_cross_entropy_with_logits(out["edge_logit"], adj, reduction="none")
                    * pair_mask).sum()
        node_sq = ((out["node_feat"] - batch.node_target) ** 2).sum(-1) * node_mask  # [B, N]
        edge_sq = ((out["edge_feat"] - batch.edge_target) ** 2).sum(-1) * adj  # [B, P]
        recon = (node_bce + edge_bce + 0.5 * node_sq.sum() + 0.5 * edge_sq.sum()) / B
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(dim=1).mean()
        w = self.kl_weight() if kl_weight is None else kl_weight
        right = ((out["edge_logit"] > 0).float() == adj) & pair_mask
        acc = right.sum() / pair_mask.sum().clamp_min(1)
        return {"loss": recon + w * kl, "recon": recon, "kl": kl, "edge_acc": acc}

    @torch.no_grad()
    def evaluate(self, pieces: Sequence[StreetPiece], batch_size: int = 512) -> dict[str, float]:
        """Held-out metrics of reconstructions with ``z = mu`` (decoded in float64, as the design space
        decodes), over ``pieces``:

        - ``loss``, ``recon``, ``kl``: the loss terms (full KL weight ``beta``), per graph.
        - ``edge_acc``, ``edge_precision``, ``edge_recall``, ``edge_f1``: edge existence (probability
          > 0.5) on the pairs of the piece's true nodes.
        - ``node_count_acc``: fraction of pieces decoded with the right number of nodes.
        - ``xy_mae_m``, ``elevation_mae_m``: mean absolute error of node positions and elevations on the
          true nodes (metres); ``log_length_mae``, ``log_travel_time_mae``: of the log edge features on
          the true edges (0.1 is about 10 % off).
        - ``connected_as_decoded``: fraction whose decoded edges (p > 0.5) already join every node to the
          start; ``start_reaches_goal``: fraction where the start reaches the goal in the decoded map
          after the repair (1 by construction); ``loop_ascent_max_abs``: the largest ``|sum of elevation
          changes|`` around any cycle of a cycle basis of the decoded maps (m).
        """
        from torch_geometric.data import Batch  # lazy: optional package torch_geometric

        was_training = self.vae.training
        self.vae.eval()
        vae64 = copy.deepcopy(self.vae).double().eval()  # decodes as the design space does
        c = self.vae.config
        totals: dict[str, float] = {}
        tp = fp = fn = right = pairs = 0.0
        count_ok = 0
        xy_err = el_err = n_nodes = ll_err = lt_err = n_edges = 0.0
        connected = reached = 0
        loop_err = 0.0
        for i in range(0, len(pieces), batch_size):
            part = pieces[i:i + batch_size]
            batch = Batch.from_data_list([piece_to_data(p, c) for p in part])
            for k, v in self.losses(batch, kl_weight=self.hparams.beta).items():
                totals[k] = totals.get(k, 0.0) + float(v) * len(part)
            mu, _ = self.vae.encode(batch)
            mu = mu.double()
            out = vae64.decode(mu)
            true_pair = batch.pair_mask  # [B, P]
            pred = out["edge_logit"] > 0
            adj = batch.adj > 0.5
            tp += float((pred & adj & true_pair).sum())
            fp += float((pred & ~adj & true_pair).sum())
            fn += float((~pred & adj & true_pair).sum())
            right += float(((pred == adj) & true_pair).sum())
            pairs += float(true_pair.sum())
            exists = (out["node_logit"] > 0) | self.vae.always
            count_ok += int((exists.sum(1) == batch.node_mask.sum(1)).sum())
            nm = batch.node_mask.double()
            d = (out["node_feat"] - batch.node_target.double()).abs()  # [B, N, 3]
            xy_err += float((d[..., :2].sum(-1) / 2 * nm).sum()) * c.xy_scale_m
            el_err += float((d[..., 2] * nm).sum()) * c.elev_scale_m
            n_nodes += float(nm.sum())
            e = (out["edge_feat"] - batch.edge_target.double()).abs()  # [B, P, 2]
            ll_err += float((e[..., 0] * batch.adj).sum()) * c.log_length[1]
            lt_err += float((e[..., 1] * batch.adj).sum()) * c.log_travel_time[1]
            n_edges += float(batch.adj.sum())
            streets = vae64.decode_streets(mu)
            for s in streets:
                connected += int(s.connected_as_decoded)
                reached += int(_reaches(s))
                loop_err = max(loop_err, loop_ascent_error(s))
        self.vae.train(was_training)
        n = len(pieces)
        precision, recall = tp / max(tp + fp, 1.0), tp / max(tp + fn, 1.0)
        out_metrics = {k: v / n for k, v in totals.items()}
        out_metrics.update({
            "edge_acc": right / max(pairs, 1.0), "edge_precision": precision, "edge_recall": recall,
            "edge_f1": 2 * precision * recall / max(precision + recall, 1e-12),
            "node_count_acc": count_ok / n, "xy_mae_m": xy_err / n_nodes, "elevation_mae_m": el_err / n_nodes,
            "log_length_mae": ll_err / max(n_edges, 1.0), "log_travel_time_mae": lt_err / max(n_edges, 1.0),
            "connected_as_decoded": connected / n, "start_reaches_goal": reached / n,
            "loop_ascent_max_abs": loop_err,
        })
        return out_metrics

    # -- Lightning hooks -------------------------------------------------------------------------------
    def training_step(self, batch, batch_idx: int) -> Tensor:
        out = self.losses(batch)
        B = int(batch.num_graphs)
        self.log_dict({f"train/{k}": v for k, v in out.items() if k != "loss"}, on_step=False,
                      on_epoch=True, batch_size=B)
        self.log("train/loss", out["loss"], on_step=False, on_epoch=True, prog_bar=True, batch_size=B)
        return out["loss"]

    def validation_step(self, batch, batch_idx: int) -> None:
        out = self.losses(batch, kl_weight=self.hparams.beta)
        B = int(batch.num_graphs)
        self.log_dict({f"val/{k}": v for k, v in out.items()}, on_step=False, on_epoch=True, batch_size=B)

    def configure_optimizers(self) -> Any:
        opt = torch.optim.Adam(self.vae.parameters(), lr=self.hparams.lr)
        if not self.hparams.cosine:
            return opt
        total = max(1, int(self.trainer.estimated_stepping_batches))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def _reaches(street) -> bool:
    """Whether the goal of a :class:`~credtorch.nn.graph_vae.DecodedStreet` is reachable from node 0."""
    G = street.to_graph()
    return street.goal in nx.descendants(G, 0) | {0}


def loop_ascent_error(street) -> float:
    """The largest ``|sum of elevation changes|`` (m) around the cycles of a cycle basis of a decoded
    street's directed graph (each cycle followed in one direction), 0 for a tree."""
    G = street.to_graph()
    worst = 0.0
    for cycle in nx.cycle_basis(nx.Graph(G)):
        total = 0.0
        for u, v in zip(cycle, cycle[1:] + cycle[:1]):
            total += float(next(iter(G[u][v].values()))["elevation_change"])
        worst = max(worst, abs(total))
    return worst
