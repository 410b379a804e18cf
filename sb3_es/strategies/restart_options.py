"""The options of :class:`~sb3_es.strategies.restart.RestartStrategy`: regimes, stopping criteria, defaults.

Each default cites where it comes from; :func:`check_restart_options` validates a set of options (with
errors that name the option and its allowed values) and fills in the defaults. What the criteria mean is in
:mod:`sb3_es.strategies.restart`; docs/restarts.md has the measurements behind the choices.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

RESTART_REGIMES = ("ipop", "bipop")
RESTART_FROM = ("mean0", "best")
#: Auger & Hansen (2005): the population size doubles at each restart
DEFAULT_POPULATION_FACTOR = 2.0
#: the largest growth per restart accepted (Auger & Hansen (2005) found factors of 1.5 to 3 work; 9 restarts at 10
#: already multiply lambda by 10^9)
MAX_POPULATION_FACTOR = 10.0
#: Hansen (2009) and pycma's recommended ``restarts=9``: at most 9 large-population restarts
DEFAULT_MAX_RESTARTS = 9
#: pycma's ``tolfun``: fitness values closer than this count as equal
DEFAULT_FLAT_FITNESS_TOLERANCE = 1e-11
#: Hansen (2009), TolX: a run has converged when sigma < 1e-12 sigma0
DEFAULT_MIN_SIGMA_RATIO = 1e-12
#: Hansen (2009), TolX on the standard deviations sigma * sqrt(C_ii) of all coordinates: the same 1e-12 sigma0
DEFAULT_MIN_STEP_SIZE_RATIO = 1e-12
#: reasons a run ends (``runs[i]["stop"]``)
STOP_REASONS = ("degeneracy", "sigma_collapse", "step_size_collapse", "flat_fitness", "stagnation", "budget")

#: the options of :class:`RestartStrategy` (besides the regime) and their defaults
RESTART_OPTIONS: dict[str, Any] = {
    "restart_from": "mean0",
    "max_restarts": DEFAULT_MAX_RESTARTS,
    "population_factor": DEFAULT_POPULATION_FACTOR,
    "stagnation_generations": None,
    "flat_fitness_generations": None,
    "flat_fitness_tolerance": DEFAULT_FLAT_FITNESS_TOLERANCE,
    "min_sigma_ratio": DEFAULT_MIN_SIGMA_RATIO,
    "min_step_size_ratio": DEFAULT_MIN_STEP_SIZE_RATIO,
    "restart_on_degeneracy": True,
    "target_fitness": None,
    "stagnation_test": "best",
}
#: values of the ``stagnation_test`` option
STAGNATION_TESTS = ("best", "median")
#: Hansen (2009), Stagnation: the medians of the newest and of the oldest 30% of the window are compared
STAGNATION_FRACTION = 0.3

def default_history_length(n: int, population_size: int) -> int:
    """10 + ceil(30 n / lambda) generations: Hansen (2009)'s TolHistFun/EqualFunValues window (pycma's tolfun).

    :param n: dimension of the search space
    :param population_size: lambda, the population size of the run
    """
    return 10 + math.ceil(30 * n / population_size)


def default_stagnation_generations(n: int, population_size: int) -> int:
    """120 + ceil(30 n / lambda) generations: the shortest window of Hansen (2009)'s Stagnation criterion.

    :param n: dimension of the search space
    :param population_size: lambda, the population size of the run
    """
    return 120 + math.ceil(30 * n / population_size)


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_restart_options(regime: str, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Validate a regime and its options; return all options with defaults filled in.

    :param regime: ``"ipop"`` or ``"bipop"``
    :param options: any of the keys of :data:`RESTART_OPTIONS`
    :return: a new dict with every key of :data:`RESTART_OPTIONS`
    """
    if not isinstance(regime, str) or regime not in RESTART_REGIMES:
        raise ValueError(f"regime must be one of {RESTART_REGIMES}, got {regime!r}")
    options = dict(options or {})
    unknown = sorted(set(options) - set(RESTART_OPTIONS))
    if unknown:
        raise TypeError(f"unknown restart option(s) {unknown}; allowed: {sorted(RESTART_OPTIONS)}")
    merged = {**RESTART_OPTIONS, **options}
    if merged["restart_from"] not in RESTART_FROM:
        raise ValueError(f"restart_from must be one of {RESTART_FROM}, got {merged['restart_from']!r}")
    max_restarts = merged["max_restarts"]
    if not _is_int(max_restarts) or max_restarts < 0:
        raise ValueError(f"max_restarts must be an int >= 0, got {max_restarts!r}")
    factor = merged["population_factor"]
    if not _is_real(factor) or not (math.isfinite(factor) and 1 <= factor <= MAX_POPULATION_FACTOR):
        raise ValueError(
            f"population_factor must be a float in [1, {MAX_POPULATION_FACTOR:g}] (IPOP: {DEFAULT_POPULATION_FACTOR:g}), "
            f"got {factor!r}"
        )
    for key in ("stagnation_generations", "flat_fitness_generations"):
        value = merged[key]
        if value is not None and (not _is_int(value) or value < 1):
            raise ValueError(f"{key} must be None (its default window) or an int >= 1, got {value!r}")
    for key in ("flat_fitness_tolerance", "min_sigma_ratio", "min_step_size_ratio"):
        value = merged[key]
        if not _is_real(value) or not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{key} must be a finite float >= 0, got {value!r}")
    target = merged["target_fitness"]
    if target is not None and not (_is_real(target) and math.isfinite(target)):
        raise ValueError(f"target_fitness must be None (no target) or a finite float, got {target!r}")
    if merged["stagnation_test"] not in STAGNATION_TESTS:
        raise ValueError(f"stagnation_test must be one of {STAGNATION_TESTS}, got {merged['stagnation_test']!r}")
    if not isinstance(merged["restart_on_degeneracy"], bool):
        raise TypeError(f"restart_on_degeneracy must be a bool, got {merged['restart_on_degeneracy']!r}")
    merged["max_restarts"] = int(max_restarts)
    merged["population_factor"] = float(factor)
    merged["flat_fitness_tolerance"] = float(merged["flat_fitness_tolerance"])
    merged["min_sigma_ratio"] = float(merged["min_sigma_ratio"])
    merged["min_step_size_ratio"] = float(merged["min_step_size_ratio"])
    return merged
