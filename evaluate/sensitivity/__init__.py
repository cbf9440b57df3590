"""Sensitivity: how the verdict moves with the setting. Every method's query at the same beliefs and the
experiment's Table I under the horizons ``shortest``, ``2e`` and ``S-1`` and under matched candidate budgets
(RR with 20 walks, CR with 100 weights); CR's two diversity rules; and generators beyond the paper at the same
beliefs. Writes ``results/sensitivity/``.

    python -m evaluate.sensitivity          # every step below
    python -m evaluate.sensitivity --list   # the steps, nothing run

Parts and what they make:

- ``settings`` (``compare``: ``compare_<domain>_<setting>.json``; ``table``: ``sensitivity.md`` and ``.json``,
  the same-belief gains and Table I per setting), reading the experiments ``shortest/``, ``budget_rr20/``,
  ``budget_cr100/`` (``cred experiment``), ``results/fair/`` (``2e``, :mod:`evaluate.reproduction`) and
  ``results/cred_surrogate/`` (``S-1``, made before the horizon was a setting);
- ``diversity``: ``diversity/diversity.md``, CR's and CRED's cosine rule against route diversity;
- ``beyond``: ``beyond/beyond.md``, RR+ED, CR+walks and CRED+walks against the paper's five.
"""

from evaluate._study import Study, cred, part

_OUT = "results/sensitivity"

STUDY = Study(
    name="sensitivity",
    summary="the same-belief gains and Table I per horizon and candidate budget; CR's diversity rules; "
            "generators beyond the paper",
    folder=f"{_OUT}/",
    parts={"settings": "settings", "diversity": "diversity", "beyond": "beyond"},
    steps=(
        part("settings", "compare", "--out", _OUT, "--settings", "2e", "RR 20", "CR 100", "--users", "10",
             "--seeds", "0", "1", "2"),
        part("settings", "compare", "--out", _OUT, "--settings", "shortest", "S-1", "--users", "10", "--seeds", "0"),
        cred("experiment", "--domain", "both", "--seeds", "0", "1", "2", "--methods", "rr", "--candidates", "20",
             "--out", f"{_OUT}/budget_rr20"),
        cred("experiment", "--domain", "both", "--seeds", "0", "1", "2", "--methods", "cr", "--candidates", "100",
             "--out", f"{_OUT}/budget_cr100"),
        cred("experiment", "--domain", "both", "--seeds", "0", "1", "2", "--horizon", "shortest",
             "--out", f"{_OUT}/shortest"),
        part("settings", "table", "--out", _OUT, "--experiment", "2e=results/fair",
             "--experiment", "S-1=results/cred_surrogate", "--experiment", f"shortest={_OUT}/shortest",
             "--experiment", f"RR 20={_OUT}/budget_rr20", "--experiment", f"CR 100={_OUT}/budget_cr100"),
        part("diversity", "--out", f"{_OUT}/diversity", "--users", "10", "--seeds", "0"),
        part("beyond", "--out", f"{_OUT}/beyond", "--users", "10", "--seeds", "0"),
    ),
    notes=("The table's 2e rows read results/fair/ (python -m evaluate.reproduction) and its S-1 rows "
           "results/cred_surrogate/ (made before the horizon was a setting; docs/reproduction.md).",),
)
