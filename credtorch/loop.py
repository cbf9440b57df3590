"""The active preference loop, as the paper's Sec. III describes it.

    belief = prior
    log(iteration 0)
    for t = 1..iterations:
        query  = generator.propose(belief, training environment)    # RR | MBP | MBP+ED | CR | CRED
        answer = answerer.answer(query)                             # simulated or human
        belief = belief.update(query.psi, answer)                   # psi from the env the query was shown in
        log(iteration t)

Each log record holds the belief entropy, the information gain of the chosen query, a description of
the query's environment, the answer, and (when the true weights are known, i.e. a simulated user) the
three policy metrics on the training map and on every evaluation map.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Mapping

import torch

from credtorch.belief.belief import Belief
from credtorch.envs.gridworld import DEFAULT_LEGEND, TERRAINS
from credtorch.envs.mdp import TabularMDP
from credtorch.metrics import belief_entropy, policy_metrics
from credtorch.queries.base import QueryGenerator
from credtorch.users import Answerer


@dataclass(frozen=True)
class LoopConfig:
    """``metric_samples`` belief samples estimate each policy metric (evenly strided through the chains)."""

    iterations: int = 30
    metric_samples: int = 100


def describe_environment(mdp: TabularMDP) -> dict:
    """A JSON description of the environment a query was shown in."""
    if "street_params" in mdp.meta:
        return {"domain": "street", "name": mdp.name, "street_params": list(mdp.meta["street_params"])}
    if mdp.meta.get("domain") == "gridworld":
        inv = {v: k for k, v in DEFAULT_LEGEND.items()}
        rows = ["".join(inv[TERRAINS[int(i)]] for i in row) for row in mdp.meta["terrain"]]
        return {"domain": "gridworld", "name": mdp.name, "rows": rows}
    return {"domain": mdp.meta.get("domain", "unknown"), "name": mdp.name}


def evaluate_belief(belief: Belief, true_w: torch.Tensor, maps: Mapping[str, TabularMDP],
                    num_samples: int = 100) -> dict[str, dict[str, float]]:
    """The three policy metrics of the belief on each map."""
    return {name: policy_metrics(mdp, true_w, belief.samples, num_samples).as_dict() for name, mdp in maps.items()}


def active_preference_learning(generator: QueryGenerator, answerer: Answerer, belief: Belief,
                               train: TabularMDP, rng: torch.Generator, config: LoopConfig = LoopConfig(),
                               eval_maps: Mapping[str, TabularMDP] | None = None,
                               true_w: torch.Tensor | None = None,
                               on_iteration: Callable[[dict, Belief], None] | None = None,
                               start_iteration: int = 0) -> tuple[Belief, list[dict]]:
    """Run the loop for ``config.iterations`` queries; returns the final belief and the per-iteration log.

    ``eval_maps`` (name -> MDP) are scored each iteration when ``true_w`` is given; ``on_iteration`` sees
    every record as it is made (progress, checkpoints).
    """
    maps = dict(eval_maps or {})
    maps.setdefault(train.name, train)
    log: list[dict] = []

    def record(it: int, query=None, answer=None, seconds=0.0) -> dict:
        rec = {"iteration": it, "entropy": belief_entropy(belief.samples),
               "info_gain": None if query is None else float(query.info_gain),
               "env": None if query is None else describe_environment(query.env),
               "answer": None if answer is None else int(answer),
               "seconds": seconds}
        if true_w is not None:
            rec["metrics"] = evaluate_belief(belief, true_w, maps, config.metric_samples)
        rec["belief_mean"] = belief.mean().tolist()
        log.append(rec)
        if on_iteration is not None:
            on_iteration(rec, belief)
        return rec

    if start_iteration == 0:
        record(0)
    for it in range(start_iteration + 1, config.iterations + 1):
        t0 = time.perf_counter()
        query = generator.propose(belief, train, rng)
        answer = answerer.answer(query)
        belief = belief.update(query.psi, answer.value, rng)
        record(it, query, answer.value, time.perf_counter() - t0)
    return belief, log
