"""Reading an experiment's results dict (:mod:`credtorch.study.report`): the methods' and metrics' names and
colours, and the values and curves of a metric or a log entry per method and iteration."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from credtorch.queries.methods import DISPLAY_NAMES, TEST_MAP_GROUPS
from credtorch.study import stats
from credtorch.study.stats import is_finite_number


# -- names and colours ----------------------------------------------------------------------------
METHOD_ORDER: tuple[str, ...] = ("rr", "mbp", "mbp-ed", "cr", "cred")
METHOD_NAMES: dict[str, str] = DISPLAY_NAMES  # one table of the methods' display names (queries/methods.py)
METHOD_COLOURS: dict[str, str] = {"rr": "#1f77b4", "mbp": "#ff7f0e", "mbp-ed": "#2ca02c",
                                  "cr": "#d62728", "cred": "#9467bd", "cr-walks": "#8c564b", "cred-walks": "#e377c2",
                                  "cr-walks-matched": "#bcbd22", "cred-walks-matched": "#17becf"}
OURS = "cred"

METRICS: tuple[str, ...] = ("reward_difference_pct", "policy_accuracy", "jaccard")
METRIC_NAMES: dict[str, str] = {"reward_difference_pct": "Difference in Rewards (%)",
                                "policy_accuracy": "Policy Accuracy",
                                "jaccard": "Jaccard Similarity"}
TABLE_HEADERS: dict[str, str] = {"reward_difference_pct": "Diff. in Rewards (↑)",
                                 "policy_accuracy": "Policy Accuracy (↑)",
                                 "jaccard": "Jaccard Similarity (↑)",
                                 "paper_reward_difference_pct": "Paper's Diff. in Rewards (↑)",
                                 "normalised_regret_pct": "Normalised Regret (↑)",
                                 "paper_reward_difference_signed_pct": "Paper's Diff., signed (±)"}
#: The paper's reward difference (:mod:`credtorch.core.metrics`: ``w . Phi`` alone, no move cost), reported beside
#: Table I's three metrics where the runs recorded it; the hypotheses are judged on :data:`METRICS` and the
#: ranking is checked under both reward differences.
PAPER_METRIC = "paper_reward_difference_pct"
#: Reported beside them where the runs recorded them (:mod:`credtorch.core.metrics`): the regret normalised
#: by the spread of each user's objective over the map's routes, and the paper's formula without ``-|.|``.
EXTRA_METRICS: tuple[str, ...] = (PAPER_METRIC, "normalised_regret_pct", "paper_reward_difference_signed_pct")
#: Of those, the ones of either sign, where neither a higher nor a lower mean is better: no best is marked
#: and no ranking is made under them (the paper's ``-|.|`` ranks the same deviations).
EITHER_SIGN: tuple[str, ...] = ("paper_reward_difference_signed_pct",)
METRIC_DEFINITIONS: dict[str, str] = {
    "reward_difference_pct": "100 (R_est - R_gt) / |R_gt| with R the true weights' return under the planning "
                             "model (w . Phi minus the move cost every user shares), of the optimal routes of "
                             "a belief sample and of the true weights",
    PAPER_METRIC: "the paper's (Sec. V-C): 100 (w . Phi_est - w . Phi_gt) / |w . Phi_gt|, the true reward w . Phi "
                  "of the same two routes without the move cost, as -|.|: under route-cost a learned route can "
                  "have more w . Phi than the true one (paying more move cost), and a deviation either way counts "
                  "against it (where the paper's value is <= 0 the two are equal)",
    "normalised_regret_pct": "-100 (O_gt - O_est) / (O_gt - O_worst) with O the objective the true route maximises "
                             "(the true weights' return with the goal reward), O_worst the lowest over the map's "
                             "reference routes and the learned ones: in [-100, 0], 0 at best",
    "paper_reward_difference_signed_pct": "the paper's formula 100 (w . Phi_est - w . Phi_gt) / |w . Phi_gt| "
                                          "as it is, signed",
}
DOMAIN_NAMES: dict[str, str] = {"gridworld": "GridWorld", "street": "OpenStreetMaps"}

ALPHA = stats.ALPHA  # 0.05


def method_name(method: str) -> str:
    """Display name (the paper's): ``"mbp-ed" -> "MBP+ED"``; unknown keys are upper-cased."""
    return METHOD_NAMES.get(method, method.upper())


def method_colour(method: str) -> str:
    """The paper's colour for a method; unknown methods get gray."""
    return METHOD_COLOURS.get(method, "#7f7f7f")


def domain_name(results: dict) -> str:
    d = results.get("domain", "")
    return DOMAIN_NAMES.get(d, str(d))


# -- reading the results -----------------------------------------------------------------------------
def methods(results: dict) -> list[str]:
    """The methods that have at least one run: ``results["methods"]`` order first, then any others
    found in ``runs`` (in the paper's order, then alphabetically)."""
    with_runs = {r.get("method") for r in results.get("runs", [])}
    out = [m for m in results.get("methods", []) if m in with_runs]
    extra = sorted(with_runs - set(out) - {None},
                   key=lambda m: (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), m))
    return out + extra


def baselines(results: dict) -> list[str]:
    """Every method with runs except CRED."""
    return [m for m in methods(results) if m != OURS]


def _runs(results: dict, method: str) -> list[dict]:
    return sorted((r for r in results.get("runs", []) if r.get("method") == method),
                  key=lambda r: r.get("user", 0))


def _entries(run: dict) -> dict[int, dict]:
    return {int(e["iteration"]): e for e in run.get("log", []) if e.get("iteration") is not None}


def iterations(results: dict, method: str | None = None) -> list[int]:
    """Sorted iterations that appear in the logs of ``method``'s runs (of all runs if ``None``)."""
    runs = results.get("runs", []) if method is None else _runs(results, method)
    its: set[int] = set()
    for r in runs:
        its.update(_entries(r))
    return sorted(its)


_all_iterations = iterations  # metric_boxplots' parameter is called ``iterations``


def final_iteration(results: dict, method: str | None = None) -> int | None:
    """The last iteration every run (of ``method``, or of all methods if ``None``) reached:
    ``min over runs of max(iteration in log)``; ``None`` without runs."""
    runs = results.get("runs", []) if method is None else _runs(results, method)
    lasts = [max(_entries(r)) for r in runs if _entries(r)]
    return min(lasts) if lasts else None


def _maps(results: dict, maps: Sequence[str] | None) -> list[str]:
    return list(results.get("test_maps", [])) if maps is None else list(maps)


def map_groups(results: dict) -> list[tuple[str, list[str], bool]]:
    """The runs' test maps in Table I's groups (:data:`credtorch.queries.methods.TEST_MAP_GROUPS` of their
    domain): ``(title, maps, the paper's)`` for each group with a map the runs evaluated, in the table's
    order, then the test maps of no group ("test maps" when no group applies). Empty without test maps."""
    tested = list(results.get("test_maps", []))
    out, seen = [], set()
    for title, maps, paper in TEST_MAP_GROUPS.get(results.get("domain"), ()):
        got = [m for m in maps if m in tested]
        if got:
            out.append((title, got, paper))
            seen.update(got)
    rest = [m for m in tested if m not in seen]
    if rest:
        out.append(("other test maps" if out else "test maps", rest, False))
    return out


def primary_maps(results: dict) -> list[str] | None:
    """The maps H2 and H3 are judged on: the first of :func:`map_groups` (``None``, all test maps, without
    groups)."""
    groups = map_groups(results)
    return groups[0][1] if groups else None


def paper_maps(results: dict) -> list[str] | None:
    """The group of the paper's own test maps, what the comparison with the paper's Table I reads (``None``,
    all test maps, where the runs evaluated none of them)."""
    return next((maps for _, maps, paper in map_groups(results) if paper), None)


def metric_values(results: dict, method: str, metric: str, iteration: int,
                  maps: Sequence[str] | None = None) -> np.ndarray:
    """The values of ``metric`` for ``method`` at ``iteration``: one per (user, map) pair, users in
    order, maps in the order of ``maps`` (default: the test maps). Missing entries are skipped."""
    out: list[float] = []
    for run in _runs(results, method):
        e = _entries(run).get(iteration)
        if e is None:
            continue
        mets = e.get("metrics") or {}
        for mp in _maps(results, maps):
            v = (mets.get(mp) or {}).get(metric)
            if is_finite_number(v):
                out.append(float(v))
    return np.asarray(out, dtype=float)


def metric_curve(results: dict, method: str, metric: str, maps: Sequence[str] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iterations, mean, std)`` of ``metric`` for ``method``: at each iteration, mean and std
    (``ddof=0``) over the (user, map) values of :func:`metric_values`. Iterations without values are
    left out."""
    its, mu, sd = [], [], []
    for it in iterations(results, method):
        v = metric_values(results, method, metric, it, maps)
        if v.size:
            its.append(it)
            mu.append(v.mean())
            sd.append(v.std())
    return np.asarray(its, dtype=int), np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)


def log_values(results: dict, method: str, key: str, iteration: int) -> np.ndarray:
    """``log[key]`` (e.g. ``"entropy"``, ``"info_gain"``) of each of ``method``'s runs (users) at
    ``iteration``; ``None`` / missing skipped."""
    out = []
    for run in _runs(results, method):
        e = _entries(run).get(iteration)
        if e is not None and is_finite_number(e.get(key)):
            out.append(float(e[key]))
    return np.asarray(out, dtype=float)


def log_curve(results: dict, method: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iterations, mean, std)`` over users of ``log[key]`` per iteration (``ddof=0``); iterations
    where every run has ``None`` (e.g. ``info_gain`` at 0) are left out."""
    its, mu, sd = [], [], []
    for it in iterations(results, method):
        v = log_values(results, method, key, it)
        if v.size:
            its.append(it)
            mu.append(v.mean())
            sd.append(v.std())
    return np.asarray(its, dtype=int), np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)



def _g(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.3g}"


def _p(p: float) -> str:
    return "0" if p == 0 else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def _pm(v: np.ndarray, digits: int = 2) -> str:
    return "–" if v.size == 0 else f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"
