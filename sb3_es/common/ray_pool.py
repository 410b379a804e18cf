"""Candidate evaluation on Ray actors (``worker_backend="ray"``): one actor per worker, on this machine or a cluster.

The actors are :class:`~sb3_es.common.workers.WorkerState` objects, as the worker processes' bodies are; a
generation is cut into chunks and merged as for the process pool (:func:`~sb3_es.common.chunks.split_into_chunks`,
:func:`~sb3_es.common.chunks.merge_results`), so the result does not depend on the backend or the number of actors.
What is the same for every actor in a generation (the sampling plan, the observation statistics) is put into the
object store once (:func:`ray.put`) and passed by reference: each node fetches it once, each actor on a node reads it
from shared memory, and the per-actor request is its chunk's index and episode seeds.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import cloudpickle
import numpy as np

from sb3_es.common import lifecycle
from sb3_es.common.chunks import check_plan, merge_results, payload_bytes, split_into_chunks
from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.workers import SINGLE_THREAD_ENV, WorkerError, WorkerSpec, WorkerState
from sb3_es.strategies.sampling import SamplingPlan


class RayWorkerPool:
    """Ray actors (one per worker) that keep their environments between generations.

    Uses Ray as it finds it when it is initialized; else connects to the cluster at ``address`` or
    ``$RAY_ADDRESS`` (failing within ``lifecycle.RAY_CONNECT_TIMEOUT`` s when nothing listens there), else
    starts a local instance bound to 127.0.0.1 without dashboard. What this pool initialized it shuts
    down in :meth:`close`. A cluster with fewer CPUs than ``n_workers`` gets one actor per CPU (with a
    warning); actors that are not running within ``lifecycle.RAY_ACTOR_START_TIMEOUT`` s (CPUs taken
    by other work) give a :class:`WorkerError`.

    :param n_workers: number of actors
    :param spec: what each actor builds
    :param address: Ray cluster address (None: ``$RAY_ADDRESS`` or a new local cluster)
    :param max_restarts: actor re-creations allowed per ``evaluate`` call
    """

    def __init__(self, n_workers: int, spec: WorkerSpec, address: str | None = None, max_restarts: int = 3) -> None:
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
            self._actor_class = ray.remote(num_cpus=1, runtime_env={"env_vars": SINGLE_THREAD_ENV})(WorkerState)
            self.max_restarts = max_restarts
            self.bytes_sent = 0
            self._actors = [self._actor_class.remote(self._spec_ref) for _ in range(n_workers)]
            self._wait_running(self._actors)
        except BaseException:
            self.close()
            raise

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
                f"{total:g} CPUs, {free:g} free; each actor needs 1): free CPUs, lower n_workers, or raise "
                "sb3_es.common.lifecycle.RAY_ACTOR_START_TIMEOUT"
            )

    @property
    def n_workers(self) -> int:
        """Number of actors (the generation is cut into chunks for them)."""
        return len(self._actors)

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
        chunks = split_into_chunks(len(candidates), len(self._actors))
        rms_ref = ray.put(obs_rms)  # the same for every actor: into the object store once
        sent = payload_bytes(obs_rms) + len(chunks) * len(rms_ref.binary())
        if plan is None:
            method = "evaluate"
            args = [(candidates[c], task_seeds[c]) for c in chunks]
            sent += sum(payload_bytes(a) for a in args)
        else:
            check_plan(plan, chunks)
            method, plan_ref = "evaluate_segment", ray.put(plan)
            args = [(plan_ref, i, task_seeds[c]) for i, c in enumerate(chunks)]
            sent += payload_bytes(plan) + sum(payload_bytes(a[1:]) + len(plan_ref.binary()) for a in args)
        self.bytes_sent += sent  # what the driver serializes (a reference: its id)
        queue = list(range(len(chunks)))[::-1]
        results: dict[int, tuple] = {}
        running: dict[Any, tuple[int, int]] = {}  # future -> (actor, chunk)
        restarts = 0

        def submit(actor: int, chunk: int) -> None:
            running[getattr(self._actors[actor], method).remote(*args[chunk], rms_ref)] = (actor, chunk)

        for actor in range(len(self._actors)):
            if queue:
                submit(actor, queue.pop())
        while running:
            (future,), _ = ray.wait(list(running), num_returns=1)
            actor, chunk = running.pop(future)
            try:
                results[chunk] = ray.get(future)
            except ray.exceptions.RayActorError:
                restarts += 1
                if restarts > self.max_restarts:
                    raise WorkerError(f"Ray actor {actor} died {restarts} times in one generation; giving up") from None
                self._actors[actor] = self._actor_class.remote(self._spec_ref)
                self._wait_running([self._actors[actor]])
                submit(actor, chunk)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise WorkerError(f"exception in Ray actor {actor}:\n{exc}") from None
            if queue:
                submit(actor, queue.pop())
        return merge_results([results[k] for k in range(len(chunks))])

    def close(self) -> None:
        """Kill the actors; shut Ray down if this pool initialized it (its processes and ports are then gone)."""
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
        if self._owns_ray:
            self._owns_ray = False
            lifecycle.release_ray(self._ray)
