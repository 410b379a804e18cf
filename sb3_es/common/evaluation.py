"""Roll out many candidate weight vectors on one VecEnv, slot by slot, with one batched forward per step.

The candidate episodes ("tasks") of a generation are queued; each VecEnv slot takes the next
one as soon as its current episode ends, so all slots stay busy until the queue runs dry.
Actions of all slots come from one batched product (:meth:`sb3_es.policies.LinearPolicy.batch_actions`).

What a task sees depends only on the task, never on the slot or the process that ran it:

* its episode starts with ``reset(seed=task_seed)`` of the slot's environment (and a fresh frame
  stack, with a VecFrameStack); only the slots that run a task are stepped
  (:mod:`sb3_es.common.vec_slots`);
* observations are normalized with the VecNormalize statistics *frozen* at the start of the
  generation; the observations VecNormalize sees of each task are summarized as moments (count,
  mean, var), which the caller merges into the statistics in task order after the generation.

So the same candidates and seeds give the same returns in-process, on worker processes or on
Ray actors, whatever the number of slots. No ES math lives here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_es.common.vec_slots import ObsChain, SlotStepper
from sb3_es.policies import LinearPolicy

#: called after every VecEnv step with (new_obs, rewards, dones, infos, n_active_slots); False stops the rollout
StepHook = Callable[[np.ndarray, np.ndarray, np.ndarray, list, int], bool]


@dataclass
class RolloutResult:
    """Outcome of evaluating a batch of tasks (candidate episodes).

    :param returns: (n_candidates, n_episodes) undiscounted episode returns from the environment
    :param lengths: (n_candidates, n_episodes) episode lengths (environment steps)
    :param obs_moments: per task (count, mean, var) of the raw observations, or None without VecNormalize
    :param completed: False when the step hook asked to stop before every episode ended
    :param stop_requested: the step hook returned False (possibly on the very last step)
    :param first_obs: per task its first observation as the policy sees it (only with ``record_episodes``)
    :param final_infos: per task the info dict of its last step, with ``terminal_observation`` and
        ``TimeLimit.truncated`` as SB3's VecEnvs add them (only with ``record_episodes``)
    :param clipped_returns: (n_candidates, n_episodes) episode sums of the rewards clipped to
        [-fitness_reward_clip, fitness_reward_clip] (only with ``fitness_reward_clip``)
    """

    returns: np.ndarray
    lengths: np.ndarray
    obs_moments: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    completed: bool = True
    stop_requested: bool = False
    first_obs: np.ndarray | None = None
    final_infos: list[dict] | None = None
    clipped_returns: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        """Environment steps of all finished tasks (what ``num_timesteps`` counts)."""
        return int(self.lengths.sum())

    def fitness(self, alive_bonus_offset: float = 0.0) -> np.ndarray:
        """Training fitness per candidate: mean over episodes of return + alive_bonus_offset * length (the return
        of the clipped rewards when the rollout clipped them).

        :param alive_bonus_offset: added to the return once per environment step of the episode (its length)
        :return: (n_candidates,) mean fitness of every candidate over its episodes
        """
        returns = self.returns if self.clipped_returns is None else self.clipped_returns
        return (returns + alive_bonus_offset * self.lengths).mean(axis=1)


def check_vec_env(env: VecEnv) -> VecNormalize | None:
    """Return the VecNormalize of ``env`` (or None); raise a ValueError for an unsupported VecEnv wrapper.

    :param env: the VecEnv to check, optionally wrapped in the wrappers of
        :data:`~sb3_es.common.vec_slots.SUPPORTED_WRAPPERS`
    """
    return ObsChain(env).vec_normalize


def merge_obs_moments(rms: RunningMeanStd, moments: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Merge per-task moments into running statistics, in task order (exact parallel-variance formula).

    :param rms: the running statistics to update in place (VecNormalize's ``obs_rms``)
    :param moments: per task (count, mean, var) of its observations (``RolloutResult.obs_moments``); tasks
        with count 0 are skipped
    """
    counts, means, variances = moments
    for count, mean, var in zip(counts, means, variances, strict=True):
        if count > 0:
            rms.update_from_moments(mean, var, float(count))


def _steps_to_bound(ep_length: np.ndarray, running: np.ndarray, max_episode_steps: int) -> int:
    """Steps until the longest running episode reaches ``max_episode_steps`` (at least 1)."""
    return max(max_episode_steps - int(ep_length[running].max(initial=0)), 1)


def _truncate_at_bound(
    dones: np.ndarray, truncated: np.ndarray, active: np.ndarray, ep_length: np.ndarray, max_episode_steps: int
) -> tuple[np.ndarray, int]:
    """End of the countdown: mark the episodes at the bound done and ``truncated``, as a TimeLimit would
    (countdown 0: recount after the restarts); when none is there (the longest one ended earlier), the new countdown."""
    cut = active & (ep_length >= max_episode_steps) & ~dones
    if cut.any():
        truncated[cut] = True
        return dones | cut, 0
    return dones, _steps_to_bound(ep_length, active, max_episode_steps)


class _ClippedReturns:
    """Per-slot sums of the rewards clipped to [-clip, clip] and each finished task's total (nothing without a clip)."""

    def __init__(self, clip: float | None, n_envs: int, n_tasks: int) -> None:
        self.clip = clip
        self.running = np.zeros(n_envs)
        self.totals = None if clip is None else np.zeros(n_tasks)

    def add(self, rewards: np.ndarray) -> None:
        if self.clip is not None:
            self.running += np.clip(rewards, -self.clip, self.clip)

    def end(self, slot: int, task: int) -> None:
        if self.totals is not None:
            self.totals[task] = self.running[slot]
        self.running[slot] = 0.0

    def per_candidate(self, shape: tuple[int, int]) -> np.ndarray | None:
        return None if self.totals is None else self.totals.reshape(shape)


def evaluate_candidates(
    env: VecEnv,
    policy: LinearPolicy,
    candidates: np.ndarray,
    task_seeds: np.ndarray,
    step_hook: StepHook | None = None,
    record_episodes: bool = False,
    max_episode_steps: int | None = None,
    fitness_reward_clip: float | None = None,
) -> RolloutResult:
    """Run one episode per entry of ``task_seeds`` (shape (n_candidates, n_episodes)) for every candidate.

    :param env: a VecEnv (DummyVecEnv, SubprocVecEnv, ...), optionally wrapped in the wrappers of
        :data:`~sb3_es.common.vec_slots.SUPPORTED_WRAPPERS` (VecNormalize statistics are used frozen;
        the rewards are read unnormalized)
    :param policy: policy whose ``batch_actions`` maps weights and observations to actions
    :param candidates: (n_candidates, policy.n_params) weight vectors
    :param task_seeds: (n_candidates, n_episodes) reset seed of every episode
    :param step_hook: called after every VecEnv step with the observations as the policy sees them (at an
        episode end the next episode's first one, the last one in ``info["terminal_observation"]``);
        returning False stops early
    :param record_episodes: also return every task's first observation and last info dict
    :param max_episode_steps: an episode that has not ended after this many steps is truncated (as by a
        TimeLimit; its last observation is not counted in the moments); None: no bound but the env's own
    :param fitness_reward_clip: also sum every episode's rewards clipped to [-fitness_reward_clip, fitness_reward_clip]
        (``clipped_returns``); None: not
    :return: returns, lengths and observation moments per task
    """
    task_seeds = np.asarray(task_seeds)
    n_candidates, n_episodes = task_seeds.shape
    if len(candidates) != n_candidates:
        raise ValueError(f"task_seeds has {n_candidates} rows for {len(candidates)} candidates")
    chain = ObsChain(env)
    base = chain.base
    vec_normalize = chain.vec_normalize
    track = vec_normalize is not None and vec_normalize.norm_obs
    n_tasks, n_envs = n_candidates * n_episodes, env.num_envs
    flat_seeds = task_seeds.reshape(-1)
    returns = np.zeros(n_tasks)
    clipped = _ClippedReturns(fitness_reward_clip, n_envs, n_tasks)
    lengths = np.zeros(n_tasks, dtype=np.int64)
    obs_dim = int(np.prod(vec_normalize.observation_space.shape)) if track else 0  # type: ignore[union-attr]
    sums = np.zeros((n_tasks, obs_dim)) if track else None
    squares = np.zeros((n_tasks, obs_dim)) if track else None
    first_obs: list[np.ndarray | None] = [None] * n_tasks
    final_infos: list[dict] = [{} for _ in range(n_tasks)]

    slots = SlotStepper(base)
    slot_task = np.full(n_envs, -1, dtype=np.int64)
    slot_weights = np.zeros((n_envs, policy.n_params))
    layers = policy.layer_views(slot_weights)
    ep_return = np.zeros(n_envs)
    ep_length = np.zeros(n_envs, dtype=np.int64)
    raw_obs = np.zeros((n_envs, *base.observation_space.shape), dtype=base.observation_space.dtype)
    next_task = 0

    def start(slot: int) -> np.ndarray:
        """Give ``slot`` the next task (seeded reset) or leave it idle with zero weights; its policy observation."""
        nonlocal next_task
        ep_return[slot] = 0.0
        ep_length[slot] = 0
        if next_task >= n_tasks:
            slot_task[slot] = -1
            slot_weights[slot] = 0.0
            return chain.restart(slot, raw_obs[slot])[0]
        task = slot_task[slot] = next_task
        next_task += 1
        slot_weights[slot] = candidates[task // n_episodes]
        raw_obs[slot] = slots.reset(slot, int(flat_seeds[task]))
        row, norm_input = chain.restart(slot, raw_obs[slot])
        if track:
            flat = norm_input.reshape(-1).astype(np.float64)  # type: ignore[union-attr]
            sums[task] += flat  # type: ignore[index]
            squares[task] += flat * flat  # type: ignore[index]
        if record_episodes:
            first_obs[task] = row.copy()
        return row

    initial = [start(slot) for slot in range(n_envs)]
    identity = chain.identity
    obs = raw_obs if identity else np.stack(initial)
    n_running = int(np.count_nonzero(slot_task >= 0))
    stop_requested = False
    # at most the steps until the longest running episode reaches max_episode_steps: a countdown, so that
    # the slots are compared with the bound only about once per max_episode_steps steps
    horizon = max_episode_steps if max_episode_steps is not None else -1
    while n_running > 0 and not stop_requested:
        active = slot_task >= 0
        n_active = n_running
        actions = policy.batch_actions(layers, obs)
        rewards, dones, infos = slots.step(actions, raw_obs, active)
        obs = raw_obs if identity else chain.observe(raw_obs)
        ep_return += rewards
        clipped.add(rewards)
        ep_length += 1
        if horizon > 0 and (horizon := horizon - 1) == 0:
            dones, horizon = _truncate_at_bound(dones, slots.truncated, active, ep_length, max_episode_steps)  # type: ignore[arg-type]
        if track:
            counted = active & ~dones
            tasks = slot_task[counted]
            norm_input = raw_obs if chain.norm_input is None else chain.norm_input
            flat = norm_input[counted].reshape(len(tasks), obs_dim)
            sums[tasks] += flat  # type: ignore[index]
            squares[tasks] += flat.astype(np.float64) ** 2  # type: ignore[index]
        if dones.any():
            for slot in np.flatnonzero(dones & active):
                task = slot_task[slot]
                returns[task] = ep_return[slot]
                clipped.end(slot, task)
                lengths[task] = ep_length[slot]
                info = infos[slot]
                info["TimeLimit.truncated"] = bool(slots.truncated[slot])
                info["terminal_observation"] = obs[slot].copy()
                final_infos[task] = info
                obs[slot] = start(slot)
                n_running += int(slot_task[slot] >= 0) - 1
            # after truncating: count down from the longest episode still running
            horizon = _steps_to_bound(ep_length, slot_task >= 0, max_episode_steps) if horizon == 0 else horizon  # type: ignore[arg-type]
        if step_hook is not None:
            stop_requested = not step_hook(obs, rewards, dones, infos, n_active)
    moments = None
    if track:
        # the reset observation and every non-terminal next observation: `length` observations per task;
        # unfinished tasks (lengths 0) contribute nothing
        counts = lengths
        safe = np.maximum(counts, 1)[:, None]
        means = sums / safe  # type: ignore[operator]
        variances = np.maximum(squares / safe - means**2, 0.0)  # type: ignore[operator]
        shape = vec_normalize.observation_space.shape  # type: ignore[union-attr]
        moments = (counts, means.reshape(-1, *shape), variances.reshape(-1, *shape))
    shape2 = (n_candidates, n_episodes)
    result = RolloutResult(
        returns.reshape(shape2), lengths.reshape(shape2), moments, n_running == 0, stop_requested,
        clipped_returns=clipped.per_candidate(shape2),
    )  # fmt: skip
    if record_episodes:
        if all(row is not None for row in first_obs):
            result.first_obs = np.stack(first_obs)  # type: ignore[arg-type]
        result.final_infos = final_infos
    return result
