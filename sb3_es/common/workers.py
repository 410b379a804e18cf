"""Candidate evaluation on workers: what a worker builds and does, and the model's pool.

The pools are worker processes (:mod:`sb3_es.common.process_pool`) or Ray actors (:mod:`sb3_es.common.ray_pool`).
Each worker owns a DummyVecEnv (built from an env factory, with the training env's observation
wrappers) and the policy; per generation it gets a chunk of candidates (their weights, or the sampling plan it
rebuilds them from: :mod:`sb3_es.common.chunks`), their episode seeds and a snapshot of the observation
statistics, runs :func:`~sb3_es.common.evaluation.evaluate_candidates` on it and sends back returns, lengths,
observation moments and each episode's first observation and last info dict (for the callbacks' replay,
:mod:`sb3_es.common.callback_steps`). Because every task is seeded and normalized independently of where it runs,
and a plan rebuilds the candidates bit for bit, the merged result equals the in-process one.
:class:`WorkerPoolMixin` gives ``BaseES`` its pool. No ES math lives here.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from sb3_es.common import chunks
from sb3_es.common.env_checks import check_env_spaces, rebuild_differences
from sb3_es.common.evaluation import RolloutResult, evaluate_candidates
from sb3_es.common.vec_slots import ObsChain, build_worker_vec_env, slot_monitors

if TYPE_CHECKING:
    from sb3_es.common.callback_steps import CallbackSteps
    from sb3_es.strategies.sampling import SamplingPlan

#: environment variables that pin BLAS / OpenMP pools to one thread inside workers
SINGLE_THREAD_ENV = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")}
WORKER_BACKENDS = ("process", "ray")


class WorkerError(RuntimeError):
    """An exception raised inside a worker; the message carries the worker's traceback."""


# ---------------------------------------------------------------------------------------------- env factory
class SpecEnvFactory:
    """Rebuild an environment from its gymnasium spec, with the wrappers the spec recorded (SB3's Monitor dropped).

    :param spec: the training environment's ``EnvSpec``
    """

    def __init__(self, spec: gym.envs.registration.EnvSpec) -> None:
        wrappers = []
        for wrapper in spec.additional_wrappers:
            if wrapper.entry_point == "stable_baselines3.common.monitor:Monitor":
                continue  # workers need no episode monitor
            if wrapper.kwargs is None:
                raise ValueError(
                    f"Cannot rebuild the training env in workers: its wrapper {wrapper.name} does not record its "
                    "constructor arguments (gymnasium.utils.RecordConstructorArgs). Pass env_factory=<a callable "
                    "returning the wrapped gymnasium env>, or create the model from an env id."
                )
            wrappers.append(wrapper)
        self.spec = copy.deepcopy(spec)
        self.spec.additional_wrappers = tuple(wrappers)

    def __call__(self) -> gym.Env:
        return gym.make(self.spec)

    def _warn_if_env_differs(self, envs: list[gym.Env]) -> None:
        """Warn when the training env objects differ from a fresh build (changed after ``gym.make``).

        :param envs: the gymnasium envs of the training VecEnv's slots (a DummyVecEnv's ``envs``); one warning at most
        """
        rebuilt = self()
        try:
            for env in envs:
                differences = rebuild_differences(env, rebuilt, self.spec.kwargs)
                if differences:
                    warnings.warn(
                        f"Workers rebuild the training env from its gymnasium spec ({self.spec.id}), but the training "
                        f"env object differs from a fresh build: {'; '.join(differences)}. The workers would train the "
                        "env as gym.make builds it (so n_workers=1 and n_workers>1 would train different envs): pass "
                        "env_factory=<a callable returning the changed env>, or give the change to gym.make as a kwarg.",
                        UserWarning,
                        stacklevel=4,
                    )
                    return
        finally:
            rebuilt.close()


def make_env_factory(env: Any, env_factory: Callable[[], gym.Env] | None) -> Callable[[], gym.Env]:
    """The user's factory, else one rebuilt from the VecEnv's gymnasium spec (clear error if impossible).

    :param env: the model's VecEnv (VecNormalize allowed on top)
    :param env_factory: a user-supplied callable returning a gymnasium env, or None
    """
    if env_factory is not None:
        if not callable(env_factory):
            raise TypeError(f"env_factory must be a callable returning a gymnasium env, got {env_factory!r}")
        return env_factory
    base = env.venv if hasattr(env, "venv") else env
    spec = base.get_attr("spec", [0])[0]
    if spec is None:
        raise ValueError(
            "Cannot rebuild the training env in workers: it has no gymnasium spec (not made by gym.make). "
            "Pass env_factory=<a callable returning the gymnasium env>."
        )
    factory = SpecEnvFactory(spec)
    if hasattr(base, "envs"):  # the env objects are in this process (DummyVecEnv): compare them to a fresh build
        factory._warn_if_env_differs(base.envs)
    return factory


# ---------------------------------------------------------------------------------------------- worker side
def pin_threads() -> None:
    """One BLAS/OpenMP/torch thread in this process: the environment variables only reach libraries
    loaded after they are set, and a forked worker inherits libraries already loaded by its parent."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    import torch

    torch.set_num_threads(1)


@dataclass
class WorkerSpec:
    """What a worker needs to build its environments and policy (sent once, cloudpickled)."""

    env_factory: Callable[[], gym.Env]
    n_slots: int
    policy_class: type
    policy_kwargs: dict[str, Any]
    wrappers: list[tuple[str, dict[str, Any]]]  # VecEnv wrappers to rebuild (ObsChain.worker_wrappers)
    max_episode_steps: int | None = None  # episode bound (see evaluate_candidates)
    fitness_reward_clip: float | None = None  # training-fitness reward clip (see evaluate_candidates)


class WorkerState:
    """The environments and policy of one worker; also the body of a Ray actor."""

    def __init__(self, spec_bytes: bytes) -> None:
        from stable_baselines3.common.vec_env import DummyVecEnv, unwrap_vec_normalize

        spec: WorkerSpec = cloudpickle.loads(spec_bytes)
        pin_threads()
        self.env = build_worker_vec_env(DummyVecEnv([spec.env_factory] * spec.n_slots), spec.wrappers)
        self.vec_normalize = unwrap_vec_normalize(self.env)
        self.policy = spec.policy_class(**spec.policy_kwargs)
        source = "the env rebuilt from the gymnasium spec" if isinstance(spec.env_factory, SpecEnvFactory) else "env_factory"
        check_env_spaces(self.env, self.policy.observation_space, self.policy.action_space, source)
        self.max_episode_steps = spec.max_episode_steps
        self.fitness_reward_clip = spec.fitness_reward_clip

    def evaluate(self, candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None) -> tuple:
        """Evaluate a chunk of candidates on this worker's envs, with the given observation statistics.

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: (mean, var, count) of the observation statistics frozen for the generation (None without
            observation normalization)
        :return: returns, lengths, observation moments, first observations, last info dicts and clipped returns
            (the fields of :class:`RolloutResult` that :func:`~sb3_es.common.chunks.merge_results` joins)
        """
        if obs_rms is not None:
            rms = self.vec_normalize.obs_rms
            rms.mean, rms.var, rms.count = obs_rms
        result = evaluate_candidates(
            self.env, self.policy, candidates, task_seeds, record_episodes=True, max_episode_steps=self.max_episode_steps,
            fitness_reward_clip=self.fitness_reward_clip,
        )  # fmt: skip
        return result.returns, result.lengths, result.obs_moments, result.first_obs, result.final_infos, result.clipped_returns

    def evaluate_segment(self, plan: SamplingPlan, segment: int, task_seeds: np.ndarray, obs_rms: tuple | None) -> tuple:
        """:meth:`evaluate` the candidates of one segment of a sampling plan, rebuilt here (the same weights, bit for bit,
        as the model's ``ask`` gave).

        :param plan: the generation's sampling plan (all segments, or the one of this chunk)
        :param segment: which of the plan's segments is this chunk
        :param task_seeds: the seed of every episode, one row per candidate of the segment
        :param obs_rms: (mean, var, count) of the observation statistics frozen for the generation (None without
            observation normalization)
        :return: as :meth:`evaluate`
        """
        return self.evaluate(plan.candidates(segment), task_seeds, obs_rms)


def check_processes_per_actor(value: object) -> int:
    """``value`` if it is an int >= 1 (worker processes per Ray actor), else a ValueError naming the parameter.

    :param value: the value given
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"ray_processes_per_actor must be an int >= 1, got {value!r}")
    return value


def _make_worker_pool(
    backend: str, n_workers: int, spec: WorkerSpec, address: str | None = None, processes_per_actor: int = 1
) -> Any:
    """Create the pool for ``worker_backend`` ("process" or "ray").

    :param backend: ``"process"`` (:class:`~sb3_es.common.process_pool.ProcessWorkerPool`) or ``"ray"``
        (:class:`~sb3_es.common.ray_pool.RayWorkerPool`)
    :param n_workers: number of worker processes or Ray actors
    :param spec: what each worker builds
    :param address: Ray cluster address (only with ``"ray"``; None: ``$RAY_ADDRESS`` or a new local instance)
    :param processes_per_actor: worker processes per Ray actor (only with ``"ray"``)
    :return: the started pool (``n_workers``, ``evaluate``, ``close``)
    """
    if backend == "process":
        from sb3_es.common.process_pool import ProcessWorkerPool

        return ProcessWorkerPool(n_workers, spec)
    if backend == "ray":
        from sb3_es.common.ray_pool import RayWorkerPool  # Ray is an optional extra

        return RayWorkerPool(n_workers, spec, address=address, processes_per_actor=processes_per_actor)
    raise ValueError(f"worker_backend must be one of {WORKER_BACKENDS}, got {backend!r}")


# ---------------------------------------------------------------------------------------------- the model's pool
class WorkerPoolMixin:
    """The worker pool of :class:`~sb3_es.common.base_es.BaseES` (mixed in before ``BaseAlgorithm``): started on first
    use from the model's env, policy and settings, closed by ``learn`` when it returns, never pickled."""

    env: Any
    policy: Any
    strategy: Any
    n_workers: int
    worker_backend: str
    env_factory: Callable[[], gym.Env] | None
    ray_address: str | None
    ray_processes_per_actor: int
    restart_regime: str | None
    fitness_reward_clip: float | None
    _episode_bound: int
    _worker_pool: Any

    def __getstate__(self) -> dict[str, Any]:
        """Pickle/deepcopy without the live worker pool (pipes, processes, Ray handles): a copy starts its own."""
        state = self.__dict__.copy()
        state["_worker_pool"] = None
        return state

    def _worker_spec(self) -> WorkerSpec:
        """What each worker builds: the model's env (rebuilt), policy and episode settings."""
        assert self.env is not None
        return WorkerSpec(
            env_factory=make_env_factory(self.env, self.env_factory),
            n_slots=self.env.num_envs,
            policy_class=type(self.policy),
            policy_kwargs=self.policy._get_constructor_parameters(),
            wrappers=ObsChain(self.env).worker_wrappers(),
            max_episode_steps=self._episode_bound,
            fitness_reward_clip=self.fitness_reward_clip,
        )

    def _workers(self) -> Any:
        """The worker pool, started on first use (closed by ``learn`` when it returns)."""
        if self._worker_pool is None:
            n_workers = self.n_workers
            if self.restart_regime is None:  # more would get no candidate (restarts can grow the population)
                n_workers = min(n_workers, self.strategy.population_size)
            self._worker_pool = _make_worker_pool(
                self.worker_backend, n_workers, self._worker_spec(), self.ray_address, self.ray_processes_per_actor
            )
        return self._worker_pool

    def close_workers(self) -> None:
        """Shut the worker pool down (it restarts on the next ``learn``)."""
        if self._worker_pool is not None:
            pool, self._worker_pool = self._worker_pool, None
            pool.close()

    def _ask_for_workers(self) -> tuple[np.ndarray, SamplingPlan | None]:
        """The strategy's candidates for the workers, with the sampling plan whose segments are the pool's chunks when
        the strategy has plans (CSA-ES, sep-CMA-ES) and ``chunks.SEND_SAMPLING_PLANS`` is set: the same candidates
        as ``ask()``, bit for bit; each worker rebuilds its chunk from O(n) numbers instead of receiving its weights."""
        if not (chunks.SEND_SAMPLING_PLANS and self.strategy.has_sampling_plan):
            return self.strategy.ask(), None
        starts = chunks.chunk_starts(self.strategy.population_size, self._workers().n_workers)
        return self.strategy.ask_with_plan(starts)

    def _evaluate_on_workers(
        self,
        candidates: np.ndarray,
        task_seeds: np.ndarray,
        obs_rms: tuple | None,
        steps: CallbackSteps,
        plan: SamplingPlan | None = None,
    ) -> RolloutResult:
        """Evaluate a generation's candidates on the workers, then make its ``on_step`` calls as the in-process run
        makes them (:meth:`CallbackSteps.replay`).

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: the observation statistics frozen for the generation (None without normalization)
        :param steps: the generation's callback steps
        :param plan: the candidates' sampling plan from :meth:`_ask_for_workers` (None: send their weights)
        :return: the merged results of the workers
        """
        result = self._workers().evaluate(candidates, task_seeds, obs_rms, plan)
        # the workers' envs have no Monitor: the training env's record the episodes (DummyVecEnv), or the
        # callbacks at least get the info["episode"] they would have added
        base = ObsChain(self.env).base
        monitors = slot_monitors(base)
        steps.replay(result, monitors, add_episode=monitors is None and bool(base.env_is_wrapped(Monitor)[0]))
        return result
