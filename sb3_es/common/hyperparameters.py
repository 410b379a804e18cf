"""Hyperparameter checks shared by the constructor and ``load``, the settings that are never saved, and the renamed
keywords (their former names are still accepted, with a ``DeprecationWarning``)."""

from __future__ import annotations

import functools
import inspect
import math
import numbers
import os
import warnings
from collections.abc import Callable, Collection
from typing import Any, TypeVar

from sb3_es.common.workers import WORKER_BACKENDS, check_processes_per_actor
from sb3_es.strategies import RESTART_REGIMES, check_restart_options, resolve_population_size
from sb3_es.strategies.base import LARGE_POPULATION_SIZE

#: sigma0 outside this range is accepted with a warning (float32 policy weights lose a smaller step; a
#: larger one gives weights of 1e4 and more)
SIGMA0_WARN_RANGE = (1e-6, 1e4)
#: population sizes / episodes per candidate above these are accepted with a warning (one generation
#: of 10**7 candidates is ten million episodes and as many weight vectors in memory)
POPULATION_WARN_SIZE = LARGE_POPULATION_SIZE
N_EVAL_EPISODES_WARN = 1_000


#: where and how to run, not what was learned: never saved (pass them to ``load`` again), with their defaults
RUNTIME_SETTINGS: dict[str, Any] = {
    "n_workers": 1, "worker_backend": "process", "env_factory": None, "ray_address": None, "ray_processes_per_actor": 1,
}

#: keywords of the algorithms that were renamed, former name -> name: the former one is still accepted (with a
#: ``DeprecationWarning``) by the constructor, ``load``, rl-zoo3's hyperparameters and stored optuna trials, and a
#: model file that stores it loads it under the new name
RENAMED_KEYWORDS: dict[str, str] = {"restarts": "restart_regime", "clip_reward": "fitness_reward_clip"}
#: why each keyword was renamed (the end of its deprecation message)
_RENAMED_BECAUSE = {
    "restarts": "it names the regime, while RestartStrategy.restarts and pycma's restarts are counts",
    "clip_reward": "it clips the raw reward in the training fitness only, while VecNormalize's clip_reward bounds the "
    "normalized reward",
}

_Init = TypeVar("_Init", bound=Callable[..., None])


def rename_deprecated_keywords(
    values: dict[str, Any], where: str, stacklevel: int = 2, also_given: Collection[str] = ()
) -> dict[str, Any]:
    """``values`` with the former names of :data:`RENAMED_KEYWORDS` replaced by the new ones, warning once for each.

    :param values: keyword arguments or hyperparameters, as given
    :param where: what they were given to, for the messages (e.g. ``"CSAES"``, ``"CSAES.load"``)
    :param stacklevel: ``warnings.warn``'s stacklevel as seen from the caller of this function (2: its caller)
    :param also_given: names given besides ``values`` (e.g. as positional arguments): a former name given with its
        new name in either is a TypeError
    :return: a new dict (the renamed entries last)
    """
    renamed = dict(values)
    for old, new in RENAMED_KEYWORDS.items():
        if old not in renamed:
            continue
        if new in renamed or new in also_given:
            raise TypeError(f"{where} got both {new} and its deprecated former name {old}: pass {new} only")
        warnings.warn(
            f"{where}: {old} is deprecated, use {new} (the same values): {_RENAMED_BECAUSE[old]}",
            DeprecationWarning,
            stacklevel=stacklevel + 1,
        )
        renamed[new] = renamed.pop(old)
    return renamed


def accept_renamed_keywords(init: _Init) -> _Init:
    """Decorate an algorithm's ``__init__`` so that it takes the former names of :data:`RENAMED_KEYWORDS` too.

    A former name is passed on under its new name with a ``DeprecationWarning`` pointing at the caller's line;
    given together with the new name (as a keyword or positionally) it is a TypeError naming both. The signature
    stays that of ``init`` (``inspect.signature`` follows ``__wrapped__``).

    :param init: the ``__init__`` to wrap
    :return: the wrapped ``__init__``
    """
    positional = [
        name
        for name, parameter in inspect.signature(init).parameters.items()
        if parameter.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        if not RENAMED_KEYWORDS.keys().isdisjoint(kwargs):
            kwargs = rename_deprecated_keywords(kwargs, type(self).__name__, stacklevel=2,
                                                also_given=positional[1 : len(args) + 1])  # fmt: skip
        init(self, *args, **kwargs)

    return __init__  # type: ignore[return-value]


def renamed_attribute(old: str) -> property:
    """A property under the former name ``old`` of a model attribute (:data:`RENAMED_KEYWORDS`): reading or setting
    it reads or sets the new attribute, with a ``DeprecationWarning``.

    :param old: a key of :data:`RENAMED_KEYWORDS`
    :return: the property, for the algorithm class's body
    """
    new = RENAMED_KEYWORDS[old]
    message = f"{old} is deprecated, use {new} (the same values): {_RENAMED_BECAUSE[old]}"

    def get_new(self: Any) -> Any:
        warnings.warn(message, DeprecationWarning, stacklevel=2)
        return getattr(self, new)

    def set_new(self: Any, value: Any) -> None:
        warnings.warn(message, DeprecationWarning, stacklevel=2)
        setattr(self, new, value)

    return property(get_new, set_new, doc=f"Deprecated: the former name of ``{new}`` (reading or setting it warns).")


def _check_real(name: str, value: Any, kind: str, allowed: str, valid: Callable[[float], bool]) -> None:
    """TypeError naming ``name`` unless ``value`` is a real number (not a bool), ValueError unless ``valid(value)``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {kind}, got {value!r}")
    if not valid(float(value)):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def check_hyperparameters(**values: Any) -> None:
    """Raise a ValueError/TypeError naming the first bad hyperparameter among those given (others are not checked).

    :param values: any of ``sigma0``, ``population_size``, ``n_eval_episodes``, ``alive_bonus_offset``,
        ``fitness_reward_clip``, ``n_workers``, ``worker_backend``, ``ray_processes_per_actor``, ``env_factory``,
        ``reevaluate_best_after``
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
        _check_real("alive_bonus_offset", values["alive_bonus_offset"], "a float", "finite", math.isfinite)
    if values.get("fitness_reward_clip") is not None:
        _check_real("fitness_reward_clip", values["fitness_reward_clip"], "a float > 0 or None", "a finite float > 0 or None",
                    lambda x: math.isfinite(x) and x > 0)  # fmt: skip
    if "n_workers" in values:
        n = values["n_workers"]
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
            raise ValueError(f"n_workers must be an int >= 1, got {n!r}")
    if "worker_backend" in values and values["worker_backend"] not in WORKER_BACKENDS:
        raise ValueError(f"worker_backend must be one of {WORKER_BACKENDS}, got {values['worker_backend']!r}")
    if "ray_processes_per_actor" in values:
        check_processes_per_actor(values["ray_processes_per_actor"])
    if values.get("reevaluate_best_after") is not None:
        k = values["reevaluate_best_after"]
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 0:
            raise ValueError(f"reevaluate_best_after must be an int >= 0 or None, got {k!r}")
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


def checked_max_episode_steps(value: Any) -> int | None:
    """``max_episode_steps`` as an int >= 1 or None; TypeError/ValueError naming it otherwise.

    :param value: the ``max_episode_steps`` given to the algorithm (an integer, not a bool, or None)
    :return: ``value`` as a Python int, or None
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"max_episode_steps must be an int >= 1 or None, got {value!r}")
    if value < 1:
        raise ValueError(f"max_episode_steps must be an int >= 1 or None, got {value!r}")
    return int(value)


def check_restart_regime(restart_regime: str | None, restart_kwargs: Any) -> None:
    """Raise a ValueError/TypeError for a bad restart regime or options (options only with a regime).

    :param restart_regime: the algorithm's ``restart_regime`` (``"ipop"``, ``"bipop"`` or None)
    :param restart_kwargs: the algorithm's ``restart_kwargs`` (a dict or None)
    """
    if restart_kwargs is not None and not isinstance(restart_kwargs, dict):
        raise TypeError(f"restart_kwargs must be a dict or None, got {restart_kwargs!r}")
    if restart_regime is not None and (not isinstance(restart_regime, str) or restart_regime not in RESTART_REGIMES):
        raise ValueError(f"restart_regime must be None or one of {RESTART_REGIMES}, got {restart_regime!r}")
    if restart_regime is None:
        if restart_kwargs:
            raise ValueError(
                f"restart_kwargs {sorted(restart_kwargs)} need restart_regime='ipop' or 'bipop', got restart_regime=None"
            )
    else:
        check_restart_options(restart_regime, strategy_restart_options(restart_kwargs))


def strategy_restart_options(restart_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """The algorithms' ``restart_kwargs`` as options of :class:`~sb3_es.strategies.RestartStrategy`.

    ``target_return`` (the training fitness at which restarts end, higher is better) becomes the strategy's
    ``target_fitness`` (lower is better: its negation); the strategy's own name is refused, so that a target
    is never given with the wrong sign.

    :param restart_kwargs: the algorithm's ``restart_kwargs``
    :return: a new dict for ``RestartStrategy``
    """
    options = dict(restart_kwargs or {})
    if "target_fitness" in options:
        raise TypeError("restart_kwargs takes target_return (a return, higher is better), not the strategy's target_fitness")
    if "target_return" in options:
        target = options.pop("target_return")
        real = isinstance(target, numbers.Real) and not isinstance(target, bool)
        if target is not None and not (real and math.isfinite(target)):
            raise ValueError(f"target_return must be None (no target) or a finite float, got {target!r}")
        options["target_fitness"] = None if target is None else -float(target)
    return options


def warn_unusual_hyperparameters(sigma0: float, n_eval_episodes: int) -> None:
    """Warn on a ``sigma0`` outside :data:`SIGMA0_WARN_RANGE` and on more than :data:`N_EVAL_EPISODES_WARN` episodes.

    :param sigma0: the algorithm's initial step size
    :param n_eval_episodes: the algorithm's number of episodes per candidate
    """
    if not SIGMA0_WARN_RANGE[0] <= sigma0 <= SIGMA0_WARN_RANGE[1]:
        warnings.warn(
            f"sigma0={sigma0!r} is outside {SIGMA0_WARN_RANGE}: the search will hardly move or blow up", stacklevel=3
        )
    if n_eval_episodes > N_EVAL_EPISODES_WARN:
        warnings.warn(
            f"n_eval_episodes={n_eval_episodes}: that many episodes per candidate (> {N_EVAL_EPISODES_WARN})", stacklevel=3
        )


def warn_population_and_workers(population: int, n_workers: int, restart_regime: str | None, worker_backend: str) -> None:
    """Warn on a huge population, on more workers than candidates (they are clamped) or than CPUs (processes).

    :param population: the strategy's lambda
    :param n_workers: workers asked for
    :param restart_regime: the restart regime (restarts can grow the population: no clamping then)
    :param worker_backend: ``"process"`` or ``"ray"`` (only processes compete for this machine's CPUs)
    """
    if population > POPULATION_WARN_SIZE:
        warnings.warn(
            f"population_size={population}: that many episodes (x n_eval_episodes) and weight vectors "
            f"per generation (> {POPULATION_WARN_SIZE})",
            stacklevel=3,
        )
    if n_workers > population and restart_regime is None:
        warnings.warn(
            f"n_workers={n_workers} is more than population_size={population}: "
            f"only {population} workers are started (one candidate each)",
            stacklevel=3,
        )
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    started = n_workers if restart_regime is not None else min(n_workers, population)
    if worker_backend == "process" and started > cpus:
        warnings.warn(
            f"n_workers={started} worker processes on {cpus} CPUs: they will only "
            "take turns (n_workers = number of CPUs is fastest)",
            stacklevel=3,
        )
