"""A differentiable surrogate of the planner for environment design: ``(theta, w) -> Phi``.

What it predicts. For a design space (:class:`credtorch.envs.design_space.DesignSpace`: a box of design
variables ``theta`` that make environments) and reward weights ``w``, the exact planner's optimal route in
``env(theta)`` under ``w`` has features ``Phi*(theta, w)`` (summed along the route; the ``route-cost``
planning model of :mod:`credtorch.envs.mdp`, value iteration, first-best action on ties). The surrogate
``Phi_hat(theta, w)`` regresses ``Phi*`` with a plain MLP::

    x = [2 * u - 1, w]          u = (theta - lo) / (hi - lo) in [0, 1]^d,  w in the unit ball
    Phi_hat = mean + std * MLP(x)          mean, std: per-feature statistics of the training targets

``Phi*`` is piecewise constant in ``w`` and jumps wherever the optimal route switches; the MLP (SiLU, so
smooth) is a smoothed version of it, and that is what environment design needs: the information gain of
the counterfactual pair (paper, Eq. 2-3) computed on ``Phi_hat`` is a differentiable function of ``theta``
with gradients that point towards route switches, where the exact objective is flat (CR's gain is exactly
0 in most random street environments: every counterfactual weight takes the same route). The queries a
person sees never come from the surrogate: the candidates it proposes are checked by exact planning in
the decoded map (:class:`credtorch.queries.design.SurrogateSearch`).

Training data (:func:`route_feature_data`): ``theta`` uniform in the box, ``w`` uniform in the unit ball
(the prior of :mod:`credtorch.belief`), exact rollouts of value iteration. Trained by
:class:`credtorch.nn.lightning.surrogate_module.SurrogateModule`, reproduced by
``train/train_surrogate.py``; shipped in ``checkpoints/surrogate/<space>/`` as ``model.pt`` (state dict,
read with ``weights_only=True``) and ``config.json`` (``{"format": FORMAT, "model": <SurrogateConfig>,
"space": <fingerprint>, ...}``). A checkpoint only fits the design space it was trained on; the
fingerprint (name, bounds and, for a latent space, the decoder checkpoint's SHA-256) is compared on load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from scipy.stats import spearmanr
from torch import Tensor, nn

from credtorch.belief.belief import sample_unit_ball
from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.mdp import MDPBatch
from credtorch.errors import CredError
from credtorch.planning import ValueIteration, rollout
from credtorch.safeio import JsonConfig, load_network, save_network

FORMAT = "credtorch.surrogate/1"
#: ``<checkpoints>/surrogate/<space name>`` (:mod:`credtorch.checkpoints`; read at import)
DEFAULT_CHECKPOINTS: Path = checkpoint_dir("surrogate", check=False)


@dataclass(frozen=True)
class SurrogateConfig(JsonConfig):
    """Sizes of a :class:`RouteFeatureSurrogate`: ``design_dim`` (``d``), ``feature_dim`` (``D``),
    ``hidden`` width and ``layers`` hidden layers; ``feature_names`` the features ``w`` weighs."""

    design_dim: int
    feature_dim: int
    hidden: int = 256
    layers: int = 4
    feature_names: tuple[str, ...] = ()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SurrogateConfig":
        """:meth:`JsonConfig.from_dict`, with the sizes checked."""
        cfg = super().from_dict(d)
        if min(cfg.design_dim, cfg.feature_dim, cfg.hidden, cfg.layers) < 1:
            raise ValueError("design_dim, feature_dim, hidden and layers must be >= 1")
        return cfg


class RouteFeatureSurrogate(nn.Module):
    """``Phi_hat(u, w)``: unit-box design variables ``u`` ``[..., d]`` and weights ``w`` ``[..., D]`` ->
    predicted route features ``[..., D]`` (module docstring). ``target_mean``/``target_std`` ``[D]`` are
    buffers (part of the state dict), set from the training targets by :meth:`set_target_stats`."""

    def __init__(self, config: SurrogateConfig) -> None:
        super().__init__()
        self.config = config
        d, D, H = config.design_dim, config.feature_dim, config.hidden
        layers: list[nn.Module] = []
        width = d + D
        for _ in range(config.layers):
            layers += [nn.Linear(width, H), nn.SiLU()]
            width = H
        layers.append(nn.Linear(width, D))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("target_mean", torch.zeros(D))
        self.register_buffer("target_std", torch.ones(D))

    def set_target_stats(self, targets: Tensor) -> None:
        """Per-feature mean and std of training targets ``[N, D]``."""
        flat = targets.reshape(-1, self.config.feature_dim).to(self.target_mean.dtype)
        self.target_mean.copy_(flat.mean(0))
        self.target_std.copy_(flat.std(0).clamp_min(1e-6))

    def normalised(self, u: Tensor, w: Tensor) -> Tensor:
        """The MLP's output (targets in standard units): ``[..., d]``, ``[..., D]`` -> ``[..., D]``."""
        return self.mlp(torch.cat([2.0 * u - 1.0, w], dim=-1))

    def forward(self, u: Tensor, w: Tensor) -> Tensor:
        return self.target_mean + self.target_std * self.normalised(u, w)

    def features(self, u: Tensor, weights: Tensor) -> Tensor:
        """Predicted route features of every weight in every environment: ``u`` ``[S, d]``, ``weights``
        ``[M, D]`` -> ``[S, M, D]`` (in ``u``'s dtype)."""
        S, M = u.shape[0], weights.shape[0]
        w = weights.to(u.dtype)
        return self(u[:, None].expand(S, M, -1), w[None].expand(S, M, -1))


# -- training data -----------------------------------------------------------------------------------
def route_feature_data(space, n_envs: int, weights_per_env: int, generator: torch.Generator,
                       model: str = "route-cost", chunk: int = 512, progress=None) -> dict[str, Tensor]:
    """Exact training examples: ``{"u": [n, d], "w": [n, B, D], "phi": [n, B, D]}`` (float64).

    ``u`` uniform in the unit box (``theta = lo + u (hi - lo)``), ``B = weights_per_env`` weights uniform in
    the unit ball per environment, ``phi`` the features of value iteration's optimal route of each weight in
    ``space.environments(theta)`` under the planning ``model``. ``progress(done, total)`` is called per chunk.
    """
    lo, hi = space.bounds
    u = torch.rand(int(n_envs), space.dim, generator=generator, dtype=torch.float64)
    phis, ws = [], []
    planner = ValueIteration()
    for c in range(0, int(n_envs), chunk):
        uc = u[c:c + chunk]
        envs = [m.with_model(model) for m in space.environments(lo + uc * (hi - lo))]
        batch = MDPBatch.of(envs)
        w = sample_unit_ball(len(envs) * int(weights_per_env), batch.feature_dim, generator)
        w = w.view(len(envs), int(weights_per_env), -1)
        phis.append(rollout(planner.plan(batch, w)).features.to(torch.float64))
        ws.append(w)
        if progress is not None:
            progress(min(c + chunk, int(n_envs)), int(n_envs))
    return {"u": u, "w": torch.cat(ws), "phi": torch.cat(phis)}


def flatten_examples(data: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """``(u [n B, d], w [n B, D], phi [n B, D])`` float32 rows, one per (environment, weight)."""
    n, B, D = data["phi"].shape
    u = data["u"][:, None].expand(n, B, -1).reshape(n * B, -1)
    return u.float(), data["w"].reshape(n * B, D).float(), data["phi"].reshape(n * B, D).float()


# -- accuracy ----------------------------------------------------------------------------------------
def feature_errors(net: RouteFeatureSurrogate, data: dict[str, Tensor]) -> dict[str, Any]:
    """Held-out accuracy: mean absolute error per feature, relative to the mean |Phi*|, and overall."""
    u, w, phi = flatten_examples(data)
    with torch.no_grad():
        pred = net(u, w)
    mae = (pred - phi).abs().mean(0)
    rel = mae / phi.abs().mean(0).clamp_min(1e-9)
    names = list(net.config.feature_names) or [f"f{k}" for k in range(phi.shape[1])]
    return {"mae": dict(zip(names, mae.tolist())), "relative_mae": dict(zip(names, rel.tolist())),
            "relative_mae_mean": float(rel.mean())}


def spearman(a: Tensor, b: Tensor) -> float:
    """Spearman rank correlation of two vectors ``[n]`` (average ranks on ties; nan if either is constant)."""
    r = spearmanr(a.detach().cpu().numpy(), b.detach().cpu().numpy()).statistic
    return float(r) if r == r else math.nan


# -- checkpoints -------------------------------------------------------------------------------------
def space_fingerprint(space) -> dict[str, Any]:
    """What a surrogate checkpoint must match: the space's ``name``, bounds and ``source`` (e.g. the
    decoder checkpoint's SHA-256; ``space.source()`` if the space has one)."""
    lo, hi = space.bounds
    fp = {"name": space.name, "dim": int(space.dim), "low": [float(x) for x in lo],
          "high": [float(x) for x in hi]}
    if hasattr(space, "source"):
        fp["source"] = space.source()
    return fp


def save_surrogate(net: RouteFeatureSurrogate, space, directory: str | Path,
                   extra: dict[str, Any] | None = None) -> Path:
    """Write ``model.pt`` (state dict) and ``config.json`` (``FORMAT``, config, space fingerprint, extra)."""
    return save_network(net, directory, FORMAT, {"space": space_fingerprint(space), **(extra or {})})


def load_surrogate(directory: str | Path, space=None) -> tuple[RouteFeatureSurrogate, dict[str, Any]]:
    """A checkpoint folder -> ``(network in eval mode, config.json)``, read by :mod:`credtorch.safeio`
    (``weights_only=True``); with ``space``, its fingerprint must equal the checkpoint's. Any problem is a
    one-line :class:`CredError`."""
    directory = Path(directory)
    net, meta = load_network(directory, FORMAT, "surrogate", SurrogateConfig.from_dict, RouteFeatureSurrogate,
                             "train one with train/train_surrogate.py")
    if space is not None:
        want, got = space_fingerprint(space), meta.get("space")
        if got != want:
            raise CredError(f"{directory}: this surrogate was trained on design space "
                            f"{(got or {}).get('name')!r} with other bounds or decoder than {want['name']!r}; "
                            f"retrain it with train/train_surrogate.py")
    return net, meta


def default_checkpoint(space) -> Path:
    """Where the shipped surrogate of ``space`` lives: ``checkpoints/surrogate/<space.name>``."""
    return DEFAULT_CHECKPOINTS / space.name
