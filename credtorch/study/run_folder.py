"""A run's folder read back (``cred run`` or a person's session, ``cred ask``): its belief samples and
true weights (:func:`load_run`), the learned weights (:func:`learned_weights`), the optimal routes of
weights on a map (:func:`optimal_route`, :func:`route_summary`) and the metrics of the final belief on
maps (:func:`evaluate_run`, ``cred evaluate``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from credtorch.belief.belief import Belief
from credtorch.core.loop import evaluate_belief
from credtorch.core.users import check_weights
from credtorch.envs.maps import load_environment
from credtorch.errors import CredError
from credtorch.limits import check_count
from credtorch.planning import ValueIteration, rollout
from credtorch.study.spec import RunSpec, read_run_config


def _bad_run(run_dir, what: str):
    return CredError(f"{run_dir}: {what}")


def load_run(run_dir) -> tuple[torch.Tensor, torch.Tensor | None, RunSpec, dict]:
    """A run folder: final belief samples ``[N, D]``, true weights ``[D]`` (``None`` when run.json's
    ``config.true_weights`` is null or absent), the run's settings (:func:`credtorch.study.spec.
    read_run_config`) and run.json.

    Written by ``cred run`` (a simulated user: the true weights are known) or by a person's session
    (``cred ask``: ``"true_weights": null``), both as ``run.json`` (``{"config": {...}, "log": [...]}``) and
    ``belief_samples.npy``. A missing file, an unreadable one, samples that are not a finite ``[N, D]`` array
    with ``N, D >= 1``, settings that are not a run's (true weights that are not null and not ``D`` finite
    numbers of norm ``<= 1``, among others) are a :class:`CredError` naming the problem."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CredError(f"{run_dir} is not a run folder (no such folder)")
    try:
        run = json.loads((run_dir / "run.json").read_text())
        arr = np.load(run_dir / "belief_samples.npy", allow_pickle=False)
    except FileNotFoundError as e:
        raise CredError(f"{run_dir} is not a run folder ({Path(e.filename).name} is missing)") from None
    except (OSError, ValueError, EOFError) as e:  # JSONDecodeError is a ValueError
        raise _bad_run(run_dir, f"unreadable run ({type(e).__name__}: {e})") from None
    if not isinstance(run, dict) or not isinstance(run.get("config"), dict):
        raise _bad_run(run_dir, "run.json has no 'config' object (not written by cred run or cred ask)")
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1 or arr.dtype.kind not in "fiu":
        raise _bad_run(run_dir, f"belief_samples.npy must be an [N, D] array of numbers, got shape "
                                f"{list(arr.shape)} of {arr.dtype}")
    samples = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float64))
    if not bool(torch.isfinite(samples).all()):
        raise _bad_run(run_dir, "belief_samples.npy holds values that are not finite")
    try:
        spec, _ = read_run_config(run["config"])  # the settings checked as every command checks them
    except CredError as e:
        raise _bad_run(run_dir, f"run.json's settings: {e}") from None
    if not spec.true_weights:  # a person's session
        return samples, None, spec, run
    if len(spec.true_weights) != samples.shape[1]:
        raise _bad_run(run_dir, f"run.json's true weights have {len(spec.true_weights)} components, the belief "
                                f"samples {samples.shape[1]}")
    return samples, torch.tensor(spec.true_weights, dtype=torch.float64), spec, run


def learned_weights(samples: torch.Tensor, feature_names: Sequence[str]) -> dict:
    """The learned reward of a belief: ``{"feature_names", "mean", "std", "samples"}``, with ``mean`` the
    belief mean (the point estimate the experiment's logs record as ``belief_mean``; the mean of samples
    in the unit ball lies in it) and ``std`` the per-feature standard deviation of the samples (``ddof=0``),
    the belief's spread. ``samples``: ``[N, D]``."""
    x = torch.as_tensor(samples, dtype=torch.float64)
    return {"feature_names": list(feature_names), "mean": x.mean(0).tolist(),
            "std": x.std(0, correction=0).tolist(), "samples": int(x.shape[0])}


def optimal_route(mdp, weights: torch.Tensor):
    """``(w, trajectory)``: the checked weights ``[D]`` and the optimal route under them (exact value
    iteration in float64, greedy rollout from the MDP's start): :class:`credtorch.core.types.Trajectory`."""
    w = check_weights(weights, mdp.feature_dim)
    ro = rollout(ValueIteration(torch.float64).plan(mdp, w.view(1, -1)))
    return w, ro.trajectory(0, 0)


def route_summary(mdp, traj) -> dict:
    """A route as JSON: ``states`` (labels: ``[row, col]`` on a grid, node ids on a street map), ``moves``,
    ``reached_goal``, ``features`` (name -> the route's feature total ``Phi`` in the planner's units) and,
    on street maps, ``features_in_map_units`` (``Phi_k`` times the map's ``feature_scale``)."""
    phi = [float(x) for x in traj.features.tolist()]
    out = {"states": traj.labels(), "moves": len(traj.actions), "reached_goal": bool(traj.reached_goal),
           "features": dict(zip(mdp.feature_names, phi))}
    scale = mdp.meta.get("feature_scale")
    if scale is not None:
        out["features_in_map_units"] = {n: x * float(c) for n, x, c in zip(mdp.feature_names, phi, scale)}
    return out


NO_TRUE_WEIGHTS = ("the run has no true weights (a person's session): reward difference, policy accuracy and "
                   "Jaccard need them and are not available")


def evaluate_run(run_dir, maps: Sequence[str], num_samples: int = 100) -> dict:
    """A run's final belief on ``maps``::

        {"maps": {name: {reward_difference_pct, policy_accuracy, jaccard}},   # {} without true weights
         "metrics_available": bool, "note": str (only when not available),
         "model": the run's planning model, "true_weights": [D] or None,
         "learned": learned_weights(...),                                     # mean and spread, named
         "routes": {name: route_summary(...)}}   # the optimal route of the belief mean on each map

    The metrics (:func:`credtorch.core.loop.evaluate_belief`, ``num_samples`` evenly strided belief samples,
    ``>= 1``) need the true weights and are left out for a run without them (:func:`load_run`); the
    learned reward's routes are there either way. Feature names are those of the first map."""
    num_samples = check_count("--samples", num_samples)
    if not maps:
        raise CredError("name at least one map to evaluate on")
    samples, true_w, spec, run = load_run(run_dir)
    model = spec.model
    mdps = {}
    for m in maps:
        mdp = load_environment(m).to_mdp().with_model(model)
        if mdp.feature_dim != samples.shape[1]:
            raise CredError(f"map {m} has {mdp.feature_dim} features, the run's belief {samples.shape[1]}")
        mdps[mdp.name] = mdp
    first = next(iter(mdps.values()))
    learned = learned_weights(samples, first.feature_names)
    mean = torch.tensor(learned["mean"], dtype=torch.float64)
    routes = {name: route_summary(mdp, optimal_route(mdp, mean)[1]) for name, mdp in mdps.items()}
    out: dict = {"maps": {}, "metrics_available": true_w is not None, "model": model,
                 "true_weights": None if true_w is None else true_w.tolist()}
    if true_w is None:
        out["note"] = NO_TRUE_WEIGHTS
    else:
        belief = Belief(samples, torch.zeros(0, samples.shape[1], dtype=torch.float64), torch.zeros(0))
        out["maps"] = evaluate_belief(belief, true_w, mdps, int(num_samples))
    out["learned"] = learned
    out["routes"] = routes
    return out
