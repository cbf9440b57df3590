"""Helpers of the meta-policy tests: tiny untrained networks, unit-ball weights, exact actions, small grids."""

from __future__ import annotations

import numpy as np
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.nn.meta_policy import MetaPolicyConfig, build_meta_policy
from credtorch.planning import ValueIteration


def tiny_net(domain: str, names, seed: int = 0, **kw):
    torch.manual_seed(seed)  # only the init of an untrained test network
    return build_meta_policy(MetaPolicyConfig(domain, tuple(names), hidden=8, iterations=3, **kw))


MAPS = [("arid_highlands", "gridworld"), ("street_3x3", "street"), ("sf_north", "street")]


def unit_weights(mdp, n=12, seed=0):
    return sample_unit_ball(n, mdp.feature_dim, torch.Generator().manual_seed(seed))


def exact_actions(mdp, w, dtype=torch.float64):
    """Value iteration's greedy action in every state, ``[1, B, S]``."""
    vi = ValueIteration(dtype).plan(mdp, w)
    B = w.shape[0]
    return vi, torch.stack([vi.act(torch.full((1, B), s), torch.full((1,), 10 ** 6))
                            for s in range(mdp.num_states)], -1)


def grid_mdp(terrain, goal, start=(0, 0)):
    from credtorch.envs.gridworld import GridWorld

    return GridWorld(name="g", terrain=np.asarray(terrain), start=start, goal=goal).to_mdp()


def optimal_counts(mdp, w):
    """Per weight and state, the terrain counts of value iteration's route to the goal: ``[B, S, D]``."""
    _, act = exact_actions(mdp, w)
    B, S = w.shape[0], mdp.num_states
    out = torch.zeros(B, S, mdp.feature_dim, dtype=torch.float64)
    for b in range(B):
        for s0 in range(S):
            s = s0
            while s != mdp.goal:
                a = int(act[0, b, s])
                out[b, s0] += mdp.features[s, a]
                s = int(mdp.next_state[s, a])
    return out
