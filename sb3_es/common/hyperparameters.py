"""Hyperparameter checks shared by the constructor and ``load``, and the settings that are never saved."""

from __future__ import annotations

import math
import numbers
from typing import Any

from sb3_es.common.workers import WORKER_BACKENDS
from sb3_es.strategies import resolve_population_size

#: where and how to run, not what was learned: never saved (pass them to ``load`` again), with their defaults
RUNTIME_SETTINGS: dict[str, Any] = {"n_workers": 1, "worker_backend": "process", "env_factory": None, "ray_address": None}


def check_hyperparameters(**values: Any) -> None:
    """Raise a ValueError/TypeError naming the first bad hyperparameter among those given (others are not checked).

    :param values: any of ``sigma0``, ``population_size``, ``n_eval_episodes``, ``alive_bonus_offset``,
        ``n_workers``, ``worker_backend``, ``env_factory``
    """
    if "sigma0" in values:
        sigma0 = values["sigma0"]
        if isinstance(sigma0, bool) or not isinstance(sigma0, numbers.Real) or not (math.isfinite(sigma0) and sigma0 > 0):
            raise ValueError(f"sigma0 must be a finite float > 0, got {sigma0!r}")
    if "population_size" in values:
        resolve_population_size(values["population_size"], 1)
    if "n_eval_episodes" in values:
        n = values["n_eval_episodes"]
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"n_eval_episodes must be an int >= 1, got {n!r}")
    if "alive_bonus_offset" in values:
        offset = values["alive_bonus_offset"]
        if isinstance(offset, bool) or not isinstance(offset, numbers.Real):
            raise TypeError(f"alive_bonus_offset must be a float, got {offset!r}")
        if not math.isfinite(offset):
            raise ValueError(f"alive_bonus_offset must be finite, got {offset!r}")
    if "n_workers" in values:
        n = values["n_workers"]
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"n_workers must be an int >= 1, got {n!r}")
    if "worker_backend" in values and values["worker_backend"] not in WORKER_BACKENDS:
        raise ValueError(f"worker_backend must be one of {WORKER_BACKENDS}, got {values['worker_backend']!r}")
    if values.get("env_factory") is not None and not callable(values["env_factory"]):
        raise TypeError(f"env_factory must be a callable returning a gymnasium env, got {values['env_factory']!r}")


def check_strategy_agrees(strategy: Any, population_size: int | str, sigma0: float) -> None:
    """Raise a ValueError naming the hyperparameter that a (loaded) strategy state was not built with.

    :param strategy: the strategy (or RestartStrategy), its state restored
    :param population_size: the model's ``population_size`` (int or rule name)
    :param sigma0: the model's ``sigma0``
    """
    lam = resolve_population_size(population_size, strategy.n)
    saved = getattr(strategy, "base_population_size", strategy.population_size)  # restarts grow their own
    if lam != saved:
        raise ValueError(
            f"population_size={population_size!r} (lambda {lam}) disagrees with the saved strategy's "
            f"{saved}: a strategy state is built for its lambda. Load without "
            "population_size (or with the saved value) to continue, or train a new model."
        )
    if sigma0 != strategy.sigma0:
        raise ValueError(
            f"sigma0={sigma0!r} disagrees with the saved strategy's sigma0 {strategy.sigma0!r} "
            f"(its step size has adapted to {strategy.sigma:.6g}). Load without sigma0 (or with the saved "
            "value) to continue, or train a new model."
        )
