"""The ``cred`` command: its parser and its entry point. The commands themselves are by group in
:mod:`credtorch.apps.plan_commands` (``plan``, ``maps list``, ``maps show``), :mod:`credtorch.apps.run_commands`
(``run``, ``evaluate``, ``experiment``, ``report``, ``bench``, ``compare-queries``) and the modules of
:data:`COMMAND_MODULES`; with :mod:`credtorch.apps.output` they are the only places that print and write
files.

Errors a user can cause are :class:`~credtorch.errors.CredError`: one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys
from typing import Sequence

from credtorch.apps.options import (MAP_HELP, acquisition_argument, batch_arguments, candidates_argument,
                                    demonstrations_argument, design_space_argument, diversity_argument,
                                    equal_band_argument, horizon_argument, iterations_argument, map_argument,
                                    method_argument, model_argument, planner_argument, query_type_arguments,
                                    sampler_argument, seed_argument, test_map_argument, true_weights_argument,
                                    user_demonstrations_argument)
from credtorch.apps.plan_commands import cmd_maps_list, cmd_maps_show, cmd_plan
from credtorch.apps.run_commands import (cmd_bench, cmd_compare_queries, cmd_evaluate, cmd_experiment, cmd_report,
                                         cmd_run)
from credtorch.errors import CredError
from credtorch.study.allocator import keep_freed_memory


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit status 2, and whose "invalid choice" (a mistyped
    subcommand, ``--domain grid``) suggests the closest choice (``difflib.get_close_matches``, cutoff 0.6)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {' '.join(message.split())}\n")
        raise SystemExit(2)

    def _check_value(self, action, value):  # argparse's hook for choices (subcommands included)
        if action.choices is not None and value not in action.choices:
            names = [str(c) for c in action.choices]
            close = difflib.get_close_matches(str(value), names, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise argparse.ArgumentError(action, f"invalid choice: {value!r}{hint} (choose from "
                                                 f"{', '.join(names)})")


def package_version() -> str:
    """credtorch's installed version (``importlib.metadata``), or ``"unknown"`` when it is not installed."""
    from importlib.metadata import PackageNotFoundError, version  # lazy: keeps 'cred --help' fast

    try:
        return version("credtorch")
    except PackageNotFoundError:
        return "unknown"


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

    map_help = MAP_HELP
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
        model_argument(s)
        planner_argument(s, "the planner (default exact value iteration; learned: the shipped meta-policy, "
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
        map_argument(r)
        method_argument(r)
        true_weights_argument(r)
        iterations_argument(r)
        seed_argument(r)
        r.add_argument("--out", required=True, help="folder for run.json and belief_samples.npy (made with its "
                                                    "parents; a folder that already holds a run needs --force)")
        r.add_argument("--force", action="store_true", help="overwrite the run already in --out")
        test_map_argument(r)
        r.add_argument("--quiet", action="store_true")
        model_argument(r)
        planner_argument(r)
        equal_band_argument(r)
        design_space_argument(r)
        horizon_argument(r)
        diversity_argument(r)
        acquisition_argument(r)
        sampler_argument(r)
        batch_arguments(r)
        query_type_arguments(r)
        demonstrations_argument(r)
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
        from credtorch.envs.registry import DomainChoices  # lazy: keeps 'cred --help' from importing torch

        x.add_argument("--domain", required=True, metavar="DOMAIN",
                       choices=DomainChoices(("gridworld", "street", "both")),
                       help="gridworld, street, both, or a registered domain (mo:deep-sea-treasure-v0, "
                            "mo:fruit-tree-v0, a domain of credtorch.envs.registry)")
        x.add_argument("--users", type=int, help="ground-truth users (default 10; --quick 3)")
        iterations_argument(x, None, "queries per run (default 30; --quick 10)")
        x.add_argument("--methods", nargs="+", help="a subset of rr mbp mbp-ed cr cred")
        seed_argument(x, None, "seed of the users and the runs (default 0)")
        x.add_argument("--seeds", type=int, nargs="+", metavar="S",
                       help="several seeds: each in OUT[/DOMAIN]/seed<S>/, pooled in OUT[/DOMAIN]/")
        x.add_argument("--workers", type=int, help="processes, or the local Ray cluster's CPUs (default: one per "
                                                  "core)")
        x.add_argument("--backend", choices=("process", "ray"), default="process",
                       help="where runs execute: a process pool here (default) or Ray")
        x.add_argument("--ray-address", metavar="ADDR",
                       help="join this Ray cluster (default: start a local one); with --backend ray")
        model_argument(x)
        planner_argument(x)
        equal_band_argument(x)
        design_space_argument(x)
        horizon_argument(x)
        candidates_argument(x)
        diversity_argument(x)
        acquisition_argument(x)
        sampler_argument(x)
        user_demonstrations_argument(x)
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
        b.add_argument("--mo-env", default="minecart-deterministic-v0", metavar="ID",
                       help="--mo-front: the continuous MO-Gymnasium environment (default minecart-deterministic-v0; "
                            "mo-mountaincar-v0: against its recorded per-weight search)")
        b.add_argument("--baselines", metavar="JSON",
                       help="--mo-front: the output of python -m evaluate.mo --part reference_baselines (e.g. "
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
        model_argument(cq)
        horizon_argument(cq)
        cq.set_defaults(func=cmd_compare_queries)
    groups = {"cred": sub, "maps": msub, "help": {name: text for _, name, text in COMMAND_MODULES.values()}}
    for module, (group, name, text) in COMMAND_MODULES.items():
        if want("maps" if group == "maps" else name):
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
