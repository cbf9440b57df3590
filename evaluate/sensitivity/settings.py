"""How the verdict moves with the setting: every method's query at the same beliefs, and the experiment's
Table I, under several trajectory horizons and candidate budgets (:mod:`credtorch.planning.horizon`).

    python -m evaluate.sensitivity --part settings compare --out results/sensitivity       # the same-belief part
    python -m evaluate.sensitivity --part settings table --out results/sensitivity \\
        --experiment 2e=results/fair --experiment S-1=results/cred_surrogate ...           # the table

Settings (rows):

- ``horizon shortest`` / ``2e`` (the default) / ``S-1``: every method's trajectories capped at ``T`` of that
  rule; each method scores its own default candidates (RR 100 random walks, CR 20 routes, ...);
- ``RR 20`` / ``CR 100`` (under ``2e``): the matched candidate budgets, RR's pool cut to CR's 20
  trajectories (190 pairs) and CR raised to 100 counterfactual weights (4,950 pairs, RR's).

``compare`` runs :func:`credtorch.study.compare.compare_queries` per setting and domain (the users of seeds 0, 1
and 2 pooled, beliefs after 3 and 10 random answers, the same beliefs for every setting:
:data:`credtorch.study.compare.BELIEF_HORIZON`) and writes ``OUT/compare_<domain>_<setting>.json``.
``table`` writes ``OUT/sensitivity.md`` and ``.json`` from those files and from experiment folders
(``--experiment SETTING=DIR``: DIR/<domain>/results.json, pooled seeds; for a budget row, its runs' RR or CR
replace the default runs' in a copy of the ``2e`` results so that CRED is compared with them paired by
user): per setting and method, the same-belief information gain at 3 and 10 answers, and at iteration 30 the
test-map metrics (:mod:`credtorch.study.report`), each with CRED − the best baseline and its Holm p.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

SETTINGS: dict[str, dict] = {
    "shortest": {"horizon": "shortest"},
    "2e": {"horizon": "2e"},
    "S-1": {"horizon": "S-1"},
    "RR 20": {"horizon": "2e", "variant": ("rr", 20)},
    "CR 100": {"horizon": "2e", "variant": ("cr", 100)},
}
DOMAINS = ("gridworld", "street")


def _slug(setting: str) -> str:
    return setting.replace(" ", "_")


def variant_factory(method: str, n: int):
    """``(domain, env, horizon) -> generator``: ``method`` with ``n`` candidates (:func:`with_candidates`)."""
    from credtorch.queries.methods import make_generator

    return lambda domain, env, horizon: make_generator(method, domain, env, horizon=horizon, candidates=n)


def run_compare(out: Path, settings: list[str], domains: list[str], users: int, seeds: list[int]) -> None:
    from credtorch.study.compare import compare_queries_pooled

    for domain in domains:
        for setting in settings:
            cfg = SETTINGS[setting]
            if "variant" in cfg:  # only the variant's row is new; the rest are the 2e rows
                m, n = cfg["variant"]
                kwargs = {"methods": ("cred",), "variants": {f"{m}@{n}": variant_factory(m, n)}}
            else:
                kwargs = {}
            t0 = time.perf_counter()
            res = compare_queries_pooled(domain, (3, 10), users, seeds, label=f"{domain} {setting}",
                                         horizon=cfg["horizon"], **kwargs)
            sys.stderr.write(f"\r{domain} {setting}: {time.perf_counter() - t0:.0f} s{' ' * 30}\n")
            (out / f"compare_{domain}_{_slug(setting)}.json").write_text(json.dumps(res, indent=1) + "\n")


def _holm_line(tests: dict, ref_mean: float, means: dict) -> str:
    """CRED − the baseline with the best mean, and that test's Holm p."""
    if not tests:
        return "–"
    best = max(tests, key=lambda m: means[m])
    t = tests[best]
    d = t["mean_diff"]
    p = t["p_holm"]
    return f"{d:+.3f} vs {_name(best)} (Holm p {p:.2g})" if d is not None and p is not None else "–"


def _name(m: str) -> str:
    from credtorch.queries.methods import DISPLAY_NAMES

    base, _, n = m.partition("@")
    return DISPLAY_NAMES.get(base, base) + (f" {n}" if n else "")


def compare_rows(out: Path, domain: str, setting: str) -> dict:
    """``{method: {"3": gain, "10": gain}}`` and the CRED − best-baseline cells of one setting."""
    path = out / f"compare_{domain}_{_slug(setting)}.json"
    if not path.exists():
        return {}
    res = json.loads(path.read_text())
    if "variant" in SETTINGS[setting]:  # the variant against the 2e rows' CRED, paired by user
        base = json.loads((out / f"compare_{domain}_2e.json").read_text())
        for k in ("3", "10"):
            for m, v in res["users"][k].items():
                if m != "cred":
                    base["users"][k][m] = v
                    base["answers"][k][m] = res["answers"][k][m]
        assert base["users"]["3"]["cred"] == res["users"]["3"]["cred"], "the variant run's CRED is the 2e one"
        base["config"]["budget"] = {**base["config"].get("budget", {}), **res["config"].get("budget", {})}
        from credtorch.study.compare import paired_tests

        keep = [m for m in base["users"]["3"] if m == "cred" or "@" in m
                or m not in [v.partition("@")[0] for v in res["users"]["3"] if "@" in v]]
        for k in ("3", "10"):
            base["users"][k] = {m: base["users"][k][m] for m in keep}
            base["answers"][k] = {m: base["answers"][k][m] for m in keep}
            base["tests"][k] = paired_tests(base["users"][k])
        res = base
    out_rows = {m: {k: res["answers"][k][m]["info_gain"] for k in ("3", "10")} for m in res["users"]["3"]}
    cells = {k: _holm_line(res["tests"][k], res["answers"][k]["cred"]["info_gain"],
                           {m: res["answers"][k][m]["info_gain"] for m in res["users"][k]}) for k in ("3", "10")}
    budgets = res["config"].get("budget", {})
    return {"gains": out_rows, "cred_vs_best": cells, "budget": budgets,
            "horizon": res["config"].get("horizon"), "users": len(res["users"]["3"]["cred"])}


def experiment_rows(results: dict) -> dict:
    """Per method the metrics on the paper's test maps at the final iteration (mean over users) and CRED − best
    baseline. The paper's test maps: every setting's runs were evaluated on them (the maps whose users' routes
    differ joined the default test maps after some of the settings' runs were made), so the rows compare."""
    from credtorch.study import report
    from credtorch.study.report.data import paper_maps

    it = report.final_iteration(results)
    maps = paper_maps(results)
    out: dict = {"iteration": it, "metrics": {}, "cred_vs_best": {}, "users": {}, "maps": maps}
    for met in report.table_metrics(results):
        c = report.compare_metric(results, met, it, maps)
        out["metrics"][met] = {m: c.cis[m].mean for m in c.cis if c.cis[m].n}
        out["users"] = {m: c.cis[m].n for m in c.cis}
        if c.pairwise:
            best = max(c.pairwise, key=lambda b: c.cis[b].mean)
            t = c.pairwise[best]
            out["cred_vs_best"][met] = {"baseline": best, "diff": t.mean_diff, "p_holm": t.p_holm}
    return out


def with_variant_runs(default: dict, variant: dict, method: str) -> dict:
    """The default setting's results with ``method``'s runs replaced by the variant's, on the users both
    have: a variant of one seed (its runs carry no ``seed``) is paired with that seed's users of the pooled
    default (the users of the first pooled seed keep their numbers)."""
    seeds = (variant.get("config") or {}).get("seeds")
    if seeds is None:  # one seed: its runs are the default's of that seed
        seed = (variant.get("config") or {}).get("seed", 0)
        vr = [{**r, "seed": seed} for r in variant["runs"] if r["method"] == method]
        keep = [r for r in default["runs"] if r.get("seed") == seed and r["method"] != method]
    else:
        vr = [r for r in variant["runs"] if r["method"] == method]
        keep = [r for r in default["runs"] if r["method"] != method]
    units = {(r.get("seed"), r["user"]) for r in vr}
    return {**default, "runs": [r for r in keep if (r.get("seed"), r["user"]) in units] + vr}


def _results_file(folder: Path, domain: str) -> Path:
    """``folder/domain/results.json``, or its ``.gz`` where only that is kept."""
    plain = folder / domain / "results.json"
    return plain if plain.exists() else plain.with_suffix(".json.gz")


def _experiment(folder: Path, domain: str) -> dict | None:
    """An experiment folder's pooled results of ``domain``: ``folder/domain/results.json[.gz]``, or else the
    seeds' ``folder/seed<S>/domain/results.json[.gz]`` pooled (:func:`credtorch.study.pooling.
    combine_results`, as ``cred report`` pools them); ``None`` where neither exists."""
    from credtorch.study.pooling import combine_results, read_results

    if _results_file(folder, domain).exists():
        return read_results(_results_file(folder, domain))
    seeds = sorted(p for p in folder.glob("seed*") if _results_file(p, domain).exists())
    return combine_results([read_results(_results_file(p, domain)) for p in seeds]) if seeds else None


def write_table(out: Path, experiments: dict[str, Path]) -> None:
    from credtorch.study import report

    data: dict = {}
    lines = ["# How the verdict moves with the setting", "",
             "Information gain (nats) of each method's query at the same beliefs (`cred compare-queries`: the "
             "users of seeds 0-2, beliefs after 3 and 10 random answers made with 2e walks, the same in every "
             "row), and the experiment's metrics on the paper's test maps at iteration 30 (3 seeds pooled, 30 "
             "users; the paper's maps because every setting's runs were evaluated on them). "
             "CRED − best: CRED minus the baseline with the best mean, Holm p over CRED's comparisons with "
             "every baseline (paired Wilcoxon over users). Budget rows: under 2e, only the named method's "
             "candidates changed; CRED and the other baselines are the 2e rows'. (a / b users): users of the "
             "same-belief comparison / of the experiment.", ""]
    for domain in DOMAINS:
        data[domain] = {}
        default = None
        if "2e" in experiments:
            default = _experiment(experiments["2e"], domain)
        lines += [f"## {report.DOMAIN_NAMES[domain]}", "",
                  "| setting | method | candidates / query | gain, 3 answers | gain, 10 answers | reward diff. % | "
                  "paper's reward diff. % | accuracy | Jaccard |", "|---|---|---|---|---|---|---|---|---|"]
        for setting in SETTINGS:
            cmp_ = compare_rows(out, domain, setting)
            exp = None
            path = experiments.get(setting)
            res = _experiment(path, domain) if path is not None else None
            if res is not None:
                if "variant" in SETTINGS[setting] and default is not None:
                    res = with_variant_runs(default, res, SETTINGS[setting]["variant"][0])
                exp = experiment_rows(res)
            data[domain][setting] = {"compare": cmp_, "experiment": exp}
            if not cmp_ and exp is None:
                continue
            methods = list(cmp_.get("gains", {})) or list((exp or {}).get("metrics", {}).get("policy_accuracy", {}))
            if "variant" in SETTINGS[setting]:  # the other rows are the 2e rows
                methods = [m for m in methods if "@" in m]
            n_cmp = cmp_.get("users")
            n_exp = max(((exp or {}).get("users") or {}).values(), default=None)
            label = setting + f" ({n_cmp or '–'} / {n_exp or '–'} users)"
            for m in methods:
                g = cmp_.get("gains", {}).get(m, {})
                em = m.partition("@")[0]
                def met(key, digits=2):
                    v = ((exp or {}).get("metrics", {}).get(key, {}) or {}).get(em)
                    return "–" if v is None else f"{v:.{digits}f}"
                b = cmp_.get("budget", {}).get(m)
                bud = "–" if not b else f"{b['trajectories']:,} / {b['pairs']:,}"
                lines.append(f"| {label} | {_name(m)} | {bud} | {g.get('3', float('nan')):.3f} | "
                             f"{g.get('10', float('nan')):.3f} | {met('reward_difference_pct')} | "
                             f"{met('paper_reward_difference_pct')} | {met('policy_accuracy', 3)} | "
                             f"{met('jaccard', 3)} |")
            cells = cmp_.get("cred_vs_best", {})
            ecells = (exp or {}).get("cred_vs_best", {})

            def ecell(key):
                c = ecells.get(key)
                if not c or c["diff"] is None:
                    return "–"
                return f"{c['diff']:+.3f} vs {_name(c['baseline'])} (Holm p {c['p_holm']:.2g})"
            lines.append(f"| {label} | **CRED − best** | | {cells.get('3', '–')} | {cells.get('10', '–')} | "
                         f"{ecell('reward_difference_pct')} | {ecell('paper_reward_difference_pct')} | "
                         f"{ecell('policy_accuracy')} | {ecell('jaccard')} |")
        lines.append("")
    (out / "sensitivity.md").write_text("\n".join(lines) + "\n")
    (out / "sensitivity.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("compare", "table"))
    p.add_argument("--out", type=Path, default=Path("results/sensitivity"))
    p.add_argument("--settings", nargs="+", choices=tuple(SETTINGS), default=list(SETTINGS))
    p.add_argument("--domains", nargs="+", choices=DOMAINS, default=list(DOMAINS))
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--experiment", action="append", default=[], metavar="SETTING=DIR")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.what == "compare":
        run_compare(args.out, args.settings, args.domains, args.users, args.seeds)
    else:
        exps = {}
        for item in args.experiment:
            k, _, v = item.partition("=")
            if k not in SETTINGS:
                p.error(f"unknown setting {k!r} in --experiment")
            exps[k] = Path(v)
        write_table(args.out, exps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
