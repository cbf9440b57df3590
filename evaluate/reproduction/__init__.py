"""Reproduction: the paper's experiment (Sec. V) under the default horizon ``2e``, and the two shipped methods
beyond the paper's five (CR+walks, CRED+walks) in full runs beside them. Writes ``results/fair/``.

    python -m evaluate.reproduction          # every step below (hours on 2 cores)
    python -m evaluate.reproduction --list   # the steps, nothing run

Steps: ``cred experiment --domain both --seeds 0 1 2`` (10 users a seed, 30 queries, the five methods:
``results/fair/{gridworld,street}/``, Table I in ``table.md``, H1-H3 in ``report.md``, the figures
``entropy.png``, ``info_gain.png``, ``metrics_boxplots.png``, ``learning_curves.png``); then per new method
its runs of seed 0 (``results/fair/{walks,cred_walks,cred_walks_matched}/``; CRED+walks also at CRED's own pair
budget, ``cred-walks-matched``: 10 counterfactual routes and 10 walks an environment), merged with seed 0's runs of the five
(``with_paper_methods/``) and compared with each of them (``stats.md``: :mod:`.method_vs_paper`).

Parts: ``method_vs_paper`` (one method against the paper's five in merged runs), ``first_difference`` (where
two experiments' runs of the same users part: ``street/first_difference.md``, the street runs under ``2e``
against those made under ``S-1``) and ``seed_runs`` (copy the finished runs of some methods into a new runs
folder, so that ``cred experiment`` recomputes only the others).
"""

from evaluate._study import Study, cred, part


def _beside_the_five(method: str, folder: str) -> list:
    """``method``'s runs of seed 0, merged with seed 0's runs of the five, and the comparison (``stats.md``)."""
    steps = [cred("experiment", "--domain", "both", "--seeds", "0", "--methods", method, "--workers", "2",
                  "--out", f"results/fair/{folder}")]
    steps += [cred("report", "--results", f"results/fair/{d}/seed0/results.json",
                   f"results/fair/{folder}/{d}/results.json", "--out", f"results/fair/{folder}/{d}/with_paper_methods")
              for d in ("gridworld", "street")]
    steps.append(part("method_vs_paper", "--method", method, "--results",
                      *(f"results/fair/{folder}/{d}/with_paper_methods/results.json" for d in ("gridworld", "street")),
                      "--out", f"results/fair/{folder}/stats.md"))
    return steps


STUDY = Study(
    name="reproduction",
    summary="the paper's experiment under the default horizon 2e, and CR+walks / CRED+walks (also at CRED's "
            "pair budget) beside it",
    folder="results/fair/",
    parts={"method_vs_paper": "method_vs_paper", "seed_runs": "seed_runs", "first_difference": "first_difference"},
    steps=(cred("experiment", "--domain", "both", "--seeds", "0", "1", "2", "--workers", "2", "--out", "results/fair"),
           part("first_difference", "--seed", "0", "--old", "results/cred_surrogate/seed0/street/results.json",
                "--new", "results/fair/street/results.json", "--out", "results/fair/street/first_difference.md"),
           *_beside_the_five("cr-walks", "walks"), *_beside_the_five("cred-walks", "cred_walks"),
           *_beside_the_five("cred-walks-matched", "cred_walks_matched")),
)
