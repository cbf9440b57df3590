"""The ``mo:<env id>`` family of domains (:func:`credtorch.envs.registry.get_domain` resolves it here):
MO-Gymnasium environments as domains, tabular or run through a learned policy.

- a tabular environment (:data:`credtorch.envs.mo_gym.ADAPTERS`) is compiled and planned exactly
  (:class:`~credtorch.envs.mo_gym.MOGymEnvironment`), with deep-sea-treasure's design space
  (:func:`credtorch.envs.mo_design.treasure_space`);
- a continuous-state environment (:data:`credtorch.envs.mo_rollout.ROLLOUT_ENVS`) is run
  (:func:`credtorch.envs.mo_rollout.rollout_map`) by its shipped weight-conditioned meta-policy
  (``checkpoints/mo_policy/<env id>``, :mod:`credtorch.nn.mo_q_network`): RR, MBP and CR, and on minecart
  MBP+ED and CRED over its mines' yields (:mod:`credtorch.learned.minecart_design`).

The family lies above the networks because its continuous domains are served by one; the environments
themselves (credtorch.envs) know nothing of networks.
"""

from __future__ import annotations

import importlib.util
from functools import lru_cache

import torch

from credtorch.checkpoints import checkpoint_dir
from credtorch.envs.gym_rollout import RolloutEnvironment
from credtorch.envs.mo_design import treasure_space
from credtorch.envs.mo_gym import ADAPTERS, DESIGN_SPACES, PREFIX, TEST_MAPS, MOGymEnvironment, _description, _make
from credtorch.envs.mo_rollout import ROLLOUT_ENVS, rollout_map
from credtorch.envs.registry import Domain
from credtorch.learned.minecart_design import yield_space
from credtorch.learned.rollout_policy import PlanLibraryPolicy, library_plans, simulator_for
from credtorch.envs.minecart_design import ENV_ID as DESIGN_ENV
from credtorch.nn.mo_q_network import load_mo_q, serve_weights


@lru_cache(maxsize=4)
def shipped_meta_policy(env_id: str):
    """The shipped meta-policy of ``env_id`` (``checkpoints/mo_policy/<env id>``) and its config.json."""
    return load_mo_q(checkpoint_dir("mo_policy", env_id))


def policy_of(net):
    """``policy(obs [N, obs_dim], w [N, D]) -> actions [N]`` of a :class:`~credtorch.nn.mo_q_network.
    WeightConditionedQ`: greedy in ``w . Q(s, w)`` for the served weight (:func:`~credtorch.nn.mo_q_network.
    serve_weights`)."""
    def policy(obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        return net.act(obs.to(torch.float32), serve_weights(w))

    return policy


@lru_cache(maxsize=4)
def _shipped_policy(env_id: str):
    """The shipped network's policy, with the checkpoint's plan library where it has one (built once: the
    library's plans are replayed to label their states)."""
    policy = policy_of(shipped_meta_policy(env_id)[0])
    library = library_plans(checkpoint_dir("mo_policy", env_id))
    return PlanLibraryPolicy(simulator_for(env_id), library, policy) if library else policy


def rollout_environment(env_id: str, net=None, library=None) -> RolloutEnvironment:
    """The map of ``mo:<env_id>``, its policy the meta-policy ``net`` (default: the shipped one). With a plan
    library (``library``, a list of plans from the reset state; by default, for the shipped network, the
    checkpoint's ``plans.json`` where it has one) the policy is :class:`~credtorch.learned.rollout_policy.
    PlanLibraryPolicy`: the library's plans where they pass, the network elsewhere."""
    if env_id not in ROLLOUT_ENVS:
        return rollout_map(env_id)  # names the rollout domains in one line
    if library is None and net is None:
        return rollout_map(env_id, _shipped_policy(env_id))
    policy = policy_of(shipped_meta_policy(env_id)[0] if net is None else net)
    if library:
        policy = PlanLibraryPolicy(simulator_for(env_id), list(library), policy)
    return rollout_map(env_id, policy)


def _rollout_domain(env_id: str) -> Domain:
    """The domain of a rollout environment, users in the positive orthant: RR, MBP and CR, and on minecart
    MBP+ED and CRED over its mines' yields (:func:`credtorch.learned.minecart_design.yield_space`, served by
    the layout-conditioned meta-policy)."""
    name = PREFIX + env_id
    designed = env_id == DESIGN_ENV
    design = (lambda template: yield_space()) if designed else None
    methods = ("rr", "mbp", "mbp-ed", "cr", "cred") if designed else ("rr", "mbp", "cr")
    return Domain(name, lambda: rollout_environment(env_id), test_maps=(name,), model="native",
                  positive_weights=True, methods=methods, design_space=design,
                  description=f"MO-Gymnasium {env_id} (continuous state, run through its meta-policy): features "
                              f"{', '.join(ROLLOUT_ENVS[env_id])}"
                              + ("; designed over its mines' yields" if design else ""))


def listing() -> list[tuple[str, tuple[str, ...], str]]:
    """The ``mo:`` domains that compile (:data:`~credtorch.envs.mo_gym.ADAPTERS`) and those that are run
    (:data:`credtorch.envs.mo_rollout.ROLLOUT_ENVS`), as ``(domain, test maps, description)``, without
    importing MO-Gymnasium (:func:`credtorch.envs.registry.map_rows`)."""
    missing = "" if importlib.util.find_spec("mo_gymnasium") else " (needs the mo-gymnasium package)"

    rows = [(PREFIX + env_id, TEST_MAPS.get(env_id, (PREFIX + env_id,)), _description(env_id) + missing)
            for env_id in ADAPTERS]
    return rows + [(PREFIX + env_id, (PREFIX + env_id,), f"MO-Gymnasium {env_id} (continuous state, run through its "
                    f"meta-policy): features {', '.join(names)}{missing}") for env_id, names in ROLLOUT_ENVS.items()]




def domain_for(name: str):
    """The registry's resolver of ``mo:<env id>`` (:func:`credtorch.envs.registry.register_family`): the
    domain of a tabular MO-Gymnasium environment, planned ``native``, users in the positive orthant, test
    maps :data:`~credtorch.envs.mo_gym.TEST_MAPS`; an environment that does not exist or does not compile is a :class:`CredError`."""
    env_id = name[len(PREFIX):]
    if env_id in ROLLOUT_ENVS:  # continuous state: run through its meta-policy
        return _rollout_domain(env_id)
    _make(env_id).close()  # exists and has an adapter, else one line
    design = None
    if env_id in DESIGN_SPACES:
        def design(template):
            return treasure_space(env_id)
    return Domain(name, lambda: MOGymEnvironment(env_id), test_maps=TEST_MAPS.get(env_id, (name,)), model="native",
                  design_space=design,
                  positive_weights=ADAPTERS[env_id].positive_weights,
                  description=_description(env_id))
