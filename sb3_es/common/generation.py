"""One generation of :class:`~sb3_es.common.base_es.BaseES`: where it started (:class:`GenerationStart`, what a
rollback restores and what a save inside the generation writes), its rollback when it ends without ``tell``
(:class:`GenerationGuardMixin`), and what its rollouts gave (:class:`Generation`, from ``collect_generation``,
applied by ``train``). No ES math lives here.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecNormalize

from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.obs_statistics import ObsMoments
from sb3_es.common.training_logs import GenerationEpisodes


@dataclass
class GenerationStart:
    """What a generation changes before ``tell``: restored when it is dropped, saved when a save happens inside it."""

    generation: int
    strategy_rng: dict[str, Any]
    episode_rng: dict[str, Any]
    num_timesteps: int


@dataclass
class Generation:
    """A generation's candidates and their rollouts, collected but not yet told to the strategy.

    :param candidates: the candidates' flat weights, one row each (from the strategy's ``ask``)
    :param result: their rollouts (``n_eval_episodes`` each); episodes with a non-finite observation are already
        out of its observation moments
    :param obs_rms: the observation statistics frozen for the generation (None without observation normalization)
    :param vec_normalize: the training env's VecNormalize, if any (its statistics take the generation's observations)
    :param non_finite_obs: per candidate, whether an episode had a non-finite observation (None: none had)
    :param dropped: a callback stopped training before the generation's last callback step: it is not told
    :param stopped: a callback stopped training (the generation is told unless ``dropped``)
    :param reevaluated_best: the last row of ``candidates`` is the best candidate, re-evaluated (not told to the
        strategy; ``reevaluate_best_after``)
    """

    candidates: np.ndarray
    result: RolloutResult
    obs_rms: ObsMoments | None
    vec_normalize: VecNormalize | None
    non_finite_obs: np.ndarray | None = None
    dropped: bool = False
    stopped: bool = False
    reevaluated_best: bool = False

    def statistics_result(self) -> RolloutResult:
        """The rollouts whose observations enter the VecNormalize statistics: all but the best candidate's
        re-evaluation (whose tasks, the last ones, get count 0), so that re-evaluating changes no statistics."""
        moments = self.result.obs_moments
        if not self.reevaluated_best or moments is None:
            return self.result
        counts = moments[0].copy()
        counts[-self.result.returns.shape[1] :] = 0
        return dataclasses.replace(self.result, obs_moments=(counts, *moments[1:]))


class GenerationGuardMixin:
    """The rollback of an unfinished generation in :class:`~sb3_es.common.base_es.BaseES` (mixed in before
    ``BaseAlgorithm``): ``learn`` runs every generation inside :meth:`_generation_guard`."""

    strategy: Any
    num_timesteps: int
    _episode_rng: np.random.Generator
    _generation_start: GenerationStart | None
    _pending_episodes: GenerationEpisodes

    @contextlib.contextmanager
    def _generation_guard(self) -> Iterator[GenerationStart]:
        """Around one generation: if it ends without ``tell`` (a callback's stop, an exception, KeyboardInterrupt), the
        strategy's RNG (``ask`` changes nothing else), the episode RNG and ``num_timesteps`` are restored to its start
        and its episodes forgotten. While it runs, ``_generation_start`` holds that start (what ``save`` writes).

        :return: a context manager giving the generation's start
        """
        start = self._generation_start = GenerationStart(
            self.strategy.generation, self.strategy.rng_state, self._episode_rng.bit_generator.state, self.num_timesteps
        )
        self._pending_episodes.clear()
        try:
            yield start
        finally:
            self._generation_start = None
            if self.strategy.generation == start.generation:
                self.strategy.rng_state = start.strategy_rng
                self._episode_rng.bit_generator.state = start.episode_rng
                self.num_timesteps = start.num_timesteps
                self._pending_episodes.clear()
