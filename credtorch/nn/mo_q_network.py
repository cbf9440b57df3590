"""The weight-conditioned multi-objective Q-network: the meta-policy of environments with continuous state.

Where a map has too many states to compile into a :class:`~credtorch.envs.mdp.TabularMDP` (MO-Gymnasium's
``minecart-deterministic-v0``: position, speed, heading and cart load are real numbers), no exact planner
exists, and the paper would train one RL policy per sampled weight. This network replaces those policies
with one: ``Q(s, w) -> [A, D]``, the vector-valued action values of the greedy policy for the scalarisation
weight ``w``, so that the policy for any counterfactual weight is ``pi_w(s) = argmax_a w . Q(s, w)[a]``, one
forward pass per move for a whole batch of weights.

It is the network of Envelope Q-learning (Yang, Sun and Narasimhan, "A Generalized Algorithm for
Multi-Objective Reinforcement Learning and Policy Adaptation", NeurIPS 2019; the architecture of
morl-baselines' ``Envelope``): an MLP over the concatenation of the observation ``[obs_dim]`` and the
weight ``[D]``, ``hidden`` layers of ``width`` ReLU units, and ``A * D`` outputs reshaped to ``[A, D]``.
Training: by plan distillation from a search (:class:`credtorch.nn.lightning.plan_distillation.
PlanDistillation`, where the simulator can be copied: minecart) or by Envelope Q-learning
(:class:`credtorch.nn.lightning.envelope_module.EnvelopeQLearning`); the shipped checkpoint:
``checkpoints/mo_policy/<env id>/`` (``model.pt``, a state dict read with ``weights_only=True``, and
``config.json``, ``{"format": FORMAT, "model": <MOQConfig>, "training": {...}, "quality": {...}}``), made by
``train/train_mo_policy.py``.

Weights: the network serves weights in the positive orthant, L1-normalised and mixed with 1 % of the uniform
weight (:func:`serve_weights`), the
weights it was trained on (MO-Gymnasium's objectives are all maximised, and the reference front speaks
for them). A weight with a negative component is served by its projection onto the orthant.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from credtorch.errors import CredError
from credtorch.safeio import write_atomic

#: The checkpoint format this module reads and writes.
FORMAT = "credtorch-mo-q/1"


@dataclass(frozen=True)
class MOQConfig:
    """``obs_dim`` observation size, ``num_actions`` ``A``, ``reward_dim`` ``D``, ``width`` units in each of
    ``hidden`` layers; ``env_id`` the Gymnasium id it was trained on; ``obs_shift`` and ``obs_scale``
    (``[obs_dim]`` each, or ``None``: identity) standardise the observation before the first layer,
    ``(obs - shift) / scale`` (set from the training states: minecart's speed is about 0.03 where its
    position is about 0.5)."""

    obs_dim: int
    num_actions: int
    reward_dim: int
    width: int = 256
    hidden: int = 3
    env_id: str = ""
    obs_shift: tuple[float, ...] | None = None
    obs_scale: tuple[float, ...] | None = None
    #: A layout-conditioned network (environment design): the items of the layout (``layout_items``, each
    #: ``layout_item_dim`` numbers given to the network: minecart's mines and their yields) and the fixed
    #: features of each item (``item_features``, ``[layout_items][k]``: the mines' positions), ``layout_scale``
    #: dividing the given numbers; 0 items: a network of the observation and the weight only.
    layout_items: int = 0
    layout_item_dim: int = 0
    item_features: tuple[tuple[float, ...], ...] | None = None
    layout_scale: float = 1.0
    layout_width: int = 64


class LayoutEncoder(nn.Module):
    """The layout's embedding ``[N, layout_width]`` from its items ``[N, items, item_dim]``: each item's given
    numbers (divided by ``layout_scale``) beside its fixed features (the mine's position) through a shared
    two-layer MLP, summed over the items (a Deep Sets encoder: Zaheer et al., NeurIPS 2017)."""

    def __init__(self, config: MOQConfig) -> None:
        super().__init__()
        fixed = torch.tensor(config.item_features or [[] for _ in range(config.layout_items)], dtype=torch.float32)
        self.register_buffer("fixed", fixed.view(config.layout_items, -1), persistent=False)
        n_in = config.layout_item_dim + self.fixed.shape[1]
        self.scale = float(config.layout_scale)
        self.net = nn.Sequential(nn.Linear(n_in, config.layout_width), nn.ReLU(),
                                 nn.Linear(config.layout_width, config.layout_width), nn.ReLU())

    def forward(self, layout: Tensor) -> Tensor:
        items = layout.to(torch.float32).reshape(*layout.shape[:-1], self.fixed.shape[0], -1) / self.scale
        fixed = self.fixed.expand(*items.shape[:-1], -1)
        return self.net(torch.cat([items, fixed], dim=-1)).sum(dim=-2)


class WeightConditionedQ(nn.Module):
    """``forward(obs [N, obs_dim], w [N, D], layout [N, items * item_dim] or None) -> Q [N, A, D]`` (module
    docstring); a layout-conditioned network (``config.layout_items > 0``) needs the layout."""

    def __init__(self, config: MOQConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        n_in = config.obs_dim + config.reward_dim
        self.layout = LayoutEncoder(config) if config.layout_items else None
        if self.layout is not None:
            n_in += config.layout_width
        for _ in range(config.hidden):
            layers += [nn.Linear(n_in, config.width), nn.ReLU()]
            n_in = config.width
        layers.append(nn.Linear(n_in, config.num_actions * config.reward_dim))
        self.net = nn.Sequential(*layers)
        shift = torch.zeros(config.obs_dim) if config.obs_shift is None else torch.tensor(config.obs_shift)
        scale = torch.ones(config.obs_dim) if config.obs_scale is None else torch.tensor(config.obs_scale)
        self.register_buffer("obs_shift", shift.to(torch.float32), persistent=False)
        self.register_buffer("obs_scale", scale.to(torch.float32), persistent=False)

    def forward(self, obs: Tensor, w: Tensor, layout: Tensor | None = None) -> Tensor:
        parts = [(obs - self.obs_shift) / self.obs_scale, w]
        if self.layout is not None:
            if layout is None:
                raise ValueError("this meta-policy is conditioned on a layout: pass one")
            parts.append(self.layout(layout.expand(*obs.shape[:-1], -1)))
        q = self.net(torch.cat(parts, dim=-1))
        return q.view(*obs.shape[:-1], self.config.num_actions, self.config.reward_dim)

    @torch.no_grad()
    def act(self, obs: Tensor, w: Tensor, layout: Tensor | None = None) -> Tensor:
        """Greedy actions ``[N]`` (long) for observations ``[N, obs_dim]`` under weights ``[N, D]`` (already
        served: :func:`serve_weights`) and, for a layout-conditioned network, layouts ``[N or 1, L]``:
        ``argmax_a w . Q(s, w)[a]``, scored in float64 so that the choice does not turn on float32 rounding
        of the dot product (ties: the lowest action)."""
        q = self(obs, w, layout).to(torch.float64)  # [N, A, D]
        return torch.einsum("nad,nd->na", q, w.to(torch.float64)).argmax(dim=1)


#: The share of the uniform weight mixed into every served weight (:func:`serve_weights`).
SERVE_FLOOR = 0.01


def serve_weights(w: Tensor) -> Tensor:
    """The weights the network is asked for: ``w`` ``[..., D]`` clamped to the positive orthant and
    L1-normalised (all-zero after clamping: uniform), then mixed with ``SERVE_FLOOR`` of the uniform
    weight, ``(1 - 0.01) w + 0.01 / D``. Scaling a weight does not change its optimal policy, so only the
    direction matters. The mixture keeps every objective in play: where an objective's weight is 0 (a
    belief sample with a negative fuel weight, projected) many episodes tie (every full cart of ore is
    worth the same however much fuel it burns) and the policy has no reason to come home; the episode
    served instead is optimal for a weight within 1 % of it. Same shape, float32."""
    w = torch.as_tensor(w, dtype=torch.float32).clamp_min(0.0)
    total = w.sum(dim=-1, keepdim=True)
    uniform = torch.full_like(w, 1.0 / w.shape[-1])
    w = torch.where(total > 0, w / total.clamp_min(1e-12), uniform)
    return (1.0 - SERVE_FLOOR) * w + SERVE_FLOOR * uniform


def save_mo_q(net: WeightConditionedQ, folder: str | Path, **extra) -> Path:
    """Write ``model.pt`` and ``config.json`` (with ``extra`` sections) into ``folder``; returns it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), folder / "model.pt")
    doc = {"format": FORMAT, "model": asdict(net.config), **extra}
    write_atomic(folder / "config.json", json.dumps(doc, indent=2) + "\n")
    return folder


def load_mo_q(folder: str | Path) -> tuple[WeightConditionedQ, dict]:
    """The network in ``folder`` (eval mode) and its config.json document. A missing or mismatched
    checkpoint is a one-line :class:`CredError`."""
    folder = Path(folder)
    path = folder / "config.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CredError(f"no meta-policy checkpoint at {folder} (no config.json there)") from None
    except (OSError, ValueError) as exc:
        raise CredError(f"{path}: not a meta-policy config ({exc})") from None
    if doc.get("format") != FORMAT:
        raise CredError(f"{path}: format {doc.get('format')!r}, expected {FORMAT!r}")
    net = WeightConditionedQ(MOQConfig(**doc["model"]))
    try:
        state = torch.load(folder / "model.pt", map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except (OSError, RuntimeError, KeyError) as exc:
        raise CredError(f"{folder / 'model.pt'}: cannot load the meta-policy ({str(exc).splitlines()[0]})") from None
    return net.eval(), doc
