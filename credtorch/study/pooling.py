"""Results of ``cred experiment`` read back and pooled: one results file read and checked
(:func:`read_results`), parts of one seed merged (methods run separately joined: :func:`merge_results`),
seeds pooled as replicates (:func:`combine_results`)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Sequence

from credtorch.errors import CredError
from credtorch.queries.methods import ALL_METHODS, resolved_design_space


def read_results(path) -> dict:
    """A ``results.json`` of ``cred experiment`` (or ``cred report``), plain or gzip-compressed
    (``results.json.gz``, as the committed results are kept; a path ``X`` that does not exist is read from
    ``X.gz`` where that exists); a missing or unreadable file is a one-line
    :class:`~credtorch.errors.CredError`."""
    path = Path(path)
    if not path.exists() and path.with_name(path.name + ".gz").exists():
        path = path.with_name(path.name + ".gz")
    try:
        raw = path.read_bytes()
        text = gzip.decompress(raw).decode("utf-8") if raw[:2] == b"\x1f\x8b" else raw.decode("utf-8")
        return json.loads(text)
    except FileNotFoundError:
        raise CredError(f"no such results file: {path}") from None
    except (OSError, EOFError, UnicodeDecodeError) as e:
        raise CredError(f"{path}: unreadable results file ({e})") from None
    except json.JSONDecodeError as e:
        raise CredError(f"{path}: not valid JSON ({e})") from None


def merge_results(parts: Sequence[dict]) -> dict:
    """One results dict from several of the same domain, maps and seed (e.g. methods run separately).

    Runs are keyed by (method, user); a pair present twice must be identical, as the same seed makes it.
    """
    if not parts:
        raise CredError("no results to merge")
    first = parts[0]
    try:
        runs: dict[tuple[str, int], dict] = {}
        for p in parts:
            for key in ("domain", "train_map", "test_maps"):
                if p[key] != first[key]:
                    raise CredError(f"cannot merge results with different {key}: {p[key]!r} and {first[key]!r}")
            if p["config"].get("seed") != first["config"].get("seed"):
                raise CredError("cannot merge results of different seeds")
            _same_design_space(p, first, "merge")
            _same_query_form(p, first, "merge")
            for r in p["runs"]:
                k = (r["method"], int(r["user"]))
                if k in runs and runs[k] != r:
                    raise CredError(f"two different runs of method {k[0]} for user {k[1]}")
                runs[k] = r
    except (KeyError, TypeError) as e:
        raise CredError(f"not a results file of cred experiment (missing {e})") from None
    methods = [m for m in ALL_METHODS if any(k[0] == m for k in runs)]
    ordered = [runs[k] for k in sorted(runs, key=lambda k: (k[1], ALL_METHODS.index(k[0])))]
    config = dict(first["config"])
    config["methods"] = methods
    return {"domain": first["domain"], "train_map": first["train_map"], "test_maps": first["test_maps"],
            "methods": methods, "config": config, "runs": ordered}


def _same_design_space(a: dict, b: dict, verb: str) -> None:
    """A one-line CredError when two results' MBP+ED and CRED designed in different spaces (``""`` is the
    domain's default space by name)."""
    da, db = (resolved_design_space(r["domain"], r["config"].get("design_space", "")) for r in (a, b))
    if da != db:
        raise CredError(f"cannot {verb} results with different design spaces: {da} and {db}")


def _same_query_form(a: dict, b: dict, verb: str) -> None:
    """A one-line CredError when two results asked different queries (``config["query_type"]`` and ``k``;
    results stored before these settings asked pairs), sampled their beliefs differently (``"sampler"``) or
    started from a different number of the users' demonstrations (``"user_demonstrations"``)."""
    fa, fb = ((r["config"].get("query_type", "pair"), int(r["config"].get("k", 2))) for r in (a, b))
    if fa != fb:
        raise CredError(f"cannot {verb} results of different query types: {fa[0]} of {fa[1]} and "
                        f"{fb[0]} of {fb[1]}")
    for key, default in (("sampler", "am"), ("user_demonstrations", 0)):  # absent: results stored before them
        va, vb = (r["config"].get(key, default) for r in (a, b))
        if va != vb:
            raise CredError(f"cannot {verb} results of different {key.replace('_', ' ')}: {va} and {vb}")


def combine_results(parts: Sequence[dict]) -> dict:
    """One results dict from several: parts of the same seed are merged (:func:`merge_results`), and
    several seeds are pooled as replicates.

    Each seed has its own ten ground-truth users, so pooling renumbers them: the run of user ``u`` of the
    ``i``-th seed (seeds in increasing order) becomes user ``i * n + u``, with ``n`` one more than the
    largest user index of any seed, and keeps its ``seed``. ``config["seeds"]`` lists the pooled seeds.
    """
    if not parts:
        raise CredError("no results to merge")
    by_seed: dict = {}
    try:
        for p in parts:
            by_seed.setdefault(p["config"].get("seed"), []).append(p)
    except (KeyError, TypeError, AttributeError) as e:
        raise CredError(f"not a results file of cred experiment (missing {e})") from None
    merged = {seed: merge_results(group) for seed, group in by_seed.items()}
    if len(merged) == 1:
        return next(iter(merged.values()))
    seeds = sorted(merged, key=lambda s: (s is None, s))
    first = merged[seeds[0]]
    for s in seeds[1:]:
        for key in ("domain", "train_map", "test_maps"):
            if merged[s][key] != first[key]:
                raise CredError(f"cannot pool results with different {key}: {merged[s][key]!r} and {first[key]!r}")
        _same_design_space(merged[s], first, "pool")
        _same_query_form(merged[s], first, "pool")
    n = 1 + max(int(r["user"]) for m in merged.values() for r in m["runs"])
    runs = []
    for i, s in enumerate(seeds):
        for r in merged[s]["runs"]:
            runs.append({**r, "user": i * n + int(r["user"]), "seed": s})
    methods = [m for m in ALL_METHODS if any(r["method"] == m for r in runs)]
    config = {k: v for k, v in first["config"].items() if k not in ("seed", "users_weights")}
    config.update(methods=methods, seeds=seeds, users=len({r["user"] for r in runs}))
    return {"domain": first["domain"], "train_map": first["train_map"], "test_maps": first["test_maps"],
            "methods": methods, "config": config, "runs": runs}
