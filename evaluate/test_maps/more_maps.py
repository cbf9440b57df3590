"""Table I on more test maps, from an experiment's stored final beliefs.

    python -m evaluate.test_maps --part more_maps --results results/fair/gridworld/results.json --maps mill_creek \\
        --out results/test_maps/gridworld.md

Each run of ``cred experiment`` keeps the belief samples its last metrics were computed on
(``final_samples``, the ``metric_samples`` evenly strided samples of the final belief). This script scores
them on the given maps with the same function the loop uses (:func:`credtorch.core.loop.evaluate_belief`, exact
float64 planning under the run's planning model), so a map added after the runs gets the numbers it would
have had in them. It adds those metrics to each run's final log record and writes, per map (the run's own
test maps and the added ones) and for all of them together, Table I (:func:`credtorch.study.report.results_table`:
mean over users with 95 % bootstrap intervals, CRED against each baseline paired by user, Holm).
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import torch


def with_maps(results: dict, maps: list[str]) -> dict:
    """A copy of ``results`` whose runs' final records also hold the metrics on ``maps``."""
    from credtorch.belief.belief import Belief
    from credtorch.envs.maps import load_environment
    from credtorch.core.loop import evaluate_belief

    out = copy.deepcopy(results)
    model = (out.get("config") or {}).get("model", "route-cost")
    mdps = {}
    for name in maps:
        mdp = load_environment(name).to_mdp().with_model(model)
        mdps[mdp.name] = mdp
    for run in out["runs"]:
        if "final_samples" not in run:
            raise SystemExit(f"run of {run['method']} user {run['user']} has no final_samples (made before runs "
                             "kept them): rerun the experiment")
        samples = torch.tensor(run["final_samples"], dtype=torch.float64)
        belief = Belief(samples, torch.zeros(0, samples.shape[1], dtype=torch.float64), torch.zeros(0))
        true_w = torch.tensor(run["true_weights"], dtype=torch.float64)
        last = run["log"][-1]
        last.setdefault("metrics", {}).update(evaluate_belief(belief, true_w, mdps, samples.shape[0]))
    return out


def main(argv: list[str] | None = None) -> int:
    from credtorch.study import report
    from credtorch.study.pooling import read_results

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, required=True)
    p.add_argument("--maps", nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    res = read_results(args.results)
    scored = with_maps(res, args.maps)
    every = list(res["test_maps"]) + [m for m in args.maps if m not in res["test_maps"]]
    parts = [f"# Table I per test map ({report.domain_name(res)})", "",
             f"The runs of `{args.results}` scored on their own test maps ({', '.join(res['test_maps'])}) and, "
             f"from their final belief samples, on {', '.join(m for m in args.maps if m not in res['test_maps'])} "
             "(`python -m evaluate.test_maps --part more_maps`).", ""]
    for maps in [[m] for m in every] + [every]:
        parts += [f"## {', '.join(maps)}", "", report.results_table(scored, maps=maps).rstrip(), ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(parts) + "\n")
    (args.out.with_suffix(".json")).write_text(json.dumps(
        {"maps": every, "final_metrics": [{"method": r["method"], "user": r["user"], "seed": r.get("seed"),
                                           "metrics": r["log"][-1]["metrics"]} for r in scored["runs"]]}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
