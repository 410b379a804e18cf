"""SB3 callback steps of a generation: one ``on_step`` per ``n_envs`` environment steps, as with PPO.

A generation's candidate episodes run on ``n_envs`` slots; at its end slots go idle, so some VecEnv
steps take fewer than ``n_envs`` environment steps. The callbacks still see what they see with an
SB3 algorithm: ``num_timesteps`` grows by ``n_envs`` per ``on_step`` call, and each call carries the
``dones``/``infos`` of the episodes that ended since the previous one, slot by slot. The rule, from
the generation's running count C of environment steps:

* after a VecEnv step that takes C across a multiple of ``n_envs``, one ``on_step`` (with every slot
  busy, that is after every VecEnv step, with its own locals);
* the generation's last, partial callback step (C not a multiple of ``n_envs``) is called at its end
  and counts the steps left (fewer than ``n_envs``), so ``num_timesteps`` is exactly the environment steps
  taken, the sum of the episode lengths that the Monitors record (before, it counted ``n_envs`` and ran
  ahead of the Monitor files by up to ``n_envs - 1`` steps per generation).

The schedule depends only on the episode lengths, so a generation evaluated on workers is replayed
afterwards with the same calls (:func:`replay`): same ``num_timesteps``, episode ends in the same
callback steps and slots, ``info["episode"]`` and the envs' last info dicts; ``rewards`` are zeros
and a slot's ``new_obs`` row is its episode's first observation (at an episode end the next one's,
the last one in ``info["terminal_observation"]``), as only these travel back from the workers.
"""

from __future__ import annotations

import heapq
import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.training_logs import GenerationEpisodes
from sb3_es.common.sb3_compat import record_monitor_episode, record_vec_monitor_episode


class CallbackSteps:
    """Turns the VecEnv steps of one generation into ``on_step`` calls (in-process) or replays them (workers).

    :param model: the algorithm whose ``num_timesteps`` (the step count callbacks read) advances by ``n_envs`` per
        call; its ``start_time`` dates the episodes of a replay
    :param callback: the callback of ``learn``
    :param n_envs: number of VecEnv slots
    :param monitors: VecMonitor wrappers of the training env, innermost first (their episodes are recorded here)
    :param episodes: receives the episode ends of every callback step (SB3's info buffer, filled at ``tell``)
    """

    def __init__(self, model: Any, callback: BaseCallback, n_envs: int, monitors: list, episodes: GenerationEpisodes) -> None:
        self.model = model
        self.callback = callback
        self.n_envs = n_envs
        self.monitors = monitors
        self.episodes = episodes
        self.pending = 0  # environment steps not yet given to a callback step
        self.stopped = False
        self.stopped_at_end = False  # the stop came on the generation's last callback step
        self._merged: tuple[np.ndarray, np.ndarray, list] | None = None
        self._obs: np.ndarray | None = None
        if monitors:
            self._returns = np.zeros(n_envs)
            self._lengths = np.zeros(n_envs, dtype=np.int64)

    @property
    def dropped(self) -> bool:
        """A callback stopped training before the generation's last callback step: the generation is dropped."""
        return self.stopped and not self.stopped_at_end

    # ------------------------------------------------------------------ in-process
    def vec_step(self, new_obs: np.ndarray, rewards: np.ndarray, dones: np.ndarray, infos: list, n_active: int) -> bool:
        """Step hook of :func:`~sb3_es.common.evaluation.evaluate_candidates`; False when a callback stops.

        :param new_obs: observations of all slots after the VecEnv step, as the policy sees them (at an episode
            end the next episode's first one)
        :param rewards: reward of every slot at this VecEnv step (0 for an idle slot)
        :param dones: which slots' episodes ended at this VecEnv step
        :param infos: info dict of every slot at this VecEnv step
        :param n_active: number of slots that ran a task in this VecEnv step (the environment steps it took)
        :return: False when a callback stopped training, else True
        """
        if self.monitors:
            self._record_monitors(rewards, dones, infos)
        if self.pending == 0 and n_active == self.n_envs and self._merged is None:
            return self._call(new_obs, rewards, dones, infos)  # all slots busy: this VecEnv step is a callback step
        self._merge(rewards, dones, infos)
        self._obs = new_obs
        self.pending += n_active
        if self.pending < self.n_envs:
            return True
        self.pending -= self.n_envs
        return self._flush()

    def finish(self, completed: bool) -> None:
        """After the rollout: the last partial callback step, if any (not after a stop).

        :param completed: every task of the rollout ended (``RolloutResult.completed``); read only after a stop,
            to tell whether the stop came on the generation's last callback step
        """
        if self.stopped:
            self.stopped_at_end = completed and self.pending == 0 and self._merged is None
            return
        if self._merged is not None or self.pending > 0:
            steps, self.pending = self.pending, 0
            if not self._flush(steps):
                self.stopped_at_end = True

    def _record_monitors(self, rewards: np.ndarray, dones: np.ndarray, infos: list) -> None:
        """VecMonitor's bookkeeping at the VecEnv step (idle slots: reward 0, never an episode end)."""
        self._returns += rewards
        self._lengths += 1
        for slot in np.flatnonzero(dones):
            for monitor in self.monitors:
                record_vec_monitor_episode(monitor, infos[slot], float(self._returns[slot]), int(self._lengths[slot]))
            self._returns[slot] = 0.0
            self._lengths[slot] = 0

    def _empty(self) -> tuple[np.ndarray, np.ndarray, list]:
        return np.zeros(self.n_envs), np.zeros(self.n_envs, dtype=bool), [{} for _ in range(self.n_envs)]

    def _merge(self, rewards: np.ndarray, dones: np.ndarray, infos: list) -> None:
        if self._merged is None:
            self._merged = self._empty()
        summed, ended, merged_infos = self._merged
        summed += rewards
        for slot in range(self.n_envs):
            if not ended[slot]:  # a slot ends at most once in a merged callback step (the queue is empty)
                merged_infos[slot] = infos[slot]
        ended |= dones

    def _flush(self, steps: int | None = None) -> bool:
        assert self._obs is not None
        summed, ended, merged_infos = self._merged if self._merged is not None else self._empty()
        self._merged = None
        return self._call(self._obs, summed, ended, merged_infos, steps)

    def _call(
        self, new_obs: np.ndarray, rewards: np.ndarray, dones: np.ndarray, infos: list, steps: int | None = None
    ) -> bool:
        """One ``on_step``, after ``steps`` environment steps (``n_envs``; the generation's last one: those left)."""
        self.model.num_timesteps += self.n_envs if steps is None else steps
        self.episodes.record(infos, dones)  # info["episode"], info["is_success"] (SB3's info buffer)
        self.callback.update_locals({"new_obs": new_obs, "rewards": rewards, "dones": dones, "infos": infos})
        if self.callback.on_step():
            return True
        self.stopped = True
        return False

    # ------------------------------------------------------------------ workers
    def replay(self, result: RolloutResult, monitors: list | None, add_episode: bool) -> None:
        """The ``on_step`` calls of a generation evaluated elsewhere, as :meth:`vec_step` would have made them.

        :param result: merged worker results (with ``first_obs`` and ``final_infos``)
        :param monitors: the Monitor of every slot of the training env (None: unknown), which records the
            episode ending in its slot (file, ``info["episode"]``), as it would have in-process
        :param add_episode: else add ``info["episode"]`` (the env has Monitors this process cannot reach)
        """
        assert result.first_obs is not None and result.final_infos is not None
        lengths = result.lengths.reshape(-1)
        returns = result.returns.reshape(-1)
        slot, end, next_task, step_of_end, n_calls = callback_schedule(lengths, self.n_envs)
        new_obs = np.zeros((self.n_envs, *result.first_obs.shape[1:]), dtype=result.first_obs.dtype)
        first = min(self.n_envs, len(lengths))
        new_obs[:first] = result.first_obs[:first]
        order = np.lexsort((slot, end))  # as they happen: by VecEnv step, then slot
        ends_per_call = np.bincount(step_of_end, minlength=n_calls)
        rewards = np.zeros(self.n_envs)
        last_steps = int(lengths.sum()) - (n_calls - 1) * self.n_envs  # the last callback step: the steps left
        now = round((time.time_ns() - self.model.start_time) / 1e9, 6)
        position = 0
        for call in range(n_calls):
            dones = np.zeros(self.n_envs, dtype=bool)
            infos: list = [{} for _ in range(self.n_envs)]
            for task in order[position : position + ends_per_call[call]]:
                s = slot[task]
                info = dict(result.final_infos[task])
                if monitors is not None and monitors[s] is not None:
                    record_monitor_episode(monitors[s], info, float(returns[task]), int(lengths[task]))
                elif add_episode and "episode" not in info:
                    info["episode"] = {"r": round(float(returns[task]), 6), "l": int(lengths[task]), "t": now}
                for monitor in self.monitors:
                    record_vec_monitor_episode(monitor, info, float(returns[task]), int(lengths[task]))
                dones[s], infos[s] = True, info
                following = next_task[task]
                new_obs[s] = result.first_obs[following] if following >= 0 else info["terminal_observation"]
            position += ends_per_call[call]
            self.model.num_timesteps += self.n_envs if call < n_calls - 1 else last_steps
            self.episodes.record(infos, dones)
            self.callback.update_locals({"new_obs": new_obs, "rewards": rewards, "dones": dones, "infos": infos})
            if not self.callback.on_step():
                self.stopped = True
                self.stopped_at_end = call == n_calls - 1
                return


def callback_schedule(lengths: np.ndarray, n_envs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Where the episodes of a generation end when run in-process on ``n_envs`` slots, in callback steps.

    Slot i starts with task i; a slot whose episode ends takes the next task (slots ending at the same
    VecEnv step in slot order), exactly as :func:`~sb3_es.common.evaluation.evaluate_candidates` does.

    :param lengths: episode length of every task, in task order
    :param n_envs: number of slots
    :return: per task its slot, its last VecEnv step (1-based), the next task on its slot (-1: none) and
        the callback step (0-based) its end belongs to; the number of callback steps of the generation
    """
    n_tasks = len(lengths)
    slot = np.zeros(n_tasks, dtype=np.int64)
    start = np.zeros(n_tasks, dtype=np.int64)
    next_task = np.full(n_tasks, -1, dtype=np.int64)
    last_task = list(range(min(n_envs, n_tasks)))
    heap = [(int(lengths[t]), t, t) for t in last_task]  # (end step, slot, task)
    slot[: len(heap)] = np.arange(len(heap))
    heapq.heapify(heap)
    following = len(heap)
    while heap and following < n_tasks:
        ended, s, task = heapq.heappop(heap)
        slot[following], start[following], next_task[task] = s, ended, following
        heapq.heappush(heap, (ended + int(lengths[following]), s, following))
        following += 1
    end = start + lengths
    if n_tasks == 0:
        return slot, end, next_task, np.zeros(0, dtype=np.int64), 0
    # active slots per VecEnv step t = 1..T, and the running count of environment steps before step t
    active = np.zeros(int(end.max()) + 2, dtype=np.int64)
    np.add.at(active, start + 1, 1)
    np.add.at(active, end + 1, -1)
    active = np.cumsum(active)[1:-1]
    steps_before = np.concatenate([[0], np.cumsum(active)])  # steps_before[t - 1]: before VecEnv step t
    step_of_end = steps_before[end - 1] // n_envs
    n_calls = -(-int(steps_before[-1]) // n_envs)
    return slot, end, next_task, step_of_end, n_calls
