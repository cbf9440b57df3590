"""The belief over reward weights: the Boltzmann likelihood, adaptive Metropolis, the posterior."""

from credtorch.belief.belief import Belief, log_prior, sample_unit_ball
from credtorch.belief.likelihood import BoltzmannLikelihood
from credtorch.belief.mcmc import AdaptiveMetropolisConfig, MCMCResult, adaptive_metropolis, effective_sample_size

__all__ = ["Belief", "BoltzmannLikelihood", "AdaptiveMetropolisConfig", "MCMCResult", "adaptive_metropolis",
           "effective_sample_size", "log_prior", "sample_unit_ball"]
