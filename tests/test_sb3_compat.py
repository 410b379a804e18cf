"""Every assumption :mod:`sb3_es.common.sb3_compat` makes about SB3's and gymnasium's internals, against the installed
versions: a release that breaks one fails the test named after it, not a training run (CI runs this file with the
newest versions and with the oldest ones pyproject.toml supports)."""

import csv
import inspect
import json
import multiprocessing.connection
import zipfile
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.classic_control import CartPoleEnv
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
    VecTransposeImage,
)

from sb3_es import CSAES
from sb3_es.common import sb3_compat
from sb3_es.common.env_checks import env_step_limit

#: what ``BaseAlgorithm._setup_learn`` sets from its ``env.reset()``, which :func:`setup_learn_without_reset` leaves out
RESET_ATTRIBUTES = {"_last_obs", "_last_episode_starts", "_last_original_obs"}


class _InfoKey(gym.Wrapper):
    """Puts ``info["level"] = 7`` into every step's info (for the monitors' ``info_keywords``)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "level": 7}


class _CountResets(gym.Wrapper):
    """Counts its ``reset`` calls in ``resets``."""

    def __init__(self, env):
        super().__init__(env)
        self.resets = 0

    def reset(self, **kwargs):
        self.resets += 1
        return self.env.reset(**kwargs)


class _Frames(gym.Env):
    """Images of one value: the number of steps since the reset (starting at 1), of any shape."""

    def __init__(self, shape=(1, 4, 4)):
        self.observation_space = spaces.Box(0, 255, shape, np.uint8)
        self.action_space = spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 1
        return np.full(self.observation_space.shape, self.t, np.uint8), {}

    def step(self, action):
        self.t += 1
        return np.full(self.observation_space.shape, self.t, np.uint8), 0.0, False, False, {}


def _cartpole():
    return gym.make("CartPole-v1")


# ---------------------------------------------------------------------------------------------- SubprocVecEnv pipes
@pytest.fixture
def subproc():
    env = SubprocVecEnv([_cartpole] * 3, start_method="fork")  # fork: forkserver costs seconds per process
    yield env
    env.close()


def test_subproc_vec_env_has_one_connection_per_slot_in_remotes(subproc):
    remotes = subproc.remotes
    assert len(remotes) == subproc.num_envs == 3
    assert all(isinstance(remote, multiprocessing.connection.Connection) for remote in remotes)


def test_env_method_reset_is_the_slots_seeded_reset(subproc):
    """``env_method("reset", seed=...)`` (what SlotStepper resets a slot with) answers the env's own ``(obs, info)``."""
    answer = subproc.env_method("reset", seed=11, indices=[1])
    assert len(answer) == 1
    obs, info = answer[0]
    assert isinstance(info, dict)
    np.testing.assert_array_equal(obs, _cartpole().reset(seed=11)[0])


@pytest.mark.parametrize("vec_env_cls", [SubprocVecEnv, DummyVecEnv])
def test_env_method_per_slot_is_each_slots_own_step_without_auto_reset(vec_env_cls):
    """The pipe command ``("env_method", ("step", (action,), {}))`` answers one message, the env's own 5-tuple, in the
    order of the calls: a different action per slot, no auto-reset and no ``terminal_observation`` at the episode end."""
    kwargs = {"start_method": "fork"} if vec_env_cls is SubprocVecEnv else {}
    venv = vec_env_cls([_cartpole] * 3, **kwargs)
    try:
        references = {slot: _cartpole() for slot in (0, 2)}
        for slot, reference in references.items():
            venv.env_method("reset", seed=slot, indices=[slot])
            reference.reset(seed=slot)
        actions = {0: 1, 2: 0}  # a constant push: both episodes end within a few dozen steps
        done = False
        while not done:
            calls = [(2, (actions[2],)), (0, (actions[0],))]  # not in slot order: the answers follow the calls
            answers = sb3_compat.env_method_per_slot(venv, "step", calls)
            assert len(answers) == 2
            for (slot, _), answer in zip(calls, answers, strict=True):
                obs, reward, terminated, truncated, info = answer
                expected = references[slot].step(actions[slot])
                np.testing.assert_array_equal(obs, expected[0])  # at the episode end, the last one: not reset
                assert (reward, terminated, truncated) == expected[1:4]
                assert "terminal_observation" not in info and "TimeLimit.truncated" not in info
                done = done or terminated or truncated
    finally:
        venv.close()


# ---------------------------------------------------------------------------------------------- Monitor, VecMonitor
def _rows(path):
    with open(path) as f:
        next(f)  # the JSON header line
        return list(csv.DictReader(f))


def test_record_monitor_episode_does_what_monitor_step_does_at_an_episode_end(tmp_path):
    """The fields record_monitor_episode reads and writes are the ones Monitor keeps, with the same results."""
    ran = Monitor(_InfoKey(_cartpole()), str(tmp_path / "ran"), info_keywords=("level",))
    ran.reset(seed=0)
    rewards, done = [], False
    while not done:
        _, reward, terminated, truncated, info = ran.step(1)
        rewards.append(float(reward))
        done = terminated or truncated
    recorded = Monitor(_InfoKey(_cartpole()), str(tmp_path / "recorded"), info_keywords=("level",))
    assert isinstance(recorded.t_start, float) and recorded.info_keywords == ("level",)
    assert isinstance(recorded.current_reset_info, dict) and recorded.results_writer is not None
    mine = {"level": 7}
    sb3_compat.record_monitor_episode(recorded, mine, sum(rewards), len(rewards))
    theirs = info["episode"]
    assert set(mine["episode"]) == set(theirs) == {"r", "l", "t", "level"}
    assert {k: mine["episode"][k] for k in "rl"} == {k: theirs[k] for k in "rl"} and mine["episode"]["level"] == 7
    assert recorded.get_episode_rewards() == ran.get_episode_rewards()
    assert recorded.get_episode_lengths() == ran.get_episode_lengths()
    assert len(recorded.get_episode_times()) == len(ran.get_episode_times()) == 1
    assert recorded.get_total_steps() == ran.get_total_steps() == len(rewards)
    ran.close()
    recorded.close()
    (row_ran,), (row_recorded,) = _rows(tmp_path / "ran.monitor.csv"), _rows(tmp_path / "recorded.monitor.csv")
    assert list(row_recorded) == list(row_ran)
    assert {k: row_recorded[k] for k in ("r", "l", "level")} == {k: row_ran[k] for k in ("r", "l", "level")}


def test_record_vec_monitor_episode_does_what_vec_monitor_does_at_an_episode_end(tmp_path):
    """The fields record_vec_monitor_episode reads and writes are the ones VecMonitor keeps, with the same results."""
    ran = VecMonitor(DummyVecEnv([lambda: _InfoKey(_cartpole())]), str(tmp_path / "ran"), info_keywords=("level",))
    ran.seed(0)
    ran.reset()
    episode_return, length, dones = 0.0, 0, [False]
    while not dones[0]:
        _, rewards, dones, infos = ran.step(np.array([1]))
        episode_return, length = episode_return + float(rewards[0]), length + 1
    recorded = VecMonitor(DummyVecEnv([lambda: _InfoKey(_cartpole())]), str(tmp_path / "recorded"), info_keywords=("level",))
    assert isinstance(recorded.t_start, float) and recorded.info_keywords == ("level",) and recorded.episode_count == 0
    mine = {"level": 7}
    sb3_compat.record_vec_monitor_episode(recorded, mine, episode_return, length)
    theirs = infos[0]["episode"]
    assert set(mine["episode"]) == set(theirs) == {"r", "l", "t", "level"}
    assert mine["episode"]["l"] == theirs["l"] == length and mine["episode"]["r"] == pytest.approx(float(theirs["r"]))
    assert recorded.episode_count == ran.episode_count == 1
    ran.close()
    recorded.close()
    (row_ran,), (row_recorded,) = _rows(tmp_path / "ran.monitor.csv"), _rows(tmp_path / "recorded.monitor.csv")
    assert list(row_recorded) == list(row_ran) and row_recorded["l"] == row_ran["l"]


# ---------------------------------------------------------------------------------------------- observation wrappers
@pytest.mark.parametrize(
    ("shape", "channels_order", "expected"),
    [((4,), None, (3, False, (12,))), ((1, 4, 4), "first", (3, True, (3, 4, 4))), ((4, 4, 1), "last", (3, False, (4, 4, 3)))],
)
def test_frame_stack_layout_is_how_vec_frame_stack_stacks(shape, channels_order, expected):
    stack = VecFrameStack(DummyVecEnv([lambda: _Frames(shape)]), n_stack=3, channels_order=channels_order)
    layout = sb3_compat.frame_stack_layout(stack)
    assert layout == expected
    n_stack, channels_first, stacked_shape = layout
    assert stack.observation_space.shape == stacked_shape
    stack.reset()
    obs, *_ = stack.step(np.array([0]))  # frames 1 and 2 behind the zeros of the first frame's place, on the stack axis
    frames = np.split(obs[0], n_stack, axis=0 if channels_first else -1)
    assert [int(frame.max()) for frame in frames] == [0, 1, 2]


def test_transposes_images_is_vec_transpose_images_skip():
    venv = DummyVecEnv([lambda: _Frames((4, 5, 1))])
    assert sb3_compat.transposes_images(VecTransposeImage(venv))
    assert VecTransposeImage(venv).observation_space.shape == (1, 4, 5)
    skipped = VecTransposeImage(venv, skip=True)
    assert not sb3_compat.transposes_images(skipped) and skipped.observation_space.shape == (4, 5, 1)


def test_time_limit_steps_is_what_the_time_limit_truncates_at():
    env = TimeLimit(CartPoleEnv(), max_episode_steps=3)
    assert env.spec is None  # no public max_episode_steps for an env not made by gym.make
    assert sb3_compat.time_limit_steps(env) == 3
    env.reset(seed=0)
    assert [env.step(0)[3] for _ in range(3)] == [False, False, True]
    assert env_step_limit(DummyVecEnv([_cartpole])) == _cartpole().spec.max_episode_steps == 500


# ---------------------------------------------------------------------------------------------- BaseAlgorithm
def _fingerprint(value):
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, deque):
        return ("deque", list(value), value.maxlen)
    if isinstance(value, np.ndarray):
        return ("array", value.shape, value.tobytes())
    return ("object", id(value))


def _changes(model, setup):
    """The result of ``setup()`` and the names of the model's attributes it set to another value."""
    originals = dict(vars(model))  # kept alive: no id reused by a new object
    before = {k: _fingerprint(v) for k, v in originals.items()}
    result = setup()
    changed = {k for k, v in vars(model).items() if k not in before or before[k] != _fingerprint(v)}
    return result, changed


def _model():
    env = VecNormalize(make_vec_env(lambda: _CountResets(_cartpole()), n_envs=2), norm_obs=True, norm_reward=False)
    model = CSAES("LinearPolicy", env, seed=0, stats_window_size=7)
    model.num_timesteps, model._episode_num = 50, 3
    model.ep_info_buffer = deque([{"r": 1.0, "l": 1, "t": 0.0}], maxlen=7)
    return model


@pytest.mark.parametrize("reset_num_timesteps", [True, False])
def test_setup_learn_without_reset_is_sb3s_setup_learn_less_the_env_reset(reset_num_timesteps):
    """SB3's ``_setup_learn`` sets exactly the attributes the copy sets, to the same values, plus those of its
    ``env.reset()``; the copy resets no env."""
    theirs, ours = _model(), _model()
    (their_total, their_callback), their_changes = _changes(
        theirs, lambda: BaseAlgorithm._setup_learn(theirs, 1000, None, reset_num_timesteps, "run", False)
    )
    (our_total, our_callback), our_changes = _changes(
        ours, lambda: sb3_compat.setup_learn_without_reset(ours, 1000, None, reset_num_timesteps, "run", False)
    )
    assert their_changes - RESET_ATTRIBUTES == our_changes
    assert our_changes.isdisjoint(RESET_ATTRIBUTES)
    assert theirs.env.get_attr("resets") == [1, 1] and ours.env.get_attr("resets") == [0, 0]
    assert their_total == our_total == (1000 if reset_num_timesteps else 1050)
    assert type(their_callback) is type(our_callback) and isinstance(our_callback, BaseCallback)
    assert our_callback.model is ours
    for name in our_changes - {"start_time", "_logger"}:
        assert _fingerprint(getattr(ours, name)) == _fingerprint(getattr(theirs, name)), name
    assert isinstance(ours._logger, Logger) and type(ours._logger) is type(theirs._logger)
    assert [type(f) for f in ours._logger.output_formats] == [type(f) for f in theirs._logger.output_formats]
    assert sb3_compat.timesteps_at_start(ours) == theirs._num_timesteps_at_start == ours.num_timesteps
    assert ours._episode_num == (0 if reset_num_timesteps else 3) and ours.ep_info_buffer.maxlen == 7
    theirs.env.close()
    ours.env.close()


def test_counters_are_the_ones_sb3_keeps_and_saves(tmp_path):
    """``_num_timesteps_at_start`` and ``_episode_num`` are attributes of every algorithm; ``_episode_num`` is saved."""
    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=1), seed=0)
    assert model._num_timesteps_at_start == 0 and model._episode_num == 0
    sb3_compat.set_timesteps_at_start(model, 40)
    assert sb3_compat.timesteps_at_start(model) == 40
    sb3_compat.count_episodes(model, 2)
    sb3_compat.count_episodes(model, 3)
    model.save(tmp_path / "model.zip")
    assert CSAES.load(tmp_path / "model.zip")._episode_num == 5


def test_saved_data_is_json_with_the_policy_class_pickled(tmp_path):
    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=1), seed=0)
    BaseAlgorithm.save(model, tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read(sb3_compat.SAVED_DATA_MEMBER))
    assert sb3_compat.SERIALIZED_KEY in data["policy_class"]
    assert sb3_compat.pickled_class_name(data["policy_class"]) == "sb3_es.policies.LinearPolicy"
    assert sb3_compat.pickled_class_name(None) == "None"


@pytest.mark.parametrize(
    ("owner", "name", "parameters"),
    [
        (BaseAlgorithm, "_setup_model", []),
        (BaseAlgorithm, "_setup_learn", ["total_timesteps", "callback", "reset_num_timesteps", "tb_log_name", "progress_bar"]),
        (BaseAlgorithm, "_init_callback", ["callback", "progress_bar"]),
        (BaseAlgorithm, "_excluded_save_params", []),
        (BaseAlgorithm, "_update_current_progress_remaining", ["num_timesteps", "total_timesteps"]),
        (BasePolicy, "_predict", ["observation", "deterministic"]),
        (BasePolicy, "_get_constructor_parameters", []),
        (BaseCallback, "_init_callback", []),
        (BaseCallback, "_on_step", []),
        (BaseCallback, "_on_training_end", []),
    ],
)
def test_protected_hooks_have_the_arguments_sb3_es_uses(owner, name, parameters):
    """The protected methods sb3-es overrides or calls, as SB3's own subclasses do."""
    assert list(inspect.signature(getattr(owner, name)).parameters)[1:] == parameters
