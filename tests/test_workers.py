"""Evaluation on worker processes and Ray actors: same results, faults, no stray processes."""

import multiprocessing as mp
import os
import signal
import sys

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from conftest import PidRecorder, alive, assert_same_training, kill_once_factory, normalized_env

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.common import chunks
from sb3_es.common.workers import WorkerError


@pytest.mark.parametrize("algo", [CSAES, SepCMAES, CMAES])
def test_same_result_with_one_or_two_workers(algo):
    results = []
    for n_workers in (1, 2):
        env = normalized_env(n_envs=3)
        model = algo("LinearPolicy", env, population_size=6, seed=11, n_workers=n_workers)
        model.learn(4000)
        results.append((model.strategy.mean, model.strategy.sigma, model.num_timesteps, env.obs_rms.mean.copy(),
                        env.obs_rms.var.copy(), model.best_fitness))  # fmt: skip
    (a, b) = results
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:3] == b[1:3] and a[5] == b[5]
    np.testing.assert_array_equal(a[3], b[3])
    np.testing.assert_array_equal(a[4], b[4])


def test_fitness_reward_clip_same_fitness_with_one_or_two_workers():
    fitness = []
    for n_workers in (1, 2):
        model = CSAES("LinearPolicy", normalized_env(n_envs=3), population_size=6, seed=3, n_workers=n_workers,
                      fitness_reward_clip=1.0)  # fmt: skip
        model.learn(1200)  # one generation of 200-step episodes
        fitness.append(model._last_fitness)
    np.testing.assert_array_equal(fitness[0], fitness[1])
    assert fitness[1].min() >= -200.0 > min(ep["r"] for ep in model.ep_info_buffer)  # clipped on the workers too


def test_no_child_processes_remain_and_callbacks_see_every_step():
    recorder = PidRecorder()
    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=4, seed=0, n_workers=2)
    model.learn(1500, callback=recorder)
    assert len(recorder.pids) == 2
    assert recorder.n_calls >= model.num_timesteps / 2
    assert model._worker_pool is None and mp.active_children() == []
    assert not any(alive(pid) for pid in recorder.pids)


class _Crashing(gym.Wrapper):
    """Raises inside the worker once the episode reaches step 5."""

    def step(self, action):
        self._t = getattr(self, "_t", 0) + 1
        if self._t >= 5:
            raise ValueError("boom inside the environment")
        return self.env.step(action)


def _crashing_env():
    return _Crashing(gym.make("CartPole-v1"))


def test_env_exception_surfaces_with_worker_traceback_and_nothing_is_lost(tmp_path):
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(300)
    generation, mean = model.strategy.generation, model.strategy.mean
    model.n_workers, model.env_factory = 2, _crashing_env
    with pytest.raises(WorkerError, match=r"(?s)exception in worker.*Traceback.*ValueError: boom inside the environment"):
        model.learn(300, reset_num_timesteps=False)
    assert mp.active_children() == []
    assert model.strategy.generation == generation
    np.testing.assert_array_equal(model.strategy.mean, mean)
    model.save(tmp_path / "after_error")
    assert CSAES.load(tmp_path / "after_error").strategy.generation == generation


class _KillOnce(gym.Wrapper):
    """SIGKILLs its own worker process at step 10 of an episode, once per marker file."""

    def __init__(self, env, marker):
        super().__init__(env)
        self.marker, self._t = marker, 0

    def reset(self, **kwargs):
        self._t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        self._t += 1
        if self._t == 10 and self.marker is not None and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        return self.env.step(action)


def test_killed_worker_is_replaced_and_its_candidates_re_evaluated(tmp_path):
    marker = str(tmp_path / "killed")
    reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=2)
    reference.learn(2000)
    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=2, n_workers=2,
                  env_factory=lambda: _KillOnce(gym.make("CartPole-v1"), marker))  # fmt: skip
    model.learn(2000)
    assert os.path.exists(marker), "no worker was killed"
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
    assert model.num_timesteps == reference.num_timesteps
    assert mp.active_children() == []


class _AlwaysKill(gym.Wrapper):
    def step(self, action):
        os.kill(os.getpid(), signal.SIGKILL)


def test_worker_that_keeps_dying_gives_a_clear_error():
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2,
                  env_factory=lambda: _AlwaysKill(gym.make("CartPole-v1")))  # fmt: skip
    with pytest.raises(WorkerError, match="max_restarts=3"):
        model.learn(500)
    assert mp.active_children() == []
    assert model.strategy.generation == 0


class _Interrupt(BaseCallback):
    def _on_step(self):
        raise KeyboardInterrupt


def test_keyboard_interrupt_closes_workers():
    recorder = PidRecorder()
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2)
    model.learn(300, callback=recorder)
    with pytest.raises(KeyboardInterrupt):
        model.learn(300, callback=_Interrupt(), reset_num_timesteps=False)
    assert model._worker_pool is None and mp.active_children() == []


class _Unrecorded(gym.Wrapper):
    pass


def test_unrebuildable_env_asks_for_an_env_factory():
    env = make_vec_env("CartPole-v1", wrapper_class=_Unrecorded)
    model = CSAES("LinearPolicy", env, population_size=4, n_workers=2)
    with pytest.raises(ValueError, match=r"wrapper _Unrecorded does not record.*env_factory"):
        model.learn(100)


def test_recorded_wrappers_are_rebuilt_in_workers():
    from gymnasium.wrappers import RescaleAction

    models = []
    for n_workers in (1, 2):
        env = make_vec_env("Pendulum-v1", n_envs=2, wrapper_class=RescaleAction,
                           wrapper_kwargs=dict(min_action=-1, max_action=1))  # fmt: skip
        models.append(SepCMAES("LinearPolicy", env, population_size=4, n_workers=n_workers, seed=0).learn(800))
    # the workers' envs rescale the actions too (unscaled torques in [-1, 1] would give other returns, another mean)
    assert_same_training(models[1], models[0])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(n_workers=0), ValueError, "n_workers"),
        (dict(worker_backend="mpi"), ValueError, r"worker_backend must be one of \('process', 'ray'\)"),
        (dict(env_factory="CartPole-v1"), TypeError, "env_factory"),
        (dict(ray_processes_per_actor=0), ValueError, "ray_processes_per_actor must be an int >= 1, got 0"),
        (dict(ray_processes_per_actor=2.0), ValueError, "ray_processes_per_actor must be an int >= 1, got 2.0"),
    ],
)
def test_bad_worker_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        CSAES("LinearPolicy", "CartPole-v1", **kwargs)


def test_ray_missing_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2, worker_backend="ray")
    with pytest.raises(ImportError, match=r'pip install "sb3-es\[ray\]"'):
        model.learn(100)


@pytest.mark.slow
@pytest.mark.ray
def test_ray_backend_matches_in_process():
    ray = pytest.importorskip("ray")
    try:
        results = []
        for kwargs in ({}, dict(n_workers=2, worker_backend="ray")):
            env = normalized_env("CartPole-v1", n_envs=2)
            model = CMAES("LinearPolicy", env, population_size=6, seed=5, **kwargs)
            model.learn(3000)
            results.append((model.strategy.mean, model.num_timesteps, env.obs_rms.mean.copy()))
        np.testing.assert_array_equal(results[0][0], results[1][0])
        assert results[0][1] == results[1][1]
        np.testing.assert_array_equal(results[0][2], results[1][2])
    finally:
        ray.shutdown()


# ---------------------------------------------------------------------------------------------- sampling plans
class _PoolReadings(BaseCallback):
    """``read(pool)`` of the model's worker pool at the end of every generation (``readings``; the pool is gone when
    ``learn`` returns; None in-process)."""

    def __init__(self, read):
        super().__init__()
        self.read, self.readings = read, []

    def _on_rollout_end(self):
        pool = self.model._worker_pool
        self.readings.append(None if pool is None else self.read(pool))

    def _on_step(self):
        return True


def _train_pendulum(algo, n_workers, plans=True, monkeypatch=None, **kwargs):
    """Two generations on Pendulum (VecNormalize, 3 slots) of a 128-weight policy; the model and its bytes sent."""
    monkeypatch.setattr(chunks, "SEND_SAMPLING_PLANS", plans)
    model = algo("LinearPolicy", normalized_env(n_envs=3), population_size=10, seed=7, n_workers=n_workers,
                 policy_kwargs=dict(net_arch=[32]), **kwargs)  # fmt: skip
    sent = _PoolReadings(lambda pool: pool.bytes_sent)
    model.learn(3000, callback=sent)
    return model, sent.readings


def _assert_same(model, reference):
    assert_same_training(model, reference)
    assert model.best_fitness == reference.best_fitness
    np.testing.assert_array_equal(model._last_fitness, reference._last_fitness)


@pytest.mark.filterwarnings("ignore:n_workers=8 worker processes")
@pytest.mark.parametrize("algo", [CSAES, SepCMAES])
def test_sampling_plans_train_as_in_process_with_two_and_eight_workers(algo, monkeypatch):
    reference, _ = _train_pendulum(algo, 1, monkeypatch=monkeypatch)
    assert reference.strategy.generation == 2
    for n_workers in (2, 8):
        model, _ = _train_pendulum(algo, n_workers, monkeypatch=monkeypatch)
        _assert_same(model, reference)
    monkeypatch.setattr(chunks, "CHUNKS_PER_WORKER", 3)  # more chunks (plan segments) than workers
    model, _ = _train_pendulum(algo, 2, monkeypatch=monkeypatch)
    _assert_same(model, reference)


@pytest.mark.parametrize("algo", [CSAES, SepCMAES])
def test_sampling_plans_send_less_than_weights_and_train_the_same(algo, monkeypatch):
    with_plans, sent_plans = _train_pendulum(algo, 2, monkeypatch=monkeypatch)
    with_weights, sent_weights = _train_pendulum(algo, 2, plans=False, monkeypatch=monkeypatch)
    _assert_same(with_plans, with_weights)
    # per generation: 2 x (mean, std for sep, one state) against 10 x 128 weights
    assert sent_plans[0] < sent_weights[0] / 2


def test_a_plan_that_does_not_match_the_chunks_is_refused():
    _, plan = CSAES("LinearPolicy", "Pendulum-v1", population_size=6).strategy.ask_with_plan([0, 2])
    with pytest.raises(ValueError, match="are not the pool's chunks"):
        chunks.chunk_requests(chunks.split_into_chunks(6, 3), np.zeros((6, 3)), np.zeros((6, 1)), None, plan)


@pytest.mark.slow
@pytest.mark.ray
def test_ray_sampling_plans_train_as_in_process(monkeypatch):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False)  # one instance for every model here
    try:
        for algo, n_workers in ((CSAES, 2), (SepCMAES, 3)):  # 3: chunks of 4, 3 and 3 candidates
            reference, _ = _train_pendulum(algo, 1, monkeypatch=monkeypatch)
            model, _ = _train_pendulum(algo, n_workers, monkeypatch=monkeypatch, worker_backend="ray")
            _assert_same(model, reference)
    finally:
        ray.shutdown()


@pytest.mark.slow
@pytest.mark.ray
def test_ray_actors_with_worker_processes_train_as_in_process(monkeypatch, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=5, include_dashboard=False, log_to_driver=False)
    try:
        # CSA-ES sends sampling plans, CMA-ES weights; 5 workers as actors of 2, 2 and 1 processes
        for algo in (CSAES, CMAES):
            reference, _ = _train_pendulum(algo, 1, monkeypatch=monkeypatch)
            # (actors, workers, worker processes per actor)
            shape = _PoolReadings(lambda pool: (len(pool._actors), pool.n_workers, list(pool._sizes)))
            model = algo("LinearPolicy", normalized_env(n_envs=3), population_size=10, seed=7, n_workers=5,
                         worker_backend="ray", ray_processes_per_actor=2, policy_kwargs=dict(net_arch=[32]))  # fmt: skip
            model.learn(3000, callback=shape)
            _assert_same(model, reference)
            assert shape.readings[0] == (3, 5, [2, 2, 1])
        # a worker process that dies inside an actor is replaced, its chunk evaluated again
        marker = str(tmp_path / "killed")
        reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=2)
        reference.learn(2000)
        model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=2, n_workers=4,
                      worker_backend="ray", ray_processes_per_actor=2, env_factory=kill_once_factory(marker))  # fmt: skip
        model.learn(2000)
        assert os.path.exists(marker), "no worker was killed"
        np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
        assert model.num_timesteps == reference.num_timesteps
    finally:
        ray.shutdown()
