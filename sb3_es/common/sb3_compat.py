"""The one place that relies on Stable-Baselines3 and gymnasium internals rather than their documented API.

ES rollouts step VecEnv slots one by one and keep phantom episodes out of the Monitors (:mod:`sb3_es.common.vec_slots`),
so they need a few things SB3 does not offer publicly. Each is wrapped here, and ``tests/test_sb3_compat.py`` checks
every assumption below against the installed versions: an SB3 or gymnasium release that breaks one fails a test
named after it instead of a training run.

Checked against stable-baselines3 2.4.0 (the oldest version pyproject.toml supports) and 2.9.2, with gymnasium 1.0.0
and 1.4.0 (by reading their sources and by running ``tests/test_sb3_compat.py`` under both pairs).

What each piece relies on:

* :func:`env_method_per_slot` (a different action per slot, all slots stepping in parallel): ``SubprocVecEnv.remotes``
  holds one ``multiprocessing`` connection per slot, in slot order, and the worker answers the message
  ``("env_method", (name, args, kwargs))`` with exactly one message, the return value of
  ``env.get_wrapper_attr(name)(*args, **kwargs)`` (the public ``env_method`` sends the same message, but the same
  arguments to every slot). The slot's own ``step`` is called that way: no auto-reset, no ``terminal_observation``.
* :func:`record_monitor_episode`: what ``Monitor.step`` does at an episode end, with its fields ``t_start``,
  ``info_keywords``, ``episode_returns``, ``episode_lengths``, ``episode_times``, ``total_steps``,
  ``current_reset_info`` and ``results_writer`` (``None`` or a ``ResultsWriter`` with ``write_row``).
* :func:`record_vec_monitor_episode`: what ``VecMonitor.step_wait`` does at an episode end, with its fields
  ``t_start``, ``info_keywords``, ``episode_count`` and ``results_writer``.
* :func:`frame_stack_layout`: ``VecFrameStack.stacked_obs`` is a ``StackedObservations`` with ``n_stack``,
  ``channels_first`` and ``stacked_shape`` (the shape of one slot's stack); :func:`transposes_images`:
  ``VecTransposeImage.skip`` keeps the constructor's ``skip``.
* :func:`setup_learn_without_reset`: a copy of ``BaseAlgorithm._setup_learn`` without its ``env.reset()`` (and the
  ``_last_obs``, ``_last_episode_starts`` and ``_last_original_obs`` it sets from it), writing the private counters
  ``_episode_num``, ``_total_timesteps``, ``_num_timesteps_at_start``, the logger ``_logger`` unless
  ``_custom_logger``, and reading ``_stats_window_size``; it calls the protected ``_init_callback``. It cannot be
  ``super()._setup_learn`` with the reset skipped: that takes patching the user's env object, and for a VecNormalize
  ``get_original_obs()`` raises AttributeError before the first reset (``old_obs`` is set by ``reset``/``step`` only).
* :func:`timesteps_at_start`, :func:`set_timesteps_at_start`: ``_num_timesteps_at_start``, what SB3's ``dump_logs``
  counts ``time/fps`` from; :func:`count_episodes`: ``_episode_num``, the episode count SB3 keeps (and saves).
* :func:`time_limit_steps`: gymnasium's ``TimeLimit`` keeps ``max_episode_steps`` as ``_max_episode_steps`` (its
  ``spec`` has it too, but is None for an env not made by ``gym.make``).
* :data:`SAVED_DATA_MEMBER`, :func:`pickled_class_name`: ``BaseAlgorithm.save`` writes the model's attributes as JSON
  into the zip member ``data``; an attribute JSON cannot hold is a dict whose ``":serialized:"`` entry is its
  cloudpickle, base64-encoded (the policy class, for one).

Besides these, sb3-es overrides or calls the protected hooks SB3's own algorithms, policies and callbacks use the
same way (``BaseAlgorithm._setup_model``, ``_setup_learn``, ``_excluded_save_params``,
``_update_current_progress_remaining``; ``BasePolicy._predict``, ``_get_constructor_parameters``;
``BaseCallback._init_callback``, ``_on_step``, ...); the tests check that those still exist with the arguments used.
"""

from __future__ import annotations

import base64
import pickletools
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import configure_logger
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecFrameStack, VecMonitor, VecTransposeImage

#: the zip member of a saved model that holds its attributes as JSON (written by ``BaseAlgorithm.save``)
SAVED_DATA_MEMBER = "data"
#: the key of a JSON entry of :data:`SAVED_DATA_MEMBER` that holds a cloudpickled object, base64-encoded
SERIALIZED_KEY = ":serialized:"


# ---------------------------------------------------------------------------------------------- VecEnv slots
def env_method_per_slot(venv: VecEnv, method_name: str, calls: Sequence[tuple[int, tuple]]) -> list[Any]:
    """Call ``method_name`` of some slots' envs, each with its own positional arguments; their return values.

    A SubprocVecEnv gets every call before the first answer is read, so the slots run in parallel; any other
    VecEnv gets one public ``env_method`` call per slot.

    :param venv: the base VecEnv (not a VecEnvWrapper)
    :param method_name: name of the method of the slots' gymnasium envs (their outermost wrapper's)
    :param calls: (slot index, positional arguments) of every call, in the order of the results
    :return: the return value of every call
    """
    if isinstance(venv, SubprocVecEnv):
        remotes = venv.remotes
        for slot, args in calls:
            remotes[slot].send(("env_method", (method_name, args, {})))
        return [remotes[slot].recv() for slot, _ in calls]
    return [venv.env_method(method_name, *args, indices=[int(slot)])[0] for slot, args in calls]


def frame_stack_layout(wrapper: VecFrameStack) -> tuple[int, bool, tuple[int, ...]]:
    """How a VecFrameStack stacks: the number of frames, whether on the first axis, and one slot's stacked shape.

    :param wrapper: a VecFrameStack over a Box observation space
    :return: ``(n_stack, channels_first, stacked_shape)``
    """
    stacked = wrapper.stacked_obs
    return int(stacked.n_stack), bool(stacked.channels_first), tuple(stacked.stacked_shape)


def transposes_images(wrapper: VecTransposeImage) -> bool:
    """Whether a VecTransposeImage transposes its observations (False when it was built with ``skip=True``).

    :param wrapper: a VecTransposeImage
    """
    return not wrapper.skip


def time_limit_steps(wrapper: gym.wrappers.TimeLimit) -> int:
    """The ``max_episode_steps`` of a gymnasium TimeLimit.

    :param wrapper: a TimeLimit
    """
    return int(wrapper._max_episode_steps)


# ---------------------------------------------------------------------------------------------- Monitors
def record_vec_monitor_episode(monitor: VecMonitor, info: dict, episode_return: float, length: int) -> None:
    """Do what VecMonitor does at a real episode end: ``info["episode"]``, its count and its results file.

    :param monitor: a VecMonitor of the training env
    :param info: the info dict of the episode's last step (gets ``info["episode"]``; read for the monitor's
        ``info_keywords``)
    :param episode_return: the episode's undiscounted return
    :param length: the episode's length (environment steps)
    """
    episode = {"r": episode_return, "l": length, "t": round(time.time() - monitor.t_start, 6)}
    for key in monitor.info_keywords:
        episode[key] = info[key]
    info["episode"] = episode
    monitor.episode_count += 1
    if monitor.results_writer:
        monitor.results_writer.write_row(episode)


def record_monitor_episode(monitor: Monitor, info: dict, episode_return: float, length: int) -> None:
    """Do what a Monitor does at an episode end, for an episode its env did not run (it ran on a worker).

    :param monitor: the Monitor of the slot the episode would have run on in-process
    :param info: the info dict of the episode's last step (gets ``info["episode"]``; read for the monitor's
        ``info_keywords``)
    :param episode_return: the episode's undiscounted return
    :param length: the episode's length (environment steps)
    """
    elapsed = time.time() - monitor.t_start
    episode = {"r": round(episode_return, 6), "l": length, "t": round(elapsed, 6)}
    for key in monitor.info_keywords:
        episode[key] = info[key]
    monitor.episode_returns.append(episode_return)
    monitor.episode_lengths.append(length)
    monitor.episode_times.append(elapsed)
    monitor.total_steps += length
    episode.update(monitor.current_reset_info)
    if monitor.results_writer:
        monitor.results_writer.write_row(episode)
    info["episode"] = episode


# ---------------------------------------------------------------------------------------------- BaseAlgorithm
def setup_learn_without_reset(
    model: BaseAlgorithm,
    total_timesteps: int,
    callback: MaybeCallback,
    reset_num_timesteps: bool,
    tb_log_name: str,
    progress_bar: bool,
) -> tuple[int, BaseCallback]:
    """SB3's ``_setup_learn`` without its ``env.reset()``: the step counters, the episode buffers, the logger and the
    callback, as SB3 sets them up.

    :param model: the algorithm
    :param total_timesteps: environment steps to train for (this session's, before ``num_timesteps`` is added)
    :param callback: the callback(s) given to ``learn``
    :param reset_num_timesteps: whether to reset the step and episode counts (and start a new log run)
    :param tb_log_name: name of the run for TensorBoard logging
    :param progress_bar: display a progress bar using tqdm and rich
    :return: the total timesteps (``num_timesteps`` included when not reset) and the callback, initialized
    """
    model.start_time = time.time_ns()
    if model.ep_info_buffer is None or reset_num_timesteps:
        model.ep_info_buffer = deque(maxlen=model._stats_window_size)
        model.ep_success_buffer = deque(maxlen=model._stats_window_size)
    if reset_num_timesteps:
        model.num_timesteps = 0
        model._episode_num = 0
    else:
        total_timesteps += model.num_timesteps
    model._total_timesteps = total_timesteps
    model._num_timesteps_at_start = model.num_timesteps
    if not model._custom_logger:
        model._logger = configure_logger(model.verbose, model.tensorboard_log, tb_log_name, reset_num_timesteps)
    return total_timesteps, model._init_callback(callback, progress_bar)


def timesteps_at_start(model: BaseAlgorithm) -> int:
    """``num_timesteps`` when this ``learn`` call started (what ``time/fps`` counts from).

    :param model: the algorithm
    """
    return model._num_timesteps_at_start


def set_timesteps_at_start(model: BaseAlgorithm, num_timesteps: int) -> None:
    """Set the step count ``time/fps`` counts this session's steps from (a resumed run's own start).

    :param model: the algorithm
    :param num_timesteps: the step count this session started at
    """
    model._num_timesteps_at_start = num_timesteps


def count_episodes(model: BaseAlgorithm, n_episodes: int) -> None:
    """Add finished episodes to the model's episode count (SB3's, saved with the model).

    :param model: the algorithm
    :param n_episodes: episodes finished since the last count
    """
    model._episode_num += n_episodes


# ---------------------------------------------------------------------------------------------- model files
def pickled_class_name(entry: Any) -> str:
    """Dotted name of the class in an attribute entry of a saved model's JSON (read from the pickle's opcodes, never
    executed); the entry's ``repr`` when it is no pickled object.

    :param entry: a value of the :data:`SAVED_DATA_MEMBER` JSON, e.g. its ``policy_class``
    """
    if not isinstance(entry, dict):
        return repr(entry)
    try:
        opcodes = pickletools.genops(base64.b64decode(entry[SERIALIZED_KEY]))
        strings = [arg for _, arg, _ in opcodes if isinstance(arg, str)]
        if len(strings) >= 2:
            return f"{strings[-2]}.{strings[-1]}"
    except Exception:  # a damaged entry: fall back to the module name
        pass
    return f"{entry.get('__module__', '?')}.?"
