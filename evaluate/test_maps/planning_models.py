"""Which planning model? Route diversity and iteration-0 accuracy of the candidates, per bundled map.

    python -m evaluate.test_maps --part planning_models --out results/test_maps/planning_models

The question: a model under which, for every ``||w|| <= 1``, the optimal route reaches the goal and
never enters a state twice, *and* the preferences still matter. For each bundled map and each candidate
(:data:`credtorch.envs.mdp.MODELS`, plus ``route-cost`` with a larger margin ``delta = 0.25`` to show how
the margin trades diversity) it reports, with the library's own functions:

- route diversity (:func:`credtorch.core.metrics.route_diversity`) of ``--weights`` weights uniform in the unit
  ball (seed ``--seed``): distinct optimal routes, distinct simple ones, the share of weights whose route
  revisits a state, the share that reach the goal, and the moves of ``w = 0``'s route against the fewest;
- iteration-0 scores (:func:`credtorch.core.metrics.policy_metrics`): the prior belief (uniform on the ball,
  ``--samples`` evenly strided draws) scored against each of the 10 ground-truth users of the experiment
  (seed ``--seed``): mean policy accuracy, Jaccard and reward difference. The paper reports an
  iteration-0 street accuracy of about 0.90.

Writes ``OUT.md`` and ``OUT.json``. No test map tunes anything here: the model was fixed by the guarantee
(module docstring of :mod:`credtorch.envs.mdp`) before these numbers were computed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from credtorch.belief import Belief, sample_unit_ball
from credtorch.core.metrics import policy_metrics, route_diversity
from credtorch.core.users import ground_truth_weights
from credtorch.envs import BUNDLED, load_mdp
from credtorch.envs.mdp import MODELS, PlanningModel

CANDIDATES = [*MODELS.values(), PlanningModel("route-cost, delta 0.25", step_cost=1.25, finite_horizon=False)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=int, default=200)
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/test_maps/planning_models")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for name, bm in BUNDLED.items():
        base = load_mdp(name)
        d = base.feature_dim
        w = sample_unit_ball(args.weights, d, torch.Generator().manual_seed(args.seed))
        users = ground_truth_weights(d, num_users=10, seed=args.seed)
        prior = Belief.prior(d, torch.Generator().manual_seed(args.seed), num_samples=10_000).samples
        for model in CANDIDATES:
            mdp = base.with_model(model)
            div = route_diversity(mdp, w)
            m = [policy_metrics(mdp, u, prior, args.samples) for u in users]
            rows.append({"map": name, "domain": bm.domain, "role": bm.role, "model": model.name,
                         **div.as_dict(),
                         "iter0_policy_accuracy": sum(x.policy_accuracy for x in m) / len(m),
                         "iter0_jaccard": sum(x.jaccard for x in m) / len(m),
                         "iter0_reward_difference_pct": sum(x.reward_difference_pct for x in m) / len(m)})
            r = rows[-1]
            print(f"{name:>16} {model.name:>22}: {r['distinct']:3d} routes ({r['distinct_simple']} simple), "
                  f"revisit {r['revisit_share']:.2f}, w=0 {r['zero_weight_moves']}/{r['fewest_moves']} moves, "
                  f"iteration-0 accuracy {r['iter0_policy_accuracy']:.3f}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))
    lines = [f"# Planning models compared ({args.weights} weights uniform in the ball, seed {args.seed}; "
             f"iteration-0 = the prior against the 10 ground-truth users)", "",
             "Written by `python -m evaluate.test_maps --part planning_models`. Routes: distinct optimal routes (of them "
             "simple, i.e. never entering a state twice); revisit: share of weights whose optimal route enters "
             "a state twice; w = 0: moves of the zero weight's route / fewest moves to the goal.", "",
             "| map | role | model | routes (simple) | revisit | reach | w = 0 moves | iteration-0 accuracy "
             "| iteration-0 Jaccard | iteration-0 reward diff. % |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['map']} | {r['role']} | {r['model']} | {r['distinct']} ({r['distinct_simple']}) | "
                     f"{r['revisit_share']:.2f} | {r['reach_share']:.2f} | {r['zero_weight_moves']} / "
                     f"{r['fewest_moves']} | {r['iter0_policy_accuracy']:.3f} | {r['iter0_jaccard']:.3f} | "
                     f"{r['iter0_reward_difference_pct']:.2f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
