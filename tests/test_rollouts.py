"""Callback steps, num_timesteps, SubprocVecEnv and VecEnv wrappers: as with an SB3 algorithm, with or without workers."""

import csv
import glob
import multiprocessing as mp
import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
    VecTransposeImage,
)

from sb3_es import CSAES, SepCMAES
from sb3_es.common.callback_steps import callback_schedule
from sb3_es.common.evaluation import evaluate_candidates


class _Success(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds info["is_success"] at episode ends (CartPole: the pole was still up when the time ran out)."""

    def __init__(self, env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info["is_success"] = bool(truncated and not terminated)
        return obs, reward, terminated, truncated, info


class StepRecorder(BaseCallback):
    """Records every on_step: num_timesteps and the episode ends per slot (return, length, is_success)."""

    def __init__(self):
        super().__init__()
        self.calls = []
        self.obs_shapes = set()

    def _on_step(self):
        slots = list(enumerate(zip(self.locals["dones"], self.locals["infos"], strict=True)))
        ends = tuple(
            (i, info["episode"]["r"], info["episode"]["l"], info.get("is_success"), np.shape(info.get("terminal_observation")))
            for i, (done, info) in slots
            if done
        )
        assert all("episode" not in info for _, (done, info) in slots if not done)
        self.obs_shapes.add((self.locals["new_obs"].shape, bool(np.isfinite(self.locals["new_obs"]).all())))
        self.calls.append((self.num_timesteps, ends))
        return True


def _cartpole(n_workers, n_envs=3, **kwargs):
    env = make_vec_env("CartPole-v1", n_envs=n_envs, wrapper_class=_Success)
    return CSAES("LinearPolicy", env, population_size=6, seed=3, n_workers=n_workers,
                 env_factory=lambda: _Success(gym.make("CartPole-v1")), **kwargs)  # fmt: skip


def test_worker_callbacks_get_the_in_process_episode_ends():
    """Item 10: with workers, on_step replays the real dones/infos (episode, is_success) and a usable new_obs."""
    recorded = []
    for n_workers in (1, 2):
        recorder = StepRecorder()
        model = _cartpole(n_workers)
        model.learn(2500, callback=recorder)
        recorded.append((recorder.calls, recorder.obs_shapes, model.num_timesteps))
    (in_process, shapes_1, steps_1), (workers, shapes_2, steps_2) = recorded
    assert steps_1 == steps_2
    assert in_process == workers
    assert sum(len(ends) for _, ends in in_process) == 6 * model.strategy.generation
    assert {end[3] for _, ends in in_process for end in ends} <= {True, False}  # is_success at every end
    assert {end[4] for _, ends in in_process for end in ends} == {(4,)}
    assert shapes_1 == shapes_2 == {((3, 4), True)}


def test_stop_on_max_episodes_same_step_in_process_and_with_workers():
    """Items 10, 11: StopTrainingOnMaxEpisodes stops both at the same step; the stopped generation is dropped in both."""
    results = []
    for n_workers in (1, 2):
        model = _cartpole(n_workers)
        model.learn(100_000, callback=StopTrainingOnMaxEpisodes(max_episodes=15))
        results.append((model.num_timesteps, model.strategy.generation, model.strategy.mean.copy(), len(model.ep_info_buffer)))
    (t1, g1, m1, e1), (t2, g2, m2, e2) = results
    assert t1 == t2 < 100_000  # 15 episodes, not the whole budget
    # SB3 counts max_episodes per env: 45 episodes end inside generation 8 (6 candidates each): it is dropped
    assert g1 == g2 == 7
    assert e1 == e2 == 42
    np.testing.assert_array_equal(m1, m2)


class _StopAfter(BaseCallback):
    def __init__(self, calls):
        super().__init__()
        self.stop_at = calls

    def _on_step(self):
        return self.n_calls < self.stop_at


def test_callback_stop_drops_the_generation_with_workers_too():
    """Item 11: a stop inside a generation drops it, in-process and with workers (same generations, same mean)."""
    results = []
    for n_workers in (1, 2):
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0, n_workers=n_workers)
        model.learn(200)
        generation, mean = model.strategy.generation, model.strategy.mean.copy()
        model.learn(10_000, callback=_StopAfter(5), reset_num_timesteps=False)  # stops on the 5th step of a generation
        assert model.strategy.generation == generation
        np.testing.assert_array_equal(model.strategy.mean, mean)
        results.append((model.num_timesteps, mean))
    assert results[0][0] == results[1][0]
    np.testing.assert_array_equal(results[0][1], results[1][1])


@pytest.mark.parametrize("n_workers", [1, 2])
def test_checkpoints_come_every_save_freq_calls_named_by_the_exact_step_count(n_workers, tmp_path):
    """Item 12: rl-zoo3's --save-freq 500 with n_envs=4 is CheckpointCallback(save_freq=125): a checkpoint every 125
    callback steps, as with PPO. Its name is the exact environment step count then, which is not a multiple of 500
    once a generation has ended on a partial callback step (num_timesteps counts the steps really taken, the Monitor
    files' total: issue "trust, second round", item 3)."""

    class Seen(BaseCallback):
        def __init__(self):
            super().__init__()
            self.at = []

        def _on_step(self):
            if self.n_calls % 125 == 0:
                self.at.append(self.num_timesteps)
            return True

    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=4), population_size=6, seed=0, n_workers=n_workers)
    seen = Seen()
    model.learn(2150, callback=[CheckpointCallback(save_freq=500 // 4, save_path=str(tmp_path)), seen])
    saved = sorted(int(os.path.basename(p).split("_")[2]) for p in glob.glob(str(tmp_path / "rl_model_*_steps.zip")))
    assert saved == seen.at and len(saved) == seen.n_calls // 125 >= 4
    assert all(4 * 125 * (k + 1) - 4 * model.strategy.generation <= t <= 500 * (k + 1) for k, t in enumerate(saved))


def test_callback_schedule_matches_the_slots():
    # 3 slots, lengths 5, 2, 2, 4: slot 1 takes task 3 at step 2; then slots go idle
    slot, end, next_task, step_of_end, n_calls = callback_schedule(np.array([5, 2, 2, 4]), 3)
    np.testing.assert_array_equal(slot, [0, 1, 2, 1])
    np.testing.assert_array_equal(end, [5, 2, 2, 6])
    np.testing.assert_array_equal(next_task, [-1, 3, -1, -1])
    # active slots per VecEnv step: 3 3 2 2 2 1 -> running count 3 6 8 10 12 13: 5 callback steps (13 / 3 rounded up)
    assert n_calls == 5
    np.testing.assert_array_equal(step_of_end, [3, 1, 1, 4])


def _monitor_rows(folder):
    rows = []
    for path in glob.glob(os.path.join(folder, "*.monitor.csv")):
        with open(path) as f:
            next(f)
            rows += [(float(r["r"]), int(r["l"])) for r in csv.DictReader(f)]
    return sorted(rows)


def _real_episodes(model):
    return sorted((float(ep["r"]), int(ep["l"])) for ep in model.ep_info_buffer)


class EpisodeCounter(BaseCallback):
    def __init__(self):
        super().__init__()
        self.episodes = 0

    def _on_step(self):
        self.episodes += sum("episode" in info for info in self.locals["infos"])
        return True


def test_subproc_vec_env_has_no_phantom_episodes(tmp_path):
    """Item 13: idle slots are not stepped and no auto-reset episode is cut: Monitor files hold the real episodes."""
    env = make_vec_env("CartPole-v1", n_envs=3, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork"),
                       monitor_dir=str(tmp_path / "subproc"))  # fmt: skip
    counter = EpisodeCounter()
    model = CSAES("LinearPolicy", env, population_size=6, seed=1)
    model.learn(1500, callback=counter)
    env.close()
    reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=3, monitor_dir=str(tmp_path / "dummy")),
                      population_size=6, seed=1)  # fmt: skip
    reference.learn(1500)
    assert _monitor_rows(tmp_path / "subproc") == _real_episodes(model) == _monitor_rows(tmp_path / "dummy")
    assert counter.episodes == len(model.ep_info_buffer) == 6 * model.strategy.generation
    assert model.num_timesteps == reference.num_timesteps
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
    assert mp.active_children() == []


def test_workers_episodes_reach_the_training_envs_monitor_files(tmp_path):
    """With workers, the training env's Monitor files get the same episodes, in the same slots, as in-process."""
    per_slot = []
    for n_workers in (1, 2):
        folder = tmp_path / f"w{n_workers}"
        model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2, monitor_dir=str(folder)), population_size=4,
                      seed=5, n_workers=n_workers)  # fmt: skip
        model.learn(1000)
        assert _monitor_rows(folder) == _real_episodes(model)
        per_slot.append([_file_rows(p) for p in sorted(glob.glob(str(folder / "*.monitor.csv")))])
        total_steps = sum(monitor.get_total_steps() for monitor in model.env.envs)
        assert total_steps == sum(length for _, length in _real_episodes(model))
    assert per_slot[0] == per_slot[1]


def _file_rows(path):
    with open(path) as f:
        next(f)
        return [(float(r["r"]), int(r["l"])) for r in csv.DictReader(f)]


class _OtherVecEnv(VecEnv):
    """A VecEnv that is neither a DummyVecEnv nor a SubprocVecEnv (forwards to one)."""

    def __init__(self, venv):
        self.inner = venv
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)

    def reset(self):
        return self.inner.reset()

    def step_async(self, actions):
        self.inner.step_async(actions)

    def step_wait(self):
        return self.inner.step_wait()

    def close(self):
        self.inner.close()

    def get_attr(self, attr_name, indices=None):
        return self.inner.get_attr(attr_name, indices)

    def set_attr(self, attr_name, value, indices=None):
        self.inner.set_attr(attr_name, value, indices)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return self.inner.env_method(method_name, *args, indices=indices, **kwargs)

    def env_is_wrapped(self, wrapper_class, indices=None):
        return self.inner.env_is_wrapped(wrapper_class, indices)


def test_other_vec_env_classes_step_only_active_slots(tmp_path):
    env = _OtherVecEnv(make_vec_env("CartPole-v1", n_envs=3, monitor_dir=str(tmp_path)))
    model = CSAES("LinearPolicy", env, population_size=4, seed=1)
    model.learn(600)
    reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=3), population_size=4, seed=1)
    reference.learn(600)
    assert _monitor_rows(tmp_path) == _real_episodes(model)
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)


def test_vec_monitor_records_the_real_episodes(tmp_path):
    """Item 14: VecMonitor is supported: its file, episode count and the callbacks' info["episode"] are the real episodes."""
    results = []
    for n_workers in (1, 2):
        env = VecMonitor(DummyVecEnv([lambda: gym.make("CartPole-v1")] * 2), filename=str(tmp_path / f"w{n_workers}"))
        counter = EpisodeCounter()
        model = CSAES("LinearPolicy", env, population_size=4, seed=2, n_workers=n_workers)
        model.learn(1000, callback=counter)
        env.close()
        assert env.episode_count == counter.episodes == len(model.ep_info_buffer)
        with open(tmp_path / f"w{n_workers}.monitor.csv") as f:
            next(f)
            rows = sorted((float(r["r"]), int(r["l"])) for r in csv.DictReader(f))
        assert rows == _real_episodes(model)
        results.append(model.strategy.mean)
    np.testing.assert_array_equal(*results)


class _ReferenceStack(gym.ObservationWrapper):
    """Stacks the last n observations on the last axis, zeros before the episode's first (SB3's VecFrameStack per env)."""

    def __init__(self, env, n):
        super().__init__(env)
        low = np.repeat(env.observation_space.low, n, axis=-1)
        self.observation_space = spaces.Box(low, np.repeat(env.observation_space.high, n, axis=-1), dtype=np.float32)
        self.n, self.width = n, env.observation_space.shape[-1]

    def reset(self, **kwargs):
        self.stack = np.zeros(self.observation_space.shape, dtype=np.float32)
        return super().reset(**kwargs)

    def observation(self, obs):
        self.stack = np.concatenate([self.stack[self.width :], obs]).astype(np.float32)
        return self.stack


def test_frame_stack_restarts_at_each_slots_reset():
    """Item 14: VecFrameStack gives every slot its own stack, restarted at the slot's reset (= a per-episode stack)."""
    stacked = VecFrameStack(make_vec_env("Pendulum-v1", n_envs=3), n_stack=3)
    reference = make_vec_env("Pendulum-v1", n_envs=1, wrapper_class=_ReferenceStack, wrapper_kwargs=dict(n=3))
    policy = CSAES("LinearPolicy", stacked, population_size=4).policy
    candidates = np.random.default_rng(0).standard_normal((4, policy.n_params))
    seeds = np.arange(8).reshape(4, 2)
    a = evaluate_candidates(stacked, policy, candidates, seeds)
    b = evaluate_candidates(reference, policy, candidates, seeds)
    np.testing.assert_array_equal(a.returns, b.returns)


class _ImageEnv(gym.Env):
    """A tiny channel-last image env whose episode length and reward depend on the actions."""

    observation_space = spaces.Box(0, 255, (6, 6, 3), dtype=np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return self.np_random.integers(0, 256, (6, 6, 3), dtype=np.uint8)

    def step(self, action):
        self.t += 1
        return self._obs(), float(action) + 0.1 * self.t, self.t >= 5 + 3 * int(action), False, {}


class _ChannelFirst(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Box(0, 255, (3, 6, 6), dtype=np.uint8)

    def observation(self, obs):
        return np.transpose(obs, (2, 0, 1))


def test_transpose_image_and_zoo_wrapper_order_same_with_workers():
    """Item 14: VecTransposeImage (added by SB3 for channel-last images) and VecFrameStack(VecNormalize(...))."""
    means = []
    for n_workers in (1, 2):
        model = CSAES("LinearPolicy", make_vec_env(_ImageEnv, n_envs=2), population_size=4, seed=0, n_workers=n_workers,
                      env_factory=_ImageEnv)  # fmt: skip
        assert isinstance(model.env, VecTransposeImage)
        model.learn(300)
        means.append(model.strategy.mean)
    channel_first = make_vec_env(_ImageEnv, n_envs=2, wrapper_class=_ChannelFirst)
    reference = CSAES("LinearPolicy", channel_first, population_size=4, seed=0)
    reference.learn(300)
    np.testing.assert_array_equal(means[0], reference.strategy.mean)
    np.testing.assert_array_equal(means[1], reference.strategy.mean)

    results = []
    for n_workers in (1, 2):
        env = VecFrameStack(VecNormalize(make_vec_env("Pendulum-v1", n_envs=3), norm_reward=False), n_stack=2)
        model = SepCMAES("LinearPolicy", env, population_size=4, seed=4, n_workers=n_workers)
        model.learn(1600)
        rms = env.venv.obs_rms
        assert rms.mean.shape == (3,) and model.policy.n_params == 6
        results.append((model.strategy.mean, rms.mean.copy(), rms.var.copy(), (model.num_timesteps, rms.count)))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    np.testing.assert_array_equal(results[0][2], results[1][2])
    assert results[0][3] == results[1][3]


class _StepCounter(BaseCallback):
    """Sums the environment steps the callbacks are told of (num_timesteps growth per on_step)."""

    def __init__(self):
        super().__init__()
        self.calls, self.last = 0, 0

    def _on_step(self):
        self.calls += 1
        self.last = self.num_timesteps
        return True


@pytest.mark.parametrize(("vec_env_cls", "n_workers"), [(DummyVecEnv, 1), (SubprocVecEnv, 1), (DummyVecEnv, 2)])
def test_num_timesteps_is_exactly_the_steps_the_monitors_record(vec_env_cls, n_workers, tmp_path):
    """issue "trust, second round", item 3: make_vec_env(CartPole-v1, n_envs=4, monitor_dir=d), CSAES with population 4,
    learn(3000): the Monitor files held 3788 steps and num_timesteps was 3773 (each generation's last, partial callback
    step counted n_envs). Now both are the sum of the episode lengths, and callbacks see the same count."""
    # fork: SubprocVecEnv's default forkserver costs seconds per process to start and is not what this test is about
    kwargs = dict(start_method="fork") if vec_env_cls is SubprocVecEnv else None
    env = make_vec_env("CartPole-v1", n_envs=4, seed=0, monitor_dir=str(tmp_path), vec_env_cls=vec_env_cls,
                       vec_env_kwargs=kwargs)  # fmt: skip
    counter = _StepCounter()
    model = CSAES("LinearPolicy", env, seed=0, population_size=4, n_workers=n_workers).learn(3000, callback=counter)
    env.close()
    monitor_steps = sum(length for _, length in _monitor_rows(tmp_path))
    assert model.num_timesteps == monitor_steps == counter.last > 3000
    assert len(_monitor_rows(tmp_path)) == 4 * model.strategy.generation
