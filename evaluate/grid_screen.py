"""How informative can counterfactual queries on a 15 x 15 GridWorld map be? An exact screen of design spaces.

    python evaluate/grid_screen.py                     # results/query_anatomy/grid_screen.{json,md}
    python evaluate/grid_screen.py --users 1 --maps 64 --out /tmp/gs

The screen and its spaces: :mod:`credtorch.study.grid_screen`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from credtorch.study.grid_screen import SPACES, screen

ROOT = Path(__file__).resolve().parents[1]
def merge(old: dict, new: dict) -> dict:
    """``new``'s spaces added to (or replacing) ``old``'s, when both screened the same users, maps and beliefs."""
    same = all(old.get(k) == new[k] for k in ("seed", "users", "maps", "answers", "rr"))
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
             f"of seed {res['seed']}, beliefs after k random answers), against RR's query on the training map; "
             "per user, and the size |psi| of the best pair", "",
             "| answers | user | RR | " + " | ".join(res["spaces"]) + " |", "|---|---|---|" + "---|" * len(res["spaces"])]
    for k in map(str, res["answers"]):
        for u in range(res["users"]):
            lines.append(f"| {k} | {u} | {res['rr'][k][u]:.3f} | " + " | ".join(
                f"{res['best'][k][s][u]:.3f} ({res['best_size'][k][s][u]:.0f})" for s in res["spaces"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--users", type=int, default=3)
    p.add_argument("--maps", type=int, default=1024)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--spaces", nargs="+", choices=SPACES, default=list(SPACES),
                   help="the spaces to screen; others already in the output folder's file are kept")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "query_anatomy")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    res = screen(a.users, a.maps, a.seed, spaces=tuple(a.spaces))
    old = a.out / "grid_screen.json"
    if old.exists():
        res = merge(json.loads(old.read_text()), res)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "grid_screen.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "grid_screen.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
