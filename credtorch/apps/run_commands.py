"""``cred run``, ``cred evaluate``, ``cred experiment``, ``cred report``, ``cred bench`` and ``cred
compare-queries``: simulated users' runs, the experiment, its report, the benchmarks."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from credtorch.apps.options import run_spec
from credtorch.apps.output import _check_out_dir, _out_dir, _print_json, _write_json
from credtorch.apps.plan_commands import _load, _optimal_route, _route_text, format_learned_weights
from credtorch.errors import CredError
from credtorch.limits import check_count
from credtorch.study.sweep import make_backend


def cmd_run(args) -> int:
    import numpy as np  # lazy: keeps 'cred --help' fast

    from credtorch.study.experiment import execute_run  # lazy: keeps 'cred --help' from importing torch

    spec = run_spec(args)  # every setting checked, one line per bad value
    env, mdp = _load(spec.train_map, model=spec.model)
    spec = spec.for_map(mdp)  # the domain's rules; the weights, test maps, horizon and demonstrations on the map
    out = _check_out_dir(args.out)
    if (out / "answers.jsonl").exists():  # a person's answers are never overwritten, not even with --force
        raise CredError(f"{out} holds a person's session (answers.jsonl): choose another --out")
    if (out / "run.json").exists() and not args.force:
        raise CredError(f"{out} already holds a run (run.json): choose another --out, or add --force to "
                        "overwrite it")
    out = _out_dir(args.out)
    batch = spec.batch
    state = {"config": spec.to_json(), "log": []}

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

    from credtorch.study.run_folder import learned_weights  # lazy: keeps 'cred --help' from importing torch

    result, belief = execute_run(spec, on_iteration=save, notify=lambda note: sys.stderr.write(f"cred run: {note}\n"))
    state.update(horizon=result["horizon"], budget=result["budget"])
    if "design" in result:
        state["design"] = result["design"]
    _write_json(out / "run.json", state)
    print(format_learned_weights(learned_weights(belief.samples, mdp.feature_names), list(spec.true_weights)))
    print(f"wrote {out / 'run.json'} and {out / 'belief_samples.npy'}")
    return 0


def cmd_evaluate(args) -> int:
    from credtorch.study.run_folder import evaluate_run  # lazy: keeps 'cred --help' from importing torch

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
    import torch  # lazy: keeps 'cred --help' fast
    from credtorch.apps.viz import map_figure, route_label, save_figure  # lazy: keeps 'cred --help' from importing torch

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
    from credtorch.study.experiment import (ExperimentSpec, parse_methods,
                                            run_experiments)  # lazy: keeps 'cred --help' from importing torch
    from credtorch.study.pooling import combine_results  # lazy: keeps 'cred --help' from importing torch

    methods = parse_methods(args.methods) if args.methods else None
    from credtorch.envs import registry  # lazy: keeps 'cred --help' from importing torch
    from credtorch.queries.methods import default_methods  # lazy: keeps 'cred --help' from importing torch

    if args.domain not in registry.RESERVED:  # a registered domain (mo:<env id>, ...)
        registry.require_domain(args.domain)
    users = args.users if args.users is not None else (QUICK["users"] if args.quick else 10)
    iterations = args.iterations if args.iterations is not None else (QUICK["iterations"] if args.quick else 30)
    if not 1 <= users <= 10:
        raise CredError("--users must lie in 1..10 (the ground truth has 10 users)")
    if args.seed is not None and args.seeds is not None:
        raise CredError("give --seed or --seeds, not both")
    seeds = args.seeds if args.seeds is not None else [0 if args.seed is None else args.seed]
    # every setting checked, one line per bad value (each seed by its experiment's spec, below)
    settings = run_spec(args, method=(methods or ("cr",))[0], iterations=iterations, seed=seeds[0])
    twice = [s for i, s in enumerate(seeds) if s in seeds[:i]]
    if twice:
        raise CredError(f"--seeds lists seed {twice[0]} more than once")
    if args.workers is not None:
        check_count("--workers", args.workers)
    make_backend(args.backend, args.workers, args.ray_address)  # Ray missing, a stray --ray-address: fail now
    if args.design_space and args.domain == "both":  # a space of one domain
        from credtorch.queries.methods import DESIGN_SPACES  # lazy: keeps 'cred --help' from importing torch

        if args.design_space not in DESIGN_SPACES:
            raise CredError(f"unknown design space {args.design_space!r} (choose from {', '.join(DESIGN_SPACES)})")
        raise CredError(f"--design-space {args.design_space} belongs to one domain: give --domain "
                        f"{DESIGN_SPACES[args.design_space]}")
    box = _box_iterations(args.box_iterations, iterations)
    domains = ("gridworld", "street") if args.domain == "both" else (args.domain,)
    out = _check_out_dir(args.out)
    specs, folders = [], []
    for domain in domains:
        dest = out / domain if len(domains) > 1 else out
        for seed in seeds:
            # resolved here, before anything is written: the domain's rules (methods, design space, model,
            # user demonstrations on a compiled map) and maps
            specs.append(ExperimentSpec.of(replace(settings, seed=seed), domain, users,
                                           methods or default_methods(domain)).resolved())
            folders.append(dest / f"seed{seed}" if args.seeds is not None else dest)
    _out_dir(args.out)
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
    from credtorch.study.pooling import combine_results, read_results  # lazy: keeps 'cred --help' from importing torch

    merged = combine_results([read_results(f) for f in args.results])
    from credtorch.study.report import final_iteration  # lazy: keeps 'cred --help' from importing torch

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
            from tqdm import tqdm  # lazy: keeps 'cred --help' fast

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
    import matplotlib.pyplot as plt  # lazy: keeps 'cred --help' fast

    from credtorch.study import report  # lazy: keeps 'cred --help' from importing torch

    figures = {"entropy.png": report.entropy_figure(results), "info_gain.png": report.info_gain_figure(results),
               "metrics_boxplots.png": report.metric_boxplots(results, box_iterations)}
    if hasattr(report, "learning_curve_figure"):
        figures["learning_curves.png"] = report.learning_curve_figure(results)
    for name, fig in figures.items():
        fig.savefig(dest / name, dpi=120, bbox_inches="tight")
        plt.close(fig)
    (dest / "table.md").write_text(report.table_one(results))
    (dest / "report.md").write_text(report.hypotheses_report(results))


def cmd_bench(args) -> int:
    from credtorch.study.bench import run_benchmarks  # lazy: keeps 'cred --help' from importing torch

    state: dict = {}

    def progress(step: str, done: int, total: int) -> None:  # on stderr: stdout keeps the numbers (--json)
        if args.quiet:
            return
        if "bar" not in state:
            from tqdm import tqdm  # lazy: keeps 'cred --help' fast

            state["bar"] = tqdm(total=total, desc="bench", unit="benchmark", file=sys.stderr,
                                postfix=step)
        bar = state["bar"]
        bar.set_postfix_str(step, refresh=False)
        bar.update(done - bar.n)

    if args.updates_only and not args.query_types:
        raise CredError("--updates-only goes with --query-types")
    if args.scaling:
        check_count("--weights", args.weights)
    if not args.max_learned_s > 0:
        raise CredError("--max-learned-s must be positive")
    try:
        if args.scaling:
            from credtorch.study.bench_scaling import (GRID_SIDES, STREET_RADII_M, merge_scaling, run_scaling,
                                                       scaling_figure)  # lazy: keeps 'cred --help' from importing torch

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
            from credtorch.study.acquisition_bench import query_type_benchmarks  # lazy: keeps 'cred --help' from importing torch

            results = query_type_benchmarks(quick=args.quick, updates_only=args.updates_only)
        elif args.meta_policy_rl:
            from credtorch.study.mo_policy_bench import bench_rows  # lazy: keeps 'cred --help' from importing torch

            results = {"meta_policy_rl": bench_rows(quick=args.quick)}
        elif args.mo_front:
            from credtorch.envs.mo_rollout import ROLLOUT_ENVS  # lazy: keeps 'cred --help' from importing torch
            from credtorch.study.mo_front_bench import (ENV_ID, front_table, front_table_markdown, reference_table,
                                                        serving_costs)  # lazy: keeps 'cred --help' from importing torch

            if args.mo_env not in ROLLOUT_ENVS:
                raise CredError(f"--mo-env {args.mo_env}: not a continuous MO domain (those are "
                                f"{', '.join(ROLLOUT_ENVS)})")
            if args.baselines is not None and not Path(args.baselines).is_file():
                raise CredError(f"--baselines {args.baselines}: no such file")
            if args.mo_env == ENV_ID:
                table = front_table(args.baselines)
                serving = serving_costs()
            else:
                table = reference_table(args.mo_env)
                serving = table["serving"]
            if not args.json:
                print(front_table_markdown(table), end="")
            results = {"mo_front": {r["method"]: {k: v for k, v in r.items() if k != "method"}
                                    for r in table["rows"]},
                       "serving_20_weights": serving}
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
    from credtorch.queries.methods import METHODS  # lazy: keeps 'cred --help' from importing torch
    from credtorch.study.compare import (check_arguments, check_distinct_seeds, compare_queries, markdown_table,
                                         pool_seeds)  # lazy: keeps 'cred --help' from importing torch
    from credtorch.study.experiment import parse_methods  # lazy: keeps 'cred --help' from importing torch

    kwargs = {"methods": parse_methods(args.methods)} if args.methods else {}
    for s in check_distinct_seeds(args.seed):  # every seed's arguments checked before the first (long) run
        check_arguments(args.domain, args.answers, args.users, s, kwargs.get("methods", METHODS))
    spec = run_spec(args, seed=args.seed[0])  # the model and the horizon, as every command checks them
    result = pool_seeds([compare_queries(args.domain, args.answers, args.users, s, model=spec.model,
                                         horizon=spec.trajectory_horizon, **kwargs) for s in args.seed])
    if args.json:
        _print_json(result, indent=1)
    else:
        print(markdown_table(result), end="")
    return 0
