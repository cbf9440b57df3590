"""The studies behind the committed results, one command each, run from the repository root:

    python -m evaluate.reproduction      # results/fair/: the paper's experiment (Table I, H1-H3, figures)
    python -m evaluate.sensitivity       # results/sensitivity/: the verdict per horizon and candidate budget
    python -m evaluate.test_maps         # results/test_maps/: what the test maps and metrics can tell apart
    python -m evaluate.design            # results/design/: environment design, exact screens and bounds
    python -m evaluate.learned_planner   # results/meta_policy/: the shipped meta-policies' quality
    python -m evaluate.queries           # results/queries/: acquisitions, batches, demonstrations
    python -m evaluate.mo                # results/mo/: the MO-Gymnasium environments
    python -m evaluate.mutation          # results/mutation_check.md: formula mistakes against the tests

``--list`` prints a study's steps without running them, ``--part NAME [OPTIONS]`` runs one part
(:mod:`evaluate._study`); docs/reproduction.md lists what each makes.
"""
