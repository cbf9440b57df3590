"""Labelled states from searched plans of any copyable environment: the data plan distillation trains on
(:class:`credtorch.nn.plan_labels.PlanLabels`), built from the plans of :func:`credtorch.planning.
rollout_search.search`.

Every plan is replayed from the reset state; every state it passes (identified by its exact float64 state)
gets as candidates the remainders of *all* plans that pass it: the first action from there and the features
still to come (the plan's ``Phi`` less what was collected on the way). The label of ``(s, w)`` is then the best
remainder for ``w`` (:meth:`PlanLabels.labels`), and a policy that takes the labelled move at every state
follows, from the reset state, the best of the plans for ``w``: at a state that several plans share, the
prefix so far is the same for all of them, so the best remainder is the best plan. The labels are exact for the
plan set; how good the plan set is for a weight is the search's question (its quality is measured against
per-weight searches, :mod:`credtorch.learned.rollout_policy`).
"""

from __future__ import annotations

import numpy as np

from credtorch.nn.plan_labels import PlanLabels
from credtorch.planning.rollout_search import BatchSimulator, RolloutPlan, replay


def plan_labels(sim: BatchSimulator, plans: list[RolloutPlan], starts: list | None = None) -> PlanLabels:
    """The labelled states of ``plans`` (module docstring); ``starts[i]`` is the ``(state, obs)`` plan ``i``
    starts from (``None``: the reset state; a DAgger plan starts where the network left the labelled states).
    The *branch* states, where the candidates' first moves differ (the label depends on the weight), come
    first and are the ``core`` that training draws half of each batch from; then the others in the order
    they are first passed."""
    table: dict[bytes, tuple[np.ndarray, dict]] = {}
    order: list[bytes] = []
    starts = starts or [None] * len(plans)
    for plan, start in zip(plans, starts):
        states, obs, rewards, _ = replay(sim, plan.actions, start)
        togo = np.asarray(plan.phi, dtype=np.float64) - np.concatenate(
            [np.zeros((1, rewards.shape[1])), np.cumsum(rewards, axis=0)])[:-1]  # [n, D]: Phi from step t on
        for t, a in enumerate(plan.actions[:len(rewards)]):
            key = states[t].tobytes()
            if key not in table:
                table[key] = (obs[t], {})
                order.append(key)
            cand = table[key][1]
            ident = (int(a), tuple(np.round(togo[t], 9)))
            cand.setdefault(ident, togo[t].copy())
    branch = [k for k in order if len({a for a, _ in table[k][1]}) > 1]
    order = branch + [k for k in order if len({a for a, _ in table[k][1]}) <= 1]
    rows = []
    for key in order:
        o, cand = table[key]
        firsts = [a for a, _ in cand]
        rows.append((o.astype(np.float32), firsts, list(cand.values())))
    data = PlanLabels.build(rows, order)
    data.core = len(branch)
    return data
