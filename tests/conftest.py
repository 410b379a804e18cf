"""Helpers shared by the test files (imported as ``from conftest import ...``; pytest puts this folder on sys.path).

Tests marked ``slow`` (the long trainings, most rl-zoo3 and benchmark CLI runs, the Ray clusters) are left out of the
README's ``python -m pytest -q -m "not slow"``; ``.ci/run`` runs them after it (``-m slow``).
"""

import csv
import math
import os
import signal

import gymnasium as gym
import numpy as np
import psutil
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_es.common import lifecycle


#: the algorithms' renamed keywords: (former name, name, a value that changes training, the other keywords it needs)
RENAMED = [
    ("restarts", "restart_regime", "ipop", {"restart_kwargs": {"stagnation_generations": 1}}),
    ("clip_reward", "fitness_reward_clip", 1.0, {}),
]


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Every test ends with the SIGTERM and SIGINT handlers it started with: a test that starts Ray itself (as a user
    would) leaves ray.init's SIGTERM handler behind, and later tests assert the default one."""
    handlers = lifecycle._signal_handlers()
    yield
    lifecycle._restore_signal_handlers(handlers)


def normalized_env(env_id="Pendulum-v1", n_envs=2):
    """``make_vec_env(env_id, n_envs)`` under a VecNormalize of the observations only (the paper's setting)."""
    return VecNormalize(make_vec_env(env_id, n_envs=n_envs), norm_obs=True, norm_reward=False)


def assert_same_training(model, reference):
    """``model`` is where ``reference`` is, bit for bit: timesteps, generation, the strategy's mean and step size, and
    the VecNormalize observation statistics where the env has them (e.g. a resumed run against an uninterrupted one)."""
    assert model.num_timesteps == reference.num_timesteps
    assert model.strategy.generation == reference.strategy.generation
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
    assert model.strategy.sigma == reference.strategy.sigma
    normalize, reference_normalize = model.get_vec_normalize_env(), reference.get_vec_normalize_env()
    assert (normalize is None) == (reference_normalize is None)
    if normalize is not None:
        np.testing.assert_array_equal(normalize.obs_rms.mean, reference_normalize.obs_rms.mean)
        np.testing.assert_array_equal(normalize.obs_rms.var, reference_normalize.obs_rms.var)


def read_progress(folder):
    """The rows of the SB3 logger's ``progress.csv`` in ``folder``, as dicts."""
    with open(folder / "progress.csv") as f:
        return list(csv.DictReader(f))


def alive(pid):
    """Whether process ``pid`` exists and is not a zombie (an exited child not yet reaped still has a pid)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


class PidRecorder(BaseCallback):
    """Records the worker pool's process ids at the end of every generation (``pids``; empty without workers)."""

    def __init__(self):
        super().__init__()
        self.pids = []

    def _on_rollout_end(self):
        pool = self.model._worker_pool
        if pool is not None:
            self.pids = list(pool.pids)

    def _on_step(self):
        return True


def sphere(x):
    """f(x) = |x|^2 of each row of ``x``."""
    return np.sum(x**2, axis=1)


def minimize(es, f, budget, target=1e-8, until_restart=False):
    """ask/tell until f < target, ``budget`` evaluations or (``until_restart``) the first restart of a
    RestartStrategy; return (best f, evaluations)."""
    evals, best = 0, math.inf
    while evals < budget and best >= target:
        x = es.ask()
        fx = f(x)
        es.tell(x, fx)
        evals += len(fx)
        best = min(best, float(fx.min()))
        if until_restart and getattr(es, "restarts", 0) > 0:
            break
    return best, evals


def kill_once_factory(marker):
    """An env factory: a CartPole whose process SIGKILLs itself at step 10 of an episode, once per marker file (the
    class is defined here, in a function: pickled by value, so Ray actors need not import this module)."""

    class KillOnce(gym.Wrapper):
        def step(self, action):
            self.t = getattr(self, "t", 0) + 1
            if self.t == 10 and not os.path.exists(marker):
                open(marker, "w").close()
                os.kill(os.getpid(), signal.SIGKILL)
            return self.env.step(action)

    return lambda: KillOnce(gym.make("CartPole-v1"))
