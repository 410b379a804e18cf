"""Roll out many candidate weight vectors on one VecEnv, slot by slot, with one batched forward per step.

The candidate episodes of a generation are queued; each VecEnv slot takes the next one as soon
as its current episode ends (the VecEnv has already reset it), so all slots stay busy until the
queue runs dry. Actions of all slots come from one batched product (see
:meth:`sb3_es.policies.LinearPolicy.batch_actions`). No ES math lives here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_es.policies import LinearPolicy

#: called after every VecEnv step with (new_obs, rewards, dones, infos); returning False stops the rollout
StepHook = Callable[[np.ndarray, np.ndarray, np.ndarray, list], bool]


@dataclass
class RolloutResult:
    """Outcome of evaluating a batch of candidates.

    :param returns: (n_candidates, n_episodes) undiscounted episode returns from the environment
    :param lengths: (n_candidates, n_episodes) episode lengths
    :param n_vec_steps: number of VecEnv steps taken (each is ``num_envs`` environment steps)
    :param completed: False when the step hook asked to stop before every episode ended
    :param stop_requested: the step hook returned False (possibly on the very last step)
    """

    returns: np.ndarray
    lengths: np.ndarray
    n_vec_steps: int
    completed: bool
    stop_requested: bool = False

    def fitness(self, alive_bonus_offset: float = 0.0) -> np.ndarray:
        """Training fitness per candidate: mean over episodes of return + alive_bonus_offset * length."""
        return (self.returns + alive_bonus_offset * self.lengths).mean(axis=1)


def evaluate_candidates(
    env: VecEnv,
    policy: LinearPolicy,
    candidates: np.ndarray,
    n_episodes: int = 1,
    seed: int | None = None,
    step_hook: StepHook | None = None,
) -> RolloutResult:
    """Run ``n_episodes`` episodes of every candidate (rows of ``candidates``) on ``env``.

    Every slot is reset at the start (seeded with ``seed + slot`` when ``seed`` is given), so the
    outcome depends only on the candidates, the seed and the environment, not on earlier calls.
    Slots left without work once the queue is empty keep stepping (a VecEnv steps all slots) with
    zero weights until the last episode ends; their episodes are discarded.

    :param env: the VecEnv (may be wrapped in VecNormalize; rewards are then read unnormalized)
    :param policy: policy whose ``batch_actions`` maps weights and observations to actions
    :param candidates: (n_candidates, policy.n_params) weight vectors
    :param n_episodes: episodes per candidate
    :param seed: base seed for the reset at the start
    :param step_hook: called after every VecEnv step; returning False stops early
    :return: the returns and lengths per candidate and episode
    """
    n_candidates = len(candidates)
    n_tasks = n_candidates * n_episodes
    n_envs = env.num_envs
    returns = np.zeros(n_tasks)
    lengths = np.zeros(n_tasks, dtype=np.int64)
    vec_normalize: VecNormalize | None = unwrap_vec_normalize(env)

    slot_task = np.full(n_envs, -1, dtype=np.int64)
    slot_weights = np.zeros((n_envs, policy.n_params))
    layers = policy.layer_views(slot_weights)
    ep_return = np.zeros(n_envs)
    ep_length = np.zeros(n_envs, dtype=np.int64)
    next_task = 0

    def assign(slot: int) -> None:
        nonlocal next_task
        if next_task < n_tasks:
            slot_task[slot] = next_task
            slot_weights[slot] = candidates[next_task // n_episodes]
            next_task += 1
        else:
            slot_task[slot] = -1
            slot_weights[slot] = 0.0

    for slot in range(n_envs):
        assign(slot)
    n_running = int(np.count_nonzero(slot_task >= 0))
    if seed is not None:
        env.seed(seed)
    obs = env.reset()
    n_vec_steps = 0
    stop_requested = False
    while n_running > 0 and not stop_requested:
        actions = policy.batch_actions(layers, obs)
        obs, rewards, dones, infos = env.step(actions)
        n_vec_steps += 1
        if vec_normalize is not None:
            rewards = vec_normalize.get_original_reward()
        ep_return += rewards
        ep_length += 1
        if dones.any():
            for slot in np.flatnonzero(dones):
                task = slot_task[slot]
                if task >= 0:
                    returns[task] = ep_return[slot]
                    lengths[task] = ep_length[slot]
                    n_running -= 1
                    assign(slot)
                    n_running += int(slot_task[slot] >= 0)
                ep_return[slot] = 0.0
                ep_length[slot] = 0
        if step_hook is not None:
            stop_requested = not step_hook(obs, rewards, dones, infos)
    shape = (n_candidates, n_episodes)
    return RolloutResult(returns.reshape(shape), lengths.reshape(shape), n_vec_steps, n_running == 0, stop_requested)
