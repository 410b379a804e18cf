"""Roll out many candidate weight vectors on one VecEnv, slot by slot, with one batched forward per step.

The candidate episodes ("tasks") of a generation are queued; each VecEnv slot takes the next
one as soon as its current episode ends, so all slots stay busy until the queue runs dry.
Actions of all slots come from one batched product (:meth:`sb3_es.policies.LinearPolicy.batch_actions`).

What a task sees depends only on the task, never on the slot or the process that ran it:

* its episode starts with ``reset(seed=task_seed)`` of the slot's environment;
* observations are normalized with the VecNormalize statistics *frozen* at the start of the
  generation; the raw observations of each task are summarized as moments (count, mean, var),
  which the caller merges into the statistics in task order after the generation.

So the same candidates and seeds give the same returns in-process, on worker processes or on
Ray actors, whatever the number of slots. No ES math lives here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize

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
    """

    returns: np.ndarray
    lengths: np.ndarray
    obs_moments: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    completed: bool = True
    stop_requested: bool = False

    @property
    def n_steps(self) -> int:
        """Environment steps of all finished tasks (what ``num_timesteps`` counts)."""
        return int(self.lengths.sum())

    def fitness(self, alive_bonus_offset: float = 0.0) -> np.ndarray:
        """Training fitness per candidate: mean over episodes of return + alive_bonus_offset * length."""
        return (self.returns + alive_bonus_offset * self.lengths).mean(axis=1)


def check_vec_env(env: VecEnv) -> VecNormalize | None:
    """Return the VecNormalize of ``env`` (or None); raise for other VecEnv wrappers (they keep slot state)."""
    vec_normalize = None
    while isinstance(env, VecEnvWrapper):
        if isinstance(env, VecNormalize) and vec_normalize is None:
            vec_normalize = env
        else:
            raise ValueError(
                f"Unsupported VecEnv wrapper {type(env).__name__}: ES rollouts reset slots one by one, "
                "so only VecNormalize (outermost, once) can wrap the DummyVecEnv/SubprocVecEnv"
            )
        env = env.venv
    return vec_normalize


class _Slots:
    """Steps the slots of the base VecEnv without auto-reset semantics getting in the way.

    For a DummyVecEnv the gymnasium envs are stepped directly (no auto-reset that a seeded reset
    would redo, no copies of the info dicts); any other VecEnv goes through its own step, and
    its auto-reset observation is replaced by the seeded reset of the next task.
    """

    def __init__(self, base: VecEnv) -> None:
        self.base = base
        self.envs = base.envs if isinstance(base, DummyVecEnv) else None
        n = base.num_envs
        self.rewards = np.zeros(n)
        self.dones = np.zeros(n, dtype=bool)

    def reset(self, slot: int, seed: int) -> np.ndarray:
        if self.envs is not None:
            return self.envs[slot].reset(seed=seed)[0]
        return self.base.env_method("reset", seed=seed, indices=[slot])[0][0]

    def step(self, actions: np.ndarray, obs: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
        """Write the raw next observations into ``obs``; return rewards, dones, infos.

        A DummyVecEnv steps only the ``active`` slots; another VecEnv steps all (idle ones auto-reset).
        """
        if self.envs is None:
            new_obs, rewards, dones, infos = self.base.step(actions)
            obs[:] = new_obs
            return rewards, dones, infos
        infos: list = [{} for _ in self.envs]
        self.rewards[:] = 0.0
        self.dones[:] = False
        for i in np.flatnonzero(active):
            obs[i], self.rewards[i], terminated, truncated, infos[i] = self.envs[i].step(actions[i])
            self.dones[i] = terminated or truncated
        return self.rewards, self.dones, infos


def merge_obs_moments(rms: RunningMeanStd, moments: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Merge per-task moments into running statistics, in task order (exact parallel-variance formula)."""
    counts, means, variances = moments
    for count, mean, var in zip(counts, means, variances, strict=True):
        if count > 0:
            rms.update_from_moments(mean, var, float(count))


def evaluate_candidates(
    env: VecEnv,
    policy: LinearPolicy,
    candidates: np.ndarray,
    task_seeds: np.ndarray,
    step_hook: StepHook | None = None,
) -> RolloutResult:
    """Run one episode per entry of ``task_seeds`` (shape (n_candidates, n_episodes)) for every candidate.

    :param env: DummyVecEnv/SubprocVecEnv, optionally wrapped in VecNormalize (its statistics are
        used frozen; the rewards are read unnormalized)
    :param policy: policy whose ``batch_actions`` maps weights and observations to actions
    :param candidates: (n_candidates, policy.n_params) weight vectors
    :param task_seeds: (n_candidates, n_episodes) reset seed of every episode
    :param step_hook: called after every VecEnv step; returning False stops early
    :return: returns, lengths and observation moments per task
    """
    task_seeds = np.asarray(task_seeds)
    n_candidates, n_episodes = task_seeds.shape
    if len(candidates) != n_candidates:
        raise ValueError(f"task_seeds has {n_candidates} rows for {len(candidates)} candidates")
    vec_normalize = check_vec_env(env)
    base = vec_normalize.venv if vec_normalize is not None else env
    track = vec_normalize is not None and vec_normalize.norm_obs
    n_tasks, n_envs = n_candidates * n_episodes, env.num_envs
    flat_seeds = task_seeds.reshape(-1)
    returns = np.zeros(n_tasks)
    lengths = np.zeros(n_tasks, dtype=np.int64)
    obs_dim = int(np.prod(env.observation_space.shape))
    sums = np.zeros((n_tasks, obs_dim)) if track else None
    squares = np.zeros((n_tasks, obs_dim)) if track else None

    slots = _Slots(base)
    slot_task = np.full(n_envs, -1, dtype=np.int64)
    slot_weights = np.zeros((n_envs, policy.n_params))
    layers = policy.layer_views(slot_weights)
    ep_return = np.zeros(n_envs)
    ep_length = np.zeros(n_envs, dtype=np.int64)
    raw_obs = np.zeros((n_envs, *env.observation_space.shape), dtype=env.observation_space.dtype)
    next_task = 0

    def start(slot: int) -> None:
        """Give ``slot`` the next task (seeded reset) or leave it idle with zero weights."""
        nonlocal next_task
        ep_return[slot] = 0.0
        ep_length[slot] = 0
        if next_task >= n_tasks:
            slot_task[slot] = -1
            slot_weights[slot] = 0.0
            return
        task = slot_task[slot] = next_task
        next_task += 1
        slot_weights[slot] = candidates[task // n_episodes]
        raw_obs[slot] = slots.reset(slot, int(flat_seeds[task]))
        if track:
            flat = raw_obs[slot].reshape(-1).astype(np.float64)
            sums[task] += flat  # type: ignore[index]
            squares[task] += flat * flat  # type: ignore[index]

    for slot in range(n_envs):
        start(slot)
    n_running = int(np.count_nonzero(slot_task >= 0))
    stop_requested = False
    while n_running > 0 and not stop_requested:
        active = slot_task >= 0
        n_active = n_running
        obs = vec_normalize.normalize_obs(raw_obs) if vec_normalize is not None else raw_obs
        actions = policy.batch_actions(layers, obs)
        rewards, dones, infos = slots.step(actions, raw_obs, active)
        ep_return += rewards
        ep_length += 1
        if track:
            counted = active & ~dones
            tasks = slot_task[counted]
            flat = raw_obs[counted].reshape(len(tasks), obs_dim)
            sums[tasks] += flat  # type: ignore[index]
            squares[tasks] += flat.astype(np.float64) ** 2  # type: ignore[index]
        if dones.any():
            for slot in np.flatnonzero(dones & active):
                task = slot_task[slot]
                returns[task] = ep_return[slot]
                lengths[task] = ep_length[slot]
                start(slot)
                n_running += int(slot_task[slot] >= 0) - 1
        if step_hook is not None:
            stop_requested = not step_hook(raw_obs, rewards, dones, infos, n_active)
    moments = None
    if track:
        # the reset observation and every non-terminal next observation: `length` observations per task;
        # unfinished tasks (lengths 0) contribute nothing
        counts = lengths
        safe = np.maximum(counts, 1)[:, None]
        means = sums / safe  # type: ignore[operator]
        variances = np.maximum(squares / safe - means**2, 0.0)  # type: ignore[operator]
        shape = env.observation_space.shape
        moments = (counts, means.reshape(-1, *shape), variances.reshape(-1, *shape))
    shape2 = (n_candidates, n_episodes)
    return RolloutResult(returns.reshape(shape2), lengths.reshape(shape2), moments, n_running == 0, stop_requested)
