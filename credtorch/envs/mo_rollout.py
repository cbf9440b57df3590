"""Continuous-state MO-Gymnasium environments as domains, run through the weight-conditioned meta-policy.

``mo:minecart-deterministic-v0`` (Abels et al., "Dynamic Weights in Multi-Objective Deep Reinforcement
Learning", ICML 2019; MO-Gymnasium's deterministic mine configuration): a cart leaves its base, mines two
ores at five mines and returns; its observation (position, speed, heading, load: 7 real numbers) is
continuous, so no tabular compilation and no exact planner exist. Features ``(ore 1, ore 2, fuel)``: the
sums of its vector reward (the ores delivered at the base, ``-`` the fuel burnt), so ``w . Phi`` is the
undiscounted scalarised return. Time limit: its registered 1,000 moves.

The counterfactual (CR) and mean-belief (MBP) routes come from the shipped weight-conditioned meta-policy
``checkpoints/mo_policy/minecart-deterministic-v0`` (:mod:`credtorch.nn.mo_q_network`, distilled from a
search in the copied simulator, :mod:`credtorch.nn.lightning.plan_distillation`, by
``train/train_mo_policy.py``) where the paper would train one RL policy per sampled weight; RR
runs random episodes. Its quality against MO-Gymnasium's reference front (``pareto_front(gamma=1)``) is
measured by :func:`credtorch.study.front.front_quality` and recorded in the checkpoint's config.json.

Not offered: ``minecart-v0`` (its mines yield random amounts: the rollout check refuses stochastic
environments), environment design (no design space).
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import torch

from credtorch.envs.gym_rollout import RolloutEnvironment
from credtorch.errors import CredError

PREFIX = "mo:"

#: Continuous-state environment ids that run as rollout domains: their feature names.
ROLLOUT_ENVS: dict[str, tuple[str, ...]] = {"minecart-deterministic-v0": ("ore 1", "ore 2", "fuel")}


def make_mo_env(env_id: str):
    """A fresh MO-Gymnasium environment ``env_id`` (``gymnasium.make``, its warnings silenced); without
    mo-gymnasium a one-line :class:`CredError`."""
    try:
        import gymnasium
        import mo_gymnasium  # noqa: F401  (registers its environments)
    except ImportError:
        raise CredError("MO-Gymnasium domains need the mo-gymnasium package (pip install mo-gymnasium)") from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id)


@lru_cache(maxsize=4)
def _front(env_id: str) -> np.ndarray:
    env = make_mo_env(env_id)
    try:
        return np.asarray(env.unwrapped.pareto_front(gamma=1.0), dtype=np.float64)
    finally:
        env.close()


@lru_cache(maxsize=4)
def shipped_meta_policy(env_id: str):
    """The shipped meta-policy of ``env_id`` (``checkpoints/mo_policy/<env id>``) and its config.json."""
    from credtorch.checkpoints import checkpoint_dir
    from credtorch.nn.mo_q_network import load_mo_q

    return load_mo_q(checkpoint_dir("mo_policy", env_id))


def policy_of(net):
    """``policy(obs [N, obs_dim], w [N, D]) -> actions [N]`` of a :class:`~credtorch.nn.mo_q_network.
    WeightConditionedQ`: greedy in ``w . Q(s, w)`` for the served weight (:func:`~credtorch.nn.mo_q_network.
    serve_weights`)."""
    from credtorch.nn.mo_q_network import serve_weights

    def policy(obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        return net.act(obs.to(torch.float32), serve_weights(w))

    return policy


def rollout_environment(env_id: str, net=None) -> RolloutEnvironment:
    """The map of ``mo:<env_id>``, its policy the meta-policy ``net`` (default: the shipped one)."""
    if env_id not in ROLLOUT_ENVS:
        raise CredError(f"mo:{env_id} is not a rollout domain (those are {', '.join('mo:' + k for k in ROLLOUT_ENVS)})")
    if net is None:
        net = shipped_meta_policy(env_id)[0]
    limit = make_mo_env(env_id).spec.max_episode_steps
    return RolloutEnvironment(PREFIX + env_id, lambda: make_mo_env(env_id), ROLLOUT_ENVS[env_id], int(limit),
                              policy=policy_of(net), reference_front=_front(env_id), domain=PREFIX + env_id,
                              meta={"env_id": env_id})


def domain_for(env_id: str):
    """The registry's domain of ``mo:<env_id>`` for a rollout environment: RR, MBP and CR (no design space),
    users in the positive orthant."""
    from credtorch.envs.registry import Domain

    name = PREFIX + env_id
    return Domain(name, lambda: rollout_environment(env_id), test_maps=(name,), model="native",
                  positive_weights=True, methods=("rr", "mbp", "cr"),
                  description=f"MO-Gymnasium {env_id} (continuous state, run through its meta-policy): features "
                              f"{', '.join(ROLLOUT_ENVS[env_id])}")
