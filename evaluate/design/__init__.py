"""Design: where CRED's queries come from and how good they can be on GridWorld. CRED's environment-design
strategies side by side, exact screens of 15 x 15 terrain and maze spaces, a better grid VAE, the exact bound
``G(L)`` on any pair of routes, the size and direction of each method's queries, the street graph VAE's
latent as a design space, and the BO budget. Writes ``results/design/``.

    python -m evaluate.design          # every step below (hours on 2 cores)
    python -m evaluate.design --list   # the steps, nothing run

Parts and what they make (each under ``results/design/<part>/``):

- ``search``: ``<domain>.md`` / ``.json``, the design strategies' information gain and seconds at the same
  beliefs (BO, the surrogate and its variants, an exact search);
- ``screen``: ``grid_screen.md``, the best exact CR gain over random maps of each terrain and maze space;
- ``grid_vae``: ``report.md``, a candidate grid VAE against the shipped one (reconstruction and design gain);
- ``bound``: ``grid_bound.md``, the exact bound ``G(L)`` beside RR's and CRED's queries;
- ``anatomy``: ``report.md``, the size ``|psi|`` and the direction gain of every method's query;
- ``graph_space``: ``street/`` (an experiment) and ``comparison.md``, CRED over the street graph VAE's latent
  against the raw street parameters;
- ``ed_budget``: ``<domain>.md`` / ``.json``, information gain against the BO budget.

``results/design/redone.md`` sums up ``search``, ``screen``, ``grid_vae`` and ``bound`` under the default
horizon ``2e`` against the same studies under ``S-1`` (``results/design_search/``, ``results/query_anatomy/``,
``results/grid_vae_candidate/``).
"""

from evaluate._study import Study, part, script

_OUT = "results/design"
_CANDIDATE = "results/grid_vae_candidate"
_BUDGETS = ("--budgets", "16+0", "16+4", "16+12", "48+0", "32+8", "64+0")

STUDY = Study(
    name="design",
    summary="CRED's design strategies, exact terrain screens, a better grid VAE, the exact bound G(L), the "
            "queries' size and direction, the graph VAE's latent, the BO budget",
    folder=f"{_OUT}/",
    parts={"search": "search", "screen": "screen", "grid_vae": "grid_vae", "bound": "bound", "anatomy": "anatomy",
           "graph_space": "graph_space", "ed_budget": "ed_budget"},
    steps=(
        part("search", "--domain", "gridworld", "--users", "5", "--seed", "7", "--horizon", "2e", "--variants",
             "rr", "cr", "bo", "surrogate", "surrogate-noascent", "surrogate-m40", "--out", f"{_OUT}/search"),
        part("search", "--domain", "gridworld", "--users", "5", "--seed", "7", "--horizon", "2e", "--variants",
             "exact-search", "--out", f"{_OUT}/search"),
        part("search", "--domain", "street", "--users", "5", "--seed", "7", "--horizon", "2e",
             "--out", f"{_OUT}/search"),
        part("screen", "--users", "3", "--maps", "256", "--seed", "7", "--horizon", "2e", "--out", f"{_OUT}/screen"),
        script("train/train_grid_vae.py", "--latent-dim", "8", "--beta", "0.5", "--epochs", "30",
               "--out-dir", f"{_CANDIDATE}/checkpoint"),
        script("train/train_surrogate.py", "--space", "grid_vae_latent", "--grid-vae", f"{_CANDIDATE}/checkpoint",
               "--out-dir", f"{_CANDIDATE}/surrogate"),
        part("grid_vae", "--candidate", f"{_CANDIDATE}/checkpoint", "--users", "3", "--maps", "256", "--seed", "7",
             "--horizon", "2e", "--out", f"{_OUT}/grid_vae"),
        part("search", "--domain", "gridworld", "--users", "5", "--seed", "7", "--horizon", "2e", "--variants", "rr",
             "bo", "surrogate", "--grid-vae", f"{_CANDIDATE}/checkpoint", "--surrogate", f"{_CANDIDATE}/surrogate",
             "--out", f"{_OUT}/grid_vae/search"),
        part("bound", "--users", "3", "--seed", "0", "--lengths", "28", "34", "40", "56", "--horizon", "2e",
             "--out", f"{_OUT}/bound"),
        part("anatomy", "--out", f"{_OUT}/anatomy"),
        part("graph_space", "--seed", "0", "--out", f"{_OUT}/graph_space/street"),
        part("ed_budget", "--domain", "gridworld", *_BUDGETS, "--out", f"{_OUT}/ed_budget/gridworld.json"),
        part("ed_budget", "--domain", "street", *_BUDGETS, "--out", f"{_OUT}/ed_budget/street.json"),
    ),
    notes=("The candidate grid VAE and its surrogate are trained into results/grid_vae_candidate/ (their model.pt "
           "files are not kept in git).",
           "bound reads CRED's gains from results/sensitivity/compare_gridworld_2e.json (python -m "
           "evaluate.sensitivity); graph_space copies the runs of RR, MBP and CR from "
           "results/route_cost/seed0/street and compares with results/cred_surrogate/seed0/street (its defaults).",
           "The street half of search is the same under S-1 and 2e (8 moves on street_3x3): "
           "results/design_search/street.md."),
)
