"""Callbacks for evaluating ES (and other) models the way the paper reports them.

:class:`ScheduledEvalCallback` tests the model at given *timesteps* (not every so many callback calls:
an ES calls ``on_step`` once per VecEnv step of a whole population, ARS once per candidate step),
and, for an ES, also tests the best candidate found so far (``model.best_candidate``, normalized with the
observation statistics of its own generation, ``model.best_candidate_obs_rms``): the paper's
"maximum episodic return" takes the better of the two (Table "stats"). Both are tested on the same
episode seeds. Results are written (atomically) after every evaluation, so a killed run keeps what it measured.
With each evaluation it records the wall-clock seconds of training so far (evaluation time excluded) and the
machine's 1-minute load average, so that time-to-threshold can be compared across algorithms and a run that
shared its machine can be told from one that ran alone.
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, unwrap_vec_normalize

from sb3_es.common.sb3_compat import set_timesteps_at_start
from sb3_es.common.vec_slots import ObsChain, build_worker_vec_env
from sb3_es.common.workers import make_env_factory

#: file written into ``log_path``
EVALUATIONS_FILE = "scheduled_evaluations.npz"


def geometric_schedule(budget: int, n_evaluations: int, first: int = 1000) -> list[int]:
    """``n_evaluations`` evenly spaced timesteps up to ``budget``, plus halvings of the first spacing
    down to ``first`` so that early successes are timed within a factor 2 (paper Table "stats2").

    :param budget: training timesteps
    :param n_evaluations: evenly spaced evaluations (>= 1)
    :param first: no evaluation before this many timesteps (>= 1)
    """
    if n_evaluations < 1 or first < 1 or budget < 1:
        raise ValueError(f"budget, n_evaluations and first must be >= 1, got {budget}, {n_evaluations}, {first}")
    step = budget / n_evaluations
    points = {round(step * k) for k in range(1, n_evaluations + 1)}
    early = step / 2
    while early >= first:
        points.add(round(early))
        early /= 2
    return sorted(p for p in points if p >= 1)


class ResumeTimestepsCallback(BaseCallback):
    """Give a loaded model back its step count when ``learn`` has reset it.

    rl-zoo3's ``-i`` loads a saved model and calls ``learn(n_timesteps)`` with SB3's default
    ``reset_num_timesteps=True``, which sets ``num_timesteps`` to 0, so the budget and every step-based
    schedule would start again. Listed before the other callbacks, this one restores the saved count when
    training starts: ``-n`` is then the run's total budget (training stops at ``n_timesteps`` steps in all)
    and a :class:`ScheduledEvalCallback` continues its schedule and its results file.

    :param num_timesteps: the step count the model was saved at (>= 0)
    :param verbose: verbosity level
    """

    def __init__(self, num_timesteps: int, verbose: int = 0):
        super().__init__(verbose)
        if isinstance(num_timesteps, bool) or not isinstance(num_timesteps, int) or num_timesteps < 0:
            raise ValueError(f"num_timesteps must be an int >= 0, got {num_timesteps!r}")
        self.resume_at = num_timesteps

    def _init_callback(self) -> None:
        self.model.num_timesteps = self.resume_at
        set_timesteps_at_start(self.model, self.resume_at)  # frames per second count this session's steps only

    def _on_step(self) -> bool:
        return True


class ScheduledEvalCallback(BaseCallback):
    """Evaluate the model (and its best candidate, if it has one) when ``num_timesteps`` passes each
    entry of ``eval_timesteps``.

    The evaluation env is rebuilt from the training env (``env_factory`` or its gymnasium spec with its
    recorded wrappers), with the training env's ``VecFrameStack``/``VecTransposeImage`` and, when training uses
    ``VecNormalize``, normalized with the training statistics (frozen, synced before each evaluation) like
    SB3's ``EvalCallback``. When training continues (the model
    starts with ``num_timesteps > 0``), points already passed are skipped and an existing results file in
    ``log_path`` is appended to.

    :param eval_timesteps: increasing timesteps at which to evaluate (several passed at once: one evaluation)
    :param log_path: folder for ``scheduled_evaluations.npz`` (None: not written)
    :param n_eval_episodes: test episodes per evaluation
    :param eval_best_candidate: also test ``model.best_candidate`` when the model has one
    :param deterministic: deterministic actions
    :param env_factory: callable returning the evaluation env (default: rebuilt from the training env)
    :param n_eval_envs: evaluation envs stepped together (default: ``min(n_eval_episodes, 10)``; one batched
        ``predict`` per step makes evaluation ~2.5x faster on HalfCheetah than one env); the episodes are spread
        evenly over them, as in SB3's ``evaluate_policy``
    :param seed: seed of the evaluation episodes: evaluation k seeds eval env i with ``seed + 1000 k + i``
    :param verbose: 1 prints each evaluation
    """

    def __init__(
        self,
        eval_timesteps: Sequence[int],
        log_path: str | None = None,
        n_eval_episodes: int = 10,
        eval_best_candidate: bool = True,
        deterministic: bool = True,
        env_factory: Callable[[], gym.Env] | None = None,
        n_eval_envs: int | None = None,
        seed: int = 0,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        points = [int(t) for t in eval_timesteps]
        if not points or any(t < 1 for t in points) or points != sorted(set(points)):
            raise ValueError(f"eval_timesteps must be strictly increasing ints >= 1 (at least one), got {eval_timesteps!r}")
        if not isinstance(n_eval_episodes, int) or n_eval_episodes < 1:
            raise ValueError(f"n_eval_episodes must be an int >= 1, got {n_eval_episodes!r}")
        if n_eval_envs is None:
            n_eval_envs = min(n_eval_episodes, 10)
        if not isinstance(n_eval_envs, int) or not 1 <= n_eval_envs <= n_eval_episodes:
            raise ValueError(f"n_eval_envs must be an int in [1, n_eval_episodes={n_eval_episodes}], got {n_eval_envs!r}")
        self.n_eval_envs = n_eval_envs
        self.eval_timesteps = points
        self.log_path = log_path
        self.n_eval_episodes = n_eval_episodes
        self.eval_best_candidate = eval_best_candidate
        self.deterministic = deterministic
        self.env_factory = env_factory
        self.seed = seed
        self._next = 0
        self.eval_env: VecEnv | None = None
        self._eval_norm: Any = None  # the eval env's VecNormalize
        self.timesteps: list[int] = []
        self.results: list[list[float]] = []
        self.ep_lengths: list[list[int]] = []
        self.candidate_results: list[list[float]] = []
        self.candidate_ep_lengths: list[list[int]] = []
        self.train_seconds: list[float] = []  # wall-clock training seconds at each evaluation (evaluations excluded)
        self.load: list[float] = []  # the machine's 1-minute load average at each evaluation
        self._clock = 0.0  # perf_counter() minus the training seconds so far (set when training starts)

    def _init_callback(self) -> None:
        self._build_eval_env()
        start = self.model.num_timesteps
        # continued training (e.g. rl-zoo3 -i): points already passed are not evaluated again, and the
        # evaluations recorded before are kept and appended to; a fresh run (0 timesteps) starts a new file
        self._next = sum(1 for t in self.eval_timesteps if t <= start)
        if self.log_path is not None:
            os.makedirs(self.log_path, exist_ok=True)
            path = os.path.join(self.log_path, EVALUATIONS_FILE)
            if start > 0 and not self.timesteps and os.path.exists(path):
                # rows after ``start`` were made in a generation the saved model does not hold (an ES saved inside a
                # generation keeps its start): they are dropped and made again when training passes them
                with np.load(path) as old:
                    keep = int(np.sum(old["timesteps"] <= start))
                    self.timesteps = old["timesteps"][:keep].tolist()
                    self.results, self.ep_lengths = old["results"][:keep].tolist(), old["ep_lengths"][:keep].tolist()
                    if "candidate_results" in old:
                        self.candidate_results = old["candidate_results"][:keep].tolist()
                        self.candidate_ep_lengths = old["candidate_ep_lengths"][:keep].tolist()
                    if "train_seconds" in old:
                        self.train_seconds, self.load = old["train_seconds"][:keep].tolist(), old["load"][:keep].tolist()
                    else:  # a file from before the clock: no time for its rows
                        self.train_seconds, self.load = [math.nan] * keep, [math.nan] * keep
        # a continued run's clock goes on from its last kept evaluation (the time between that evaluation and the
        # save it continues from is not known and not counted)
        last = self.train_seconds[-1] if self.train_seconds and math.isfinite(self.train_seconds[-1]) else 0.0
        self._clock = time.perf_counter() - last

    def _build_eval_env(self) -> None:
        factory = make_env_factory(self.training_env, self.env_factory)
        # the training env's observation wrappers, in its order (VecNormalize frozen, VecFrameStack, VecTransposeImage)
        wrappers = ObsChain(self.training_env).worker_wrappers()
        self.eval_env = build_worker_vec_env(DummyVecEnv([lambda: Monitor(factory())] * self.n_eval_envs), wrappers)
        self._eval_norm = unwrap_vec_normalize(self.eval_env)

    def _on_step(self) -> bool:
        passed = self._next
        while self._next < len(self.eval_timesteps) and self.num_timesteps >= self.eval_timesteps[self._next]:
            self._next += 1
        if self._next > passed:  # one evaluation for all the points passed since the last step
            self.evaluate()
        return True

    def _test(self, policy: Any, seed: int) -> tuple[list[float], list[int]]:
        assert self.eval_env is not None
        self.eval_env.seed(seed)
        returns, lengths = evaluate_policy(
            policy, self.eval_env, n_eval_episodes=self.n_eval_episodes, deterministic=self.deterministic,
            return_episode_rewards=True, warn=False,
        )  # fmt: skip
        return [float(r) for r in returns], [int(n) for n in lengths]  # type: ignore[union-attr]

    def _test_best_candidate(self, seed: int) -> tuple[list[float], list[int]]:
        """Test ``model.best_candidate`` under the observation statistics its fitness was measured with."""
        policy, obs_rms = self.model.best_candidate_policy()  # type: ignore[attr-defined]
        eval_norm = self._eval_norm
        if obs_rms is None or eval_norm is None:
            return self._test(policy, seed)
        current = eval_norm.obs_rms
        eval_norm.obs_rms = obs_rms
        try:
            return self._test(policy, seed)
        finally:
            eval_norm.obs_rms = current

    def evaluate(self) -> None:
        """Test the model now (and its best candidate), record, log and write the results."""
        if getattr(self, "model", None) is None:
            raise RuntimeError("ScheduledEvalCallback.evaluate() needs a model: pass the callback to model.learn() first")
        if self.eval_env is None:  # closed at the end of training: evaluating after learn() is allowed
            self._build_eval_env()
        assert self.eval_env is not None
        train_norm = self.model.get_vec_normalize_env()
        if self._eval_norm is not None and train_norm is not None:
            self._eval_norm.obs_rms = copy.deepcopy(train_norm.obs_rms)
        started = time.perf_counter()
        self.train_seconds.append(started - self._clock)
        self.load.append(os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan)
        seed = self.seed + 1000 * len(self.timesteps)
        returns, lengths = self._test(self.model, seed)
        self.timesteps.append(self.num_timesteps)
        self.results.append(returns)
        self.ep_lengths.append(lengths)
        self.logger.record("scheduled_eval/median_return", float(np.median(returns)))
        self.logger.record("scheduled_eval/mean_return", float(np.mean(returns)))
        message = f"eval at {self.num_timesteps} steps: median {np.median(returns):.2f}"
        if self.eval_best_candidate and hasattr(self.model, "best_candidate"):
            candidate = self.model.best_candidate
            if candidate is None:  # no generation finished yet: nothing to test, keep the rows aligned
                c_returns, c_lengths = [math.nan] * self.n_eval_episodes, [0] * self.n_eval_episodes
            else:
                c_returns, c_lengths = self._test_best_candidate(seed)
                self.logger.record("scheduled_eval/best_candidate_median_return", float(np.median(c_returns)))
                message += f", best candidate {np.median(c_returns):.2f}"
            self.candidate_results.append(c_returns)
            self.candidate_ep_lengths.append(c_lengths)
        if self.verbose >= 1:
            print(message)
        if self.log_path is not None:
            arrays: dict[str, np.ndarray] = {
                "timesteps": np.asarray(self.timesteps), "results": np.asarray(self.results),
                "ep_lengths": np.asarray(self.ep_lengths), "train_seconds": np.asarray(self.train_seconds),
                "load": np.asarray(self.load),
            }  # fmt: skip
            if self.candidate_results:
                arrays["candidate_results"] = np.asarray(self.candidate_results)
                arrays["candidate_ep_lengths"] = np.asarray(self.candidate_ep_lengths)
            path = os.path.join(self.log_path, EVALUATIONS_FILE)
            with open(path + ".tmp", "wb") as f:  # replaced in one step: a kill while writing keeps the previous file
                np.savez(f, **arrays)
            os.replace(path + ".tmp", path)
        self._clock += time.perf_counter() - started  # the evaluation's time is not training time

    def _on_training_end(self) -> None:
        if self.eval_env is not None:
            self.eval_env.close()
            self.eval_env = None
