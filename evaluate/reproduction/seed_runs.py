"""Copy finished runs of some methods from an experiment's results.json into a new runs folder, so that a
rerun of ``cred experiment`` into that folder recomputes only the other methods (the resume logic skips a
run whose stored spec equals the planned one and whose recorded networks are the current ones).

    python -m evaluate.reproduction --part seed_runs results/route_cost/seed0/gridworld/results.json \\
        runs/redo/gridworld/runs --except cred

Used when one method's implementation changed and the others' did not (their runs are the same code's).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import torch

from credtorch.queries.methods import network_fingerprints
from credtorch.safeio import write_atomic
from credtorch.study.experiment import ExperimentSpec, plan_runs, run_file


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path)
    p.add_argument("runs_dir", type=Path)
    p.add_argument("--except", dest="skip", nargs="+", default=["cred"])
    a = p.parse_args(argv)
    # one thread, as the CLI runs (the ground-truth users no longer depend on it, the rest of a plan may)
    torch.set_num_threads(1)
    from credtorch.study.pooling import read_results

    res = read_results(a.results)
    # per-iteration seconds are kept beside results.json, one list per run in the same order
    seconds = json.loads((a.results.parent / "timings.json").read_text())["seconds_per_iteration"]
    # the experiment's own run specs (what its resume logic compares), from the stored config
    spec = ExperimentSpec.from_config(res["config"])
    runs = {(r.user, r.method): r for r in plan_runs(spec.resolved())[1]}
    a.runs_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for r, secs in zip(res["runs"], seconds):
        if r["method"] in a.skip:
            continue
        run = runs[(r["user"], r["method"])]
        if list(run.true_weights) != r["true_weights"]:
            raise SystemExit(f"{a.results}: user {r['user']}'s weights differ from the experiment's plan")
        log = [{**rec, "seconds": t} for rec, t in zip(r["log"], secs)]
        # the networks it was made with: as results.json recorded them, else (results made before they
        # were recorded) the current ones: copying a run is the caller's word that its method's code and
        # networks did not change since (``--except`` the methods whose did)
        networks = r.get("networks", network_fingerprints(run.method, res["domain"], run.planner,
                                                                run.design_space))
        write_atomic(run_file(a.runs_dir, run), json.dumps({"spec": asdict(run), "domain": res["domain"], "log": log,
                                                            "networks": networks}))
        n += 1
    print(f"{n} runs written to {a.runs_dir}")


if __name__ == "__main__":
    main()
