"""How much information gain does more Bayesian optimisation buy? A study of the environment-design budget.

    python -m evaluate.design --part ed_budget --domain gridworld --out results/design/ed_budget/gridworld.json
    python -m evaluate.design --part ed_budget --domain street --users 3 --answers 2 --seeds 1   # a quick look

For each of the first ``--users`` ground-truth users, a belief is built by answering ``--answers`` CR
queries on the training map (the user's simulated answers, as in the experiment). At each such belief,
every budget in ``--budgets`` (``INITIAL+BO``: Sobol environments, then GP-UCB steps) proposes a CRED query
``--seeds`` times; the study records the information gain of the chosen query and the seconds it took.
For reference, the same belief gets an RR query and a CR query (no environment design) in the training map.

Only the training map and the designed environments are used: nothing here looks at a test map, so the
defaults it informs are not tuned on the test maps. Output: a markdown table on stdout (mean over users x
answers x seeds), and with ``--out FILE.json`` every value in that file and the table beside it (``FILE.md``). A progress bar on stderr counts the proposed queries (and
the beliefs built); ``--quiet`` turns it off.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from credtorch.belief import Belief
from credtorch.core.loop import LoopConfig, active_preference_learning
from credtorch.core.users import SimulatedUser, ground_truth_weights
from credtorch.envs import load_environment
from credtorch.queries.counterfactual import Counterfactual
from credtorch.queries.design import EnvironmentDesign, EnvironmentDesignConfig
from credtorch.queries.methods import DEFAULT_TRAIN_MAP, design_space, make_generator


def parse_budget(text: str) -> tuple[int, int]:
    a, _, b = text.partition("+")
    return int(a), int(b or 0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domain", choices=("gridworld", "street"), required=True)
    p.add_argument("--users", type=int, default=5)
    p.add_argument("--answers", type=int, nargs="+", default=[3, 10], help="answers before the measurement")
    p.add_argument("--budgets", nargs="+", default=["16+0", "16+4", "16+12", "48+0", "32+8"])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path)
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from tqdm import tqdm

    env = load_environment(DEFAULT_TRAIN_MAP[args.domain])
    train = env.to_mdp()
    space = design_space(args.domain, env)
    users = ground_truth_weights(train.feature_dim, num_users=10, seed=args.seed)[: args.users]
    rows: list[dict] = []
    # per (user, answers): the belief, an RR and a CR query, and seeds x budgets CRED queries
    steps = len(users) * len(args.answers) * (3 + args.seeds * len(args.budgets))
    bar = tqdm(total=steps, desc=f"ed_budget {args.domain}", unit="step", file=sys.stderr, disable=args.quiet)
    for u, w in enumerate(users):
        for k in args.answers:
            bar.set_postfix_str(f"user {u}, {k} answers", refresh=False)
            rng = torch.Generator().manual_seed(1000 * args.seed + u)
            user = SimulatedUser(w, torch.Generator().manual_seed(2000 * args.seed + u))
            belief, _ = active_preference_learning(Counterfactual(), user, Belief.prior(train.feature_dim, rng),
                                                   train, rng, LoopConfig(iterations=k))
            bar.update()
            for name in ("rr", "cr"):
                gen = make_generator(name, args.domain, env)
                t = time.perf_counter()
                q = gen.propose(belief, train, torch.Generator().manual_seed(u))
                rows.append({"user": u, "answers": k, "method": name, "seed": 0,
                             "info_gain": float(q.info_gain), "seconds": time.perf_counter() - t})
                bar.update()
            for budget in args.budgets:
                n0, n_bo = parse_budget(budget)
                ed = EnvironmentDesign(Counterfactual(), space, EnvironmentDesignConfig(num_initial=n0,
                                                                                        bo_iterations=n_bo))
                for s in range(args.seeds):
                    t = time.perf_counter()
                    q = ed.propose(belief, train, torch.Generator().manual_seed(10_000 + 100 * u + s))
                    rows.append({"user": u, "answers": k, "method": f"cred {budget}", "seed": s,
                                 "info_gain": float(q.info_gain), "seconds": time.perf_counter() - t})
                    bar.update()
    bar.close()
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"domain": args.domain, "args": {k: str(v) for k, v in vars(args).items()},
                                        "rows": rows}, indent=1))
    lines = [f"{args.domain}: information gain of the chosen query (mean ± std over users x seeds), seconds per query",
             "| method | " + " | ".join(f"after {k} answers" for k in args.answers) + " | seconds |",
             "|---|" + "---|" * (len(args.answers) + 1)]
    for m in dict.fromkeys(r["method"] for r in rows):
        cells = []
        for k in args.answers:
            v = np.array([r["info_gain"] for r in rows if r["method"] == m and r["answers"] == k])
            cells.append(f"{v.mean():.3f} ± {v.std():.3f}")
        secs = np.mean([r["seconds"] for r in rows if r["method"] == m])
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {secs:.2f} |")
    print("\n".join(lines))
    if args.out:
        args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
