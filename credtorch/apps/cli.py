"""The ``cred`` command: the only place that parses arguments, prints, and writes files.

Errors a user can cause are :class:`~credtorch.errors.CredError`: one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from credtorch.errors import CredError

if TYPE_CHECKING:
    import torch


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit status 2, and whose "invalid choice" (a mistyped
    subcommand, ``--domain grid``) suggests the closest choice (``difflib.get_close_matches``, cutoff 0.6)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {' '.join(message.split())}\n")
        raise SystemExit(2)

    def _check_value(self, action, value):  # argparse's hook for choices (subcommands included)
        if action.choices is not None and value not in action.choices:
            import difflib

            names = [str(c) for c in action.choices]
            close = difflib.get_close_matches(str(value), names, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise argparse.ArgumentError(action, f"invalid choice: {value!r}{hint} (choose from "
                                                 f"{', '.join(names)})")


def package_version() -> str:
    """credtorch's installed version (``importlib.metadata``), or ``"unknown"`` when it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("credtorch")
    except PackageNotFoundError:
        return "unknown"


def parse_weights(text: str) -> torch.Tensor:
    import torch

    parts = text.replace(" ", "").split(",")
    if parts == [""]:
        raise CredError("--weights needs at least one number")
    if "" in parts:  # "-0.5,-0.2,", "0.1,,0.2": a number left out is an error, not skipped
        raise CredError(f"--weights must be comma-separated numbers with none left out, got {text!r}")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise CredError(f"--weights must be comma-separated numbers, got {text!r}") from None
    return torch.tensor(values, dtype=torch.float64)


def parse_state(mdp, text: str) -> int:
    """A state given as ``row,col`` on a grid or a node id on a street map."""
    if mdp.meta.get("domain") == "gridworld":
        parts = text.replace(" ", "").split(",")
        try:
            label: Any = tuple(int(p) for p in parts)
        except ValueError:
            raise CredError(f"a grid state is 'row,col', got {text!r}") from None
        if len(label) != 2:
            raise CredError(f"a grid state is 'row,col', got {text!r}")
        H, W = mdp.meta["shape"]
        if not (0 <= label[0] < H and 0 <= label[1] < W):
            raise CredError(f"{mdp.name}: [{label[0]}, {label[1]}] is off the {H} x {W} map")
        return mdp.index_of(label)
    try:
        return mdp.index_of(int(text))
    except (ValueError, CredError):
        return mdp.index_of(text)


def _load(map_arg: str, start: str | None = None, goal: str | None = None, model: str = "route-cost"):
    from credtorch.envs import load_environment
    from credtorch.envs.gridworld import GridWorld

    from credtorch.queries.methods import planning_model_for  # native for an environment's own reward

    env = load_environment(map_arg)
    mdp = env.to_mdp()
    mdp = mdp.with_model(planning_model_for(mdp.meta.get("domain", ""), model))
    if start is not None or goal is not None:
        s = parse_state(mdp, start) if start is not None else None
        g = parse_state(mdp, goal) if goal is not None else None
        mdp = mdp.with_endpoints(s, g)
        # keep the environment's endpoints in step for pictures
        labels = mdp.state_labels
        start_label, goal_label = labels[mdp.start], labels[mdp.goal]
        if isinstance(env, GridWorld):
            start_label, goal_label = tuple(start_label), tuple(goal_label)
        env = dataclasses.replace(env, start=start_label, goal=goal_label)
    return env, mdp


def _optimal_route(mdp, weights: torch.Tensor):
    from credtorch.study.experiment import optimal_route

    return optimal_route(mdp, weights)


def format_learned_weights(learned: dict, true_weights: Sequence[float] | None = None) -> str:
    """Lines for :func:`credtorch.study.experiment.learned_weights`: per feature, the belief mean ± its standard
    deviation (the spread), and the true weight where it is known (a simulated user)."""
    names = learned["feature_names"]
    width = max(len(n) for n in names)
    lines = [f"learned weights (belief mean ± std over {learned['samples']:,} samples"
             + ("; true weights of the simulated user" if true_weights is not None else "") + "):"]
    for k, name in enumerate(names):
        true = "" if true_weights is None else f"   (true {true_weights[k]:+.3f})"
        lines.append(f"  {name:>{width}} {learned['mean'][k]:+.3f} ± {learned['std'][k]:.3f}{true}")
    return "\n".join(lines)


def _route_text(route: dict) -> list[str]:
    """Lines describing :func:`credtorch.study.experiment.describe_route`: moves, ends, named features."""
    labels = route["states"]
    lines = [f"{route['moves']} moves from {_fmt(labels[0])} to {_fmt(labels[-1])} "
             f"({'reaches' if route['reached_goal'] else 'does not reach'} the goal)"]
    units = route.get("features_in_map_units", {})
    for name, x in route["features"].items():
        extra = f" (= {units[name]:g} in the map's units)" if name in units else ""
        lines.append(f"  {name:>12}: {x:g}{extra}")
    return lines


# -- commands ----------------------------------------------------------------------------------------
def cmd_plan(args) -> int:
    import torch
    from credtorch.planning.base import route_returns
    from credtorch.planning import ValueIteration, rollout
    from credtorch.core.users import check_weights

    reward_model = None
    if args.reward is not None:
        from credtorch.apps.reward import load_reward

        reward_model = load_reward(args.reward)
    model_name = args.model or (reward_model.model if reward_model is not None else "route-cost")
    env, mdp = _load(args.map, args.start, args.goal, model_name)
    w = (reward_model.weights_for(mdp) if reward_model is not None else
         check_weights(parse_weights(args.weights), mdp.feature_dim))
    domain = mdp.meta.get("domain", "gridworld")
    if args.planner == "exact":
        planner = ValueIteration(torch.float64)
    else:
        from credtorch.learned.registry import make_planner

        planner = make_planner(args.planner, domain)
    policy = planner.plan(mdp, w.view(1, -1))
    ro = rollout(policy)
    traj = ro.trajectory(0, 0)
    check = None
    if args.planner != "exact":  # how far the route is from the exact optimum (the learned planner's gap)
        best = rollout(ValueIteration(torch.float64).plan(mdp, w.view(1, -1)))
        r_best = float(route_returns(best, w)[0, 0]) + (mdp.goal_bonus if bool(best.reached_goal[0, 0]) else 0.0)
        r_got = float(route_returns(ro, w)[0, 0]) + (mdp.goal_bonus if traj.reached_goal else 0.0)
        check = {"planner": args.planner, "optimal_return": r_best, "gap": r_best - r_got,
                 "gap_pct_of_w_phi": 100.0 * (r_best - r_got) / max(abs(float(w @ best.features[0, 0])), 1e-12)}
        if args.planner == "checked":
            check["fallback"] = planner.stats.fallback > 0
        elif args.planner == "learned":  # loop repair: extra exact work because the network's route would circle
            check["repaired"] = planner.stats.repaired > 0
    reward = float(w @ traj.features)
    n = len(traj.actions)
    model = mdp.model_summary()
    # the model's return: sum_t gamma^t (w.f_t - c_t) + gamma^(n-1) B [reached]
    ret = float(route_returns(ro, w)[0, 0]) + (
        mdp.goal_bonus * model["discount"] ** max(n - 1, 0) if traj.reached_goal else 0.0)
    scale = mdp.meta.get("feature_scale")
    if args.json:
        out = {"states": traj.labels(), "features": traj.features.tolist(), "return": ret,
               "reached_goal": traj.reached_goal, "reward": reward, "goal_bonus": mdp.goal_bonus,
               "feature_names": list(mdp.feature_names), "map": mdp.name, "model": model,
               "move_costs": [float(mdp.move_cost[s, a]) for s, a in zip(traj.states[:-1], traj.actions)]}
        if scale is not None:
            out["feature_scale"] = scale
        if check is not None:
            out["planner_check"] = check
        _print_json(out)
        return 0
    from credtorch.study.experiment import describe_route

    first, *rest = _route_text(describe_route(mdp, traj))
    print(f"map {mdp.name}: {first}")
    for line in rest:
        print(line)
    horizon = "none (value iteration to convergence)" if model["horizon"] is None else model["horizon"]
    print(f"  model {model['name']}: discount {model['discount']:g}, move cost {model['step_cost']:g} x |f|, "
          f"goal reward {mdp.goal_bonus:g}, horizon {horizon}")
    print(f"  reward w.Phi = {reward:.6g}; the model's return = {ret:.6g}")
    if check is not None:
        extra = (", fell back to exact value iteration" if check.get("fallback") else
                 ", repaired: the network's route circled" if check.get("repaired") else "")
        print(f"  planner {args.planner}: {check['gap']:.6g} below the exact optimum "
              f"({check['gap_pct_of_w_phi']:.3g} % of |w.Phi*|){extra}")
    if reward_model is not None:
        print(f"  weights: the learned reward's mean ({args.reward}, {reward_model.num_answers} answers)")
    print("  route: " + " ".join(_fmt(s) for s in traj.labels()))
    return 0


def _fmt(label: Any) -> str:
    return f"({label[0]},{label[1]})" if isinstance(label, list) else str(label)


#: The roles ``cred maps list`` gives: the domain's default training map, one of its default test maps
#: (``credtorch.queries.methods.DEFAULT_TEST_MAPS``, what cred run and cred experiment evaluate on), or a map bundled
#: to test on as well, named with ``--test-map``.
MAP_ROLES = ("training map", "test map", "extra test map")


def map_role(m) -> str:
    """The role of a :class:`~credtorch.envs.maps.BundledMap` as the commands use it (:data:`MAP_ROLES`)."""
    from credtorch.queries.methods import DEFAULT_TEST_MAPS, DEFAULT_TRAIN_MAP

    if DEFAULT_TRAIN_MAP.get(m.domain) == m.name:
        return MAP_ROLES[0]
    if m.name in DEFAULT_TEST_MAPS.get(m.domain, ()):
        return MAP_ROLES[1]
    return MAP_ROLES[2] if m.role == "test" else m.role


def cmd_maps_list(args) -> int:
    from credtorch.envs.maps import BUNDLED
    from credtorch.envs.registry import map_rows

    rows = [(m.name, m.domain, map_role(m), m.description) for m in BUNDLED.values()] + map_rows()
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for name, domain, role, description in rows:
        print(f"{name:{widths[0]}} {domain:{widths[1]}} {role:{widths[2]}}  {description}".rstrip())
    return 0


def cmd_maps_show(args) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise CredError(f"--out must end in .png, .pdf or .svg, got {out.name!r}")
    if not out.parent.exists():
        raise CredError(f"the folder {out.parent} does not exist")
    env, mdp = _load(args.map, args.start, args.goal)
    from credtorch.apps.viz import map_figure, route_label, save_figure

    routes, labels = [], []
    if args.weights is not None:
        w, traj = _optimal_route(mdp, parse_weights(args.weights))
        routes.append(traj.states)
        labels.append(route_label("optimal route", mdp, w, traj))
    save_figure(map_figure(env, mdp, routes, labels), out)
    print(f"wrote {out}")
    return 0


#: Significant digits of the floats in JSON printed to a terminal (``--json``): ``21.0`` rather than
#: ``20.999999999999986``. Output into a pipe or a file (``--json > out.json``, a script reading it) and the
#: files the commands write (results.json, run.json, ...) keep every digit.
PRINT_DIGITS = 6


def _rounded(data: Any, digits: int = PRINT_DIGITS) -> Any:
    """``data`` with every float rounded to ``digits`` significant digits (ints, strings, NaN kept)."""
    if isinstance(data, float):
        return float(f"{data:.{digits}g}")
    if isinstance(data, dict):
        return {k: _rounded(v, digits) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_rounded(v, digits) for v in data]
    return data


def _stdout_is_terminal() -> bool:
    try:
        return sys.stdout.isatty()
    except (AttributeError, ValueError):  # replaced or closed stdout
        return False


def _print_json(data: Any, indent: int | None = None) -> None:
    """``data`` as JSON on stdout; on a terminal its floats to :data:`PRINT_DIGITS` significant digits."""
    print(json.dumps(_rounded(data) if _stdout_is_terminal() else data, indent=indent))


def _write_json(path: Path, data) -> None:
    from credtorch.safeio import write_atomic

    write_atomic(path, json.dumps(data, indent=1))  # an interrupted run never leaves half a file


def _check_out_dir(text: str) -> Path:
    """``--out`` as a folder that exists or can be made (missing parents are made too); nothing is created."""
    out = Path(text)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise CredError(f"--out {out}: {p} exists and is not a folder")
            break
    return out


def _out_dir(text: str) -> Path:
    """``--out``, created with its missing parent folders."""
    out = _check_out_dir(text)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CredError(f"cannot create the folder {out}: {e.strerror or e}") from None
    return out


def _check_seed(seed: int, option: str = "--seed") -> None:
    from credtorch.limits import check_count

    check_count("--seed", seed)


def cmd_run(args) -> int:
    import numpy as np

    from credtorch.limits import check_count
    from credtorch.planning.horizon import parse_horizon

    from credtorch.study.experiment import (RunSpec, check_batch, check_batch_method, execute_run,
                                            parse_methods)
    from credtorch.queries.methods import DEFAULT_TEST_MAPS
    from credtorch.core.users import check_weights

    method = parse_methods([args.method])[0]
    _check_seed(args.seed)
    from credtorch.queries.acquisition import check_acquisition

    from credtorch.core.types import check_query_form, default_k

    query_type, k = check_query_form(args.query_type, default_k(args.query_type) if args.k is None else args.k)
    acquisition = check_acquisition(args.acquisition, query_type)
    from credtorch.belief import check_sampler

    sampler = check_sampler(args.sampler)
    batch, batch_method = check_batch(args.batch), check_batch_method(args.batch_method)
    if query_type != "pair" and batch != 1:
        raise CredError(f"--batch asks pairs; a {query_type} is asked one a round (leave --batch out)")
    env, mdp = _load(args.map, model=args.model)
    w = check_weights(parse_weights(args.true_weights), mdp.feature_dim)
    check_count("--iterations", args.iterations)
    domain = mdp.meta.get("domain", "gridworld")
    from credtorch.queries.methods import DESIGNING, check_design_space

    space = check_design_space(domain, args.design_space)
    tests = tuple(args.test_map) if args.test_map else DEFAULT_TEST_MAPS[domain]
    for t in tests:  # fail before the run, not after it
        tm = _load(t)[1]
        if tm.feature_dim != mdp.feature_dim:
            raise CredError(f"test map {t} has {tm.feature_dim} features, the training map {mdp.feature_dim}")
    demos = ()
    if args.demonstrations is not None:  # checked against the map before anything is written
        from credtorch.core.demonstrations import demonstration_trajectories, read_demonstrations

        demos = read_demonstrations(args.demonstrations)
        demonstration_trajectories(demos, mdp, parse_horizon(args.horizon).moves(mdp))
    out = _check_out_dir(args.out)
    if (out / "answers.jsonl").exists():  # a person's answers are never overwritten, not even with --force
        raise CredError(f"{out} holds a person's session (answers.jsonl): choose another --out")
    if (out / "run.json").exists() and not args.force:
        raise CredError(f"{out} already holds a run (run.json): choose another --out, or add --force to "
                        "overwrite it")
    out = _out_dir(args.out)
    from credtorch.core.users import with_equal_band
    from credtorch.belief.likelihood import BoltzmannLikelihood

    with_equal_band(BoltzmannLikelihood(), args.equal_band)  # a bad band fails before the run
    spec = RunSpec(method, args.map, tuple(w.tolist()), args.iterations, args.seed, tests, model=mdp.model.name,
                   planner=args.planner, equal_band=args.equal_band,
                   design_space=space if method in DESIGNING else "", horizon=parse_horizon(args.horizon).rule,
                   diversity=args.diversity if method in ("cr", "cred", "cr-walks", "cred-walks") else "cosine",
                   acquisition=acquisition, batch=batch, batch_method=batch_method, query_type=query_type, k=k,
                   demonstrations=demos, sampler=sampler)
    parse_horizon(spec.horizon).moves(mdp)  # a horizon the goal cannot be reached in fails before the run
    state = {"config": asdict_spec(spec), "log": []}

    def save(rec, belief):
        state["log"].append(rec)
        _write_json(out / "run.json", state)
        np.save(out / "belief_samples.npy", belief.samples.numpy())
        if not args.quiet:
            m = rec.get("metrics", {}).get(mdp.name, {})
            ig = "" if rec["info_gain"] is None else f" info gain {rec['info_gain']:.3f}"
            head = f"iteration {rec['iteration']:>3}"
            if batch > 1:
                head = f"round {rec['iteration']:>3} ({rec.get('questions', 0)} questions answered)"
            sys.stderr.write(f"{head}: entropy {rec['entropy']:.3f}{ig}, "
                             f"policy accuracy on {mdp.name} {m.get('policy_accuracy', float('nan')):.3f}\n")

    from credtorch.study.experiment import learned_weights

    result, belief = execute_run(spec, on_iteration=save, notify=lambda note: sys.stderr.write(f"cred run: {note}\n"))
    state.update(horizon=result["horizon"], budget=result["budget"])
    if "design" in result:
        state["design"] = result["design"]
    _write_json(out / "run.json", state)
    print(format_learned_weights(learned_weights(belief.samples, mdp.feature_names), w.tolist()))
    print(f"wrote {out / 'run.json'} and {out / 'belief_samples.npy'}")
    return 0


def asdict_spec(spec) -> dict:
    from dataclasses import asdict

    return asdict(spec)


def cmd_evaluate(args) -> int:
    from credtorch.study.experiment import evaluate_run

    if args.pictures is not None:
        pictures = _check_out_dir(args.pictures)
    res = evaluate_run(args.run, args.map, args.samples)  # checks --samples (credtorch.limits)
    if args.pictures is not None:
        res["pictures"] = _learned_route_pictures(args, res, _out_dir(str(pictures)))
    if args.json:
        _print_json(res)
        return 0
    print(format_learned_weights(res["learned"], res["true_weights"]))
    if res["metrics_available"]:
        for name, m in res["maps"].items():
            print(f"{name:>18}: reward difference {m['reward_difference_pct']:8.3f} %, policy accuracy "
                  f"{m['policy_accuracy']:.4f}, Jaccard {m['jaccard']:.4f}")
    else:
        print(f"metrics: {res['note']}")
        print("the learned reward's (the belief mean's) optimal routes:")
        for name, route in res["routes"].items():
            first, *rest = _route_text(route)
            print(f"{name}: {first}")
            for line in rest:
                print(line)
    for path in res.get("pictures", {}).values():
        print(f"wrote {path}")
    return 0


def _learned_route_pictures(args, res: dict, folder: Path) -> dict:
    """``folder/<map>_learned_route.png`` per map: the belief mean's optimal route (and the true weights' when
    known); returns map name -> path."""
    import torch
    from credtorch.apps.viz import map_figure, route_label, save_figure

    model = res["model"]
    mean = torch.tensor(res["learned"]["mean"], dtype=torch.float64)
    out = {}
    for m in args.map:
        env, mdp = _load(m, model=model)
        routes, labels = [], []
        w, traj = _optimal_route(mdp, mean)
        routes.append(traj.states)
        labels.append(route_label("learned reward's route", mdp, w, traj))
        if res["true_weights"] is not None:
            wt, tt = _optimal_route(mdp, torch.tensor(res["true_weights"], dtype=torch.float64))
            routes.append(tt.states)
            labels.append(route_label("true weights' route", mdp, wt, tt))
        path = folder / f"{mdp.name}_learned_route.png"
        save_figure(map_figure(env, mdp, routes, labels), path)
        out[mdp.name] = str(path)
    return out


QUICK = {"users": 3, "iterations": 10}


def cmd_experiment(args) -> int:
    from credtorch.limits import check_count
    from credtorch.planning.horizon import parse_horizon
    from credtorch.study.experiment import (ExperimentSpec, check_batch, check_batch_method,
                                            combine_results, parse_methods,
                                            run_experiments)
    from credtorch.study.sweep import make_backend

    methods = parse_methods(args.methods) if args.methods else None
    from credtorch.envs import registry  # a registered domain (mo:<env id>, ...)
    from credtorch.queries.methods import default_methods

    if args.domain not in registry.RESERVED:
        registry.require_domain(args.domain)
    users = args.users if args.users is not None else (QUICK["users"] if args.quick else 10)
    iterations = args.iterations if args.iterations is not None else (QUICK["iterations"] if args.quick else 30)
    if not 1 <= users <= 10:
        raise CredError("--users must lie in 1..10 (the ground truth has 10 users)")
    check_count("--iterations", iterations)
    if args.seed is not None and args.seeds is not None:
        raise CredError("give --seed or --seeds, not both")
    seeds = args.seeds if args.seeds is not None else [0 if args.seed is None else args.seed]
    for s in seeds:
        check_count("--seed", s)
    twice = [s for i, s in enumerate(seeds) if s in seeds[:i]]
    if twice:
        raise CredError(f"--seeds lists seed {twice[0]} more than once")
    if args.workers is not None:
        check_count("--workers", args.workers)
    make_backend(args.backend, args.workers, args.ray_address)  # Ray missing, a stray --ray-address: fail now
    if args.design_space:
        from credtorch.queries.methods import DESIGN_SPACES, check_design_space

        if args.design_space not in DESIGN_SPACES:
            raise CredError(f"unknown design space {args.design_space!r} (choose from {', '.join(DESIGN_SPACES)})")
        if args.domain == "both":
            raise CredError(f"--design-space {args.design_space} belongs to one domain: give --domain "
                            f"{DESIGN_SPACES[args.design_space]}")
        check_design_space(args.domain, args.design_space)
    horizon = parse_horizon(args.horizon).rule
    if args.candidates:  # 0: each method's own
        check_count("--candidates", args.candidates)
    box = _box_iterations(args.box_iterations, iterations)
    from credtorch.queries.acquisition import check_acquisition

    from credtorch.core.types import check_query_form, default_k

    query_type, k = check_query_form(args.query_type, default_k(args.query_type) if args.k is None else args.k)
    acquisition = check_acquisition(args.acquisition, query_type)
    from credtorch.belief import check_sampler

    sampler = check_sampler(args.sampler)
    batch, batch_method = check_batch(args.batch, args.candidates), check_batch_method(args.batch_method)
    if query_type != "pair" and batch != 1:
        raise CredError(f"--batch asks pairs; a {query_type} is asked one a round (leave --batch out)")
    if args.candidates and k > args.candidates:
        raise CredError(f"--k {k} is more than the {args.candidates} candidate trajectories per query "
                        "(--candidates)")
    domains = ("gridworld", "street") if args.domain == "both" else (args.domain,)
    if args.user_demonstrations:  # before anything is written
        from credtorch.queries.methods import DEFAULT_TRAIN_MAP
        from credtorch.study.experiment import check_user_demonstrations

        for domain in domains:
            check_user_demonstrations(args.user_demonstrations, domain, DEFAULT_TRAIN_MAP[domain])
    out = _out_dir(args.out)
    specs, folders = [], []
    for domain in domains:
        dest = out / domain if len(domains) > 1 else out
        for seed in seeds:
            specs.append(ExperimentSpec(domain, users, iterations, methods or default_methods(domain), seed,
                                        model=args.model, planner=args.planner, equal_band=args.equal_band,
                                        design_space=args.design_space, horizon=horizon,
                                        candidates=args.candidates, diversity=args.diversity,
                                        acquisition=acquisition, batch=batch, batch_method=batch_method,
                                        query_type=query_type, k=k, sampler=sampler,
                                        user_demonstrations=args.user_demonstrations))
            folders.append(dest / f"seed{seed}" if args.seeds is not None else dest)
    for f in folders:
        f.mkdir(parents=True, exist_ok=True)
    bar = _Progress(" + ".join(domains), disable=args.quiet)
    try:
        all_results = run_experiments(specs, workers=args.workers, progress=None if args.quiet else bar,
                                      backend=args.backend,
                                      ray_address=args.ray_address, runs_dirs=[f / "runs" for f in folders])
    finally:
        bar.close()
    by_domain: dict[str, list[dict]] = {}
    for results, dest in zip(all_results, folders):
        timings = results.pop("_timings")
        skipped, stale = results.pop("_skipped"), results.pop("_stale")
        if skipped or stale:
            again = f"; {stale} stored runs of other settings ran again" if stale else ""
            print(f"skipped {skipped} of {len(results['runs'])} runs already finished in {dest / 'runs'}{again}")
        _write_json(dest / "results.json", results)
        _write_json(dest / "timings.json", {"seconds_per_iteration": timings})
        _write_report(results, dest, box)
        print(f"wrote {dest}/results.json, table.md, report.md and figures")
        by_domain.setdefault(results["domain"], []).append(results)
    if args.seeds is not None:
        for domain, parts in by_domain.items():
            dest = out / domain if len(domains) > 1 else out
            pooled = combine_results(parts)
            _write_json(dest / "results.json", pooled)
            _write_report(pooled, dest, box)
            print(f"wrote {dest}/results.json, table.md, report.md and figures: seeds "
                  f"{' '.join(map(str, sorted(seeds)))} pooled")
    return 0


def cmd_report(args) -> int:
    from credtorch.study.experiment import combine_results, read_results

    merged = combine_results([read_results(f) for f in args.results])
    from credtorch.study.report import final_iteration

    box = _box_iterations(args.box_iterations, final_iteration(merged) or 0)
    out = _out_dir(args.out)
    _write_json(out / "results.json", merged)
    _write_report(merged, out, box)
    print(f"wrote {out}/results.json, table.md, report.md and figures")
    return 0


class _Progress:
    """The experiment's progress bar on stderr (tqdm): answered queries of all runs, with whole runs done as
    a postfix; a :data:`credtorch.study.experiment.Progress` callback. Shown from the first call (before any run
    finishes); nothing at all when ``disable`` (``--quiet``)."""

    def __init__(self, label: str, disable: bool = False):
        self.label, self.disable, self.bar = label, disable, None

    def __call__(self, done: int, total: int, runs_done: int, runs_total: int) -> None:
        if self.disable:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=self.label, unit="query", file=sys.stderr, dynamic_ncols=True,
                            postfix=f"runs {runs_done}/{runs_total}")
        self.bar.set_postfix_str(f"runs {runs_done}/{runs_total}", refresh=False)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _box_iterations(values: list[int] | None, last: int) -> list[int] | None:
    """``--box-iterations``, checked against the run length (``None``: the report's default choice)."""
    if values is None:
        return None
    bad = [v for v in values if not 0 <= v <= last]
    if bad:
        raise CredError(f"--box-iterations must lie in 0..{last} (the runs' iterations): got {bad[0]}")
    return sorted(set(values))


def _write_report(results: dict, dest: Path, box_iterations: list[int] | None = None) -> None:
    import matplotlib.pyplot as plt

    from credtorch.study import report

    figures = {"entropy.png": report.entropy_figure(results), "info_gain.png": report.info_gain_figure(results),
               "metrics_boxplots.png": report.metric_boxplots(results, box_iterations)}
    if hasattr(report, "learning_curve_figure"):
        figures["learning_curves.png"] = report.learning_curve_figure(results)
    for name, fig in figures.items():
        fig.savefig(dest / name, dpi=120, bbox_inches="tight")
        plt.close(fig)
    (dest / "table.md").write_text(report.results_table(results))
    (dest / "report.md").write_text(report.hypotheses_report(results))


def cmd_bench(args) -> int:
    from credtorch.study.bench import run_benchmarks

    state: dict = {}

    def progress(step: str, done: int, total: int) -> None:  # on stderr: stdout keeps the numbers (--json)
        if args.quiet:
            return
        if "bar" not in state:
            from tqdm import tqdm

            state["bar"] = tqdm(total=total, desc="bench", unit="benchmark", file=sys.stderr,
                                postfix=step)
        bar = state["bar"]
        bar.set_postfix_str(step, refresh=False)
        bar.update(done - bar.n)

    if args.updates_only and not args.query_types:
        raise CredError("--updates-only goes with --query-types")
    if args.scaling:
        from credtorch.limits import check_count

        check_count("--weights", args.weights)
    if not args.max_learned_s > 0:
        raise CredError("--max-learned-s must be positive")
    try:
        if args.scaling:
            import time

            from credtorch.study.bench_scaling import GRID_SIDES, STREET_RADII_M, merge_scaling, run_scaling, scaling_figure

            previous = None
            if args.merge is not None:  # read first: a bad file costs no benchmark
                try:
                    previous = json.loads(Path(args.merge).read_text())
                except (OSError, ValueError) as e:
                    raise CredError(f"--merge {args.merge}: not a readable JSON file ({e.__class__.__name__})") from None
            results = run_scaling(num_weights=args.weights, repeats=1 if args.quick else 2, progress=progress,
                                  max_learned_s=args.max_learned_s,
                                  sides=GRID_SIDES if "gridworld" in args.domains else (),
                                  radii=STREET_RADII_M if "street" in args.domains else ())
            for d in args.domains:
                results.setdefault("measured", {})[d] = (f"{time.strftime('%Y-%m-%d')}, cred bench --scaling "
                                                         f"--domains {' '.join(args.domains)}")
            if previous is not None:
                results = merge_scaling(results, previous, keep=[d for d in ("gridworld", "street")
                                                                  if d not in args.domains])
            fig = Path(args.figure)
            fig.parent.mkdir(parents=True, exist_ok=True)
            scaling_figure(results, fig)
            results["figure"] = str(fig)
        elif args.query_types:
            from credtorch.study.acquisition_bench import query_type_benchmarks

            results = query_type_benchmarks(quick=args.quick, updates_only=args.updates_only)
        elif args.meta_policy_rl:
            from credtorch.study.mo_policy_bench import bench_rows

            results = {"meta_policy_rl": bench_rows(quick=args.quick)}
        elif args.mo_front:
            from credtorch.study.mo_front_bench import front_table, front_table_markdown, serving_costs

            if args.baselines is not None and not Path(args.baselines).is_file():
                raise CredError(f"--baselines {args.baselines}: no such file")
            table = front_table(args.baselines)
            if not args.json:
                print(front_table_markdown(table), end="")
            results = {"mo_front": {r["method"]: {k: v for k, v in r.items() if k != "method"}
                                    for r in table["rows"]},
                       "serving_20_weights": serving_costs()}
        else:
            results = run_benchmarks(quick=args.quick, skip_queries=args.core_only, progress=progress)
    finally:
        if "bar" in state:
            state["bar"].close()
    if args.json:
        _print_json(results, indent=2)
    else:
        def show(prefix: str, vals: dict) -> None:
            for k, v in vals.items():
                if isinstance(v, dict):
                    show(f"{prefix}.{k}", v)
                else:
                    print(f"{prefix}.{k}: {v:.6g}" if isinstance(v, float) else f"{prefix}.{k}: {v}")

        for group, vals in results.items():
            show(group, vals)
    return 0


def cmd_compare_queries(args) -> int:
    from credtorch.planning.horizon import parse_horizon
    from credtorch.study.compare import (check_arguments, check_distinct_seeds, compare_queries, markdown_table,
                                   pool_seeds)
    from credtorch.study.experiment import parse_methods
    from credtorch.queries.methods import METHODS

    kwargs = {"methods": parse_methods(args.methods)} if args.methods else {}
    for s in check_distinct_seeds(args.seed):  # every seed's arguments checked before the first (long) run
        check_arguments(args.domain, args.answers, args.users, s, kwargs.get("methods", METHODS))
    horizon = parse_horizon(args.horizon)
    result = pool_seeds([compare_queries(args.domain, args.answers, args.users, s, model=args.model,
                                         horizon=horizon.rule, **kwargs) for s in args.seed])
    if args.json:
        _print_json(result, indent=1)
    else:
        print(markdown_table(result), end="")
    return 0


def _planner_argument(p, text: str = "plans the query generators' routes (counterfactual rollouts, the "
                                     "mean-belief policy): exact value iteration (default), the shipped "
                                     "meta-policy (learned), the meta-policy checked by exact planning "
                                     "(checked), or exact shortest paths by Dijkstra (dijkstra, route-cost "
                                     "model only; faster than value iteration on big maps); the metrics "
                                     "always plan exactly") -> None:
    from credtorch.learned.registry import PLANNERS

    p.add_argument("--planner", choices=PLANNERS, default="exact", help=text)


def _equal_band_argument(p) -> None:
    p.add_argument("--equal-band", type=float, default=0.0, metavar="DELTA",
                   help="simulated users also answer 'about equal' (Biyik et al. 2019) when the reward "
                        "difference is within about DELTA; the belief uses the same model (default 0: strict "
                        "answers, the paper's)")


def _design_space_argument(p) -> None:
    from credtorch.queries.methods import DESIGN_SPACES

    p.add_argument("--design-space", default="", metavar="NAME",
                   help="where MBP+ED and CRED design environments: " + ", ".join(
                       f"{n} ({d})" for n, d in DESIGN_SPACES.items()) + " (default: the domain's first; the "
                       "other methods design nothing and ignore it)")


def horizon_argument(p) -> None:
    """``--horizon RULE``: the trajectory horizon of every method (:mod:`credtorch.planning.horizon`)."""
    from credtorch.planning.horizon import DEFAULT_HORIZON

    p.add_argument("--horizon", default=DEFAULT_HORIZON, metavar="RULE",
                   help="the most moves of any trajectory shown, the same for every method: 2e (default: twice "
                        "the goal eccentricity, the paper's fixed horizon), shortest (the map's fewest-move "
                        "count), S-1 (states minus one, the planner's own bound), or a number of moves")


def candidates_argument(p) -> None:
    p.add_argument("--candidates", type=int, default=0, metavar="N",
                   help="every method scores N candidate trajectories per query: RR's pool of random walks, "
                        "MBP's rollouts, CR's counterfactual weights (also inside MBP+ED and CRED); default: each "
                        "method's own (RR 100, MBP 20, CR 20)")


def diversity_argument(p) -> None:
    p.add_argument("--diversity", choices=("cosine", "routes"), default="cosine",
                   help="how CR and CRED pick their counterfactual weights among those drawn: cosine (the "
                        "paper's, default) or routes (one weight per distinct optimal route first)")


def acquisition_argument(p) -> None:
    from credtorch.queries.acquisition import ACQUISITIONS

    p.add_argument("--acquisition", default="mutual_information", metavar="NAME",
                   help="how each query's pair is chosen among a method's candidates: "
                        + ", ".join(ACQUISITIONS) + " (default mutual_information, the paper's; "
                        "environment design still ranks environments by mutual information)")


def sampler_argument(p, default: str | None = "am") -> None:
    from credtorch.belief import SAMPLERS

    p.add_argument("--sampler", default=default, metavar="NAME",
                   help="how the belief is sampled after each answer: " + ", ".join(SAMPLERS) + " (am: adaptive "
                        "Metropolis over every answer, the default; smc: sequential Monte Carlo, which reweights "
                        "5,000 particles by the new answer alone: much faster with demonstrations)")


def query_type_arguments(p) -> None:
    from credtorch.core.types import MAX_QUERY_OPTIONS, QUERY_TYPES

    p.add_argument("--query-type", default="pair", metavar="TYPE",
                   help="what each query asks: " + ", ".join(QUERY_TYPES) + " (default pair, the paper's: A or "
                        "B?; choice: which of K routes is best; ranking: order K routes, best first)")
    p.add_argument("--k", type=int, metavar="K",
                   help=f"the routes each query shows: 2 for a pair, 2..{MAX_QUERY_OPTIONS} for a choice or a "
                        "ranking (default 2 for a pair, 3 for those): the best K-subset of the method's candidate "
                        "routes")


def batch_arguments(p) -> None:
    from credtorch.queries.batch import BATCH_METHODS

    p.add_argument("--batch", type=int, default=1, metavar="B",
                   help="questions asked per round, all answered before one belief update (Biyik and Sadigh "
                        "2018); --iterations counts rounds (default 1: one question per round, the paper's)")
    p.add_argument("--batch-method", default="greedy", metavar="NAME",
                   help="how a round's questions are chosen among the candidates: " + ", ".join(BATCH_METHODS)
                        + " (default greedy: the B best; docs/queries.md)")


def _model_argument(p) -> None:
    from credtorch.envs.mdp import MODELS

    p.add_argument("--model", choices=tuple(MODELS), default="route-cost",
                   help="the planning model (default route-cost: every move costs (1.05 |f|), so routes never "
                        "revisit a state; 'undiscounted': no move cost, routes may loop until the horizon)")


def named_command(argv: Sequence[str]) -> str:
    """The subcommand ``argv`` names (its first word that is one, ``--threads``' value skipped), ``""`` when
    none is named (``cred --help``, ``cred --version``, a mistyped command)."""
    names = {*_BUILT_IN, *(name for _, name, _ in COMMAND_MODULES.values())}
    skip = False
    for tok in argv:
        if skip:
            skip = False
        elif tok == "--threads":
            skip = True
        elif not tok.startswith("-"):
            return tok if tok in names else ""
    return ""


#: The subcommands defined here (the others: :data:`COMMAND_MODULES`).
_BUILT_IN = ("plan", "maps", "run", "evaluate", "experiment", "report", "bench", "compare-queries")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``cred`` parser. ``command``: build that subcommand's options only (the others are listed with
    their help: ``cred --help`` with ``""`` imports nothing that plans, torch included); ``None``: all."""

    def want(name: str) -> bool:
        return command is None or command == name

    p = _Parser(prog="cred", description="CRED: active preference learning with counterfactual reasoning "
                                         "and environment design.")
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: these small tensor operations run fastest on one)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    map_help = "a bundled map's name (cred maps list) or a map file (.json grid, .graphml street)"
    s = sub.add_parser("plan", help="the optimal route for given weights")
    if want("plan"):
        s.add_argument("--map", required=True, help=map_help)
        given = s.add_mutually_exclusive_group(required=True)
        given.add_argument("--weights", help="comma-separated weights, one per feature, norm <= 1")
        given.add_argument("--reward", help="a learned reward: a run or session folder (cred run, cred ask) or a "
                                            "file written by cred export; plans with its mean weights")
        s.add_argument("--start", help="start state: 'row,col' on a grid, a node id on a street map")
        s.add_argument("--goal", help="goal state, as --start")
        s.add_argument("--json", action="store_true", help="print one JSON object")
        _model_argument(s)
        _planner_argument(s, "the planner (default exact value iteration; learned: the shipped meta-policy, "
                             "and the JSON's planner_check gives its gap to the exact optimum; checked: the "
                             "meta-policy checked and corrected by exact planning; dijkstra: exact shortest "
                             "paths, route-cost model only)")
        s.set_defaults(func=cmd_plan, model=None)  # model None: the learned reward's model, else route-cost

    m = sub.add_parser("maps", help="bundled maps")
    msub = m.add_subparsers(dest="maps_command", required=True, parser_class=_Parser)
    ml = msub.add_parser("list", help="list the bundled maps and the registered domains' maps",
                         description="The bundled maps, then the maps of the registered domains (the mo: "
                                     "environments that compile, domains registered by entry points): name, "
                                     "domain, role and source. Roles: training map (the domain's default "
                                     "training map), test map (a default test map of cred run and cred "
                                     "experiment), extra test map (not a default: name it with --test-map). A "
                                     "map that serves several domains is listed once per domain.")
    if want("maps"):
        ml.set_defaults(func=cmd_maps_list)
    ms = msub.add_parser("show", help="draw a map, with the optimal route when weights are given")
    if want("maps"):
        ms.add_argument("map", help=map_help)
        ms.add_argument("--weights", help="comma-separated weights: draw the optimal route")
        ms.add_argument("--start")
        ms.add_argument("--goal")
        ms.add_argument("--out", required=True, help="picture file (.png, .pdf, .svg)")
        ms.set_defaults(func=cmd_maps_show)

    r = sub.add_parser("run", help="one simulated user's active preference learning run")
    if want("run"):
        r.add_argument("--map", required=True, help="training map: " + map_help)
        r.add_argument("--method", required=True, help="rr, mbp, mbp-ed, cr or cred")
        r.add_argument("--true-weights", required=True, help="the simulated user's weights, norm <= 1")
        r.add_argument("--iterations", type=int, default=30)
        r.add_argument("--seed", type=int, default=0, help="seed of the answers and the queries (>= 0; default 0)")
        r.add_argument("--out", required=True, help="folder for run.json and belief_samples.npy (made with its "
                                                    "parents; a folder that already holds a run needs --force)")
        r.add_argument("--force", action="store_true", help="overwrite the run already in --out")
        r.add_argument("--test-map", action="append", help="a map to evaluate on (repeatable; default: the "
                                                           "domain's bundled test maps)")
        r.add_argument("--quiet", action="store_true")
        _model_argument(r)
        _planner_argument(r)
        _equal_band_argument(r)
        _design_space_argument(r)
        horizon_argument(r)
        diversity_argument(r)
        acquisition_argument(r)
        sampler_argument(r)
        batch_arguments(r)
        query_type_arguments(r)
        r.add_argument("--demonstrations", metavar="FILE",
                       help="routes that start the belief before the first query, each as a demonstration: a JSON "
                            "list of routes, each its list of states ([row, col] on a grid, node ids on a street "
                            "map; or an object with \"states\", as cred plan --json prints)")
        r.set_defaults(func=cmd_run)

    e = sub.add_parser("evaluate", help="the metrics of a run's final belief on maps")
    if want("evaluate"):
        e.add_argument("--run", required=True, help="a folder written by cred run, or a person's session "
                                                    "(cred ask: no true weights, so the learned reward's routes "
                                                    "instead of the metrics)")
        e.add_argument("--map", required=True, action="append", help=map_help + " (repeatable)")
        e.add_argument("--samples", type=int, default=100, help="belief samples per metric (>= 1; default 100)")
        e.add_argument("--pictures", metavar="DIR", help="also draw the learned reward's route on each map: "
                                                         "DIR/<map>_learned_route.png")
        e.add_argument("--json", action="store_true")
        e.set_defaults(func=cmd_evaluate)

    x = sub.add_parser("experiment", help="the paper's experiment: every method for every user")
    if want("experiment"):
        from credtorch.envs.registry import DomainChoices

        x.add_argument("--domain", required=True, metavar="DOMAIN",
                       choices=DomainChoices(("gridworld", "street", "both")),
                       help="gridworld, street, both, or a registered domain (mo:deep-sea-treasure-v0, "
                            "mo:fruit-tree-v0, a domain of credtorch.envs.registry)")
        x.add_argument("--users", type=int, help="ground-truth users (default 10; --quick 3)")
        x.add_argument("--iterations", type=int, help="queries per run (default 30; --quick 10)")
        x.add_argument("--methods", nargs="+", help="a subset of rr mbp mbp-ed cr cred")
        x.add_argument("--seed", type=int, help="seed of the users and the runs (default 0)")
        x.add_argument("--seeds", type=int, nargs="+", metavar="S",
                       help="several seeds: each in OUT[/DOMAIN]/seed<S>/, pooled in OUT[/DOMAIN]/")
        x.add_argument("--workers", type=int, help="processes, or the local Ray cluster's CPUs (default: one per "
                                                  "core)")
        x.add_argument("--backend", choices=("process", "ray"), default="process",
                       help="where runs execute: a process pool here (default) or Ray")
        x.add_argument("--ray-address", metavar="ADDR",
                       help="join this Ray cluster (default: start a local one); with --backend ray")
        _model_argument(x)
        _planner_argument(x)
        _equal_band_argument(x)
        _design_space_argument(x)
        horizon_argument(x)
        candidates_argument(x)
        diversity_argument(x)
        acquisition_argument(x)
        sampler_argument(x)
        x.add_argument("--user-demonstrations", type=int, default=0, metavar="N",
                       help="demonstrations each simulated user shows before the first query, drawn from their own "
                            "Boltzmann demonstration distribution on the training map (default 0; --sampler smc "
                            "makes the later updates fast)")
        batch_arguments(x)
        query_type_arguments(x)
        x.add_argument("--quick", action="store_true", help="3 users, 10 iterations: a few minutes")
        x.add_argument("--out", required=True, help="results folder; each finished run is kept in "
                                                    "OUT[/DOMAIN][/seed<S>]/runs/, and the same command again "
                                                    "skips the runs found there")
        x.add_argument("--quiet", action="store_true")
        x.add_argument("--box-iterations", type=int, nargs="+", metavar="IT",
                       help="iterations of the box plots (default: every 5th and the last)")
        x.set_defaults(func=cmd_experiment)

    rp = sub.add_parser("report", help="figures, Table I and the hypothesis report from results.json files "
                                       "(several are merged: methods run separately are joined, different "
                                       "seeds are pooled as replicates)")
    if want("report"):
        rp.add_argument("--results", required=True, nargs="+", help="results.json files of one domain (or "
                                                                    "results.json.gz)")
        rp.add_argument("--out", required=True)
        rp.add_argument("--box-iterations", type=int, nargs="+", metavar="IT",
                        help="iterations of the box plots (default: every 5th and the last)")
        rp.set_defaults(func=cmd_report)

    b = sub.add_parser("bench", help="speed benchmarks (numbers printed)")
    if want("bench"):
        b.add_argument("--json", action="store_true")
        b.add_argument("--quick", action="store_true", help="fewer repetitions")
        b.add_argument("--core-only", action="store_true",
                       help="only planning, MCMC and information gain (not the query generators)")
        b.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
        b.add_argument("--scaling", action="store_true",
                       help="time against map size: exact, learned and checked planners on grids of side 15-256 and "
                            "street graphs of about 150-5,700 nodes (credtorch/study/bench_scaling.py)")
        b.add_argument("--query-types", action="store_true",
                       help="time belief updates (adaptive Metropolis, SMC) and the best-query search of every query "
                            "type and acquisition at APReL's size (credtorch.study.acquisition_bench.py)")
        b.add_argument("--updates-only", action="store_true",
                       help="with --query-types: the belief updates only (adaptive Metropolis, SMC, APReL's "
                            "Metropolis-Hastings), not the best-query search")
        b.add_argument("--meta-policy-rl", action="store_true",
                       help="on mo:minecart-deterministic-v0: the meta-policy's seconds to serve 20 counterfactual "
                            "weights against per-weight RL training's seconds per 1,000 steps "
                            "(credtorch/study/mo_policy_bench.py)")
        b.add_argument("--mo-front", action="store_true",
                       help="on mo:minecart-deterministic-v0: the meta-policy, search, random episodes and (with "
                            "--baselines) morl-baselines on the same 100 random weights against the front, and the "
                            "seconds to serve 20 weights (credtorch/study/mo_front_bench.py)")
        b.add_argument("--baselines", metavar="JSON",
                       help="--mo-front: evaluate/mo_reference_baselines.py's output (e.g. "
                            "results/mo/minecart-deterministic-v0/baselines.json)")
        b.add_argument("--weights", type=int, default=100, help="--scaling: weight vectors per map (default 100)")
        b.add_argument("--max-learned-s", type=float, default=120.0, metavar="S",
                       help="--scaling: after a learned call slower than S seconds, a domain's larger maps get exact "
                            "times only (default 120)")
        b.add_argument("--domains", nargs="+", choices=("gridworld", "street"), default=["gridworld", "street"],
                       help="--scaling: the domains to measure (default both)")
        b.add_argument("--merge", metavar="JSON",
                       help="--scaling: a previous --scaling --json output whose rows of the domains not measured now "
                            "are kept (e.g. results/meta_policy/scaling.json)")
        b.add_argument("--figure", default="scaling.png",
                       help="--scaling: where the log-log figure goes (default scaling.png in the current folder; "
                            "the committed one is results/meta_policy/scaling.png)")
        b.set_defaults(func=cmd_bench)

    cq = sub.add_parser("compare-queries", help="every method's query scored on the same beliefs (beliefs "
                                                "after k answered random queries): information gain, seconds, "
                                                "CRED vs each baseline paired over users")
    if want("compare-queries"):
        cq.add_argument("--domain", required=True, choices=("gridworld", "street"))
        cq.add_argument("--answers", type=int, nargs="+", default=[3, 10], metavar="K",
                        help="answers before the comparison (default 3 10; one answer stream per user)")
        cq.add_argument("--users", type=int, default=5, help="ground-truth users, 1..10 (default 5)")
        cq.add_argument("--seed", type=int, nargs="+", default=[0], metavar="S",
                        help="seed of the users, answers and queries (default 0); several seeds pool their users "
                             "(--users per seed) into one comparison")
        cq.add_argument("--methods", nargs="+", help="a subset of rr mbp mbp-ed cr cred (default all)")
        cq.add_argument("--json", action="store_true", help="print the JSON result instead of a markdown table")
        _model_argument(cq)
        horizon_argument(cq)
        cq.set_defaults(func=cmd_compare_queries)
    groups = {"cred": sub, "maps": msub, "help": {name: text for _, name, text in COMMAND_MODULES.values()}}
    for module, (group, name, text) in COMMAND_MODULES.items():
        if want("maps" if group == "maps" else name):
            import importlib

            importlib.import_module(module).register(groups)
        else:
            groups[group].add_parser(name, help=text)
    return p


#: Modules that add their own subcommands, with the group, name and one-line help of each (the help is
#: here, so that ``cred --help`` lists them without importing them): each defines ``register(groups)``,
#: where ``groups["cred"]`` are the top-level subparsers, ``groups["maps"]`` those of ``cred maps`` and
#: ``groups["help"][name]`` the help; it adds parsers (their class is :class:`_Parser`) whose ``func``
#: default runs the command and returns the exit status.
COMMAND_MODULES: dict[str, tuple[str, str, str]] = {
    "credtorch.apps.ask": ("cred", "ask", "answer preference queries yourself in this terminal (a session that "
                                          "survives a crash)"),
    "credtorch.apps.serve": ("cred", "serve", "answer preference queries yourself in a local web page (the "
                                              "session of cred ask)"),
    "credtorch.apps.maps_build": ("maps", "build", "a street map from OSM data (.pbf, OSM XML or GraphML), "
                                                   "with elevation from a GeoTIFF"),
    "credtorch.apps.reward": ("cred", "export", "write a run's learned reward (feature names, mean, covariance, "
                                                "quantiles, samples) for downstream planners: a JSON file and an "
                                                ".npz beside it, no pickles"),
}


#: Options whose values often start with '-' (negative weights, a grid cell or coordinates off the map's
#: corner): ``--weights -0.5,0.2`` is read as ``--weights=-0.5,0.2`` and ``--start -1,0`` as
#: ``--start=-1,0`` instead of argparse's "expected one argument" (argparse takes only plain numbers such as
#: ``-1`` for values, not ``-1,0``).
NEGATIVE_VALUE_OPTIONS = ("--weights", "--true-weights", "--center", "--start", "--goal")


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    it = iter(argv)
    for tok in it:
        if tok in NEGATIVE_VALUE_OPTIONS:
            nxt = next(it, None)
            out.append(tok if nxt is None else f"{tok}={nxt}")
        else:
            out.append(tok)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = _join_negative_values(sys.argv[1:] if argv is None else list(argv))
    args = build_parser(named_command(argv)).parse_args(argv)
    if args.threads < 1:
        sys.stderr.write("cred: error: --threads must be at least 1\n")
        return 2
    import torch  # after parsing: cred --help and --version never import it

    torch.set_num_threads(args.threads)
    from credtorch.study.allocator import keep_freed_memory

    keep_freed_memory()  # fewer page faults in the planners' big tables (credtorch/study/allocator.py)
    try:
        return int(args.func(args) or 0)
    except CredError as e:
        sys.stderr.write(f"cred: error: {e}\n")
        return 2
    except BrokenPipeError:  # output piped into a command that stopped reading (head)
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        sys.stderr.write("cred: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
