"""Designed minecart layouts served by the layout-conditioned meta-policy, and checked against their exact
front.

The design space (:mod:`credtorch.envs.minecart_design`) changes what the mines yield. The meta-policy of
designed layouts, ``checkpoints/mo_policy/minecart-deterministic-v0-yields`` (``train/train_minecart_design.py``),
is a :class:`~credtorch.nn.mo_q_network.WeightConditionedQ` whose input also holds the layout, through a
Deep Sets encoder of the five mines (position and yields): ``pi_{w, y}(s) = argmax_a w . Q(s, w, y)[a]``.

The check: the plans from the reset state (:func:`reset_plans`: for every mine the cheapest round trips with
1 to 8 MINE actions, and the drive straight home) do not depend on the yields, so every layout's front
within that family is exact and costs microseconds (:func:`exact_front`). A designed map serves its greedy
episodes checked against it (:class:`CheckedLayout`: the network's episode where it is within 1 % of the
front's range, else the exact plan, replayed), so no episode shown in a designed map is worse than that;
:func:`serves` says whether the network alone serves a map for given weights, and
:func:`credtorch.study.front.layout_quality` records the network's own quality over random layouts and
how many greedy episodes the check replaces.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from credtorch.checkpoints import checkpoint_dir
from credtorch.core.metrics import front_regrets
from credtorch.envs.gym_rollout import RolloutEnvironment
from credtorch.envs.minecart_design import (ENV_ID, MINES, ORES, PREFIX, YIELD_RANGE, MinecartYieldSpace,
                                            DesignedMaker, map_name)
from credtorch.envs.mo_rollout import ROLLOUT_ENVS
from credtorch.nn.mo_q_network import load_mo_q, serve_weights
from credtorch.nn.plan_labels import table_phi
from credtorch.planning.minecart_search import MinecartSimulator, plans_from

#: The layout-conditioned checkpoint's folder name under ``checkpoints/mo_policy``.
CHECKPOINT = ENV_ID + "-yields"
#: Stops at each mine of the reset state's plans (as :func:`credtorch.planning.minecart_search.candidate_plans`).
ARRIVALS = 6
TIME_LIMIT = 1000
#: The seed of the quality layouts (distinct from the training layouts') and of their weights.
LAYOUT_SEED = 2027


@lru_cache(maxsize=1)
def reset_plans() -> tuple:
    """The yield-independent plans from the reset state (:func:`credtorch.planning.minecart_search.plans_from`
    with ``every_load``, ``ARRIVALS`` stops a mine), as ``(actions, fuel, mine, MINE actions)`` (once per
    process, about 1 s)."""
    sim = MinecartSimulator()
    return tuple((tuple(a), float(ph[2]), int(m), int(j) if m >= 0 else 0)
                 for a, ph, m, j in plans_from(sim, sim.reset(), arrivals=ARRIVALS, every_load=True))


def reset_table() -> tuple:
    """:func:`reset_plans` as a :func:`credtorch.nn.plan_labels.plan_table` ``(first, fuel, mine, mines)``."""
    plans = reset_plans()
    return ([p[0][0] for p in plans], [p[1] for p in plans], [p[2] for p in plans], [p[3] for p in plans])


def exact_front(yields) -> np.ndarray:
    """The features ``[P, 3]`` of the reset state's plans under ``yields`` ``[MINES, ORES]`` (module
    docstring): the best of them for a weight is that weight's optimum within the plan family."""
    return table_phi(np.zeros(ORES), np.asarray(yields, dtype=np.float64).reshape(MINES, ORES), reset_table())


class CheckedLayout(RolloutEnvironment):
    """A designed map whose greedy episodes are checked (:func:`designed_environment`): the network's
    episode for a weight is kept where it terminates within ``tolerance`` of the exact front's range for the
    weight as served (:func:`~credtorch.nn.mo_q_network.serve_weights`), and otherwise replaced by the
    exact front's best plan for it, replayed in the designed MO-Gymnasium environment. Episodes with random
    moves (MBP's) are the network's. ``served`` counts the greedy episodes, ``replaced`` those replaced."""

    tolerance = 0.01
    #: A greedy network episode not home after this many times the longest exact plan's moves is replaced
    #: without being run on (an episode that long is no better than the plan that replaces it, which is
    #: exact; an episode with random moves runs the full time limit).
    patience = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        self.served = 0
        self.replaced = 0

    def network_episodes(self, weights, epsilon: float = 0.0, generator=None) -> list:
        """The network's own episodes (unchecked; greedy ones cut at :attr:`patience` times the longest
        exact plan)."""
        if epsilon > 0:
            return RolloutEnvironment.policy_episodes(self, weights, epsilon, generator)
        limit = self.time_limit
        try:
            self.time_limit = min(limit, self.patience * max(len(p[0]) for p in reset_plans()))
            return RolloutEnvironment.policy_episodes(self, weights, epsilon, generator)
        finally:
            self.time_limit = limit

    def policy_episodes(self, weights, epsilon: float = 0.0, generator=None) -> list:
        eps = self.network_episodes(weights, epsilon, generator)
        if epsilon > 0:
            return eps
        W = serve_weights(torch.as_tensor(weights, dtype=torch.float64)).to(torch.float64).numpy()
        phi = np.stack([self.features_of(e).numpy() for e in eps])
        v = W @ np.asarray(self.reference_front, dtype=np.float64).T  # [n, P]
        reg = front_regrets(W, phi, self.reference_front)
        bad = [i for i, e in enumerate(eps) if reg[i] > self.tolerance or not e.terminated]
        self.served += len(eps)
        self.replaced += len(bad)
        if bad:
            plans = reset_plans()
            seqs = [plans[int(np.argmax(v[i]))][0] for i in bad]
            step = [0]

            def actor(obs, live):
                t = step[0]
                step[0] += 1
                return np.asarray([seqs[i][t] for i in live])

            for i, e in zip(bad, self.run(actor, len(bad))):
                eps[i] = e
        return eps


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


def designed_environment(yields, net=None, checked: bool = True) -> RolloutEnvironment:
    """The designed map of ``yields`` ``[MINES, ORES]``, run by the layout-conditioned ``net`` (default: the
    shipped one), its reference front :func:`exact_front`; ``checked``: a :class:`CheckedLayout` (greedy
    episodes checked against the front, the exact plan where the network misses), else the network alone."""
    y = np.asarray(yields, dtype=np.float64).reshape(MINES, ORES).copy()
    net = layout_net()[0] if net is None else net
    kind = CheckedLayout if checked else RolloutEnvironment
    return kind(map_name(y), DesignedMaker(y), ROLLOUT_ENVS[ENV_ID], TIME_LIMIT,
                policy=layout_policy(net, y), reference_front=exact_front(y), domain=PREFIX + ENV_ID,
                meta={"env_id": ENV_ID, "yields": y.reshape(-1).tolist()})


def yield_space(net=None) -> MinecartYieldSpace:
    """The design space whose layouts are checked :func:`designed_environment` maps (every greedy episode
    shown is within 1 % of the layout's exact front or is its exact plan, so no layout needs to be refused:
    the space has no ``check``)."""
    return MinecartYieldSpace(lambda y: designed_environment(y, net))


def regrets_in(env: RolloutEnvironment, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """The policy's greedy episodes in ``env`` for weights ``W`` ``[n, 3]``: their regret against the exact
    front (:func:`credtorch.core.metrics.front_regrets`) ``[n]``, features ``[n, 3]`` and episodes."""
    W = np.asarray(W, dtype=np.float64)
    eps = env.policy_episodes(torch.as_tensor(W))
    phi = np.stack([env.features_of(e).numpy() for e in eps])
    return front_regrets(W, phi, env.reference_front), phi, eps


def serves(env: RolloutEnvironment, W, tolerance: float = 0.01) -> bool:
    """Whether ``env``'s policy serves it well for weights ``W`` ``[n, 3]`` (projected onto the simplex as the
    policy serves them): every greedy episode terminates within ``tolerance`` of the front's range."""
    w = serve_weights(torch.as_tensor(W, dtype=torch.float64)).to(torch.float64).numpy()
    reg, _, eps = regrets_in(env, w)
    return bool(np.all(reg <= tolerance) and all(e.terminated for e in eps))


def random_layouts(n: int, seed: int = LAYOUT_SEED) -> np.ndarray:
    """``n`` layouts ``[n, MINES, ORES]``, every yield uniform in :data:`YIELD_RANGE` (``default_rng(seed)``)."""
    return np.random.default_rng(seed).uniform(*YIELD_RANGE, size=(n, MINES, ORES))
