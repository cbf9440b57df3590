"""Test-map discrimination: what the test maps and the metrics can tell apart. How many distinct optimal
routes the users take on each test map (the paper's three GridWorld test maps have none that detours;
``mill_creek`` and ``water_meadows``, now in Table I, have many), Table I on those maps from the runs' final beliefs, route
diversity per planning model, and the scores of beliefs placed around the truth. Writes ``results/test_maps/``.

    python -m evaluate.test_maps          # every step below (minutes; more_maps reads results/fair/)
    python -m evaluate.test_maps --list   # the steps, nothing run

Parts and what they make:

- ``routes``: ``routes.md`` / ``routes.json``, distinct and detouring routes of the users and of 200 ball
  weights per test map;
- ``more_maps``: ``street.md`` (and ``.json``), Table I per test map with the extra test map ``sf_central``
  added, scored from the final belief samples of ``results/fair/`` (:mod:`evaluate.reproduction`);
- ``planning_models``: ``planning_models.md`` / ``.json``, route diversity and iteration-0 scores per planning
  model on every bundled map;
- ``metric_sensitivity``: ``metric_sensitivity.md``, the test-map scores of beliefs ``w + eps N(0, I)``;
- ``street_features``: ``street_features.md``, the distinct optimal routes of 40 unit-ball users per bundled
  street map under each street feature set.
"""

from evaluate._study import Study, part

_OUT = "results/test_maps"

STUDY = Study(
    name="test_maps",
    summary="routes per test map, Table I on more test maps, route diversity per planning model, metric "
            "sensitivity",
    folder=f"{_OUT}/",
    parts={"routes": "routes", "more_maps": "more_maps", "planning_models": "planning_models",
           "metric_sensitivity": "metric_sensitivity", "street_features": "street_features"},
    steps=(
        part("routes", "--out", _OUT),
        part("more_maps", "--results", "results/fair/street/results.json", "--maps", "sf_central",
             "--out", f"{_OUT}/street.md"),
        part("planning_models", "--out", f"{_OUT}/planning_models"),
        part("metric_sensitivity", "--out", f"{_OUT}/metric_sensitivity.md"),
        part("street_features", "--out", f"{_OUT}/street_features.md"),
    ),
    notes=("more_maps reads results/fair/<domain>/results.json (python -m evaluate.reproduction).",),
)
