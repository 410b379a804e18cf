"""When a :class:`~sb3_es.strategies.restart.RestartStrategy` run ends, and what it starts next.

The stop rules (in the order they are tested: target reached, degeneracy, sigma collapse, step-size collapse,
flat fitness, stagnation, budget) and the IPOP / BIPOP schedule of the next run's population size, step size
and budget; docs/restarts.md describes each rule and its default.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sb3_es.strategies.base import EvolutionStrategy
from sb3_es.strategies.restart_options import STAGNATION_FRACTION, default_history_length, default_stagnation_generations


class RestartRules:
    """The stop rules and the restart schedule, mixed into ``RestartStrategy`` (they read its state only)."""

    n: int
    sigma0: float
    regime: str
    options: dict[str, Any]
    base_population_size: int
    _inner: EvolutionStrategy
    _rng: np.random.Generator
    _best_f: float
    _best_history: list[float]
    _stagnant_generations: int
    _stagnation_history: list[tuple[float, float]]
    _large_restarts: int
    _budget_small: int
    _budget_large: int
    _last_large_evaluations: int

    def _window(self, key: str) -> int:
        value = self.options[key]
        if value is not None:
            return int(value)
        default = default_stagnation_generations if key == "stagnation_generations" else default_history_length
        return default(self.n, self._inner.population_size)

    def _within_tolerance(self, values: ArrayLike) -> bool:
        v = np.asarray(values, dtype=np.float64)
        tol = self.options["flat_fitness_tolerance"]
        return bool(np.all(v == v[0])) or bool(np.all(np.isfinite(v)) and np.ptp(v) <= tol)

    def _flat(self, f: NDArray[np.float64]) -> bool:
        full = len(self._best_history) >= self._window("flat_fitness_generations")
        return full and self._within_tolerance(f) and self._within_tolerance(self._best_history)

    def _stop_reason(self, run: dict[str, Any], degenerate: bool, flat: bool) -> str | None:
        target = self.options["target_fitness"]
        if target is not None and self._best_f <= target:
            return None  # the target is reached: the current run goes on
        if degenerate and self.options["restart_on_degeneracy"]:
            return "degeneracy"
        if self._inner.sigma < self.options["min_sigma_ratio"] * run["sigma0"]:
            return "sigma_collapse"
        if self._inner.step_size < self.options["min_step_size_ratio"] * run["sigma0"]:
            return "step_size_collapse"
        if flat:
            return "flat_fitness"
        if self._stagnated():
            return "stagnation"
        if run["budget"] is not None and run["evaluations"] >= run["budget"]:
            return "budget"
        return None

    def _stagnated(self) -> bool:
        window = self._window("stagnation_generations")
        if self.options["stagnation_test"] == "best":
            return self._stagnant_generations >= window
        history = np.asarray(self._stagnation_history, dtype=np.float64)
        if len(history) < window:
            return False
        k = max(1, math.ceil(STAGNATION_FRACTION * window))
        newest, oldest = np.median(history[-k:], axis=0), np.median(history[:k], axis=0)
        return bool(np.all(newest >= oldest))  # lower is better: neither the best nor the median improved

    def _large_population_size(self, k: int) -> int:
        return max(2, round(self.base_population_size * self.options["population_factor"] ** k))

    def _next_run(self) -> tuple[str, int, float, int | None] | None:
        """(kind, lambda, sigma0, evaluation budget) of the next run, or None when no restart is left."""
        if self.regime == "bipop" and self._budget_small < self._budget_large:
            next_large = self._large_population_size(self._large_restarts + 1)
            u1, u2 = self._rng.random(2)
            lam = math.floor(self.base_population_size * (0.5 * next_large / self.base_population_size) ** (u1**2))
            sigma = self.sigma0 * 10.0 ** (-2.0 * u2)
            return "small", max(2, lam), float(sigma), max(1, self._last_large_evaluations // 2)
        if self._large_restarts >= self.options["max_restarts"]:
            return None
        return "large", self._large_population_size(self._large_restarts + 1), self.sigma0, None

