"""Candidate evaluation on worker processes on this machine (``worker_backend="process"``).

Each worker process runs a :class:`~sb3_es.common.workers.WorkerState` behind a pipe; a generation is cut into
chunks (:mod:`sb3_es.common.chunks`), handed out to free workers and merged in task order. A worker that dies is
replaced and its chunk evaluated again; no worker outlives its pool or the main process
(:mod:`sb3_es.common.lifecycle`).
"""

from __future__ import annotations

import os
import traceback
from multiprocessing.connection import Connection, wait
from typing import Any

import cloudpickle
import numpy as np

from sb3_es.common import lifecycle
from sb3_es.common.chunks import chunk_requests, merge_results, split_into_chunks
from sb3_es.common.evaluation import RolloutResult
from sb3_es.common.workers import SINGLE_THREAD_ENV, WorkerError, WorkerSpec, WorkerState
from sb3_es.strategies.sampling import SamplingPlan

#: the requests a worker process serves (methods of WorkerState)
REQUESTS = ("evaluate", "evaluate_segment")


def _process_main(
    conn: Connection,
    spec_bytes: bytes,
    parent_pid: int | None,
    inherited_fds: tuple[int, ...],
    lifeline: Connection | None = None,
) -> None:
    """Loop of a worker process: (request, args) -> ("ok", result) | ("error", traceback); ("close",).

    A request names a :class:`WorkerState` method of :data:`REQUESTS`, called with ``args``.
    """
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
            if message[0] not in REQUESTS:
                raise ValueError(f"unknown request {message[0]!r}")
            conn.send(("ok", getattr(state, message[0])(*message[1])))
        except Exception:
            conn.send(("error", traceback.format_exc()))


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

    @property
    def n_workers(self) -> int:
        """Number of worker processes (the generation is cut into chunks for them)."""
        return len(self._workers)

    def evaluate(
        self, candidates: np.ndarray, task_seeds: np.ndarray, obs_rms: tuple | None, plan: SamplingPlan | None = None
    ) -> RolloutResult:
        """Hand out contiguous chunks of candidates to free workers; merge the results in task order.

        :param candidates: the candidates' flat weights, one row each
        :param task_seeds: the seed of every episode, one row per candidate
        :param obs_rms: (mean, var, count) of the observation statistics frozen for the generation (None without
            observation normalization)
        :param plan: the candidates' sampling plan, segmented as the chunks (:func:`~sb3_es.common.chunks.chunk_starts`):
            each worker then gets its segment of the plan instead of its candidates' weights; None: the weights
        :return: the merged results of the workers
        """
        chunks = split_into_chunks(len(candidates), len(self._workers))
        return merge_results(self.run_requests(chunk_requests(chunks, candidates, task_seeds, obs_rms, plan)))

    def run_requests(self, messages: list[tuple[str, tuple]]) -> list[tuple]:
        """Hand out requests to free workers, restarting a worker that dies (its request is sent again).

        :param messages: per chunk, (method of :class:`~sb3_es.common.workers.WorkerState`, arguments), as
            :func:`~sb3_es.common.chunks.chunk_requests` builds them
        :return: per request, in order, the method's result tuple
        """
        queue = list(range(len(messages)))[::-1]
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
        return [results[k] for k in range(len(messages))]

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
