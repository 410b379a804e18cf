"""Full CMA-ES's background eigendecompositions in a thread, and the process concerns that come with it.

:class:`~sb3_es.strategies.CMAStrategy` fixes which C is decomposed and at which generation the result is
adopted (:mod:`sb3_es.strategies.cma`); :data:`THREADS` runs each decomposition in a thread meanwhile, so
that the O(n^3) work overlaps the evaluation of the next generations (numpy's eigh, LAPACK syevd, releases
the GIL; scipy's LAPACK wrappers hold it for the whole call). Two things follow from a thread in a process
that also does BLAS work and forks workers:

* while at least one decomposition is pending, BLAS is limited to one thread in this process
  (threadpoolctl), so that the decomposition and the caller each have a core and every BLAS call runs with
  a thread count that the strategy state determines (OpenBLAS's products differ in the last bits between
  thread counts): results do not depend on thread timing;
* a fork waits for running decompositions (a forked child must not inherit a half-done LAPACK call, nor
  locks held by it).
"""

from __future__ import annotations

import os
import threading
import weakref
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sb3_es.strategies.cma import DecompositionExecutor, PendingDecomposition

#: the name of every decomposition thread
THREAD_NAME = "sb3-es-cma-eigh"

#: running decomposition threads, joined before a fork
_RUNNING: weakref.WeakSet[threading.Thread] = weakref.WeakSet()


def _join_running_threads() -> None:
    for thread in list(_RUNNING):
        thread.join()


if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(before=_join_running_threads)


class _BlasLimit:
    """One BLAS thread in the process while at least one decomposition is pending (reference counted)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._users = 0
        self._limiter: Any = None

    def acquire(self) -> None:
        with self._lock:
            if self._users == 0:
                from threadpoolctl import threadpool_limits

                self._limiter = threadpool_limits(limits=1, user_api="blas")
            self._users += 1

    def release(self) -> None:
        with self._lock:
            self._users -= 1
            if self._users == 0 and self._limiter is not None:
                self._limiter.restore_original_limits()
                self._limiter = None


_BLAS_LIMIT = _BlasLimit()


class ThreadedDecomposition(PendingDecomposition):
    """A decomposition running in a thread (or restored as done), holding the BLAS limit until released."""

    def __init__(self, eigenvalues: NDArray[np.float64] | None = None, vectors: NDArray[np.float64] | None = None) -> None:
        super().__init__(eigenvalues, vectors)
        self.thread: threading.Thread | None = None
        _BLAS_LIMIT.acquire()  # before a thread exists: thread counts only change while none runs
        self.limited = True

    def run_in_thread(self, work: NDArray[np.float64]) -> None:
        """Start :meth:`compute` on ``work`` in a new thread.

        :param work: the snapshot of C (destroyed)
        """
        self.thread = threading.Thread(target=self.compute, args=(work,), name=THREAD_NAME)
        _RUNNING.add(self.thread)
        self.thread.start()

    def join(self) -> None:
        """Wait for the thread (no-op once done); raise its error, once."""
        if self.thread is not None:
            self.thread.join()
            self.thread = None
        super().join()

    def release(self) -> None:
        """Wait for the thread and give the BLAS thread limit back (the result is no longer needed)."""
        try:
            self.join()
        finally:
            if self.limited:
                self.limited = False
                _BLAS_LIMIT.release()


class ThreadExecutor(DecompositionExecutor):
    """Runs each background decomposition of :class:`~sb3_es.strategies.CMAStrategy` in a thread."""

    def start(self, work: NDArray[np.float64]) -> PendingDecomposition:
        """Start decomposing ``work`` in a thread.

        :param work: a Fortran-ordered copy of C, destroyed by the decomposition
        """
        pending = ThreadedDecomposition()
        pending.run_in_thread(work)
        return pending

    def done(self, eigenvalues: NDArray[np.float64] | None, vectors: NDArray[np.float64] | None) -> PendingDecomposition:
        """A restored decomposition: it holds the BLAS limit until adopted, as a running one would.

        :param eigenvalues: ascending eigenvalues (None: it had failed)
        :param vectors: the eigenvectors
        """
        return ThreadedDecomposition(eigenvalues, vectors)

    def __reduce__(self) -> str | tuple[Any, ...]:
        return "THREADS" if self is THREADS else super().__reduce__()


#: the executor :class:`~sb3_es.CMAES` gives its strategy
THREADS = ThreadExecutor()
