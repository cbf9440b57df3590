"""A weight-conditioned policy for any deterministic, copyable continuous-state environment, trained from
searched plans, and the per-weight search that is both its teacher and its reference.

The path (``python train/train_mo_policy.py --env <id>`` for an environment with a simulator here):

1. **Search per weight** (:func:`search_weights`): for each training weight, the bucketed beam search of
   :mod:`credtorch.planning.rollout_search` in the copied simulator, on ``workers`` processes.
2. **Label** (:func:`credtorch.nn.rollout_labels.plan_labels`): every state on every plan, with the
   remainders of all plans through it.
3. **Distil** (:class:`credtorch.nn.lightning.plan_distillation.PlanDistillation`): the weight-conditioned
   Q-network fitted to those labels, returns divided by the time limit (``return_scale``) so that the
   regression is on the scale of the large-margin term.
4. **Measure** (:func:`credtorch.study.front.front_quality`): the greedy episodes of 100 random simplex
   weights, run in the environment itself, against the **reference front**: where the environment
   publishes no Pareto front (mountain car does not), the features of a per-weight search for each of those
   100 weights (:func:`credtorch.study.front.write_reference`, ``reference.json`` beside the checkpoint). The reference is the best
   answer this search finds at its resolution, not a proven optimum; the record holds the
   resolution and a finer search of a few weights measures how far it is from converged.

What an environment needs: determinism from its reset state (checked by replaying every plan in the
environment) and a copyable state, given as a :class:`~credtorch.planning.rollout_search.BatchSimulator`
(:data:`SIMULATORS`; any environment that keeps its state in ``env.unwrapped.state`` is served by
:class:`~credtorch.planning.rollout_search.ClassicControlSimulator`). An environment that is neither has no
search and no reference; it can be trained by Envelope Q-learning (``--algorithm envelope``), with no quality
guarantee.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from credtorch.envs.mo_rollout import make_mo_env
from credtorch.errors import CredError
from credtorch.nn.mo_q_network import serve_weights
from credtorch.nn.rollout_labels import plan_labels
from credtorch.planning.rollout_search import (ClassicControlSimulator, MountainCarSimulator, RolloutPlan,
                                               SearchStats, search)
from credtorch.safeio import write_atomic

#: The environments with a simulator for the search (the fast array version where one exists).
SIMULATORS: dict[str, Callable[[], object]] = {"mo-mountaincar-v0": MountainCarSimulator}
#: The search's grid (cells per observation dimension) for the training plans and the reference.
RESOLUTION = 300


def simulator_for(env_id):
    """The search's simulator: of MO-Gymnasium's ``env_id`` (:data:`SIMULATORS`, else the classic-control one
    over the environment itself), or ``env_id()`` where it is a callable (a user's own
    :class:`~credtorch.planning.rollout_search.BatchSimulator` factory; a top-level function or class, so that
    worker processes can build it). An environment that cannot be copied is a one-line :class:`CredError`."""
    if callable(env_id):
        return env_id()
    if env_id in SIMULATORS:
        return SIMULATORS[env_id]()
    return ClassicControlSimulator(lambda: make_mo_env(env_id))


def _search_chunk(env_id, W: np.ndarray, horizon: int, resolution: int):
    torch.set_num_threads(1)
    sim = simulator_for(env_id)
    stats = SearchStats()
    plans = [search(sim, w, horizon, resolution, stats=stats) for w in W]
    return plans, stats


def search_weights(env_id, W: np.ndarray, horizon: int, resolution: int = RESOLUTION,
                   workers: int = 1) -> tuple[list[RolloutPlan], dict]:
    """One searched plan per weight of ``W`` ``[n, D]`` in the simulator of ``env_id`` (:func:`simulator_for`),
    in order (the result does not depend on ``workers``), and the search's record: simulator steps, summed search seconds, wall seconds."""
    t0 = time.perf_counter()
    W = np.asarray(W, dtype=np.float64)
    if workers <= 1 or len(W) < 2:
        parts = [_search_chunk(env_id, W, horizon, resolution)]
        idx = [np.arange(len(W))]
    else:
        idx = [np.arange(i, len(W), workers) for i in range(workers)]
        with mp.get_context("spawn").Pool(workers) as pool:
            parts = pool.starmap(_search_chunk, [(env_id, W[i], horizon, resolution) for i in idx])
    plans: list = [None] * len(W)
    steps, seconds = 0, 0.0
    for ix, (ps, st) in zip(idx, parts):
        for i, p in zip(ix, ps):
            plans[int(i)] = p
        steps, seconds = steps + st.steps, seconds + st.seconds
    return plans, {"searches": len(W), "resolution": resolution, "horizon": horizon, "simulator_steps": int(steps),
                   "search_seconds": round(seconds, 2), "seconds_per_weight": round(seconds / max(len(W), 1), 3),
                   "wall_seconds": round(time.perf_counter() - t0, 1), "workers": workers}


def confirmed(env_id: str, plans: list[RolloutPlan], time_limit: int) -> list[RolloutPlan]:
    """``plans`` with their features from a replay in a fresh MO-Gymnasium environment (its own ``step``,
    capped at ``time_limit`` moves); a plan whose replay differs from the search's sums is a :class:`CredError`
    (the environment is not what the simulator says)."""
    out = []
    for p in plans:
        env = make_mo_env(env_id)
        env.reset(seed=0)
        total, term = np.zeros(len(p.phi)), False
        for a in p.actions[:time_limit]:
            _, r, term, trunc, _ = env.step(int(a))
            total += np.asarray(r, dtype=np.float64)
            if term or trunc:
                break
        env.close()
        if not np.allclose(total, p.phi, atol=1e-9) or bool(term) != p.terminated:
            raise CredError(f"{env_id}: a searched plan replays to {total.tolist()} (terminated {bool(term)}) in the "
                            f"environment, not {list(p.phi)} (terminated {p.terminated}): the simulator disagrees")
        out.append(p)
    return out


def train_weights(d: int, n: int, seed: int) -> np.ndarray:
    """The training weights ``[d + n, d]``: the simplex's corners and ``n`` Dirichlet(1) draws of ``seed``."""
    return np.concatenate([np.eye(d), np.random.default_rng(seed).dirichlet(np.ones(d), size=n)])


def save_plans(path: Path, plans: list[RolloutPlan], record: dict, starts: list | None = None) -> None:
    """Write ``plans`` (and the ``(state, obs)`` each starts from, ``None``: the reset state) as JSON."""
    starts = starts or [None] * len(plans)
    doc = {"record": record, "plans": [
        {"actions": list(p.actions), "phi": list(p.phi), "terminated": p.terminated, "weight": list(p.weight),
         "start": None if st is None else [np.asarray(st[0]).tolist(), np.asarray(st[1]).tolist()]}
        for p, st in zip(plans, starts)]}
    write_atomic(path, json.dumps(doc) + "\n")


def load_plans(path: Path) -> tuple[list[RolloutPlan], list, dict]:
    """``(plans, starts, record)`` from :func:`save_plans`'s file."""
    doc = json.loads(Path(path).read_text())
    plans, starts = [], []
    for d in doc["plans"]:
        plans.append(RolloutPlan(tuple(d["actions"]), tuple(d["phi"]), bool(d["terminated"]), tuple(d["weight"])))
        st = d.get("start")
        starts.append(None if st is None else (np.asarray(st[0], dtype=np.float64), np.asarray(st[1], dtype=np.float64)))
    return plans, starts, doc.get("record", {})


def off_table_states(sim, net, W: np.ndarray, known: set, time_limit: int) -> list:
    """DAgger (Ross et al. 2011): for each weight of ``W`` ``[n, D]``, the network's greedy episode from the
    reset state, and the first state it reaches that is not ``known`` (a key set of labelled states):
    ``[(weight, moves so far, (state, obs))]``, one at most per weight."""
    out = []
    for w in W:
        state, obs = sim.reset()
        ws = serve_weights(torch.as_tensor(w)[None])
        for t in range(time_limit):
            if state.tobytes() not in known:
                out.append((w, t, (state, obs)))
                break
            a = int(net.act(torch.as_tensor(obs, dtype=torch.float32)[None], ws)[0])
            s2, o2, _, term = sim.step(state[None], np.array([a]))
            if term[0]:
                break
            state, obs = s2[0], o2[0]
    return out


def _search_from_chunk(env_id, items, time_limit: int, resolution: int):
    torch.set_num_threads(1)
    sim = simulator_for(env_id)
    stats = SearchStats()
    plans = [search(sim, w, time_limit - t, resolution, start=start, stats=stats) for w, t, start in items]
    return plans, stats


def search_from(env_id, items: list, time_limit: int, resolution: int, workers: int = 1):
    """A plan for each ``(weight, moves so far, (state, obs))`` of ``items`` from its state, for the moves
    left; the plans in order and the simulator steps and seconds they took."""
    if not items:
        return [], {"searches": 0, "simulator_steps": 0, "search_seconds": 0.0}
    idx = [list(range(i, len(items), workers)) for i in range(max(1, min(workers, len(items))))]
    chunks = [[items[j] for j in ix] for ix in idx]
    if len(chunks) == 1:
        parts = [_search_from_chunk(env_id, chunks[0], time_limit, resolution)]
    else:
        with mp.get_context("spawn").Pool(len(chunks)) as pool:
            parts = pool.starmap(_search_from_chunk, [(env_id, c, time_limit, resolution) for c in chunks])
    plans: list = [None] * len(items)
    steps, seconds = 0, 0.0
    for ix, (ps, st) in zip(idx, parts):
        for j, p in zip(ix, ps):
            plans[j] = p
        steps, seconds = steps + st.steps, seconds + st.seconds
    return plans, {"searches": len(items), "simulator_steps": int(steps), "search_seconds": round(seconds, 2)}


#: The plan library shipped beside a checkpoint (:class:`PlanLibraryPolicy`).
PLANS_FILE = "plans.json"


class PlanLibraryPolicy:
    """``policy(obs [N, O], w [N, D]) -> actions [N]``: the searched plans from the reset state as a policy,
    with a network for every other state. At an observation that a plan passes (matched exactly, as float32)
    the move is the label of :func:`credtorch.nn.rollout_labels.plan_labels` for the served weight (the
    first move of the best remainder of the plans through it), so the greedy episode of a weight follows the
    best of the library's plans for it; anywhere else (after a random move of MBP's) ``fallback``, the
    distilled network, chooses. Weights are served as the network serves them
    (:func:`credtorch.nn.mo_q_network.serve_weights`)."""

    def __init__(self, sim, plans: list[RolloutPlan], fallback) -> None:
        self.data = plan_labels(sim, plans)
        self.index = {row.tobytes(): i for i, row in enumerate(self.data.obs.numpy())}
        self.fallback = fallback
        self.plans = len(plans)

    def __call__(self, obs, w):
        rows = np.asarray(obs, dtype=np.float32)
        idx = torch.tensor([self.index.get(r.tobytes(), -1) for r in rows], dtype=torch.long)
        known = idx >= 0
        out = torch.empty(len(rows), dtype=torch.long)
        if bool(known.any()):
            a, _ = self.data.labels(idx[known], serve_weights(w)[known].to(torch.float64))
            out[known] = a
        if not bool(known.all()):  # the network only where no library plan passes
            out[~known] = self.fallback(obs[~known], w[~known])
        return out


def library_plans(folder: Path) -> list[RolloutPlan] | None:
    """The plans from the reset state in ``folder``'s ``plans.json`` (``None`` where there is none)."""
    path = Path(folder) / PLANS_FILE
    if not path.exists():
        return None
    plans, starts, _ = load_plans(path)
    return [p for p, s in zip(plans, starts) if s is None]
