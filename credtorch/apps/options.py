"""The options of a run's settings, each defined once, and the :class:`~credtorch.study.spec.RunSpec` they
build (:func:`run_spec`).

``cred run``, ``cred experiment`` and ``cred compare-queries`` add the options they take from here
(:mod:`credtorch.apps.cli`), and ``cred ask`` and ``cred serve`` theirs (``session=True``:
:func:`credtorch.apps.session_config.add_session_arguments`): a session's option has no default (a resumed
session keeps its own; a given one must agree with it) and says that it sets a new session's value. The
option's name, type, choices and metavar are the same for every command, so every command's value reaches
the RunSpec the same way, and a bad one is refused by it with the same line. Importing this module imports
nothing that plans: the vocabularies for the help are imported when an option is added.
"""

from __future__ import annotations

from types import SimpleNamespace

from credtorch.apps.plan_commands import parse_weights

MAP_HELP = "a bundled map's name (cred maps list) or a map file (.json grid, .graphml street)"


def map_argument(p, session: bool = False) -> None:
    if session:
        p.add_argument("--map", help="training map of a new session: " + MAP_HELP)
    else:
        p.add_argument("--map", required=True, help="training map: " + MAP_HELP)


def method_argument(p, session: bool = False) -> None:
    if session:
        p.add_argument("--method", help="query method of a new session: rr, mbp, mbp-ed, cr or cred")
    else:
        p.add_argument("--method", required=True, help="rr, mbp, mbp-ed, cr or cred")


def true_weights_argument(p) -> None:
    p.add_argument("--true-weights", required=True, help="the simulated user's weights, norm <= 1")


def test_map_argument(p) -> None:
    p.add_argument("--test-map", action="append", help="a map to evaluate on (repeatable; default: the "
                                                       "domain's bundled test maps)")


def iterations_argument(p, default: int | None = 30, text: str | None = None) -> None:
    p.add_argument("--iterations", type=int, default=default, help=text)


def seed_argument(p, default: int | None = 0, text: str = "seed of the answers and the queries (>= 0; default 0)",
                  session: bool = False) -> None:
    if session:
        text = "seed of the session's queries and belief (default 0)"
    p.add_argument("--seed", type=int, default=None if session else default, help=text)


def planner_argument(p, text: str = "plans the query generators' routes (counterfactual rollouts, the "
                                    "mean-belief policy): exact value iteration (default), the shipped "
                                    "meta-policy (learned), the meta-policy checked by exact planning "
                                    "(checked), or exact shortest paths by Dijkstra (dijkstra, route-cost "
                                    "model only; faster than value iteration on big maps); the metrics "
                                    "always plan exactly") -> None:
    from credtorch.learned.registry import PLANNERS  # lazy: keeps 'cred --help' from importing torch

    p.add_argument("--planner", choices=PLANNERS, default="exact", help=text)


def equal_band_argument(p, session_default: float | None = None) -> None:
    """``--equal-band DELTA``; ``session_default``: a session's (whose option has no default: a new
    session's value)."""
    if session_default is not None:
        text = (f"weak-preference threshold: how much better (in reward) a route must be not to be 'about "
                f"equal' (default {session_default}; 0 turns '=' off)")
    else:
        text = ("simulated users also answer 'about equal' (Biyik et al. 2019) when the reward difference is "
                "within about DELTA; the belief uses the same model (default 0: strict answers, the paper's)")
    p.add_argument("--equal-band", type=float, default=None if session_default is not None else 0.0,
                   metavar="DELTA", help=text)


def design_space_argument(p) -> None:
    from credtorch.queries.methods import DESIGN_SPACES  # lazy: keeps 'cred --help' from importing torch

    p.add_argument("--design-space", default="", metavar="NAME",
                   help="where MBP+ED and CRED design environments: " + ", ".join(
                       f"{n} ({d})" for n, d in DESIGN_SPACES.items()) + " (default: the domain's first; the "
                       "other methods design nothing and ignore it)")


def horizon_argument(p, session: bool = False) -> None:
    """``--horizon RULE``: the trajectory horizon of every method (:mod:`credtorch.planning.horizon`)."""
    from credtorch.planning.horizon import DEFAULT_HORIZON  # lazy: keeps 'cred --help' from importing torch

    if session:
        p.add_argument("--horizon", metavar="RULE",
                       help="the most moves of a route shown, for a new session: 2e (default: twice the goal "
                            "eccentricity), shortest, S-1 or a number of moves")
        return
    p.add_argument("--horizon", default=DEFAULT_HORIZON, metavar="RULE",
                   help="the most moves of any trajectory shown, the same for every method: 2e (default: twice "
                        "the goal eccentricity, the paper's fixed horizon), shortest (the map's fewest-move "
                        "count), S-1 (states minus one, the planner's own bound), or a number of moves")


def candidates_argument(p) -> None:
    p.add_argument("--candidates", type=int, default=0, metavar="N",
                   help="every method scores N candidate trajectories per query: RR's pool of random walks, "
                        "MBP's rollouts, CR's counterfactual weights (also inside MBP+ED and CRED); default: each "
                        "method's own (RR 100, MBP 20, CR 20)")


def diversity_argument(p) -> None:
    p.add_argument("--diversity", choices=("cosine", "routes"), default="cosine",
                   help="how CR and CRED pick their counterfactual weights among those drawn: cosine (the "
                        "paper's, default) or routes (one weight per distinct optimal route first)")


def acquisition_argument(p) -> None:
    from credtorch.queries.acquisition import ACQUISITIONS  # lazy: keeps 'cred --help' from importing torch

    p.add_argument("--acquisition", default="mutual_information", metavar="NAME",
                   help="how each query's pair is chosen among a method's candidates: "
                        + ", ".join(ACQUISITIONS) + " (default mutual_information, the paper's; "
                        "environment design still ranks environments by mutual information)")


def sampler_argument(p, session: bool = False) -> None:
    from credtorch.belief import SAMPLERS  # lazy: keeps 'cred --help' from importing torch

    if session:
        text = ("how a new session's belief is sampled after each answer: " + ", ".join(SAMPLERS)
                + " (default am, adaptive Metropolis; smc reweights 5,000 particles by the new answer alone: much "
                "faster after --demonstrations)")
    else:
        text = ("how the belief is sampled after each answer: " + ", ".join(SAMPLERS) + " (am: adaptive "
                "Metropolis over every answer, the default; smc: sequential Monte Carlo, which reweights 5,000 "
                "particles by the new answer alone: much faster with demonstrations)")
    p.add_argument("--sampler", default=None if session else "am", metavar="NAME", help=text)


def query_type_arguments(p, session: bool = False) -> None:
    from credtorch.core.types import MAX_QUERY_OPTIONS, QUERY_TYPES  # lazy: keeps 'cred --help' from importing torch

    if session:
        p.add_argument("--query-type", metavar="TYPE",
                       help="what each question of a new session asks: " + ", ".join(QUERY_TYPES) + " (default "
                            "pair: route A or route B?; choice: which of K routes is best; ranking: order K "
                            "routes, best first)")
    else:
        p.add_argument("--query-type", default="pair", metavar="TYPE",
                       help="what each query asks: " + ", ".join(QUERY_TYPES) + " (default pair, the paper's: A "
                            "or B?; choice: which of K routes is best; ranking: order K routes, best first)")
    whose = "each question of a new session" if session else "each query"
    p.add_argument("--k", type=int, metavar="K",
                   help=f"the routes {whose} shows: 2 for a pair, 2..{MAX_QUERY_OPTIONS} for a choice or a "
                        "ranking (default 2 for a pair, 3 for those)"
                        + ("" if session else ": the best K-subset of the method's candidate routes"))


def batch_arguments(p, session: bool = False) -> None:
    from credtorch.queries.batch import BATCH_METHODS  # lazy: keeps 'cred --help' from importing torch
    from credtorch.study.spec import MAX_BATCH  # lazy: keeps 'cred --help' from importing torch

    if session:
        p.add_argument("--batch", type=int, metavar="B",
                       help=f"pairs each round of a new session asks (1..{MAX_BATCH}, default 1), all answered "
                            "before one update of the belief (as cred run --batch); pairs only; --rounds counts "
                            "rounds")
        p.add_argument("--batch-method", metavar="NAME",
                       help="how a new session's round picks its pairs among the method's candidates: "
                            + ", ".join(BATCH_METHODS) + " (default greedy: the B best; docs/queries.md)")
        return
    p.add_argument("--batch", type=int, default=1, metavar="B",
                   help="questions asked per round, all answered before one belief update (Biyik and Sadigh "
                        "2018); --iterations counts rounds (default 1: one question per round, the paper's)")
    p.add_argument("--batch-method", default="greedy", metavar="NAME",
                   help="how a round's questions are chosen among the candidates: " + ", ".join(BATCH_METHODS)
                        + " (default greedy: the B best; docs/queries.md)")


def model_argument(p) -> None:
    from credtorch.envs.mdp import MODELS  # lazy: keeps 'cred --help' from importing torch

    p.add_argument("--model", choices=tuple(MODELS), default="route-cost",
                   help="the planning model (default route-cost: every move costs (1.05 |f|), so routes never "
                        "revisit a state; 'undiscounted': no move cost, routes may loop until the horizon)")


def demonstrations_argument(p, session: bool = False) -> None:
    routes = ("a JSON list of routes, each its list of states ([row, col] on a grid, node ids on a street map; "
              "or an object with \"states\", as cred plan --json prints)")
    if session:
        text = ("routes that start a new session's belief before the first question, each as a demonstration: "
                + routes)
    else:
        text = "routes that start the belief before the first query, each as a demonstration: " + routes
    p.add_argument("--demonstrations", metavar="FILE", help=text)


def user_demonstrations_argument(p) -> None:
    p.add_argument("--user-demonstrations", type=int, default=0, metavar="N",
                   help="demonstrations each simulated user shows before the first query, drawn from their own "
                        "Boltzmann demonstration distribution on the training map (default 0; --sampler smc "
                        "makes the later updates fast)")


def run_spec(args, **given):
    """The :class:`~credtorch.study.spec.RunSpec` of parsed options ``args`` (the options above, where
    ``args`` has them and they are given), ``given`` taking precedence: ``--map`` is the training map,
    ``--true-weights`` the simulated user's weights, ``--test-map`` the test maps (``None`` where none is
    given: the domain's), ``--demonstrations`` the routes its file holds, a session's ``--rounds`` the
    iterations; the others go by their names. Every value is checked by the RunSpec (one line per bad
    value)."""
    from credtorch.study.spec import RunSpec  # lazy: keeps 'cred --help' from importing torch

    values = dict(given)
    if getattr(args, "map", None) is not None:
        values.setdefault("train_map", args.map)
    if getattr(args, "true_weights", None) is not None and "true_weights" not in values:
        values["true_weights"] = tuple(parse_weights(args.true_weights).tolist())
    if hasattr(args, "test_map"):
        values.setdefault("test_maps", tuple(args.test_map) if args.test_map else None)
    if getattr(args, "demonstrations", None) is not None and "demonstrations" not in values:
        from credtorch.core.demonstrations import read_demonstrations  # lazy: keeps 'cred --help' from importing torch

        values["demonstrations"] = read_demonstrations(args.demonstrations)
    if getattr(args, "rounds", None) is not None:
        values.setdefault("iterations", args.rounds)
    taken = {"map", "true_weights", "test_map", "demonstrations", "rounds"}
    rest = SimpleNamespace(**{k: v for k, v in vars(args).items() if k not in taken})
    return RunSpec.from_args(rest, **values)
