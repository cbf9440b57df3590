"""How informative can counterfactual queries on a 15 x 15 GridWorld map be? An exact screen of design spaces.

    python -m evaluate.design --part screen            # results/design/screen/grid_screen.{json,md}
    python -m evaluate.design --part screen --users 1 --maps 64 --out /tmp/gs

The screen and its spaces: :mod:`credtorch.study.grid_screen`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from credtorch.planning.horizon import DEFAULT_HORIZON
from credtorch.study.grid_screen import SPACES, screen

ROOT = Path(__file__).resolve().parents[2]


def merge(old: dict, new: dict) -> dict:
    """``new``'s spaces added to (or replacing) ``old``'s, when both screened the same users, maps and beliefs."""
    same = all(old.get(k) == new.get(k) for k in ("seed", "users", "maps", "answers", "rr", "horizon", "belief_horizon"))
    if not same:
        return new
    out = json.loads(json.dumps(old))
    for k in map(str, new["answers"]):
        for key in ("best", "best_size"):
            out[key][k].update(new[key][k])
    out["spaces"] = [s for s in SPACES if s in set(old["spaces"]) | set(new["spaces"])]
    return out


def markdown(res: dict) -> str:
    lines = [f"GridWorld: best exact CR gain over {res['maps']} random maps per space (users 0-{res['users'] - 1} "
             f"of seed {res['seed']}, beliefs after k random answers made with {res.get('belief_horizon', 'S-1')} "
             f"walks), against RR's query on the training map; trajectory horizon "
             f"{res.get('horizon', {}).get('rule', 'S-1')} ("
             + ", ".join(f"{v} moves on {m}" for m, v in res.get("horizon", {}).get("moves", {}).items())
             + "); per user, and the size |psi| of the best pair", "",
             "| answers | user | RR | " + " | ".join(res["spaces"]) + " |", "|---|---|---|" + "---|" * len(res["spaces"])]
    for k in map(str, res["answers"]):
        for u in range(res["users"]):
            lines.append(f"| {k} | {u} | {res['rr'][k][u]:.3f} | " + " | ".join(
                f"{res['best'][k][s][u]:.3f} ({res['best_size'][k][s][u]:.0f})" for s in res["spaces"]) + " |")
        lines.append(f"| {k} | mean | {np.mean(res['rr'][k]):.3f} | " + " | ".join(
            f"{np.mean(res['best'][k][s]):.3f}" for s in res["spaces"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--users", type=int, default=3)
    p.add_argument("--maps", type=int, default=1024)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--spaces", nargs="+", choices=SPACES, default=list(SPACES),
                   help="the spaces to screen; others already in the output folder's file are kept")
    p.add_argument("--horizon", default=DEFAULT_HORIZON,
                   help="trajectory horizon of every trajectory (credtorch.planning.horizon; default 2e)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design" / "screen")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    res = screen(a.users, a.maps, a.seed, spaces=tuple(a.spaces), horizon=a.horizon)
    old = a.out / "grid_screen.json"
    if old.exists():
        res = merge(json.loads(old.read_text()), res)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "grid_screen.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "grid_screen.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
