"""Queries: what to ask and how much. CR on GridWorld under each of the six acquisitions (full runs and the
same beliefs), batches of 5 and 10 questions by every batch rule against one question a round, and three
demonstrations before the queries against none on the street network. Writes ``results/queries/``.

    python -m evaluate.queries          # every step below (about 40 min, one thread)
    python -m evaluate.queries --list   # the steps, nothing run

Parts and what they make:

- ``acquisitions``: ``acquisitions/acquisitions.md`` (the tables against mutual information, full runs and
  same beliefs), ``acquisitions.json`` and ``learning_curves.png`` (policy accuracy per answer): CR on
  GridWorld, 10 users of seed 0; and ``acquisitions/{gridworld,street}_30_users/``, 30 users (seeds 0-2);
  ``acquisitions/{gridworld,street}_cred_30_users/``, the same on CRED;
- ``batches``: ``batches/{gridworld,street}/batch.md`` and ``batch.json`` (every run, the means and the
  paired tests), CR, 30 users (seeds 0-2);
- ``demonstrations``: ``demonstrations/demonstrations.md`` / ``.json``, with − without demonstrations per
  metric at iterations 0, 3 and 15.
"""

from evaluate._study import Study, part

_OUT = "results/queries"

STUDY = Study(
    name="queries",
    summary="acquisitions, batch sizes and rules, demonstrations before the queries",
    folder=f"{_OUT}/",
    parts={"acquisitions": "acquisitions", "batches": "batches", "demonstrations": "demonstrations"},
    steps=(part("acquisitions", "--out", f"{_OUT}/acquisitions"),
           *(part("acquisitions", "--domain", d, "--seeds", "0", "1", "2", "--users", "10", "--answers", "15",
                  "--workers", "2", "--out", f"{_OUT}/acquisitions/{d}_30_users") for d in ("gridworld", "street")),
           *(part("acquisitions", "--domain", d, "--method", "cred", "--seeds", "0", "1", "2", "--users", "10",
                  "--answers", "15", "--workers", "2", "--out", f"{_OUT}/acquisitions/{d}_cred_30_users")
             for d in ("gridworld", "street")),
           *(part("batches", "--domain", d, "--method", "cr", "--seeds", "0", "1", "2", "--users", "10",
                  "--workers", "2", "--out", f"{_OUT}/batches/{d}") for d in ("gridworld", "street")),
           part("demonstrations", "--out", f"{_OUT}/demonstrations")),
)
