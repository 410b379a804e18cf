"""What an ES logs: the episodes of a generation (:class:`GenerationEpisodes`) and, after it, SB3's logger
keys (:meth:`TrainingLogsMixin.dump_logs`): the rollout keys SB3's algorithms write, and the ES's own.

``rollout/ep_rew_mean``, ``rollout/ep_len_mean`` and ``rollout/success_rate`` as PPO logs them (from the
episode buffers); ``train/*`` for the strategy (fitness of the generation, sigma, population, restarts,
degeneracy resets, flat generations, non-finite observations); ``time/*`` as SB3 writes them.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.utils import safe_mean

from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.sb3_compat import timesteps_at_start


class GenerationEpisodes:
    """The episode ends of the running generation, kept until it is told (a dropped generation logs nothing).

    What SB3's ``_update_info_buffer`` takes at episode ends: a Monitor's ``info["episode"]`` and
    ``info["is_success"]``.
    """

    def __init__(self) -> None:
        self.episodes: list[dict[str, Any]] = []
        self.successes: list[Any] = []

    def clear(self) -> None:
        """Forget the generation's episodes (a new generation starts, or this one is dropped)."""
        self.episodes, self.successes = [], []

    def record(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        """Keep the episode and success entries of the slots whose episode ended at this step.

        :param infos: the VecEnv step's info dicts
        :param dones: the VecEnv step's episode ends
        """
        if not dones.any():  # a Monitor reports its episode at the episode's last step only
            return
        for slot in np.flatnonzero(dones):
            info = infos[slot]
            episode = info.get("episode")
            if episode is not None:
                self.episodes.append(episode)
            success = info.get("is_success")
            if success is not None:
                self.successes.append(success)

    def flush_into(self, ep_info_buffer: deque, ep_success_buffer: deque, result: RolloutResult) -> None:
        """Move the generation's entries into SB3's buffers and clear them.

        The logged episodes are the Monitor's when there is one (what PPO logs), else the returns the ES saw.

        :param ep_info_buffer: the model's ``ep_info_buffer``
        :param ep_success_buffer: the model's ``ep_success_buffer``
        :param result: the generation's rollouts (their returns and lengths when no Monitor reported)
        """
        episodes = self.episodes
        if not episodes:
            now = time.time()
            pairs = zip(result.returns.ravel(), result.lengths.ravel(), strict=True)
            episodes = [{"r": float(ret), "l": int(length), "t": now} for ret, length in pairs]
        ep_info_buffer.extend(episodes)
        ep_success_buffer.extend(self.successes)
        self.clear()


def _fitness_summary(fitness: np.ndarray | None) -> dict[str, float]:
    """Mean, max and std over the finite fitness values of the last generation (NaN when there is none)."""
    if fitness is None:
        return {}
    finite = fitness[np.isfinite(fitness)]
    if not finite.size:
        return {"mean": math.nan, "max": math.nan, "std": math.nan}
    return {"mean": float(np.mean(finite)), "max": float(np.max(finite)), "std": float(np.std(finite))}


class TrainingLogsMixin:
    """``dump_logs`` of :class:`~sb3_es.common.base_es.BaseES`: SB3's logger keys after a generation."""

    logger: Any
    strategy: Any
    start_time: float
    num_timesteps: int
    ep_info_buffer: deque | None
    ep_success_buffer: deque | None
    best_fitness: float
    n_non_finite_obs_episodes: int
    reevaluate_best_after: int | None
    n_best_reevaluations: int
    _last_fitness: np.ndarray | None

    def dump_logs(self) -> None:
        """Write the training log (rollout, train and time keys, :mod:`sb3_es.common.training_logs`): record the
        generation's keys on ``logger`` and dump them at ``num_timesteps``."""
        logger, strategy = self.logger, self.strategy
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - timesteps_at_start(self)) / time_elapsed)  # type: ignore[arg-type]
        if self.ep_info_buffer:
            logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        if self.ep_success_buffer:
            logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))  # type: ignore[arg-type]
        for name, value in _fitness_summary(self._last_fitness).items():
            logger.record(f"train/fitness_{name}", value)
        logger.record("train/best_fitness", self.best_fitness)
        if self.reevaluate_best_after is not None:
            logger.record("train/best_reevaluations", self.n_best_reevaluations)
        logger.record("train/sigma", strategy.sigma)
        logger.record("train/generation", strategy.generation)
        logger.record("train/population_size", strategy.population_size)
        logger.record("train/n_resets", strategy.n_resets)
        logger.record("train/restarts", getattr(strategy, "restarts", 0))
        logger.record("train/flat_generations", strategy.n_flat_generations)
        logger.record("train/non_finite_obs_episodes", self.n_non_finite_obs_episodes)
        logger.record("time/fps", fps)
        logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        logger.dump(step=self.num_timesteps)
