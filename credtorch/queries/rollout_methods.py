"""RR, MBP and CR on a :class:`~credtorch.envs.gym_rollout.RolloutEnvironment`: the same methods, with
episodes of the real environment in the place of exact rollouts in a compiled MDP.

Each is the tabular method's subclass with its configuration, its scoring (every pair of its candidate
trajectories by the information gain, Eq. 2, or the chosen acquisition:
:func:`~credtorch.queries.base.best_pairs_of_rollouts`) and its budget; only the candidates differ:

- RR: ``pool_size`` episodes of uniformly random actions, drawn once per environment (a pre-generated
  pool, as the tabular RR);
- MBP: ``num_rollouts`` epsilon-greedy episodes of the environment's policy for the belief's mean weight;
- CR: the paper's Algorithm 1 (``N`` weights from the belief, the ``M`` most diverse by cosine distance),
  each weight's episode run by the environment's policy (the weight-conditioned meta-policy, where the
  paper trains one RL policy per weight).

The trajectory horizon is the environment's own time limit, the same for every method. MBP+ED and CRED
(:class:`RolloutDesign`) wrap MBP and CR in Algorithm 2 where the domain has a design space of rollout maps.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

from credtorch.belief.belief import Belief
from credtorch.core.metrics import evenly_spaced
from credtorch.core.types import Query
from credtorch.envs.gym_rollout import EpisodeRollouts, RolloutEnvironment
from credtorch.queries.base import best_pairs_of_rollouts
from credtorch.queries.counterfactual import Counterfactual, most_diverse
from credtorch.queries.design import EnvironmentDesign, EnvironmentDesignConfig, gain_of, ranked_by_gain
from credtorch.queries.mean_belief_policy import MeanBeliefPolicy
from credtorch.queries.random_rollouts import RandomRollouts


class _OnRollouts:
    """What the three share: one rollout environment in the place of a batch of compiled maps; the base
    class's ``propose`` and ``propose_many`` then work as they are."""

    @staticmethod
    def as_batch(env: RolloutEnvironment) -> SimpleNamespace:
        return SimpleNamespace(mdps=[env], num_envs=1)

    def propose_batch(self, belief: Belief, batch, rng: torch.Generator) -> list[Query | None]:
        return [best_pairs_of_rollouts(self.episodes(belief, env, rng), belief, self.config.info)[0]
                for env in batch.mdps]

    def candidate_rollouts(self, belief: Belief, batch, rng: torch.Generator) -> EpisodeRollouts:
        """The candidates in ``batch`` (:meth:`as_batch`) or in one environment given as it is."""
        envs = getattr(batch, "mdps", [batch])
        if len(envs) != 1:
            raise ValueError("rollout environments are asked one at a time")
        return self.episodes(belief, envs[0], rng)


class RolloutRandom(_OnRollouts, RandomRollouts):
    """RR on a rollout environment (module docstring)."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        if id(env) not in self._pools:
            self._pools[id(env)] = (env, EpisodeRollouts(env, env.random_episodes(self.config.pool_size, rng)))
        return self._pools[id(env)][1]


class RolloutMeanBelief(_OnRollouts, MeanBeliefPolicy):
    """MBP on a rollout environment (module docstring)."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        w = belief.mean().view(1, -1).expand(self.config.num_rollouts, -1)
        return EpisodeRollouts(env, env.policy_episodes(w, self.config.epsilon, rng))


class RolloutCounterfactual(_OnRollouts, Counterfactual):
    """CR on a rollout environment (module docstring); diversity by the paper's cosine rule."""

    def episodes(self, belief: Belief, env: RolloutEnvironment, rng: torch.Generator) -> EpisodeRollouts:
        idx = torch.randint(0, belief.samples.shape[0], (self.config.num_samples,), generator=rng)
        w = belief.samples[idx]
        w = w[most_diverse(w, self.config.num_diverse)]
        return EpisodeRollouts(env, env.policy_episodes(w))


#: The methods a rollout environment runs, by name; those needing a policy for a weight.
ROLLOUT_FACTORIES = {"rr": RolloutRandom, "mbp": RolloutMeanBelief, "cr": RolloutCounterfactual}
NEEDS_POLICY = ("mbp", "cr")


#: The BO budget of design on rollout maps: 8 Sobol maps and 2 GP-UCB steps. Every designed map is run
#: (CR: 20 episodes of the policy), about 0.6 s a map on minecart, so the tabular default of 16 + 4 maps
#: takes about 12 s a query.
ROLLOUT_DESIGN = EnvironmentDesignConfig(num_initial=8, bo_iterations=2)


class RolloutDesign(EnvironmentDesign):
    """Environment design (the paper's Algorithm 2, BO as :class:`~credtorch.queries.design.EnvironmentDesign`)
    around MBP or CR on rollout environments: MBP+ED and CRED where a domain's design space makes
    :class:`~credtorch.envs.gym_rollout.RolloutEnvironment` maps (minecart's mine yields,
    :mod:`credtorch.envs.minecart_design`).

    A designed map is shown only if the space's ``check(env, weights)`` passes (where it has one): the
    weights are the belief's mean and ``check_samples`` evenly spaced belief samples, and the check asks that
    the policy serve each of them within 1 % of that map's exact front. Designed maps are checked in
    decreasing order of their query's information gain; the first that passes is asked. If none passes, the
    query is the inner generator's on the map the loop gave (``fallback``). :attr:`gate_log` records, per
    design, how many maps were checked and rejected."""

    check_samples = 4
    as_batch = staticmethod(_OnRollouts.as_batch)

    def __init__(self, inner, space, config: EnvironmentDesignConfig | None = None) -> None:
        config = ROLLOUT_DESIGN if config is None else config
        super().__init__(inner, space, config)
        self._envs: list = []
        self.gate_log: list[dict] = []

    def design_record(self) -> dict:
        """:meth:`~credtorch.queries.design._Designer.design_record` with the check's totals: designs,
        designed maps checked and rejected, and designs that fell back to the loop's map."""
        log = self.gate_log
        return {**super().design_record(), "gate": {"designs": len(log),
                                                    "checked": sum(g["checked"] for g in log),
                                                    "rejected": sum(g["rejected"] for g in log),
                                                    "fallbacks": sum(g["fallback"] for g in log)}}

    def environments(self, u: torch.Tensor) -> SimpleNamespace:
        lo, hi = self.space.bounds
        envs = self.space.environments(lo + u * (hi - lo))
        self._envs.extend(envs)
        return SimpleNamespace(mdps=envs, num_envs=len(envs))

    def design_queries(self, belief: Belief, rng: torch.Generator) -> list[Query | None]:
        self._envs = []
        queries = super().design_queries(belief, rng)
        check = getattr(self.space, "check", None)
        if check is None:
            return queries
        W = torch.cat([belief.mean().view(1, -1), evenly_spaced(belief.samples, self.check_samples)])
        gains = torch.tensor([gain_of(q) for q in queries], dtype=torch.float64)
        checked = rejected = 0
        out: list[Query | None] = [None] * len(queries)
        for i in ranked_by_gain(gains).tolist():
            if queries[i] is None:
                continue
            checked += 1
            if check(self._envs[i], W.numpy()):
                out[i] = queries[i]
                break
            rejected += 1
        fallback = all(q is None for q in out)
        if fallback and self.context is not None:
            out.append(self.inner.propose_batch(belief, self.inner.as_batch(self.context), rng)[0])
        self.gate_log.append({"checked": checked, "rejected": rejected, "fallback": fallback})
        return out


#: Environment design on rollout environments: the inner method of each.
ROLLOUT_DESIGNING = {"mbp-ed": RolloutMeanBelief, "cred": RolloutCounterfactual}
