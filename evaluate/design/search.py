"""Environment design strategies for CRED, side by side: information gain of the chosen query and seconds.

    python -m evaluate.design --part search --domain street --users 5 --seed 7
    python -m evaluate.design --part search --domain gridworld --users 5 --seed 7 --variants bo surrogate

At the same beliefs as ``cred compare-queries`` (each user's belief after 3 and 10 answers to random RR
queries on the training map, :func:`credtorch.study.compare.random_answer_beliefs`; the users of ``--seed``, which
should differ from the seeds the results are reported on, since these runs choose the defaults), every
variant asks one CRED query with the same query seed; RR and CR are the references. Variants:

- ``bo``: Algorithm 2 as the paper has it, :class:`EnvironmentDesign` (16 Sobol + 4 GP-UCB steps);
- ``surrogate``: :class:`SurrogateDesign` with its defaults (CRED's default);
- ``surrogate-noascent``: the same without gradient steps (screening only);
- ``surrogate-big``: twice the screen, starts, steps and exact checks;
- ``surrogate-checks``: every refined start checked exactly (``exact_checks = starts``, plus half as many
  screened ones);
- ``surrogate-samples``: four times the belief samples in the surrogate's gain;
- ``surrogate-m40``: CR with M = 40 counterfactual weights (of N = 200 drawn) instead of 20 (of 100):
  780 pairs per checked environment instead of 190;
- ``bo-graph`` and ``surrogate-graph``: BO and :class:`SurrogateDesign` in the street graph VAE's latent
  space (:mod:`credtorch.queries.graph_design`; street only);
- ``exact-search``: a diagnostic, not a method (about 40x a query's time): :class:`ExactSearch`, the
  default design's exactly checked environments refined by an evolution strategy on the *exact* gain
  (2,560 more exact evaluations). It asks whether the design space holds queries that beat RR, which a
  better optimiser could find, or whether the space itself is the limit.

Every variant's trajectories (RR's walks, CR's routes in every designed environment) are capped at the
trajectory horizon ``--horizon`` (:mod:`credtorch.planning.horizon`; default ``2e``, 56 moves on the 15 x 15
grids, 8 on the street network; ``results/design_search/`` ran RR's walks to ``S-1``), recorded in the output.

Writes ``results/design/search/<domain>.json`` and ``.md``: mean information gain over users (95 %
bootstrap interval), mean seconds, and each variant minus ``bo`` (paired Wilcoxon over users).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from credtorch.core.users import ground_truth_weights
from credtorch.planning.horizon import DEFAULT_HORIZON, parse_horizon
from credtorch.queries.counterfactual import Counterfactual, CounterfactualConfig
from credtorch.queries.design import EnvironmentDesign, SurrogateDesign, SurrogateDesignConfig, gain_of
from credtorch.queries.methods import design_space, make_generator
from credtorch.study.compare import BELIEF_HORIZON, ask, compare_seeds, query_seed, random_answer_beliefs, training_map

ROOT = Path(__file__).resolve().parents[2]
VARIANTS = ("rr", "cr", "bo", "surrogate", "surrogate-noascent", "surrogate-big", "surrogate-checks",
            "surrogate-samples", "surrogate-m40", "bo-graph", "surrogate-graph", "exact-search")
GRAPH_VARIANTS = ("bo-graph", "surrogate-graph")
#: variants whose generator keeps state between queries (RR keeps the pool of routes it drew at its first
#: query), so each query gets a fresh one, its pool from this query's seed (not user 0's)
FRESH_PER_QUERY = ("rr",)


class ExactSearch(SurrogateDesign):
    """The default surrogate design, then an elitist evolution strategy on the exact gain.

    The exact best-pair gain ``F(theta)`` (:class:`SurrogateDesign`) is piecewise smooth in ``theta``: while
    the counterfactual weights ``W`` keep their routes, the routes' features move continuously with the
    environment (on the street network they are sums of the design's street parameters). So local search
    on exact evaluations climbs it where the surrogate's gradient is wrong. From the ``exact_checks * 3 / 2``
    candidates of the default design, each of ``generations`` generations perturbs each of the ``elite``
    best points found so far ``children`` times with Gaussian steps of ``sigma * decay ** g`` in the unit
    box (clipped, rounded to the design's ``1 / grid`` lattice) and evaluates CR exactly in every child
    with the same ``W``; the best exact query over everything evaluated is returned (ties: the first).
    """

    def __init__(self, *args, generations: int = 40, elite: int = 8, children: int = 8,
                 sigma: float = 0.08, decay: float = 0.93, **kw) -> None:
        super().__init__(*args, **kw)
        self.generations, self.elite, self.children, self.sigma, self.decay = (
            generations, elite, children, sigma, decay)

    def design(self, belief, rng: torch.Generator):
        W, X = self.candidates(belief, rng)
        queries = self.inner.queries_for_weights(belief, self.environments(X), W)
        gain = torch.tensor([gain_of(q) for q in queries], dtype=torch.float64)
        grid = self.config.grid
        for g in range(self.generations):
            top = torch.sort(-gain, stable=True).indices[: self.elite]
            parents = X[top].repeat_interleave(self.children, dim=0)  # [elite * children, d]
            step = torch.randn(parents.shape, generator=rng, dtype=torch.float64) * self.sigma * self.decay ** g
            kids = torch.round((parents + step).clamp(0.0, 1.0) * grid) / grid
            new = self.inner.queries_for_weights(belief, self.environments(kids), W)
            X = torch.cat([X, kids])
            queries += new
            gain = torch.cat([gain, torch.tensor([gain_of(q) for q in new], dtype=torch.float64)])
        return self.best(queries)


def build(variant: str, domain: str, env, grid_vae: Path | None = None, surrogate: Path | None = None,
          horizon: str = DEFAULT_HORIZON):
    """The generator of ``variant``, its trajectories capped at ``horizon``'s ``T``; ``grid_vae`` and
    ``surrogate``: a candidate grid VAE checkpoint whose latent space GridWorld designs in, and the surrogate
    trained for that space (``--grid-vae``)."""
    return _build(variant, domain, env, grid_vae, surrogate, horizon).with_horizon(horizon)


def _build(variant: str, domain: str, env, grid_vae: Path | None, surrogate: Path | None, horizon: str):
    from credtorch.nn.surrogate import default_checkpoint, load_surrogate

    if variant in ("rr", "cr"):
        return make_generator(variant, domain, env, horizon=horizon)
    if variant == "bo":
        return EnvironmentDesign(Counterfactual(), design_space(domain, env, grid_vae=grid_vae))
    if variant == "bo-graph":
        from credtorch.queries.graph_design import load_street_latent_space

        return EnvironmentDesign(Counterfactual(), load_street_latent_space())
    if variant == "surrogate-graph":
        from credtorch.queries.graph_design import load_street_latent_space

        space = load_street_latent_space()
    else:
        space = design_space(domain, env, grid_vae=grid_vae)
    net, _ = load_surrogate(surrogate or default_checkpoint(space), space)
    cfg = SurrogateDesignConfig()
    if variant == "surrogate-noascent":
        cfg = replace(cfg, steps=0)
    elif variant == "surrogate-checks":
        cfg = replace(cfg, exact_checks=cfg.starts)
    elif variant == "surrogate-samples":
        cfg = replace(cfg, info_samples=4 * cfg.info_samples)
    elif variant == "surrogate-big":
        cfg = replace(cfg, screen=2 * cfg.screen, starts=2 * cfg.starts, steps=2 * cfg.steps,
                      exact_checks=2 * cfg.exact_checks)
    inner = Counterfactual(CounterfactualConfig(num_samples=200, num_diverse=40)) if variant == "surrogate-m40" \
        else Counterfactual()
    return (ExactSearch if variant == "exact-search" else SurrogateDesign)(inner, space, net, cfg)


def run(domain: str, users: int, seed: int, variants: list[str], answers=(3, 10),
        grid_vae: Path | None = None, surrogate: Path | None = None, horizon: str = DEFAULT_HORIZON) -> dict:
    import botorch.models  # noqa: F401  (import before the first timed call)

    rule = parse_horizon(horizon)
    env, train = training_map(domain)
    weights = ground_truth_weights(train.feature_dim, 10, seed=seed)[:users]
    gens = {v: build(v, domain, env, grid_vae, surrogate, rule.rule) for v in variants if v not in FRESH_PER_QUERY}
    gains = {k: {v: [] for v in variants} for k in answers}
    secs = {k: {v: [] for v in variants} for k in answers}
    for u in range(users):
        beliefs = random_answer_beliefs(train, weights[u], seed, u, answers)
        base = compare_seeds(seed, u)[2]
        for k in answers:
            for v in variants:
                qs = query_seed(base, k)
                if v in FRESH_PER_QUERY:  # built per query, as ``cred compare-queries`` asks it
                    q, sec = ask(v, domain, env, train, beliefs[k], qs, rule.rule)
                else:
                    t0 = time.perf_counter()
                    q = gens[v].propose(beliefs[k], train, torch.Generator().manual_seed(qs))
                    sec = time.perf_counter() - t0
                secs[k][v].append(sec)
                gains[k][v].append(gain_of(q))  # 0 where no query (never two different routes)
            print(f"user {u} k {k}: " + "  ".join(f"{v} {gains[k][v][-1]:.3f} ({secs[k][v][-1]:.2f}s)"
                                                  for v in variants), flush=True)
    out = {"domain": domain, "seed": seed, "users": users, "answers": list(answers), "variants": variants,
           "horizon": {"rule": rule.rule, "moves": {train.name: rule.moves(train)}}, "belief_horizon": BELIEF_HORIZON,
           "gains": {str(k): gains[k] for k in answers}, "seconds": {str(k): secs[k] for k in answers}}
    if grid_vae is not None:
        out["grid_vae"], out["surrogate"] = str(grid_vae), str(surrogate)
    return out


def merge_previous(path: Path, res: dict) -> dict:
    """``res`` plus the variants of an earlier run in ``path`` that this one did not rerun, when that run had
    the same domain, seed, users, answers, horizon and belief horizon (the same beliefs, query seeds and
    trajectories); otherwise ``res`` alone. So ``--variants rr`` redoes one row and keeps the others."""
    if not path.is_file():
        return res
    old = json.loads(path.read_text())
    if any(old.get(k) != res.get(k) for k in ("domain", "seed", "users", "answers", "horizon", "belief_horizon")):
        return res
    keep = [v for v in old["variants"] if v not in res["variants"]]
    order = [v for v in old["variants"] if v in keep or v in res["variants"]]
    order += [v for v in res["variants"] if v not in order]
    merged = {**res, "variants": order}
    for key in ("gains", "seconds"):
        merged[key] = {k: {v: (res[key][k][v] if v in res["variants"] else old[key][k][v]) for v in order}
                       for k in res[key]}
    return merged


def markdown(res: dict) -> str:
    from credtorch.study.stats import bootstrap_mean_ci, paired_wilcoxon

    lines = [f"{res['domain']}: CRED's environment design strategies at the same beliefs (users 0-{res['users'] - 1} "
             f"of seed {res['seed']}, beliefs after k random answers made with {res.get('belief_horizon', 'S-1')} "
             f"walks); trajectory horizon {res.get('horizon', {}).get('rule', 'S-1')} ("
             + ", ".join(f"{v} moves on {m}" for m, v in res.get("horizon", {}).get("moves", {}).items())
             + "); information gain (nats), mean over users [95 % bootstrap CI]; seconds per query", "",
             "| variant | " + " | ".join(f"gain after {k}" for k in res["answers"]) + " | seconds | "
             + " | ".join(f"− bo at {k} (p)" for k in res["answers"]) + " |",
             "|---|" + "---|" * (2 * len(res["answers"]) + 1)]
    for v in res["variants"]:
        cells = [v]
        for k in map(str, res["answers"]):
            x = res["gains"][k][v]
            ci = bootstrap_mean_ci(x)
            cells.append(f"{np.mean(x):.3f} [{ci.low:.3f}, {ci.high:.3f}]")
        cells.append(f"{np.mean([np.mean(res['seconds'][str(k)][v]) for k in res['answers']]):.2f}")
        for k in map(str, res["answers"]):
            if "bo" in res["variants"] and v != "bo":
                d = np.array(res["gains"][k][v]) - np.array(res["gains"][k]["bo"])
                p = paired_wilcoxon(res["gains"][k][v], res["gains"][k]["bo"]).p
                cells.append(f"{d.mean():+.3f} (p {p:.3g})")
            else:
                cells.append("–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\np: two-sided paired Wilcoxon signed-rank over users (no correction: a tuning study).\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domain", choices=("gridworld", "street"), required=True)
    p.add_argument("--users", type=int, default=5)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--variants", nargs="+", choices=VARIANTS)
    p.add_argument("--grid-vae", type=Path, help="GridWorld: design in this grid VAE checkpoint's latent space "
                   "(needs --surrogate, trained for it with train/train_surrogate.py --grid-vae, and its own --out)")
    p.add_argument("--surrogate", type=Path, help="the surrogate checkpoint for --grid-vae's space")
    p.add_argument("--horizon", default=DEFAULT_HORIZON,
                   help="trajectory horizon of every variant's trajectories (credtorch.planning.horizon; default 2e)")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design" / "search")
    a = p.parse_args(argv)
    if a.grid_vae is not None and (a.domain != "gridworld" or a.surrogate is None
                                   or a.out in (ROOT / "results" / "design_search",
                                                ROOT / "results" / "design" / "search")):
        p.error("--grid-vae needs --domain gridworld, --surrogate and its own --out")
    torch.set_num_threads(1)
    variants = a.variants or [v for v in VARIANTS if v not in GRAPH_VARIANTS or a.domain == "street"]
    res = run(a.domain, a.users, a.seed, variants, grid_vae=a.grid_vae, surrogate=a.surrogate, horizon=a.horizon)
    res = merge_previous(a.out / f"{a.domain}.json", res)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"{a.domain}.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / f"{a.domain}.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
