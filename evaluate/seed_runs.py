"""Copy finished runs of some methods from an experiment's results.json into a new runs folder, so that a
rerun of ``cred experiment`` into that folder recomputes only the other methods (the resume logic skips a
run whose stored spec equals the planned one).

    python evaluate/seed_runs.py results/route_cost/seed0/gridworld/results.json \\
        results/cred_surrogate/gridworld/runs --except cred

Used when one method's implementation changed and the others' did not (their runs are the same code's).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from credtorch.experiment import SPEC_DEFAULTS, run_file, write_atomic

SPEC_KEYS = ("train_map", "iterations", "seed", "test_maps", "metric_samples", "model", "planner", "equal_band")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path)
    p.add_argument("runs_dir", type=Path)
    p.add_argument("--except", dest="skip", nargs="+", default=["cred"])
    a = p.parse_args(argv)
    res = json.loads(a.results.read_text())
    # per-iteration seconds are kept beside results.json, one list per run in the same order
    seconds = json.loads((a.results.parent / "timings.json").read_text())["seconds_per_iteration"]
    cfg = res["config"]
    a.runs_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for r, secs in zip(res["runs"], seconds):
        if r["method"] in a.skip:
            continue
        spec = {"method": r["method"], "true_weights": r["true_weights"], "user": r["user"],
                **{k: cfg.get(k, SPEC_DEFAULTS.get(k)) for k in SPEC_KEYS}}

        class _R:  # run_file needs .user and .method
            user, method = r["user"], r["method"]

        write_atomic(run_file(a.runs_dir, _R), json.dumps({"spec": spec, "domain": res["domain"],
                                                      "log": [{**rec, "seconds": t} for rec, t in zip(r["log"], secs)]}))
        n += 1
    print(f"{n} runs written to {a.runs_dir}")


if __name__ == "__main__":
    main()
