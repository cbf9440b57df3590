"""Designed minecart layouts served by the layout-conditioned meta-policy, and checked against their exact
front.

The design space (:mod:`credtorch.envs.minecart_design`) changes what the mines yield. The meta-policy of
designed layouts, ``checkpoints/mo_policy/minecart-deterministic-v0-yields`` (``train/train_minecart_design.py``),
is a :class:`~credtorch.nn.mo_q_network.WeightConditionedQ` whose input also holds the layout, through a
Deep Sets encoder of the five mines (position and yields): ``pi_{w, y}(s) = argmax_a w . Q(s, w, y)[a]``.

The check: the plans from the reset state (:func:`credtorch.nn.plan_labels.plan_table`: for every mine the
cheapest round trips with 1 to 8 MINE actions, and the drive straight home) do not depend on the yields,
so every layout's front within that family is exact and costs microseconds (:func:`exact_front`). Every
designed layout's episodes are measured against it: :func:`serves` decides whether the policy serves a
layout well enough to show it (each greedy episode within ``tolerance`` of the front's range for its
weight), and :func:`credtorch.study.front.layout_quality` records the policy's quality over random layouts.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.gym_rollout import RolloutEnvironment
from credtorch.envs.minecart_design import (ENV_ID, MINES, ORES, PREFIX, YIELD_RANGE, MinecartYieldSpace,
                                            make_designed, map_name)
from credtorch.envs.mo_rollout import ROLLOUT_ENVS
from credtorch.nn.mo_q_network import load_mo_q, serve_weights

#: The layout-conditioned checkpoint's folder name under ``checkpoints/mo_policy``.
CHECKPOINT = ENV_ID + "-yields"
#: Stops at each mine of the reset state's plans (as :func:`credtorch.planning.minecart_search.candidate_plans`).
ARRIVALS = 6
TIME_LIMIT = 1000
#: The seed of the quality layouts (distinct from the training layouts') and of their weights.
LAYOUT_SEED = 2027


@lru_cache(maxsize=1)
def reset_table() -> tuple:
    """:func:`credtorch.nn.plan_labels.plan_table` of the reset state, ``ARRIVALS`` stops a mine (once per
    process, about 1 s)."""
    from credtorch.nn.plan_labels import plan_table
    from credtorch.planning.minecart_search import MinecartSimulator

    sim = MinecartSimulator()
    return plan_table(sim, sim.reset(), ARRIVALS)


def exact_front(yields) -> np.ndarray:
    """The features ``[P, 3]`` of the reset state's plans under ``yields`` ``[MINES, ORES]`` (module
    docstring): the best of them for a weight is that weight's optimum within the plan family."""
    from credtorch.nn.plan_labels import table_phi

    return table_phi(np.zeros(ORES), np.asarray(yields, dtype=np.float64).reshape(MINES, ORES), reset_table())


@lru_cache(maxsize=1)
def layout_net():
    """The shipped layout-conditioned meta-policy and its config.json."""
    return load_mo_q(checkpoint_dir("mo_policy", CHECKPOINT))


def layout_policy(net, yields):
    """``policy(obs [N, 7], w [N, 3]) -> actions [N]``: ``net`` greedy for the served weight in the layout
    ``yields``."""
    y = torch.as_tensor(np.asarray(yields, dtype=np.float64).reshape(1, -1))

    def policy(obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        return net.act(obs.to(torch.float32), serve_weights(w), y)

    return policy


def designed_environment(yields, net=None) -> RolloutEnvironment:
    """The designed map of ``yields`` ``[MINES, ORES]``, run by the layout-conditioned ``net`` (default: the
    shipped one), its reference front :func:`exact_front`."""
    y = np.asarray(yields, dtype=np.float64).reshape(MINES, ORES).copy()
    net = layout_net()[0] if net is None else net
    return RolloutEnvironment(map_name(y), lambda: make_designed(y), ROLLOUT_ENVS[ENV_ID], TIME_LIMIT,
                              policy=layout_policy(net, y), reference_front=exact_front(y), domain=PREFIX + ENV_ID,
                              meta={"env_id": ENV_ID, "yields": y.reshape(-1).tolist()})


def yield_space(net=None) -> MinecartYieldSpace:
    """The design space whose layouts are :func:`designed_environment` maps, each checked by :func:`serves`
    before it is shown."""
    return MinecartYieldSpace(lambda y: designed_environment(y, net), check=serves)


def regrets_in(env: RolloutEnvironment, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """The policy's greedy episodes in ``env`` for weights ``W`` ``[n, 3]``: their regret against the exact
    front, ``(best - w . Phi) / (best - worst)`` ``[n]`` (signed; :func:`credtorch.study.front.regrets` is the
    same measure), features ``[n, 3]`` and episodes."""
    W = np.asarray(W, dtype=np.float64)
    eps = env.policy_episodes(torch.as_tensor(W))
    phi = np.stack([env.features_of(e).numpy() for e in eps])
    v = W @ np.asarray(env.reference_front, dtype=np.float64).T
    best, worst = v.max(1), v.min(1)
    return (best - np.einsum("nd,nd->n", W, phi)) / np.maximum(best - worst, 1e-12), phi, eps


def serves(env: RolloutEnvironment, W, tolerance: float = 0.01) -> bool:
    """Whether the policy serves ``env`` well for weights ``W`` ``[n, 3]`` (projected onto the simplex as the
    policy serves them): every greedy episode terminates within ``tolerance`` of the front's range."""
    w = serve_weights(torch.as_tensor(W, dtype=torch.float64)).to(torch.float64).numpy()
    reg, _, eps = regrets_in(env, w)
    return bool(np.all(reg <= tolerance) and all(e.terminated for e in eps))


def random_layouts(n: int, seed: int = LAYOUT_SEED) -> np.ndarray:
    """``n`` layouts ``[n, MINES, ORES]``, every yield uniform in :data:`YIELD_RANGE` (``default_rng(seed)``)."""
    return np.random.default_rng(seed).uniform(*YIELD_RANGE, size=(n, MINES, ORES))
