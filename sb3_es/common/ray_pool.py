"""Candidate evaluation on Ray actors (``worker_backend="ray"``), on this machine or a cluster.

With ``processes_per_actor=1`` (default) there is one actor per worker, a :class:`~sb3_es.common.workers.WorkerState`
as the worker processes' bodies are. With ``processes_per_actor=k > 1`` each actor is a :class:`NodeWorkers`
that reserves k CPUs and runs k worker processes of its own (a :class:`~sb3_es.common.process_pool.ProcessWorkerPool`):
the driver then sends one request per actor instead of one per worker, so its cost per generation (about 1 ms of
CPU per Ray task, docs/scaling.md) grows with the number of actors (say, nodes) rather than of workers.
Either way a generation is cut into ``n_workers`` chunks and merged as for the process pool
(:func:`~sb3_es.common.chunks.split_into_chunks`, :func:`~sb3_es.common.chunks.merge_results`), so the result
does not depend on the backend, the number of workers or how they are grouped into actors.
What is the same for every actor in a generation (the sampling plan, the observation statistics) is put into the
object store once (:func:`ray.put`) and passed by reference: each node fetches it once, each actor on a node reads it
from shared memory, and the per-chunk request is its chunk's index and episode seeds.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import cloudpickle
import numpy as np

from sb3_es.common import lifecycle
from sb3_es.common.chunks import check_plan, merge_results, payload_bytes, segment_request, split_into_chunks, weights_request
from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.workers import SINGLE_THREAD_ENV, WorkerError, WorkerSpec, WorkerState, check_processes_per_actor
from sb3_es.strategies.sampling import SamplingPlan


class NodeWorkers:
    """Body of a Ray actor that evaluates its chunks on worker processes of its own (``processes_per_actor`` > 1).

    :param spec_bytes: the pickled :class:`~sb3_es.common.workers.WorkerSpec` every process builds
    :param n_processes: number of worker processes (the CPUs the actor reserves)
    """

    def __init__(self, spec_bytes: bytes, n_processes: int) -> None:
        from sb3_es.common.process_pool import ProcessWorkerPool

        self.pool = ProcessWorkerPool(n_processes, cloudpickle.loads(spec_bytes))

    def evaluate_chunks(self, plan: SamplingPlan | None, chunk_args: list[tuple], obs_rms: tuple | None) -> list[tuple]:
        """Evaluate several chunks on the processes, each as a worker evaluates one.

        :param plan: the generation's sampling plan (None: the chunks carry their weights)
        :param chunk_args: per chunk, ``(segment index, task_seeds)`` with a plan, else ``(weights, task_seeds)``
        :param obs_rms: the observation statistics frozen for the generation (None without normalization)
        :return: per chunk, in order, :meth:`~sb3_es.common.workers.WorkerState.evaluate`'s tuple
        """
        if plan is None:
            requests = [weights_request(weights, seeds, obs_rms) for weights, seeds in chunk_args]
        else:
            requests = [segment_request(plan, i, seeds, obs_rms) for i, seeds in chunk_args]
        return self.pool.run_requests(requests)


class RayWorkerPool:
    """Ray actors that keep their environments between generations (one per worker, or one per group of
    ``processes_per_actor`` worker processes).

    Uses Ray as it finds it when it is initialized; else connects to the cluster at ``address`` or
    ``$RAY_ADDRESS`` (failing within ``lifecycle.RAY_CONNECT_TIMEOUT`` s when nothing listens there), else
    starts a local instance bound to 127.0.0.1 without dashboard. What this pool initialized it shuts
    down in :meth:`close`. A cluster with fewer CPUs than ``n_workers`` gets one actor per CPU (with a
    warning); actors that are not running within ``lifecycle.RAY_ACTOR_START_TIMEOUT`` s (CPUs taken
    by other work) give a :class:`WorkerError`.

    :param n_workers: number of workers (actors, or worker processes of the actors)
    :param spec: what each worker builds
    :param address: Ray cluster address (None: ``$RAY_ADDRESS`` or a new local cluster)
    :param max_restarts: actor re-creations allowed per ``evaluate`` call
    :param processes_per_actor: worker processes per actor (1: the actor is the worker); the last actor gets the
        remainder of ``n_workers``. An actor needs that many CPUs on one node
    """

    def __init__(
        self, n_workers: int, spec: WorkerSpec, address: str | None = None, max_restarts: int = 3, processes_per_actor: int = 1
    ) -> None:
        check_processes_per_actor(processes_per_actor)
        try:
            import ray
        except ImportError as exc:
            raise ImportError('worker_backend="ray" needs Ray: pip install "sb3-es[ray]"') from exc
        self._ray = ray
        self._actors: list[Any] = []
        self._owns_ray = lifecycle.init_ray(ray, address or os.environ.get("RAY_ADDRESS"), max(n_workers, 1))
        try:
            total = int(ray.cluster_resources().get("CPU", 0))
            if 1 <= total < n_workers:
                warnings.warn(
                    f"The Ray cluster has {total} CPUs, fewer than n_workers={n_workers}: using {total} actors "
                    "(the result does not depend on the number of workers)",
                    stacklevel=2,
                )
                n_workers = total
            self._spec_ref = ray.put(cloudpickle.dumps(spec))
            self.processes_per_actor = processes_per_actor
            body = WorkerState if processes_per_actor == 1 else NodeWorkers
            self._actor_class = ray.remote(num_cpus=1, runtime_env={"env_vars": SINGLE_THREAD_ENV})(body)
            self.max_restarts = max_restarts
            self.bytes_sent = 0
            whole, rest = divmod(n_workers, processes_per_actor)
            #: worker processes of each actor (1 each with processes_per_actor=1)
            self._sizes = [processes_per_actor] * whole + ([rest] if rest else [])
            self._actors = [self._new_actor(size) for size in self._sizes]
            self._wait_running(self._actors)
        except BaseException:
            self.close()
            raise

    def _new_actor(self, size: int) -> Any:
        """Start an actor with ``size`` worker processes (a WorkerState actor with processes_per_actor=1)."""
        if self.processes_per_actor == 1:
            return self._actor_class.remote(self._spec_ref)
        return self._actor_class.options(num_cpus=size).remote(self._spec_ref, size)

    def _wait_running(self, actors: list[Any]) -> None:
        """Until each actor runs (bounded): Ray would otherwise queue an unschedulable actor forever."""
        ray, timeout = self._ray, lifecycle.RAY_ACTOR_START_TIMEOUT
        refs = [actor.__ray_ready__.remote() for actor in actors]
        ready, pending = ray.wait(refs, num_returns=len(refs), timeout=timeout)
        try:
            ray.get(ready)
        except ray.exceptions.RayActorError as exc:
            raise WorkerError(f"a Ray actor failed to start:\n{exc}") from None
        if pending:
            total = ray.cluster_resources().get("CPU", 0)
            free = ray.available_resources().get("CPU", 0)
            raise WorkerError(
                f"{len(pending)} of {len(actors)} Ray actors were not running after {timeout:g} s (the cluster has "
                f"{total:g} CPUs, {free:g} free; each actor needs processes_per_actor={self.processes_per_actor}): free "
                "CPUs, lower n_workers, or raise "
                "sb3_es.common.lifecycle.RAY_ACTOR_START_TIMEOUT"
            )

    @property
    def n_workers(self) -> int:
        """Number of workers: actors, or their worker processes (the generation is cut into chunks for them)."""
        return sum(self._sizes[: len(self._actors)])

    def evaluate(
        self, candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None, plan: SamplingPlan | None = None
    ) -> RolloutResult:
        """Hand out chunks to free actors (``ray.wait``); merge the results in task order.

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: (mean, var, count) of the observation statistics frozen for the generation (None without
            observation normalization)
        :param plan: the candidates' sampling plan, segmented as the chunks (:func:`~sb3_es.common.chunks.chunk_starts`):
            put into the object store once, each actor rebuilds its segment; None: each actor gets its chunk's weights
        :return: the merged results of the actors
        """
        ray = self._ray
        chunks = split_into_chunks(len(candidates), self.n_workers)
        rms_ref = ray.put(obs_rms)  # the same for every actor: into the object store once
        sent = payload_bytes(obs_rms)
        if plan is None:
            plan_ref, method = None, "evaluate"
            args = [(candidates[c], task_seeds[c]) for c in chunks]
            sent += sum(payload_bytes(a) for a in args)
        else:
            check_plan(plan, chunks)
            plan_ref, method = ray.put(plan), "evaluate_segment"
            args = [(i, task_seeds[c]) for i, c in enumerate(chunks)]
            sent += payload_bytes(plan) + sum(payload_bytes(a) for a in args)
        queue = list(range(len(chunks)))[::-1]
        results: dict[int, tuple] = {}
        running: dict[Any, tuple[int, list[int]]] = {}  # future -> (actor, its chunks)
        restarts = 0

        def submit(actor: int, group: list[int]) -> None:
            nonlocal sent
            handle = self._actors[actor]
            if self.processes_per_actor == 1:  # the actor is a WorkerState: one chunk per call
                head = () if plan_ref is None else (plan_ref,)
                future = getattr(handle, method).remote(*head, *args[group[0]], rms_ref)
            else:
                future = handle.evaluate_chunks.remote(plan_ref, [args[k] for k in group], rms_ref)
            sent += len(rms_ref.binary()) + (0 if plan_ref is None else len(plan_ref.binary()))  # references: their ids
            running[future] = (actor, group)

        def next_group(actor: int) -> list[int]:  # an actor takes as many chunks as it has workers
            return [queue.pop() for _ in range(min(self._sizes[actor], len(queue)))]

        for actor in range(len(self._actors)):
            if queue:
                submit(actor, next_group(actor))
        while running:
            (future,), _ = ray.wait(list(running), num_returns=1)
            actor, group = running.pop(future)
            try:
                values = ray.get(future)
            except ray.exceptions.RayActorError:
                restarts += 1
                if restarts > self.max_restarts:
                    raise WorkerError(f"Ray actor {actor} died {restarts} times in one generation; giving up") from None
                self._actors[actor] = self._new_actor(self._sizes[actor])
                self._wait_running([self._actors[actor]])
                submit(actor, group)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise WorkerError(f"exception in Ray actor {actor}:\n{exc}") from None
            results.update(zip(group, [values] if self.processes_per_actor == 1 else values, strict=True))
            if queue:
                submit(actor, next_group(actor))
        self.bytes_sent += sent  # what the driver serializes (a reference: its id)
        return merge_results([results[k] for k in range(len(chunks))])

    def close(self) -> None:
        """Kill the actors; shut Ray down if this pool initialized it (its processes and ports are then gone)."""
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
        if self._owns_ray:
            self._owns_ray = False
            lifecycle.release_ray(self._ray)
