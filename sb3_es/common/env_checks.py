"""Checks of the training environment that guard against silent misbehaviour (no ES math, no rollouts).

* :func:`env_step_limit`: the TimeLimit the env already has, and :func:`episode_step_bound`: the bound
  every episode gets (that TimeLimit and/or ``max_episode_steps``, else a default with a warning);
* :func:`check_env_spaces`: an env built elsewhere (a worker's) must have the model's spaces;
* :func:`rebuild_differences`: what a fresh build from the gymnasium spec would lose of an env object
  that was changed after ``gym.make`` (workers rebuild the env from its spec).
"""

from __future__ import annotations

import math
import numbers
import warnings
from typing import Any

import gymnasium as gym
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_es.common.sb3_compat import time_limit_steps

#: episode bound for an env without a TimeLimit when ``max_episode_steps`` is not given: a safety net
#: that lets ``learn`` return, above the episodes of envs that bound themselves without a TimeLimit
#: (Atari: 108000 frames, 27000 steps at frameskip 4)
DEFAULT_MAX_EPISODE_STEPS = 100_000

#: wrappers that exist only in the training process (SB3 adds them; workers do not rebuild them)
_PROCESS_ONLY_WRAPPERS = ("Monitor",)


def _time_limit(env: gym.Env) -> int | None:
    """``max_episode_steps`` of the outermost TimeLimit around ``env`` (None without one)."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            return time_limit_steps(env)
        env = env.env
    return None


def _local_slots(env: VecEnv) -> list[gym.Env] | None:
    """The gymnasium envs of the slots when they live in this process (DummyVecEnv), else None.

    Other VecEnvs (SubprocVecEnv, ...) are not queried: an attribute their envs cannot send back
    (an unpicklable spec, a missing attribute) kills SubprocVecEnv's worker process.

    :param env: a VecEnv, VecEnv wrappers (VecNormalize, ...) allowed on top
    """
    while isinstance(env, VecEnvWrapper):
        env = env.venv
    return list(env.envs) if isinstance(env, DummyVecEnv) else None


def env_step_limit(env: VecEnv) -> int | None:
    """The smallest ``max_episode_steps`` of the TimeLimit wrappers of the env's slots, or None.

    None also when a single slot has no TimeLimit, and when the slots do not live in this process
    (``_local_slots``).

    :param env: a VecEnv, VecEnv wrappers (VecNormalize, ...) allowed on top
    """
    slots = _local_slots(env)
    if not slots:
        return None
    limits = [_time_limit(slot) for slot in slots]
    valid = [v for v in limits if v is not None and v > 0]
    return min(valid) if len(valid) == len(limits) else None


def episode_step_bound(env: VecEnv, max_episode_steps: int | None, owner: str) -> int:
    """Steps after which an episode is truncated: ``max_episode_steps`` and/or the env's own TimeLimit.

    An env without a TimeLimit and no ``max_episode_steps`` gets :data:`DEFAULT_MAX_EPISODE_STEPS`, with a
    warning when its slots live in this process (others are not queried: the default applies silently).

    :param env: the training VecEnv
    :param max_episode_steps: the algorithm's ``max_episode_steps`` (None: not given)
    :param owner: the algorithm's class name, for the warning
    """
    own = env_step_limit(env)
    if max_episode_steps is not None:
        return max_episode_steps if own is None else min(own, max_episode_steps)
    if own is not None:
        return own
    if _local_slots(env) is None:
        return DEFAULT_MAX_EPISODE_STEPS
    warnings.warn(
        f"The training env has no TimeLimit: every episode is truncated after max_episode_steps="
        f"{DEFAULT_MAX_EPISODE_STEPS} steps (the default). Pass max_episode_steps=<int> to "
        f"{owner}, or wrap the env in gymnasium.wrappers.TimeLimit.",
        UserWarning,
        stacklevel=4,
    )
    return DEFAULT_MAX_EPISODE_STEPS


def check_env_spaces(env: Any, observation_space: gym.Space, action_space: gym.Space, source: str) -> None:
    """Raise a ValueError naming both spaces when ``env`` does not have the model's spaces.

    :param env: a gymnasium env or VecEnv built from ``source``
    :param observation_space: the model's observation space
    :param action_space: the model's action space
    :param source: how the env was built, for the message (e.g. ``"env_factory"``)
    """
    for kind, theirs, ours in (
        ("observation", env.observation_space, observation_space),
        ("action", env.action_space, action_space),
    ):
        if theirs != ours:
            raise ValueError(
                f"{source}'s {kind} space {theirs!r} differs from the model's {ours!r}: the env it builds must have "
                "the training env's observation and action spaces"
            )


def _plain(value: Any) -> bool:
    """A value compared between the env objects: a number, bool or string (no arrays, no state objects)."""
    return isinstance(value, bool | str | numbers.Number)


def _same(a: Any, b: Any) -> bool:
    if all(isinstance(v, numbers.Number) and not isinstance(v, bool) for v in (a, b)):
        if a == b:  # 10 and 10.0 are the same value
            return True
        return all(isinstance(v, numbers.Real) and math.isnan(v) for v in (a, b))  # so are two NaNs
    return type(a) is type(b) and a == b


def _wrapper_names(env: gym.Env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        if type(env).__name__ not in _PROCESS_ONLY_WRAPPERS:
            names.append(type(env).__name__)
        env = env.env
    return names


def rebuild_differences(original: gym.Env, rebuilt: gym.Env, spec_kwargs: dict[str, Any] | None = None) -> list[str]:
    """What differs between the training env object and a fresh build from its spec, as ``"name=value"`` texts.

    Compared: the wrapper classes (SB3's Monitor left out), the env class, and the plain (number,
    bool, string) attributes of the unwrapped envs that are public or named like a spec kwarg
    (``g``, or ``_g`` for a kwarg ``g``). Attributes holding arrays or other objects are not compared.

    :param original: a slot of the training env
    :param rebuilt: the env a worker builds (``gym.make(spec)``)
    :param spec_kwargs: the spec's kwargs (their private ``_name`` twins are compared too)
    :return: one text per difference, empty when nothing detectable differs
    """
    differences = []
    ours, theirs = _wrapper_names(original), _wrapper_names(rebuilt)
    if ours != theirs:
        differences.append(f"wrappers {ours} (fresh build: {theirs})")
    a, b = original.unwrapped, rebuilt.unwrapped
    if type(a) is not type(b):
        return [*differences, f"env class {type(a).__name__} (fresh build: {type(b).__name__})"]
    private = {f"_{k}" for k in spec_kwargs or {}}
    values_a, values_b = vars(a), vars(b)
    for name, value in values_b.items():
        if (name.startswith("_") and name not in private) or name not in values_a:
            continue
        mine = values_a[name]
        if _plain(value) and _plain(mine) and not _same(mine, value):
            differences.append(f"{name}={mine!r} (fresh build: {name}={value!r})")
    return differences
