"""``cred plan``, ``cred maps list`` and ``cred maps show``: routes for given weights, and the maps."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from credtorch.apps.output import _print_json
from credtorch.errors import CredError

if TYPE_CHECKING:
    import torch


def parse_weights(text: str) -> torch.Tensor:
    import torch  # lazy: keeps 'cred --help' fast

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
    from credtorch.envs import load_environment  # lazy: keeps 'cred --help' from importing torch
    from credtorch.envs.gridworld import GridWorld  # lazy: keeps 'cred --help' from importing torch
    from credtorch.queries.methods import planning_model_for  # lazy: keeps 'cred --help' from importing torch

    env = load_environment(map_arg)
    mdp = env.to_mdp()
    # planning_model_for: native for an environment's own reward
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
    from credtorch.study.run_folder import optimal_route  # lazy: keeps 'cred --help' from importing torch

    return optimal_route(mdp, weights)


def format_learned_weights(learned: dict, true_weights: Sequence[float] | None = None) -> str:
    """Lines for :func:`credtorch.study.run_folder.learned_weights`: per feature, the belief mean ± its standard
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
    """Lines describing :func:`credtorch.study.run_folder.route_summary`: moves, ends, named features."""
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
    import torch  # lazy: keeps 'cred --help' fast
    from credtorch.planning.base import route_returns  # lazy: keeps 'cred --help' from importing torch
    from credtorch.planning import ValueIteration, rollout  # lazy: keeps 'cred --help' from importing torch
    from credtorch.core.users import check_weights  # lazy: keeps 'cred --help' from importing torch

    reward_model = None
    if args.reward is not None:
        from credtorch.apps.reward import load_reward  # lazy: keeps 'cred --help' from importing torch

        reward_model = load_reward(args.reward)
    model_name = args.model or (reward_model.model if reward_model is not None else "route-cost")
    env, mdp = _load(args.map, args.start, args.goal, model_name)
    w = (reward_model.weights_for(mdp) if reward_model is not None else
         check_weights(parse_weights(args.weights), mdp.feature_dim))
    domain = mdp.meta.get("domain", "gridworld")
    if args.planner == "exact":
        planner = ValueIteration(torch.float64)
    else:
        from credtorch.learned.registry import make_planner  # lazy: keeps 'cred --help' from importing torch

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
    from credtorch.study.run_folder import route_summary  # lazy: keeps 'cred --help' from importing torch

    first, *rest = _route_text(route_summary(mdp, traj))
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
    from credtorch.queries.methods import (DEFAULT_TEST_MAPS,
                                           DEFAULT_TRAIN_MAP)  # lazy: keeps 'cred --help' from importing torch

    if DEFAULT_TRAIN_MAP.get(m.domain) == m.name:
        return MAP_ROLES[0]
    if m.name in DEFAULT_TEST_MAPS.get(m.domain, ()):
        return MAP_ROLES[1]
    return MAP_ROLES[2] if m.role == "test" else m.role


def cmd_maps_list(args) -> int:
    from credtorch.envs.maps import BUNDLED  # lazy: keeps 'cred --help' from importing torch
    from credtorch.envs.registry import map_rows  # lazy: keeps 'cred --help' from importing torch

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
    from credtorch.apps.viz import map_figure, route_label, save_figure  # lazy: keeps 'cred --help' from importing torch

    routes, labels = [], []
    if args.weights is not None:
        w, traj = _optimal_route(mdp, parse_weights(args.weights))
        routes.append(traj.states)
        labels.append(route_label("optimal route", mdp, w, traj))
    save_figure(map_figure(env, mdp, routes, labels), out)
    print(f"wrote {out}")
    return 0
