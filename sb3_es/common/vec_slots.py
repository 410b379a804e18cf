"""The VecEnv under ES rollouts: its slots stepped one by one, and its wrappers' observation transforms.

ES rollouts give every slot its own seeded episodes and leave slots idle at the end of a generation,
so they never call ``VecEnv.step``/``reset`` (that would auto-reset slots, step idle ones and let
phantom episodes reach Monitor files and callbacks). Instead:

* :class:`SlotStepper` steps and resets the base VecEnv's slots individually, and only the active
  ones: a DummyVecEnv's gymnasium envs directly, any other VecEnv's through ``env_method`` (a SubprocVecEnv's
  slots step in parallel, :func:`~sb3_es.common.sb3_compat.env_method_per_slot`);
* :class:`ObsChain` applies the observation transforms of the supported VecEnv wrappers
  (:data:`SUPPORTED_WRAPPERS`) slot by slot, with a frame stack per slot that restarts at the slot's
  reset. VecMonitor episodes are recorded by the caller at real episode ends
  (:func:`~sb3_es.common.sb3_compat.record_vec_monitor_episode`).

What this needs of SB3 beyond its public API is in :mod:`sb3_es.common.sb3_compat`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
    VecTransposeImage,
)

from sb3_es.common.sb3_compat import env_method_per_slot, frame_stack_layout, transposes_images

#: VecEnv wrappers ES rollouts support (any order; VecNormalize at most once)
SUPPORTED_WRAPPERS = ("VecNormalize", "VecFrameStack", "VecTransposeImage", "VecMonitor")


class SlotStepper:
    """Steps and resets single slots of a base (unwrapped) VecEnv, without its auto-reset.

    :param base: the DummyVecEnv, SubprocVecEnv or other VecEnv under the wrappers
    """

    def __init__(self, base: VecEnv) -> None:
        self.base = base
        self.envs = base.envs if isinstance(base, DummyVecEnv) else None
        n = base.num_envs
        self.rewards = np.zeros(n)
        self.dones = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)

    def reset(self, slot: int, seed: int) -> np.ndarray:
        """``reset(seed=seed)`` of one slot; returns its observation.

        :param slot: index of the slot in the base VecEnv
        :param seed: the reset seed of the slot's next episode
        :return: the slot's first raw observation
        """
        if self.envs is not None:
            return self.envs[slot].reset(seed=seed)[0]
        return self.base.env_method("reset", seed=seed, indices=[slot])[0][0]

    def step(self, actions: np.ndarray, obs: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
        """Step the ``active`` slots only; write their raw next observations into ``obs``.

        :param actions: action of every slot (the rows of idle slots are ignored)
        :param obs: raw observation of every slot, updated in place at the active slots
        :param active: boolean mask of the slots to step
        :return: rewards, dones (idle slots: 0 and False) and the info dicts (idle slots: empty)
        """
        n = len(active)
        infos: list = [{} for _ in range(n)]
        self.rewards[:] = 0.0
        self.dones[:] = False
        indices = np.flatnonzero(active)
        if self.envs is not None:
            for i in indices:
                obs[i], self.rewards[i], terminated, truncated, infos[i] = self.envs[i].step(actions[i])
                self.dones[i] = terminated or truncated
                self.truncated[i] = truncated and not terminated
            return self.rewards, self.dones, infos
        # the env's own step (no auto-reset); a SubprocVecEnv's slots step in parallel
        results = env_method_per_slot(self.base, "step", [(int(i), (actions[i],)) for i in indices])
        for i, (next_obs, reward, terminated, truncated, info) in zip(indices, results, strict=True):
            obs[i], self.rewards[i], infos[i] = next_obs, reward, info
            self.dones[i] = terminated or truncated
            self.truncated[i] = truncated and not terminated
        return self.rewards, self.dones, infos


class _FrameStack:
    """Per-slot frame stack of a VecFrameStack: shifted at every step, zeroed and restarted at the slot's reset."""

    def __init__(self, wrapper: VecFrameStack) -> None:
        _, self.channels_first, stacked_shape = frame_stack_layout(wrapper)
        self.stack_axis = 1 if self.channels_first else -1  # of a batch of observations
        self.buffer = np.zeros((wrapper.num_envs, *stacked_shape), dtype=wrapper.observation_space.dtype)

    def _put_last(self, target: np.ndarray, frame: np.ndarray) -> None:
        width = frame.shape[self.stack_axis]
        if self.channels_first:
            target[:, -width:] = frame
        else:
            target[..., -width:] = frame

    def push(self, frames: np.ndarray) -> np.ndarray:
        self.buffer = np.roll(self.buffer, -frames.shape[self.stack_axis], axis=self.stack_axis)
        self._put_last(self.buffer, frames)
        return self.buffer

    def restart(self, slot: int, frame: np.ndarray) -> np.ndarray:
        row = self.buffer[slot : slot + 1]
        row[...] = 0
        self._put_last(row, frame)
        return row


class ObsChain:
    """The observation transforms between the base VecEnv and the policy, innermost first.

    :param env: a VecEnv wrapped in any of :data:`SUPPORTED_WRAPPERS` (VecNormalize at most once)
    :raises ValueError: for any other wrapper, naming it and the supported ones
    """

    def __init__(self, env: VecEnv) -> None:
        stages: list[tuple[str, Any]] = []
        self.vec_normalize: VecNormalize | None = None
        self.monitors: list[VecMonitor] = []
        self.env = env
        while isinstance(env, VecEnvWrapper):
            if isinstance(env, VecNormalize):
                if self.vec_normalize is not None:
                    raise ValueError("VecNormalize wraps the env twice: ES rollouts support one VecNormalize")
                self.vec_normalize = env
                if env.norm_obs:
                    stages.append(("normalize", env))
            elif isinstance(env, VecMonitor):
                self.monitors.append(env)
            elif isinstance(env, VecTransposeImage):
                if transposes_images(env):
                    stages.append(("transpose", env))
            elif isinstance(env, VecFrameStack):
                stages.append(("stack", _FrameStack(env)))
            else:
                raise ValueError(
                    f"Unsupported VecEnv wrapper {type(env).__name__}: ES rollouts step and reset slots one by one, "
                    f"so only these VecEnv wrappers are supported: {', '.join(SUPPORTED_WRAPPERS)} "
                    "(VecNormalize at most once)"
                )
            env = env.venv
        self.base = env
        self.stages = stages[::-1]
        self.monitors.reverse()
        #: the observations VecNormalize sees (what its statistics count), set by observe/restart
        self.norm_input: np.ndarray | None = None

    @property
    def identity(self) -> bool:
        """No transform: the policy sees the base VecEnv's observations."""
        return not self.stages

    def observe(self, raw_obs: np.ndarray) -> np.ndarray:
        """Observations of all slots after a step (frame stacks shifted) as the policy sees them.

        :param raw_obs: the base VecEnv's observations of all slots; what VecNormalize sees of them is kept in
            :attr:`norm_input`
        """
        x = raw_obs
        for kind, stage in self.stages:
            if kind == "normalize":
                self.norm_input = x
                x = stage.normalize_obs(x)
            elif kind == "transpose":
                x = stage.transpose_observations(x)
            else:
                x = stage.push(x)
        return x

    def restart(self, slot: int, raw_row: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """After a reset of ``slot``: its observation as the policy sees it, and as VecNormalize sees it.

        :param slot: index of the slot that was reset (its frame stack restarts)
        :param raw_row: the slot's first raw observation from the base VecEnv
        :return: the policy's observation and VecNormalize's input (None without observation normalization)
        """
        x = raw_row[None]
        norm_input = None
        for kind, stage in self.stages:
            if kind == "normalize":
                norm_input = x[0]
                x = stage.normalize_obs(x)
            elif kind == "transpose":
                x = stage.transpose_observations(x)
            else:
                x = stage.restart(slot, x)
        return x[0], norm_input

    def worker_wrappers(self) -> list[tuple[str, dict[str, Any]]]:
        """What a worker needs to rebuild these transforms on its own DummyVecEnv (innermost first)."""
        described = []
        env = self.env
        while isinstance(env, VecEnvWrapper):
            if isinstance(env, VecNormalize) and env.norm_obs:
                described.append(("VecNormalize", {"clip_obs": env.clip_obs, "epsilon": env.epsilon}))
            elif isinstance(env, VecTransposeImage) and transposes_images(env):
                described.append(("VecTransposeImage", {}))
            elif isinstance(env, VecFrameStack):
                n_stack, channels_first, _ = frame_stack_layout(env)
                order = "first" if channels_first else "last"
                described.append(("VecFrameStack", {"n_stack": n_stack, "channels_order": order}))
            env = env.venv
        return described[::-1]


def build_worker_vec_env(base: VecEnv, wrappers: list[tuple[str, dict[str, Any]]]) -> VecEnv:
    """Wrap a worker's DummyVecEnv as :meth:`ObsChain.worker_wrappers` described (VecNormalize frozen).

    :param base: the worker's unwrapped VecEnv
    :param wrappers: (name, kwargs) of every wrapper, innermost first, from :meth:`ObsChain.worker_wrappers`
    :return: the wrapped VecEnv
    """
    env = base
    for name, kwargs in wrappers:
        if name == "VecNormalize":
            env = VecNormalize(env, training=False, norm_obs=True, norm_reward=False, **kwargs)
        elif name == "VecTransposeImage":
            env = VecTransposeImage(env)
        elif name == "VecFrameStack":
            env = VecFrameStack(env, **kwargs)
        else:  # pragma: no cover
            raise ValueError(f"unknown worker wrapper {name!r}")
    return env


def slot_monitors(base: VecEnv) -> list[Monitor | None] | None:
    """The Monitor of every slot of a DummyVecEnv (None for a slot without one); None for another VecEnv.

    :param base: the unwrapped VecEnv under the VecEnv wrappers (:attr:`ObsChain.base`)
    """
    if not isinstance(base, DummyVecEnv):
        return None
    monitors: list[Monitor | None] = []
    for env in base.envs:
        while not isinstance(env, Monitor) and isinstance(env, gym.Wrapper):
            env = env.env
        monitors.append(env if isinstance(env, Monitor) else None)
    return monitors
