"""Learned planner: how good the shipped meta-policies are. Agreement with exact value iteration, route-return
gaps and the checked planner's fallbacks on the bundled test maps, held-out generated maps and larger maps;
the agreement by distance to the goal and the network's cost-to-go error there; and the experiment with
``--planner checked`` against ``--planner exact``. Writes ``results/meta_policy/``.

    python -m evaluate.learned_planner          # every step below
    python -m evaluate.learned_planner --list   # the steps, nothing run

Parts and what they make:

- ``quality``: ``report.md``, ``metrics.json`` and ``agreement.png`` (agreement per lookahead), and with
  ``--checkpoint`` the same for a candidate network (``coarse/``, ``envelope/``, ``far_weight/``,
  ``residual/``, ``grid_bellman/``: networks tried and not shipped, their training commands in each README);
- ``cost_to_go``: ``by_hops/cost_to_go_error.json``, the network's cost-to-go error by distance to the goal;
- ``checked_vs_exact``: ``checked_vs_exact.md``, Table I of ``checked/`` (``cred experiment --planner
  checked``) against the exact planner's runs of the same users.
"""

from evaluate._study import Study, cred, part

_OUT = "results/meta_policy"

STUDY = Study(
    name="learned_planner",
    summary="the shipped meta-policies' quality, their error by distance to the goal, the checked planner in "
            "the experiment",
    folder=f"{_OUT}/",
    parts={"quality": "quality", "cost_to_go": "cost_to_go", "checked_vs_exact": "checked_vs_exact"},
    steps=(
        part("quality", "--out", _OUT),
        part("quality", "--domains", "gridworld", "--lookaheads", "16", "--threads", "1", "--checkpoint",
             "checkpoints/meta_policy/gridworld", "--out", f"{_OUT}/by_hops"),
        part("cost_to_go", "--out", f"{_OUT}/by_hops/cost_to_go_error.json"),
        *(cred("experiment", "--domain", d, "--seed", "0", "--planner", "checked", "--methods", "mbp", "cr", "cred",
               "--out", f"{_OUT}/checked/{d}") for d in ("gridworld", "street")),
        part("checked_vs_exact",
             *(a for d in ("gridworld", "street") for a in (
                 "--pair", d, f"results/cred_surrogate/seed0/{d}/results.json", f"{_OUT}/checked/{d}/results.json")),
             "--out", f"{_OUT}/checked_vs_exact.md"),
    ),
    notes=("checked_vs_exact compares with results/cred_surrogate/seed0 (the exact planner's runs of the same "
           "users, made before the horizon was a setting).",
           "The networks tried and not shipped are trained by train/train_meta_policy.py (each folder's README) "
           "and scored by --part quality --checkpoint DIR."),
)
