"""Mutation check: do the tests catch wrong formulas? 27 deliberate mistakes in the metrics, the likelihood,
the information gain, the counterfactual selection, environment design, MCMC and the planning model, each
applied to a copy of the repository and run against the tests that cover it. Writes
``results/mutation_check.md`` (the table: which test group kills each mutant). Run by hand, not in CI.

    python -m evaluate.mutation                     # every mutant (about ten minutes on two busy cores)
    python -m evaluate.mutation --part check 3 7    # mutants 3 and 7 only: printed, nothing written
"""

from evaluate._study import Study, part

STUDY = Study(
    name="mutation",
    summary="deliberate formula mistakes against the test suite",
    folder="results/mutation_check.md",
    parts={"check": "check"},
    steps=(part("check"),),
)
