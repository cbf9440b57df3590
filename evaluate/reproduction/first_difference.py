"""Where two experiments' runs of the same users part: per method and user, the first query whose designed
environment, routes or answer differ, and the information gain each run had there.

    python -m evaluate.reproduction --part first_difference --seed 0 \\
        --old results/cred_surrogate/seed0/street/results.json --new results/fair/street/results.json \\
        --out results/fair/street/first_difference.md

Both files are ``cred experiment`` results of one domain (pooled or one seed); the runs of ``--seed`` are
paired by method and user. Two runs are the same up to a query when every log entry before it has the same
environment (name and parameters), the same two routes (state sequences) and the same answer; information
gains that differ in their last bits alone do not part them. Writes the table to ``--out`` and prints it.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _key(entry: dict) -> tuple:
    env, q = entry.get("env") or {}, entry.get("query") or {}
    routes = tuple(tuple((q.get(side) or {}).get("states", ())) for side in ("a", "b"))
    return env.get("name"), tuple(env.get("street_params") or env.get("params") or ()), routes, entry.get("answer")


def first_differences(old: dict, new: dict, seed: int) -> dict:
    """``{method: [(user, query or None, old gain, new gain)]}`` for the methods and users both hold."""
    def runs(res):
        return {(r["method"], r["user"]): r for r in res["runs"] if r.get("seed", seed) == seed}

    a, b = runs(old), runs(new)
    order = list(old.get("methods") or [])
    out: dict = {}
    for (method, user) in sorted(set(a) & set(b), key=lambda k: (order.index(k[0]) if k[0] in order else len(order),
                                                                   k[0], k[1])):
        la, lb = a[(method, user)]["log"], b[(method, user)]["log"]
        i = next((i for i, (x, y) in enumerate(zip(la, lb)) if _key(x) != _key(y)), None)
        out.setdefault(method, []).append((user, i, None if i is None else la[i].get("info_gain"),
                                           None if i is None else lb[i].get("info_gain")))
    return out


def _gain(g) -> str:
    return "–" if g is None else f"{g:.5f}"


def markdown(diffs: dict, old: str, new: str, seed: int) -> str:
    lines = [f"# Where the runs of `{new}` part from those of `{old}` (seed {seed})", "",
             "Per method and user: the first query whose environment, routes or answer differ (– where none does), "
             "with the information gain (nats) of the old and the new run there.", "",
             "| method | users that part | first differing query per user (old / new gain) |", "|---|---|---|"]
    for method, rows in diffs.items():
        parted = [r for r in rows if r[1] is not None]
        cells = "; ".join(f"user {u}: –" if i is None else f"user {u}: {i} ({_gain(g0)} / {_gain(g1)})"
                          for u, i, g0, g1 in rows)
        lines.append(f"| {method} | {len(parted)} of {len(rows)} | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from credtorch.study.pooling import read_results

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", required=True)
    p.add_argument("--new", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    text = markdown(first_differences(read_results(a.old), read_results(a.new), a.seed), a.old, a.new, a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
