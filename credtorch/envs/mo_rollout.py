"""Continuous-state MO-Gymnasium environments as domains, run through the weight-conditioned meta-policy.

``mo:minecart-deterministic-v0`` (Abels et al., "Dynamic Weights in Multi-Objective Deep Reinforcement
Learning", ICML 2019; MO-Gymnasium's deterministic mine configuration): a cart leaves its base, mines two
ores at five mines and returns; its observation (position, speed, heading, load: 7 real numbers) is
continuous, so no tabular compilation and no exact planner exist. Features ``(ore 1, ore 2, fuel)``: the
sums of its vector reward (the ores delivered at the base, ``-`` the fuel burnt), so ``w . Phi`` is the
undiscounted scalarised return. Time limit: its registered 1,000 moves.

The counterfactual (CR) and mean-belief (MBP) routes come from a policy for a weight, given to
:func:`rollout_map`; the domain ``mo:minecart-deterministic-v0`` (:mod:`credtorch.learned.mo_domains`) gives the
shipped weight-conditioned meta-policy ``checkpoints/mo_policy/minecart-deterministic-v0`` (:mod:`credtorch.nn.mo_q_network`, distilled from a
search in the copied simulator, :mod:`credtorch.nn.lightning.plan_distillation`, by
``train/train_mo_policy.py``) where the paper would train one RL policy per sampled weight; RR
runs random episodes. Its quality against MO-Gymnasium's reference front (``pareto_front(gamma=1)``) is
measured by :func:`credtorch.study.front.front_quality` and recorded in the checkpoint's config.json.

``mo:mo-mountaincar-v0`` (Moore 1990; MO-Gymnasium's three-objective version): a car in a valley must rock
itself up to the goal on the right hill; observation ``(position, velocity)``. Features ``(time, reverse,
forward)``: ``-1`` a move (0 on the move that reaches the goal), ``-1`` for each push left, ``-1`` for each
push right. Time limit: its registered 200 moves. MO-Gymnasium publishes no front for it, so its reference
front is recorded beside its checkpoint (``reference.json``: a per-weight search of the 100 quality weights,
:func:`credtorch.study.front.write_reference`); its meta-policy is distilled from per-weight searches in a copy
of its simulator (:mod:`credtorch.planning.rollout_search`, :mod:`credtorch.learned.rollout_policy`), and
what it serves is the searched plans' library with that network off the plans
(:class:`credtorch.learned.rollout_policy.PlanLibraryPolicy`: the network alone is within 1 % of the
reference for 24 of the 100 quality weights, the library for 97).

Minecart's environment design (MBP+ED and CRED) is over its mines' yields (:mod:`credtorch.envs.minecart_design`,
served by :mod:`credtorch.learned.minecart_design`). Not offered: ``minecart-v0`` (its mines yield random
amounts: the rollout check refuses stochastic environments), design on mountain car (no design space).
"""

from __future__ import annotations

import json
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.gym_rollout import RolloutEnvironment
from credtorch.errors import CredError

PREFIX = "mo:"

#: Continuous-state environment ids that run as rollout domains: their feature names.
ROLLOUT_ENVS: dict[str, tuple[str, ...]] = {"minecart-deterministic-v0": ("ore 1", "ore 2", "fuel"),
                                            "mo-mountaincar-v0": ("time", "reverse", "forward")}
#: Where an environment publishes no Pareto front, the reference front is recorded beside its checkpoint
#: (:func:`credtorch.study.front.write_reference`: a per-weight search of the quality weights).
REFERENCE_FILE = "reference.json"


def make_mo_env(env_id: str):
    """A fresh MO-Gymnasium environment ``env_id`` (``gymnasium.make``, its warnings silenced); without
    mo-gymnasium a one-line :class:`CredError`."""
    try:
        import gymnasium  # lazy: optional package gymnasium
        import mo_gymnasium  # noqa: F401  # lazy: optional package mo-gymnasium (registers its environments)
    except ImportError:
        raise CredError("MO-Gymnasium domains need the mo-gymnasium package (pip install mo-gymnasium)") from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id)


def recorded_front(env_id: str, folder: Path | None = None) -> np.ndarray | None:
    """The reference front ``[K, D]`` recorded in ``reference.json`` (``folder``, default the checkpoint
    ``checkpoints/mo_policy/<env id>``): its distinct plan features; ``None`` where none is recorded."""
    path = (folder or checkpoint_dir("mo_policy", env_id)) / REFERENCE_FILE
    if not path.exists():
        return None
    doc = json.loads(path.read_text())
    return np.unique(np.asarray(doc["phi"], dtype=np.float64), axis=0)


@lru_cache(maxsize=4)
def _front(env_id: str) -> np.ndarray | None:
    """MO-Gymnasium's ``pareto_front(gamma=1)`` of ``env_id``, else its :func:`recorded_front`."""
    env = make_mo_env(env_id)
    try:
        if hasattr(env.unwrapped, "pareto_front"):
            return np.asarray(env.unwrapped.pareto_front(gamma=1.0), dtype=np.float64)
    finally:
        env.close()
    return recorded_front(env_id)


def rollout_map(env_id: str, policy=None) -> RolloutEnvironment:
    """The map of ``mo:<env_id>``, run by ``policy`` (``policy(obs [N, obs_dim], w [N, D]) -> actions [N]``;
    ``None``: random episodes only); its reference front MO-Gymnasium's ``pareto_front(gamma=1)``. The
    shipped meta-policy's map is :func:`credtorch.learned.mo_domains.rollout_environment`."""
    if env_id not in ROLLOUT_ENVS:
        raise CredError(f"mo:{env_id} is not a rollout domain (those are {', '.join('mo:' + k for k in ROLLOUT_ENVS)})")
    limit = make_mo_env(env_id).spec.max_episode_steps
    return RolloutEnvironment(PREFIX + env_id, lambda: make_mo_env(env_id), ROLLOUT_ENVS[env_id], int(limit),
                              policy=policy, reference_front=_front(env_id), domain=PREFIX + env_id,
                              meta={"env_id": env_id})
