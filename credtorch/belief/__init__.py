"""The belief over reward weights: the Boltzmann likelihood (strict and "about equal" answers), the other
query types and evidence (a choice among K, a ranking, a demonstration), adaptive Metropolis, sequential
Monte Carlo, the posterior."""

from credtorch.belief.belief import (SAMPLERS, Belief, check_answers, check_sampler, log_prior, prior_for,
                                     sample_unit_ball)
from credtorch.belief.likelihood import ABOUT_EQUAL, PREFER_A, PREFER_B, BoltzmannLikelihood
from credtorch.belief.evidence import (ChoiceEvidence, ChoiceModel, DemonstrationEvidence, DemonstrationLikelihood,
                                       PairEvidence, PairModel, RankingEvidence, RankingModel, demonstrations,
                                       query_model)
from credtorch.belief.mcmc import AdaptiveMetropolisConfig, MCMCResult, adaptive_metropolis, effective_sample_size
from credtorch.belief.smc import SMCConfig

__all__ = ["ABOUT_EQUAL", "PREFER_A", "PREFER_B", "Belief", "BoltzmannLikelihood", "AdaptiveMetropolisConfig",
           "MCMCResult", "adaptive_metropolis", "check_answers", "effective_sample_size", "log_prior",
           "sample_unit_ball", "ChoiceEvidence", "ChoiceModel", "DemonstrationEvidence", "DemonstrationLikelihood",
           "PairEvidence", "PairModel", "RankingEvidence", "RankingModel", "SMCConfig", "demonstrations",
           "query_model", "SAMPLERS", "check_sampler", "prior_for"]
