"""Numpy ask/tell Evolution Strategies (minimizing). No torch, gymnasium or SB3 in here."""

from sb3_es.strategies.base import (
    MAX_CONDITION,
    POPULATION_SIZE_CHOICES,
    STEP_SIZE_COLLAPSE_RATIO,
    CovarianceAdaptation,
    EvolutionStrategy,
    default_population_size,
    paper_population_size,
    resolve_population_size,
)
from sb3_es.strategies.cma import UPDATE_RULES, CMAStrategy
from sb3_es.strategies.csa import CSAStrategy
from sb3_es.strategies.restart import (
    RESTART_FROM,
    RESTART_OPTIONS,
    RESTART_REGIMES,
    RestartStrategy,
    check_restart_options,
    default_history_length,
    default_stagnation_generations,
)
from sb3_es.strategies.sampling import SamplingPlan
from sb3_es.strategies.sep_cma import SepCMAStrategy

STRATEGIES: dict[str, type[EvolutionStrategy]] = {
    "csa": CSAStrategy,
    "sep_cma": SepCMAStrategy,
    "cma": CMAStrategy,
}

__all__ = [
    "MAX_CONDITION",
    "POPULATION_SIZE_CHOICES",
    "RESTART_FROM",
    "RESTART_OPTIONS",
    "RESTART_REGIMES",
    "STEP_SIZE_COLLAPSE_RATIO",
    "STRATEGIES",
    "UPDATE_RULES",
    "CMAStrategy",
    "CSAStrategy",
    "CovarianceAdaptation",
    "EvolutionStrategy",
    "RestartStrategy",
    "SamplingPlan",
    "SepCMAStrategy",
    "check_restart_options",
    "default_history_length",
    "default_population_size",
    "default_stagnation_generations",
    "paper_population_size",
    "resolve_population_size",
]
