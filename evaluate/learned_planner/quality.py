"""How good the shipped meta-policies are: agreement with exact value iteration, route-return gaps, and what
the checked planner does, on the bundled test maps, on held-out generated maps and on maps of other sizes.

    python -m evaluate.learned_planner --part quality      # writes results/meta_policy/
    python -m evaluate.learned_planner --part quality --held-out 20 --weights 5 --test-weights 10 --out /tmp/mp
    python -m evaluate.learned_planner --part quality --checkpoint /tmp/gridnet --out /tmp/gridnet_eval  # a candidate

For each map, ``--weights`` (default 10; ``--test-weights``, default 100, for the three bundled test maps, so
that their small group's numbers are precise) weight vectors uniform in the unit ball (seeded, one stream per
map group), and each lookahead ``k`` of the
learned planner (``k`` exact Bellman updates after the network, :mod:`credtorch.learned.planners`), with loop
repair (the planner's default: extra Bellman updates where the route from the start would circle; the share
of routes repaired and the updates they got) and without it (the network and the lookahead alone), and
the same lookahead and repair from the hop heuristic instead of the network (:class:`HopHeuristic`, no
learning: what the network adds):

* ``agreement``: share of (weight, state) pairs, goal excluded, whose learned greedy action is optimal
  (within value iteration's tie tolerance: the metrics' rule);
* ``gap_pct``: ``100 * mean(R* - R) / mean |w . Phi*|`` over routes, where ``R`` is the model's return of
  the learned route (goal reward included when it arrives) and ``R*`` the optimum's, ``Phi*`` the optimal
  route's features; ``median_gap_pct`` the median of the per-route ``100 (R* - R) / |w . Phi*|``;
* ``optimal``: share of routes with ``R >= R* - tie tolerance``; ``invalid``: share that does not reach the
  goal or enters a state twice;
* ``agreement_by_hops``: the agreement of the states in each band of fewest moves to the goal (``HOP_BANDS``:
  1-16, 17-32, 33-64, 65-128, over 128; ``None`` where a group has no such state): the relative error of a
  learned cost-to-go is about the same at every distance, so its absolute error grows with the distance while
  the margins between the actions do not, and larger maps have more far states.

The checked planner (the checkpoint's lookahead): its fallback rate, the exact Bellman updates it needed
against value iteration's sweeps on the same maps, the maps it solved by Dijkstra instead (where
``CheckedPlanner.EXACT_AFTER`` updates did not settle), and whether every route it returned is optimal.
Map groups: ``test`` (the bundled test maps), ``held_out`` (``--held-out`` maps from the training
generators with a seed no training run uses), ``other_sizes`` (grids of sides 96 and 128, start and goal in
opposite corners; the bundled ``san_francisco`` map and a 900 m cut of the unsimplified Helsinki extract,
4,705 nodes), and on grids ``larger`` (``--larger`` generated maps of sides 80-128 with random start and goal,
from another seed: a sample, where ``other_sizes`` are two fixed maps).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from credtorch.belief.belief import sample_unit_ball
from credtorch.learned.planners import CheckedPlanner, LearnedPlanner, route_is_simple
from credtorch.learned.registry import load_planner
from credtorch.nn.meta_policy import DEFAULT_CHECKPOINTS
from credtorch.planning import ValueIteration, rollout
from credtorch.planning.base import route_returns
from credtorch.planning.value_iteration import TIE_RTOL
from credtorch.study.allocator import keep_freed_memory
from credtorch.study.bench_scaling import optimal_actions
from credtorch.study.meta_policy_maps import (HELD_OUT_SEED, HOP_BANDS, LARGER_SIDES, band_names, hop_bands,
                                             maps_of)

LOOKAHEADS = (0, 1, 2, 4, 8, 16, 32)


class HopHeuristic(torch.nn.Module):
    """The baseline without learning: the cost-to-go ratio ``rho = 1``, i.e. ``D_0(s) = hops(s) x`` the map's
    mean move cost (the scale the network predicts against, :func:`credtorch.nn.meta_policy.cost_to_go`).
    Behind :class:`LearnedPlanner` it gets the same lookahead and loop repair as the network, so the two
    rows at one lookahead differ only in where the Bellman updates start: what the network adds."""

    def __init__(self, config) -> None:
        super().__init__()
        self.config = config

    def forward(self, problem) -> torch.Tensor:  # [E, B, S]
        return torch.ones_like(problem.scale)


class CoarseHeuristic(torch.nn.Module):
    """The second baseline without learning, for networks that read the coarse channel: ``rho = rho_c``, the
    coarse map's cost-to-go ratio itself (:func:`credtorch.nn.grid_meta_policy.coarse_ratio`, blocks of ``block``
    cells), with the same lookahead and loop repair: what the network adds to the coarse value iteration
    it reads."""

    def __init__(self, config, block: int) -> None:
        super().__init__()
        self.config, self.block = config, block

    def forward(self, problem) -> torch.Tensor:  # [E, B, S]
        from credtorch.nn.grid_meta_policy import coarse_ratio

        out = torch.ones_like(problem.scale)
        for e, m in enumerate(problem.batch.mdps):
            out[e, :, : m.num_states] = coarse_ratio(problem, e, self.block).flatten(1)
        return out


#: the baselines without learning: (result key, the module, when it runs, the report's description)
BASELINES = (("heuristic_by_lookahead", lambda c: HopHeuristic(c), lambda c: True,
              "the hop heuristic `D_0 = hops x mean move cost`"),
             ("coarse_by_lookahead", lambda c: CoarseHeuristic(c, c.coarse), lambda c: c.coarse > 0,
              "the coarse value iteration the network reads, `rho = rho_c` (`coarse_ratio`)"))


def score(planner: LearnedPlanner, mdp, w: torch.Tensor) -> dict:
    """The per-map numbers of the module docstring for one learned planner."""
    exact = ValueIteration(torch.float64).plan(mdp, w)
    ro_x = rollout(exact)
    pol = planner.plan(mdp, w)
    ro = rollout(pol)
    B = mdp.goal_bonus
    W = w.unsqueeze(0)
    R_star = route_returns(ro_x, W)[0] + B * ro_x.reached_goal[0]
    R = route_returns(ro, W)[0] + B * ro.reached_goal[0]
    wphi = (ro_x.features[0] * w).sum(-1).abs()
    gap = (R_star - R).clamp_min(0)
    tol = TIE_RTOL[torch.float64] * B
    ok, hops = optimal_actions(pol, exact)
    per_weight = ok[:, hops > 0].double().mean(1)  # bench_scaling.action_agreement's per-weight shares
    band = hop_bands(hops)
    by_hops = [[int(ok[:, band == j].sum()), int((band == j).sum()) * ok.shape[0]] for j in range(len(HOP_BANDS))]
    return {"agreement": float(per_weight.mean()), "agreements": per_weight.tolist(), "gap_sum": float(gap.sum()),
            "by_hops": by_hops,
            "wphi_sum": float(wphi.sum()), "gaps_pct": (100 * gap / wphi.clamp_min(1e-9)).tolist(),
            "optimal": float((gap <= tol).double().mean()), "invalid": float((~route_is_simple(ro)).double().mean()),
            "routes": int(w.shape[0])}


#: the groups whose maps are a random sample (generated): their agreement interval resamples the maps too
SAMPLED_GROUPS = ("held_out", "larger")


def summarize(rows: list[dict], sampled_maps: bool = False) -> dict:
    """The group's numbers (module docstring) from :func:`score`'s rows. ``agreement_ci``: the 95 %
    percentile-bootstrap interval of the agreement over the group's (map, weight) units
    (:func:`credtorch.study.stats.bootstrap_grouped_mean_ci`): the weights of each map resampled, and the maps
    too where they are a random sample (``sampled_maps``; generated maps), not where they are fixed (the
    bundled maps, the two grids and the street maps of ``other_sizes``)."""
    from credtorch.study.stats import bootstrap_grouped_mean_ci

    n = sum(r["routes"] for r in rows)
    gaps = [g for r in rows for g in r["gaps_pct"]]
    ci = bootstrap_grouped_mean_ci(np.array([r["agreements"] for r in rows]), resample_groups=sampled_maps)
    return {"maps": len(rows), "routes": n, "agreement_ci": [ci.low, ci.high],
            "agreement": float(np.average([r["agreement"] for r in rows], weights=[r["routes"] for r in rows])),
            "gap_pct": 100 * sum(r["gap_sum"] for r in rows) / max(sum(r["wphi_sum"] for r in rows), 1e-12),
            "median_gap_pct": float(np.median(gaps)) if gaps else float("nan"),
            "optimal": float(np.average([r["optimal"] for r in rows], weights=[r["routes"] for r in rows])),
            "invalid": float(np.average([r["invalid"] for r in rows], weights=[r["routes"] for r in rows])),
            "agreement_by_hops": {name: (good / n if n else None) for name, (good, n) in
                                  zip(band_names(), np.sum([r["by_hops"] for r in rows], 0).tolist())}}


def checked(base: LearnedPlanner, maps: list, weights: list[torch.Tensor]) -> dict:
    """The checked planner on every map: its fallback rate, the Bellman updates it needed (against value
    iteration's sweeps on the same map), and whether every route it returned is optimal."""
    planner = CheckedPlanner(base)
    worst, sweeps = 0.0, []
    t = time.perf_counter()
    for mdp, w in zip(maps, weights):
        ro = rollout(planner.plan(mdp, w))
        vi = ValueIteration(torch.float64).plan(mdp, w)
        ro_x = rollout(vi)
        sweeps.append(_sweeps(vi))
        cost, best = -route_returns(ro, w[None])[0], -route_returns(ro_x, w[None])[0]
        worst = max(worst, float(((cost - best) / mdp.goal_bonus).max()))
    st = planner.stats.as_dict()
    return {**st, "value_iteration_mean_sweeps": float(np.mean(sweeps)),
            "worst_excess_over_optimum": worst, "all_optimal": worst <= TIE_RTOL[torch.float64],
            "seconds": time.perf_counter() - t}


def _sweeps(vi) -> int:
    """Sweeps value iteration ran to its fixed point (the first ``k`` with ``V_k = V_{k-1}``): recounted
    from the converged values, as the solver keeps only the last two."""
    from credtorch.planning.problem import Problem

    problem = Problem.of(vi.batch, vi.weights)
    D = torch.zeros_like(problem.scale) + vi.batch.goal_bonus.view(-1, 1, 1)  # V_0 = 0, i.e. D_0 = B
    D[torch.arange(D.shape[0]), :, vi.batch.goal] = 0.0
    for k in range(1, problem.cost.shape[2] + 2):
        new = problem.bellman(D)
        if torch.equal(new, D):
            return k
        D = new
    return k


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", default=["gridworld", "street"], choices=("gridworld", "street"))
    p.add_argument("--held-out", type=int, default=200, help="generated held-out maps per domain")
    p.add_argument("--weights", type=int, default=10, help="unit-ball weights per map (but the test maps')")
    p.add_argument("--test-weights", type=int, default=100,
                   help="unit-ball weights per bundled test map: three small maps, whose numbers need more weights "
                        "per map than the 200 held-out maps' to be precise")
    p.add_argument("--out", type=Path, help="default results/meta_policy (the shipped networks' results; "
                                            "with --checkpoint, give another folder)")
    p.add_argument("--larger", type=int, default=20,
                   help=f"gridworld: generated maps of sides {', '.join(map(str, LARGER_SIDES))} (beyond the training "
                        "sides, random start and goal) in the group 'larger'; 0: none")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--lookaheads", type=int, nargs="+", default=list(LOOKAHEADS),
                   help=f"exact Bellman updates after the network to score (default {' '.join(map(str, LOOKAHEADS))})")
    p.add_argument("--checkpoint", type=Path, help="a meta-policy checkpoint folder to score instead of the "
                                                   "shipped one (one domain: its own)")
    a = p.parse_args(argv)
    if min(a.lookaheads) < 0:
        p.error("--lookaheads: the number of exact Bellman updates cannot be negative")
    candidate = None
    if a.checkpoint is not None:
        if a.out is None:
            p.error("--checkpoint needs its own --out (results/meta_policy holds the shipped networks' results)")
        candidate = load_planner(a.checkpoint)
        a.domains = [candidate.net.config.domain]
    a.out = a.out or Path("results/meta_policy")
    torch.set_num_threads(a.threads)
    keep_freed_memory()  # fewer page faults in the planners' big tables (credtorch/study/allocator.py)
    a.out.mkdir(parents=True, exist_ok=True)
    if min(a.weights, a.test_weights, a.held_out) < 1 or a.larger < 0:
        p.error("--weights, --test-weights and --held-out must be at least 1, --larger at least 0")
    result: dict = {"weights_per_map": a.weights, "test_weights_per_map": a.test_weights, "held_out_maps": a.held_out,
                    "larger_maps": a.larger, "lookaheads": sorted(set(a.lookaheads))}
    previous = a.out / "metrics.json"
    if previous.is_file():  # a run over some domains keeps the others' results (same settings only)
        old = json.loads(previous.read_text())
        if all(old.get(k) == result[k] for k in ("weights_per_map", "test_weights_per_map", "held_out_maps",
                                                  "larger_maps", "lookaheads")):
            result.update({d: old[d] for d in ("gridworld", "street") if d in old and d not in a.domains})
    for domain in a.domains:
        if a.checkpoint is None and not (DEFAULT_CHECKPOINTS / domain / "config.json").is_file():
            print(f"no checkpoint for {domain}; skipped", file=sys.stderr)
            continue
        shipped = candidate if candidate is not None else load_planner(domain=domain)
        groups = maps_of(domain, a.held_out, a.larger)
        weights = {}
        for i, (g, ms) in enumerate(groups.items()):  # each group its own stream: one's count moves no other's
            gen = torch.Generator().manual_seed(HELD_OUT_SEED + i)
            k = a.test_weights if g == "test" else a.weights
            weights[g] = [sample_unit_ball(k, m.feature_dim, gen) for m in ms]
        out: dict = {"checkpoint_lookahead": shipped.lookahead, "groups": {}}
        for g, ms in groups.items():
            out["groups"][g] = {"maps": [m.name for m in ms][:10], "sizes": sorted({m.num_states for m in ms}),
                                "by_lookahead": {}, "by_lookahead_no_repair": {}}
            for k in result["lookaheads"]:
                for repair, key in ((True, "by_lookahead"), (False, "by_lookahead_no_repair")):
                    planner = LearnedPlanner(shipped.net, lookahead=k, repair=repair)
                    t = time.perf_counter()
                    rows = [score(planner, m, w) for m, w in zip(ms, weights[g])]
                    r = {**summarize(rows, g in SAMPLED_GROUPS), "seconds": time.perf_counter() - t}
                    if repair:
                        r["repair"] = planner.stats.as_dict()
                    out["groups"][g][key][str(k)] = r
                    print(f"{domain} {g} lookahead {k} repair {repair}: {r}", file=sys.stderr)
                for key, make, applies, _ in BASELINES:
                    if not applies(shipped.net.config):
                        continue
                    base = LearnedPlanner(make(shipped.net.config), lookahead=k)
                    t = time.perf_counter()
                    rows = [score(base, m, w) for m, w in zip(ms, weights[g])]
                    r = {**summarize(rows, g in SAMPLED_GROUPS), "seconds": time.perf_counter() - t,
                         "repair": base.stats.as_dict()}
                    out["groups"][g].setdefault(key, {})[str(k)] = r
                    print(f"{domain} {g} lookahead {k} {key}: {r}", file=sys.stderr)
            out["groups"][g]["checked"] = checked(shipped, ms, weights[g])
        result[domain] = out
    (a.out / "metrics.json").write_text(json.dumps(result, indent=1) + "\n")
    write_report(result, a.out)
    return result


def _quality_cells(group: str, k: str, r: dict) -> str:
    """The first seven cells of a quality row (maps to invalid), ending in ``|``."""
    return (f"| {group} ({r['maps']}) | {k} | {r['agreement']:.4f} | {r['gap_pct']:.3f} | "
            f"{r['median_gap_pct']:.3f} | {r['optimal']:.3f} | {r['invalid']:.3f} |")


def write_report(result: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# Meta-policy quality (`python -m evaluate.learned_planner --part quality`)", "",
             f"{result['weights_per_map']} unit-ball weights per map, "
             f"{result.get('test_weights_per_map', result['weights_per_map'])} per bundled test map; "
             f"{result['held_out_maps']} held-out generated maps per domain"
             + (f"; {result['larger_maps']} larger generated grids (sides {', '.join(map(str, LARGER_SIDES))}, random "
                "start and goal)" if result.get("larger_maps") else "") + ". Agreement: share of (weight, state) pairs whose learned greedy action is "
             "optimal; gap: 100 x mean(R* - R) / mean |w . Phi*| (%); optimal / invalid: share of routes. "
             "Agreement 95 % CI: percentile bootstrap over the (map, weight) units, the weights of each map "
             f"resampled, and the maps too for {', '.join(SAMPLED_GROUPS)} (generated maps; the other groups' maps "
             "are fixed).", ""]
    domains = [d for d in ("gridworld", "street") if d in result]
    fig, axes = plt.subplots(1, max(1, len(domains)), figsize=(5 * max(1, len(domains)), 3.6), squeeze=False)
    for ax, d in zip(axes[0], domains):
        lines += [f"## {d} (shipped lookahead {result[d]['checkpoint_lookahead']})", "",
                  "With loop repair (the learned planner as shipped):", "",
                  "| maps | lookahead | agreement | gap % | median gap % | optimal | invalid | agreement 95 % CI | "
                  "repaired routes | of those solved exactly | updates per repaired route before that, mean (max) | "
                  "seconds |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for g, res in result[d]["groups"].items():
            ks = sorted(res["by_lookahead"], key=int)
            for k in ks:
                r = res["by_lookahead"][k]
                rp = r.get("repair", {})
                lo, hi = r.get("agreement_ci", (float("nan"), float("nan")))
                lines.append(f"{_quality_cells(g, k, r)} {lo:.4f}-{hi:.4f} | {rp.get('repaired_rate', float('nan')):.3f} | "
                             f"{rp.get('solved_exactly', '-')} | {rp.get('mean_extra_updates', float('nan')):.1f} "
                             f"({rp.get('max_extra_updates', '-')}) | {r['seconds']:.1f} |")
            ax.plot([int(k) for k in ks], [res["by_lookahead"][k]["agreement"] for k in ks], "o-", label=g)
        la = str(result[d]["checkpoint_lookahead"])
        by_hops = [(g, res["by_lookahead"][la]["agreement_by_hops"]) for g, res in result[d]["groups"].items()
                   if "agreement_by_hops" in res["by_lookahead"].get(la, {})]
        if by_hops:
            names = list(by_hops[0][1])
            lines += ["", f"Agreement by the fewest moves to the goal (lookahead {la}, with loop repair):", "",
                      "| maps | " + " | ".join(f"{n} moves" for n in names) + " |", "|---|" + "---|" * len(names)]
            lines += [f"| {g} | " + " | ".join("-" if v is None else f"{v:.4f}" for v in h.values()) + " |"
                      for g, h in by_hops]
        plain = [(g, res["by_lookahead_no_repair"]) for g, res in result[d]["groups"].items()
                 if res.get("by_lookahead_no_repair")]
        if plain:
            lines += ["", "Without loop repair (the network and the lookahead alone):", "",
                      "| maps | lookahead | agreement | gap % | median gap % | optimal | invalid | seconds |",
                      "|---|---|---|---|---|---|---|---|"]
            for g, by in plain:
                for k in sorted(by, key=int):
                    r = by[k]
                    lines.append(f"{_quality_cells(g, k, r)} {r['seconds']:.1f} |")
        for key, _, _, what in BASELINES:
            base = [(g, res[key]) for g, res in result[d]["groups"].items() if res.get(key)]
            if not base:
                continue
            lines += ["", f"No network (baseline): the same lookahead and loop repair from {what}; agreement "
                      "against the network's at the same lookahead:", "",
                      "| maps | lookahead | agreement | gap % | median gap % | optimal | invalid | network's agreement "
                      "| repaired routes | seconds |", "|---|---|---|---|---|---|---|---|---|---|"]
            for g, by in base:
                for k in sorted(by, key=int):
                    r = by[k]
                    net_r = result[d]["groups"][g]["by_lookahead"].get(k, {})
                    lines.append(f"{_quality_cells(g, k, r)} {net_r.get('agreement', float('nan')):.4f} | "
                                 f"{r['repair']['repaired_rate']:.3f} | {r['seconds']:.1f} |")
                ks = sorted(by, key=int)
                hop = key == "heuristic_by_lookahead"
                ax.plot([int(k) for k in ks], [by[k]["agreement"] for k in ks], "x:" if hop else "+--",
                        color="gray" if hop else "tan", alpha=0.7,
                        label=(f"{g}, no network" if hop else f"{g}, coarse value iteration alone")
                        if g == base[0][0] else None)
        la = result[d]["checkpoint_lookahead"]
        lines += ["", "Checked planner (the shipped lookahead; exact: the learned policy's cost warm-starts exact "
                  f"Bellman updates, the lookahead's {la} before them; a map whose updates have not settled after "
                  "`CheckedPlanner.EXACT_AFTER` is solved by Dijkstra):", "",
                  "| maps | routes | fallback (route differs from the learned one) | learned route invalid | "
                  f"Bellman updates after the warm start, mean (max) | with the lookahead's {la}, mean | "
                  "maps solved by Dijkstra | value iteration sweeps, mean | all optimal |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for g, res in result[d]["groups"].items():
            c = res["checked"]
            lines.append(f"| {g} | {c['routes']} | {c['fallback']} ({c['fallback_rate']:.3f}) | {c['invalid']} | "
                         f"{c['mean_updates']:.1f} ({c['max_updates']}) | {c['mean_updates'] + la:.1f} | "
                         f"{c.get('dijkstra', '-')} of {c['plans']} | "
                         f"{c['value_iteration_mean_sweeps']:.1f} | {c['all_optimal']} |")
        lines.append("")
        ax.axhline(0.99 if d == "gridworld" else 0.98, color="gray", ls="--", lw=1, label="target")
        ax.set_xscale("symlog", linthresh=1)
        ax.set_xticks([int(k) for k in result["lookaheads"]], [str(k) for k in result["lookaheads"]])
        ax.set_xlabel("lookahead (exact Bellman updates after the network)")
        ax.set_ylabel("action agreement")
        ax.set_title(d)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "agreement.png", dpi=120)
    plt.close(fig)
    (out / "report.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
