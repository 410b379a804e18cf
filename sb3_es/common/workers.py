"""Candidate evaluation on worker processes (or Ray actors, :mod:`sb3_es.common.ray_pool`): chunks of candidates.

Each worker owns a DummyVecEnv (built from an env factory, with the training env's observation
wrappers) and the policy; per generation it gets a chunk of candidate weights, their episode seeds
and a snapshot of the observation statistics, runs :func:`~sb3_es.common.evaluation.evaluate_candidates`
on it and sends back returns, lengths, observation moments and each episode's first observation and
last info dict (for the callbacks' replay, :mod:`sb3_es.common.callback_steps`). Because every
task is seeded and normalized independently of where it runs, the merged result equals the
in-process one. :class:`WorkerPoolMixin` gives ``BaseES`` its pool. No ES math lives here.
"""

from __future__ import annotations

import copy
import os
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import TYPE_CHECKING, Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from sb3_es.common import lifecycle
from sb3_es.common.env_checks import check_env_spaces, rebuild_differences
from sb3_es.common.evaluation import RolloutResult, evaluate_candidates
from sb3_es.common.vec_slots import ObsChain, build_worker_vec_env, slot_monitors

if TYPE_CHECKING:
    from sb3_es.common.callback_steps import CallbackSteps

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
            (the fields of :class:`RolloutResult` that :func:`merge_results` joins)
        """
        if obs_rms is not None:
            rms = self.vec_normalize.obs_rms
            rms.mean, rms.var, rms.count = obs_rms
        result = evaluate_candidates(
            self.env, self.policy, candidates, task_seeds, record_episodes=True, max_episode_steps=self.max_episode_steps,
            fitness_reward_clip=self.fitness_reward_clip,
        )  # fmt: skip
        return result.returns, result.lengths, result.obs_moments, result.first_obs, result.final_infos, result.clipped_returns


def _process_main(
    conn: Connection,
    spec_bytes: bytes,
    parent_pid: int | None,
    inherited_fds: tuple[int, ...],
    lifeline: Connection | None = None,
) -> None:
    """Loop of a worker process: ("evaluate", args) -> ("ok", result) | ("error", traceback); ("close",)."""
    import signal

    lifecycle.die_with_parent(parent_pid, inherited_fds, lifeline)  # no orphan: exits when the parent dies, even by SIGKILL
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's business: it closes the pool
    try:
        state = WorkerState(spec_bytes)
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            message = conn.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if message[0] == "close":
            return
        try:
            conn.send(("ok", state.evaluate(*message[1])))
        except Exception:
            conn.send(("error", traceback.format_exc()))


# ---------------------------------------------------------------------------------------------- pools
#: chunks per worker and generation: several, handed out as workers finish, so that a worker that
#: drew long episodes does not hold the generation up while the other one idles
CHUNKS_PER_WORKER = 1


def split_into_chunks(n_candidates: int, n_workers: int) -> list[np.ndarray]:
    """Contiguous index ranges of the candidates, ``CHUNKS_PER_WORKER`` per worker (fewer if there are fewer candidates).

    :param n_candidates: candidates in the generation
    :param n_workers: workers to share them
    """
    n_chunks = min(n_candidates, n_workers * CHUNKS_PER_WORKER)
    return [c for c in np.array_split(np.arange(n_candidates), n_chunks) if len(c)]


def merge_results(parts: list[tuple]) -> RolloutResult:
    """One :class:`RolloutResult` from the chunks' results, in chunk (= task) order.

    :param parts: per chunk, :meth:`WorkerState.evaluate`'s tuple
    """
    returns = np.concatenate([p[0] for p in parts])
    lengths = np.concatenate([p[1] for p in parts])
    moments = None
    if parts[0][2] is not None:
        moments = tuple(np.concatenate([p[2][i] for p in parts]) for i in range(3))
    first_obs = np.concatenate([p[3] for p in parts])
    final_infos = [info for p in parts for info in p[4]]
    clipped = None if parts[0][5] is None else np.concatenate([p[5] for p in parts])
    return RolloutResult(returns, lengths, moments, first_obs=first_obs, final_infos=final_infos, clipped_returns=clipped)  # type: ignore[arg-type]


class ProcessWorkerPool:
    """Worker processes on this machine, restarted (and their chunk re-evaluated) if they die.

    :param n_workers: number of processes
    :param spec: what each worker builds
    :param max_restarts: restarts allowed per ``evaluate`` call before giving up
    """

    def __init__(self, n_workers: int, spec: WorkerSpec, max_restarts: int = 3) -> None:
        self._spec_bytes = cloudpickle.dumps(spec)
        self.max_restarts = max_restarts
        self.bytes_sent = 0
        # fork while no other thread runs: no re-import of the user's __main__ (scripts need no
        # `if __name__ == "__main__"` guard) and a cheap start; forkserver once threads run (Ray's gRPC
        # threads, or any other), since forking them can deadlock or crash the child
        self._threads = lifecycle.foreign_threads()
        self.start_method = lifecycle.start_method()
        self._ctx = lifecycle.get_context(self.start_method)
        self._workers: list[tuple[Any, Connection]] = []
        try:
            for _ in range(n_workers):
                self._workers.append(self._start())
            for i in range(n_workers):
                self._wait_ready(i)
        except BaseException:
            self.close()
            raise

    def _start(self) -> tuple[Any, Connection]:
        parent, child = self._ctx.Pipe()
        if self.start_method == "fork":  # the child closes every parent pipe end it inherits
            args = (child, self._spec_bytes, os.getpid(), (*lifecycle.PARENT_ENDS, parent.fileno()))
        else:  # nothing inherited; the parent is the forkserver: watch this process's lifeline instead
            args = (child, self._spec_bytes, None, (), lifecycle.lifeline(self._ctx))
        saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
        os.environ.update(SINGLE_THREAD_ENV)  # inherited by the child at start: BLAS pinned to 1 thread
        try:
            process = self._ctx.Process(target=_process_main, args=args, daemon=True)
            process.start()
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
        child.close()
        lifecycle.PARENT_ENDS.add(parent.fileno())
        return process, parent

    def _hint(self) -> str:
        if self.start_method == "fork":
            return ""
        return (
            f" (workers start with {self.start_method} because this process runs other threads: "
            f"{', '.join(sorted(set(self._threads)))}; a script must then start training under "
            '`if __name__ == "__main__":`)'
        )

    def _wait_ready(self, i: int) -> None:
        process, conn = self._workers[i]
        try:
            kind, payload = conn.recv()
        except EOFError as exc:
            process.join(timeout=5)
            raise WorkerError(f"worker {i} died while starting (exit code {process.exitcode}){self._hint()}") from exc
        if kind == "error":
            raise WorkerError(f"worker {i} failed to start{self._hint()}:\n{payload}")

    def _restart(self, i: int) -> None:
        process, conn = self._workers[i]
        _close_parent_end(conn)
        process.join(timeout=1)
        if process.is_alive():  # not dead after all (e.g. a broken pipe): make sure it is
            process.kill()
            process.join()
        self._workers[i] = self._start()
        self._wait_ready(i)

    @property
    def pids(self) -> list[int]:
        return [p.pid for p, _ in self._workers]

    def evaluate(self, candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None) -> RolloutResult:
        """Hand out contiguous chunks of candidates to free workers; merge the results in task order.

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: (mean, var, count) of the observation statistics frozen for the generation (None without
            observation normalization)
        :return: the merged results of the workers
        """
        chunks = split_into_chunks(len(candidates), len(self._workers))
        messages = [("evaluate", (candidates[c], task_seeds[c], obs_rms)) for c in chunks]
        queue = list(range(len(chunks)))[::-1]
        results: dict[int, tuple] = {}
        busy: dict[int, int] = {}  # worker -> chunk
        restarts = 0
        for i in range(len(self._workers)):
            if queue:
                busy[i] = queue.pop()
                self._send(i, messages[busy[i]])
        while busy:
            # a dead worker makes both its pipe and its sentinel ready: handle each worker once per round,
            # and only through objects of its current process (not one replaced earlier in this round)
            owners = {}
            for i in busy:
                process, conn = self._workers[i]
                owners[conn] = owners[process.sentinel] = (i, process)
            handled = set()
            for ready in wait(list(owners)):
                i, process = owners[ready]
                if i in handled or i not in busy or self._workers[i][0] is not process:
                    continue
                handled.add(i)
                conn = self._workers[i][1]
                try:
                    if ready is conn or conn.poll():
                        kind, payload = conn.recv()
                    else:
                        raise EOFError
                except (EOFError, OSError):
                    restarts += 1
                    if restarts > self.max_restarts:
                        raise WorkerError(
                            f"worker {i} died {restarts} times in one generation (exit code "
                            f"{self._workers[i][0].exitcode}); giving up after max_restarts={self.max_restarts}"
                        ) from None
                    self._restart(i)
                    self._send(i, messages[busy[i]])  # re-evaluate the chunk it was working on
                    continue
                if kind == "error":
                    raise WorkerError(f"exception in worker {i} (pid {self._workers[i][0].pid}):\n{payload}")
                results[busy.pop(i)] = payload
                if queue:
                    busy[i] = queue.pop()
                    self._send(i, messages[busy[i]])
        return merge_results([results[k] for k in range(len(chunks))])

    def _send(self, i: int, message: tuple) -> None:
        data = cloudpickle.dumps(message)
        self.bytes_sent += len(data)
        try:
            self._workers[i][1].send_bytes(data)
        except (BrokenPipeError, OSError):
            pass  # the sentinel reports the dead worker; evaluate() restarts it

    def close(self) -> None:
        """Stop every worker (ask, then terminate); leaves no child process behind."""
        for _, conn in self._workers:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for process, conn in self._workers:
            process.join(timeout=2)
            if process.is_alive():
                process.terminate()
                process.join(timeout=2)
            if process.is_alive():  # pragma: no cover
                process.kill()
                process.join()
            _close_parent_end(conn)
        self._workers = []


def _close_parent_end(conn: Connection) -> None:
    if not conn.closed:
        lifecycle.PARENT_ENDS.discard(conn.fileno())
        conn.close()


def _make_worker_pool(backend: str, n_workers: int, spec: WorkerSpec, address: str | None = None) -> Any:
    """Create the pool for ``worker_backend`` ("process" or "ray").

    :param backend: ``"process"`` (:class:`ProcessWorkerPool`) or ``"ray"`` (:class:`~sb3_es.common.ray_pool.RayWorkerPool`)
    :param n_workers: number of worker processes or Ray actors
    :param spec: what each worker builds
    :param address: Ray cluster address (only with ``"ray"``; None: ``$RAY_ADDRESS`` or a new local instance)
    :return: the started pool (``evaluate``, ``close``)
    """
    if backend == "process":
        return ProcessWorkerPool(n_workers, spec)
    if backend == "ray":
        from sb3_es.common.ray_pool import RayWorkerPool  # Ray is an optional extra

        return RayWorkerPool(n_workers, spec, address=address)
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
    restart_regime: str | None
    fitness_reward_clip: float | None
    _episode_bound: int
    _worker_pool: Any

    def __getstate__(self) -> dict[str, Any]:
        """Pickle/deepcopy without the live worker pool (pipes, processes, Ray handles): a copy starts its own."""
        state = self.__dict__.copy()
        state["_worker_pool"] = None
        return state

    def _workers(self) -> Any:
        """The worker pool, started on first use (closed by ``learn`` when it returns)."""
        if self._worker_pool is None:
            assert self.env is not None
            spec = WorkerSpec(
                env_factory=make_env_factory(self.env, self.env_factory),
                n_slots=self.env.num_envs,
                policy_class=type(self.policy),
                policy_kwargs=self.policy._get_constructor_parameters(),
                wrappers=ObsChain(self.env).worker_wrappers(),
                max_episode_steps=self._episode_bound,
                fitness_reward_clip=self.fitness_reward_clip,
            )
            n_workers = self.n_workers
            if self.restart_regime is None:  # more would get no candidate (restarts can grow the population)
                n_workers = min(n_workers, self.strategy.population_size)
            self._worker_pool = _make_worker_pool(self.worker_backend, n_workers, spec, self.ray_address)
        return self._worker_pool

    def close_workers(self) -> None:
        """Shut the worker pool down (it restarts on the next ``learn``)."""
        if self._worker_pool is not None:
            pool, self._worker_pool = self._worker_pool, None
            pool.close()

    def _evaluate_on_workers(
        self, candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None, steps: CallbackSteps
    ) -> RolloutResult:
        """Evaluate a generation's candidates on the workers, then make its ``on_step`` calls as the in-process run
        makes them (:meth:`CallbackSteps.replay`).

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: the observation statistics frozen for the generation (None without normalization)
        :param steps: the generation's callback steps
        :return: the merged results of the workers
        """
        result = self._workers().evaluate(candidates, task_seeds, obs_rms)
        # the workers' envs have no Monitor: the training env's record the episodes (DummyVecEnv), or the
        # callbacks at least get the info["episode"] they would have added
        base = ObsChain(self.env).base
        monitors = slot_monitors(base)
        steps.replay(result, monitors, add_episode=monitors is None and bool(base.env_is_wrapped(Monitor)[0]))
        return result
