"""Why RR's queries carry more information than CRED's: the size and the direction of each query's feature
difference, at the same beliefs as ``cred compare-queries``.

    python -m evaluate.design --part anatomy              # both domains, 10 users of seed 0
    python -m evaluate.design --part anatomy --domain street --users 3 --out /tmp/qa

Under the paper's answer model (Eq. 1, ``P(A) = sigmoid(w . psi)``, ``psi = Phi(A) - Phi(B)``) a query's
information gain (Eq. 2) depends on ``psi`` through two things:

* its **size** ``|psi|`` (Euclidean, in the features' own units): the larger, the less noisy the answer
  at every ``w``, so ``E_w[H(I | w)]`` falls and the gain rises towards ``H(I)``;
* its **direction** ``psi / |psi|``: where the hyperplane ``w . psi = 0`` cuts the belief, which sets
  ``H(I)`` (at most ``log 2``, for a cut through the middle).

For every method's query at each belief this script records the gain, ``|psi|`` and the *direction gain*:
the information gain of ``c psi / |psi|``, the same direction at a common size ``c`` (per domain and
answer count: the median ``|psi|`` of RR's queries over the users). The direction gain answers "if every
method's pair differed by as much as RR's pairs do, whose cut of the belief would be the more
informative?"; it is a diagnostic, not a query anyone could ask (the size is a property of the routes).
It also records ``|psi|_1``: on GridWorld the number of cells by which the two trajectories' terrain
counts differ.

Same users, beliefs, query seeds and methods as :func:`credtorch.study.compare.compare_queries` (its docstring);
gains on the same 5,000 evenly strided belief samples, float64. Statistics: CRED against RR, paired by
user (two-sided Wilcoxon, :func:`credtorch.study.stats.paired_wilcoxon`), for the gain, the size and the
direction gain. Writes ``results/design/anatomy/<domain>.json`` and ``report.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from credtorch.core.metrics import evenly_spaced
from credtorch.core.users import ground_truth_weights
from credtorch.queries.base import InformationConfig
from credtorch.queries.information import information_gain
from credtorch.queries.methods import METHODS
from credtorch.study.compare import ask, compare_seeds, query_seed, random_answer_beliefs, training_map

ROOT = Path(__file__).resolve().parents[2]


def anatomy(domain: str, users: int, seed: int, answers=(3, 10), methods=METHODS) -> dict:
    """Per answer count and method, per-user lists of ``gain``, ``size`` (``|psi|_2``), ``l1``
    (``|psi|_1``) and ``direction_gain`` (module docstring), and the common size ``c``."""
    env, train = training_map(domain)
    weights = ground_truth_weights(train.feature_dim, 10, seed=seed)[:users]
    import botorch.models  # noqa: F401  (as compare-queries: before the first query)

    raw = {k: {m: [] for m in methods} for k in answers}  # (gain, psi, samples) per user
    for u in range(users):
        beliefs = random_answer_beliefs(train, weights[u], seed, u, answers)
        base = compare_seeds(seed, u)[2]
        for k in answers:
            samples = evenly_spaced(beliefs[k].samples, InformationConfig().num_samples).to(torch.float64)
            for m in methods:
                q, _ = ask(m, domain, env, train, beliefs[k], query_seed(base, k))
                raw[k][m].append((float(q.info_gain), q.psi.to(torch.float64), samples, beliefs[k].likelihood))
            print(f"{domain} user {u} k {k}: " + "  ".join(
                f"{m} {raw[k][m][-1][0]:.3f} |psi| {float(raw[k][m][-1][1].norm()):.1f}" for m in methods),
                file=sys.stderr, flush=True)
    out = {"domain": domain, "seed": seed, "users": users, "answers": list(answers), "methods": list(methods),
           "train_map": train.name, "feature_names": list(train.feature_names), "common_size": {}, "values": {}}
    for k in answers:
        c = float(np.median([float(psi.norm()) for _, psi, _, _ in raw[k]["rr"]]))
        out["common_size"][str(k)] = c
        vals = {}
        for m in methods:
            rows = raw[k][m]
            direction = []
            for _, psi, samples, lik in rows:
                n = float(psi.norm())
                unit = psi / n if n > 0 else psi
                direction.append(float(information_gain((c * unit)[None], samples, lik)[0]))
            vals[m] = {"gain": [r[0] for r in rows], "size": [float(r[1].norm()) for r in rows],
                       "l1": [float(r[1].abs().sum()) for r in rows], "direction_gain": direction}
        out["values"][str(k)] = vals
    return out


def markdown(res: dict) -> str:
    from credtorch.queries.methods import DISPLAY_NAMES
    from credtorch.study.stats import bootstrap_mean_ci, paired_wilcoxon

    lines = [f"## {res['domain']}", "",
             f"Users 0-{res['users'] - 1} of seed {res['seed']}; beliefs after k answered random queries on "
             f"{res['train_map']} (as `cred compare-queries`). Mean over users [95 % bootstrap CI]; "
             f"|psi| in the features' units ({', '.join(res['feature_names'])}); direction gain at the common "
             "size c = RR's median |psi|. p: CRED against RR, paired two-sided Wilcoxon over users.", ""]
    for k in map(str, res["answers"]):
        v = res["values"][k]
        lines += [f"After {k} answers (c = {res['common_size'][k]:.3g}):", "",
                  "| method | information gain | abs psi (L2) | abs psi (L1) | direction gain |", "|---|---|---|---|---|"]
        for m in res["methods"]:
            cells = [DISPLAY_NAMES.get(m, m)]
            for key in ("gain", "size", "l1", "direction_gain"):
                ci = bootstrap_mean_ci(v[m][key])
                cells.append(f"{np.mean(v[m][key]):.3g} [{ci.low:.3g}, {ci.high:.3g}]")
            lines.append("| " + " | ".join(cells) + " |")
        if "cred" in v and "rr" in v:
            ps = {key: paired_wilcoxon(v["cred"][key], v["rr"][key]).p for key in ("gain", "size", "direction_gain")}
            lines += ["", "CRED − RR: " + "; ".join(
                f"{key} {np.mean(v['cred'][key]) - np.mean(v['rr'][key]):+.3g} (p {ps[key]:.3g})" for key in ps)]
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domain", choices=("gridworld", "street", "both"), default="both")
    p.add_argument("--users", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=ROOT / "results" / "design" / "anatomy")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    domains = ("gridworld", "street") if a.domain == "both" else (a.domain,)
    a.out.mkdir(parents=True, exist_ok=True)
    parts = ["# What makes a query informative: size and direction of psi (`python -m evaluate.design --part anatomy`)", ""]
    for d in domains:
        res = anatomy(d, a.users, a.seed)
        (a.out / f"{d}.json").write_text(json.dumps(res, indent=1) + "\n")
        parts.append(markdown(res))
    (a.out / "report.md").write_text("\n".join(parts))
    print("\n".join(parts))


if __name__ == "__main__":
    main()
