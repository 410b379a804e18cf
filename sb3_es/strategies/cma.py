"""CMA-ES with a full covariance matrix and a lazily updated eigendecomposition.

Canonical (mu/mu_w, lambda)-CMA-ES of N. Hansen, "The CMA Evolution Strategy: A Tutorial"
(arXiv:1604.00772), positive recombination weights, rank-one and rank-mu update (eq. (47)).

At large n the eigendecomposition C = B D^2 B^T dominates the cost (O(n^3)). As the tutorial
recommends (Appendix B.2, "strategy internal numerical effort"), B and D are recomputed only
every I = max(1, ceil(1 / (10 n (c_1 + c_mu)))) generations; in between the stale B, D serve both
sampling and whitening, which keeps the two consistent. Above ``SMALL_N``, C is stored in its lower
triangle only (Fortran order) so that the rank-one + rank-mu update runs in place as one BLAS
syrk, and the eigendecomposition (LAPACK syevr, O(n) workspace) works on a copy in the old B's
buffer: peak memory is three n x n float64 matrices (C, the work copy, the new B).

From ``BACKGROUND_MIN_N`` on, the interval is ``BACKGROUND_INTERVAL_FACTOR`` (2) times I, and the
decomposition of the C of generation g is started at generation g and adopted at generation g + 2 I, when the
next one starts: the switch happens at a generation fixed in advance from n and lambda, never by the time a
decomposition takes. B, D then lag C by 2 I to 4 I - 1 generations instead of 0 to I - 1. Where the work runs
meanwhile is the ``decomposition_executor``'s business: here at once (:data:`SYNCHRONOUS`);
:class:`sb3_es.common.decomposition_thread.ThreadExecutor` runs it in a thread while the next generations are
evaluated (numpy's eigh, LAPACK syevd, releases the GIL), and keeps the process concerns that come with a
thread (BLAS thread counts, forks) out of this module. ``get_state`` waits for a pending decomposition and
stores its result, so a restored strategy adopts it at the same generation; the state is one n x n matrix
larger while a decomposition is pending (that is, almost always). Peak memory: C, B, the snapshot, and syevd's
copy, workspace (2 n^2) and eigenvectors: seven n x n.

``CMAStrategy.peak_memory_bytes`` counts these matrices (``matrices_at_peak``); the constructor compares
the estimate with the available memory before C and B exist (:mod:`sb3_es.strategies.memory`).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.linalg import blas

from sb3_es.strategies.base import CovarianceAdaptation

#: up to this n, C takes at most 32 MiB and numpy's faster (but workspace-hungry) eigh is used
SMALL_N = 2048
#: from this n on, the eigendecomposition runs in a background thread and is adopted I generations later
BACKGROUND_MIN_N = SMALL_N + 1
#: from BACKGROUND_MIN_N on, a decomposition is adopted (and the next started) this many lazy intervals after its
#: snapshot: the work then has 2 I generations to run beside the evaluation instead of I. At Humanoid-v4's n = 6392
#: and lambda 128 (I = 10) one decomposition takes about 40 s on a core and the first generations (falls after ~45
#: steps) 3.3 s each, so with I the caller waited at every adoption; 2 I generations are 66 s. Measured on
#: benchmark functions (docs/cma_es.md), the staler factor costs at most 8% more evaluations (n = 10 and 40).
BACKGROUND_INTERVAL_FACTOR = 2

def _eigh(work: NDArray[np.float64], large: bool) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eigenvalues (ascending) and eigenvectors of the symmetric matrix whose lower triangle is ``work``.

    ``large``: LAPACK syevr with O(n) workspace, destroying ``work``; else numpy's eigh.
    """
    if large:
        return scipy.linalg.eigh(work, lower=True, overwrite_a=True, check_finite=False, driver="evr")
    return np.linalg.eigh(work, UPLO="L")


class PendingDecomposition:
    """The eigendecomposition of a snapshot of C, from its start until its adoption (``eigen_interval`` generations later).

    This one is computed when it starts (:meth:`compute`); an executor may compute it elsewhere and override
    :meth:`join` (wait for it) and :meth:`release` (give back what it holds).

    :param eigenvalues: a result known already (a restored state), or None
    :param vectors: its eigenvectors
    """

    def __init__(self, eigenvalues: NDArray[np.float64] | None = None, vectors: NDArray[np.float64] | None = None) -> None:
        self.eigenvalues = eigenvalues  # None with no error: the decomposition failed (C is broken)
        self.vectors = vectors
        self.error: BaseException | None = None

    def compute(self, work: NDArray[np.float64]) -> None:
        """Decompose ``work`` (a copy of C's lower triangle, destroyed); errors other than a broken C are kept
        for :meth:`join` to raise in the caller.

        :param work: (n, n) array whose lower triangle holds the snapshot of C; overwritten by the decomposition
        """
        try:
            # numpy's eigh (syevd): unlike scipy's LAPACK wrappers it releases the GIL during the call
            eigenvalues, vectors = _eigh(work, large=False)
            del work
            self.eigenvalues, self.vectors = eigenvalues, np.asfortranarray(vectors)
        except (np.linalg.LinAlgError, ValueError):
            pass  # eigenvalues stay None: C is broken
        except BaseException as error:  # e.g. MemoryError: re-raised in the caller's thread
            self.error = error

    def join(self) -> None:
        """Wait for the result (done already here); raise the error of the decomposition, once."""
        if self.error is not None:
            error, self.error = self.error, None
            raise error

    def release(self) -> None:
        """The result is no longer needed: wait for it and give back what the executor holds for it."""
        self.join()


class DecompositionExecutor:
    """Where the decompositions of :class:`CMAStrategy`'s background mode run: here, at once in the caller.

    The schedule (which C is decomposed, at which generation the result is adopted) is the strategy's, so an
    executor changes only when the work happens, not the results (up to the last bits of BLAS calls whose thread
    count an executor may change). :class:`sb3_es.common.decomposition_thread.ThreadExecutor` runs them in a
    thread while the next generations are evaluated; :class:`~sb3_es.CMAES` uses it.
    """

    def start(self, work: NDArray[np.float64]) -> PendingDecomposition:
        """Start decomposing ``work`` (a Fortran-ordered copy of C, which the decomposition may destroy).

        :param work: the snapshot of C
        """
        pending = PendingDecomposition()
        pending.compute(work)
        return pending

    def done(self, eigenvalues: NDArray[np.float64] | None, vectors: NDArray[np.float64] | None) -> PendingDecomposition:
        """A decomposition whose result is known (restored from a saved state; None: it had failed).

        :param eigenvalues: ascending eigenvalues
        :param vectors: the eigenvectors, Fortran order
        """
        return PendingDecomposition(eigenvalues, vectors)

    def __reduce__(self) -> str | tuple[Any, ...]:
        return "SYNCHRONOUS" if self is SYNCHRONOUS else super().__reduce__()


#: the default executor: every decomposition at once, in the caller's thread
SYNCHRONOUS = DecompositionExecutor()

#: the covariance updates :class:`CMAStrategy` implements: ``"canonical"`` (Hansen's tutorial, arXiv:1604.00772, as
#: pycma) and ``"paper"`` (the code of arXiv:2402.06912, see the class's ``update_rule``)
UPDATE_RULES = ("canonical", "paper")


def check_update_rule(update_rule: object) -> str:
    """``update_rule`` if it is one of :data:`UPDATE_RULES`, else a ValueError naming them.

    :param update_rule: the value given
    """
    if not isinstance(update_rule, str) or update_rule not in UPDATE_RULES:
        raise ValueError(f"update_rule must be one of {UPDATE_RULES}, got {update_rule!r}")
    return update_rule


class CMAStrategy(CovarianceAdaptation):
    """CMA-ES with full covariance matrix adaptation (see :class:`EvolutionStrategy` for arguments).

    From ``n >= BACKGROUND_MIN_N`` the eigendecomposition of generation g is adopted at generation g + I (see the
    module docstring); ``decomposition_executor`` says where it runs meanwhile: at once in the caller by default
    (:data:`SYNCHRONOUS`), in a thread with :class:`sb3_es.common.decomposition_thread.ThreadExecutor` (as
    :class:`~sb3_es.CMAES` does). :meth:`close` waits for a running one.

    :param decomposition_executor: where background-mode decompositions run (not part of the saved state;
        kept by pickling); None: :data:`SYNCHRONOUS`
    :param update_rule: ``"canonical"`` (default): Hansen's tutorial, as pycma; ``"paper"``: the update of the code
        of Wong et al., "Solving Deep Reinforcement Learning Tasks with Evolution Strategies and Linear Policy
        Networks" (arXiv:2402.06912): c_mu without the 1/4 of tutorial eq. (58), the c_1 delta(h_sigma) term of the
        decay subtracted instead of added back (eq. (47)), and B, D from every generation's C below
        ``BACKGROUND_MIN_N`` (the lazy schedule above it). See :data:`UPDATE_RULES` and docs/cma_es.md
    """

    #: besides the matrices and the schedule, a pending decomposition's result is part of the state:
    #: ``pending_eigenvalues`` has shape (0,) when none is pending, is all NaN when the pending one failed
    #: (C was broken), and ``pending_vectors`` is then (0, 0)
    state_fields: ClassVar[dict[str, str]] = {
        **CovarianceAdaptation.state_fields, "C": "C", "B": "B", "D": "D", "eigen_interval": "eigen_interval",
        "background_decomposition": "_background", "eigen_generation": "_eigen_generation", "broken": "_broken",
        "eigen_condition": "_eigen_condition", "update_rule": "update_rule",
    }  # fmt: skip
    computed_state_keys: ClassVar[tuple[str, ...]] = ("pending_eigenvalues", "pending_vectors")
    transient_attributes: ClassVar[tuple[str, ...]] = ("_rng", "_pending", "decomposition_executor")

    #: the candidates need B D (n x n): no O(n) sampling plan
    has_sampling_plan = False
    C: NDArray[np.float64]
    B: NDArray[np.float64]
    D: NDArray[np.float64]
    _pending: PendingDecomposition | None = None
    decomposition_executor: DecompositionExecutor = SYNCHRONOUS
    memory_advice = (
        "full CMA-ES (CMAES) keeps n x n float64 matrices, up to seven at once; use SepCMAES (sep-CMA-ES, diagonal C) "
        "or CSAES (CSA-ES), whose memory is O(n), for policies with this many weights"
    )

    def __init__(
        self,
        n: int,
        sigma0: float,
        population_size: int | None = None,
        mean0: NDArray[np.float64] | None = None,
        seed: int | None = None,
        check_memory: bool = True,
        decomposition_executor: DecompositionExecutor | None = None,
        update_rule: str = "canonical",
    ) -> None:
        self.update_rule = check_update_rule(update_rule)
        if decomposition_executor is not None:
            if not isinstance(decomposition_executor, DecompositionExecutor):
                raise TypeError(
                    f"decomposition_executor must be a DecompositionExecutor (e.g. sb3_es.strategies.cma.SYNCHRONOUS), "
                    f"got {decomposition_executor!r}"
                )
            self.decomposition_executor = decomposition_executor
        super().__init__(n, sigma0, population_size=population_size, mean0=mean0, seed=seed, check_memory=check_memory)

    @classmethod
    def matrices_at_peak(cls, n: int) -> int:
        """How many n x n float64 matrices the peak memory counts (see the module docstring).

        * ``n >= BACKGROUND_MIN_N``: C, B and, while a decomposition runs, the snapshot of C and numpy's
          syevd: its copy of the input, its workspace (1 + 6n + 2n^2 float64) and the eigenvectors: 7;
        * ``SMALL_N < n < BACKGROUND_MIN_N`` (only with the constants changed): C, the work copy in the
          old B's buffer, the new B (syevr, O(n) workspace): 3;
        * ``n <= SMALL_N``: numpy's eigh on C while the old B exists: C, B, copy, workspace, eigenvectors: 6,
          plus 1: glibc's malloc keeps freed blocks of up to 32 MiB (n <= 2048) in its heap instead of
          returning them, and the process's peak RSS showed one matrix more (n = 2000: 226 MB against 196 MB
          with ``MALLOC_MMAP_THRESHOLD_`` fixed); 7.

        :param n: dimension of the search space
        """
        if n > SMALL_N and n < BACKGROUND_MIN_N:
            return 3
        return 7

    @classmethod
    def peak_memory_bytes(cls, n: int, population_size: int) -> int:
        """As :meth:`EvolutionStrategy.peak_memory_bytes`, plus :meth:`matrices_at_peak` n x n float64 matrices
        (the background decomposition runs while ``ask`` and ``tell`` allocate their vectors).

        :param n: dimension of the search space
        :param population_size: lambda
        """
        return super().peak_memory_bytes(n, population_size) + 8 * cls.matrices_at_peak(n) * n * n

    def _rank_mu_offset(self) -> float:
        return 0.0 if self.update_rule == "paper" else super()._rank_mu_offset()

    def _h_sigma_term_sign(self) -> float:
        return -1.0 if self.update_rule == "paper" else super()._h_sigma_term_sign()

    def _init_shape(self) -> None:
        super()._init_shape()
        # tutorial Appendix B.2: lazy update of B and D (rounded up: pycma also updates once more
        # than 1 / (10 n (c_1 + c_mu)) generations have passed)
        lazy_interval = max(1, math.ceil(1 / (10 * self.n * (self.c_1 + self.c_mu))))
        self._background = self.n >= BACKGROUND_MIN_N
        if self._background:
            self.eigen_interval = lazy_interval * BACKGROUND_INTERVAL_FACTOR
        else:
            self.eigen_interval = 1 if self.update_rule == "paper" else lazy_interval

    def _reset_covariance(self) -> None:
        self._discard_pending()
        n = self.n
        self.C = np.eye(n, order="F")  # above SMALL_N only the lower triangle is maintained
        self.B = np.eye(n, order="F")
        self.D = np.ones(n)
        self._eigen_generation = self._generation  # generation of the C that B, D (or the pending one) come from
        self._broken = False
        self._eigen_condition = 1.0

    @property
    def covariance(self) -> NDArray[np.float64]:
        """The full symmetric covariance matrix C (a new array)."""
        lower = np.tril(self.C)
        return lower + np.tril(lower, -1).T

    @property
    def decomposition_pending(self) -> bool:
        """Whether a background eigendecomposition has been started and not adopted yet."""
        return self._pending is not None

    def close(self) -> None:
        """Wait for a running background eigendecomposition (its result is kept and adopted as scheduled)."""
        if self._pending is not None:
            self._pending.join()

    def __del__(self) -> None:
        pending = self.__dict__.get("_pending")
        if pending is not None:
            try:
                pending.release()
            except Exception:  # the error of a decomposition that nobody asks for any more
                pass

    def get_state(self) -> dict[str, Any]:
        """As :meth:`EvolutionStrategy.get_state`; waits for a running decomposition and includes its result."""
        pending = self._pending
        if pending is not None:
            pending.join()
        state = super().get_state()
        if pending is None:
            state["pending_eigenvalues"], state["pending_vectors"] = np.zeros(0), np.zeros((0, 0))
        elif pending.eigenvalues is None or pending.vectors is None:  # it failed: C was broken
            state["pending_eigenvalues"], state["pending_vectors"] = np.full(self.n, np.nan), np.zeros((0, 0))
        else:
            state["pending_eigenvalues"], state["pending_vectors"] = pending.eigenvalues.copy(), pending.vectors.copy()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """As :meth:`EvolutionStrategy.set_state`; a pending decomposition is adopted at the same generation.

        :param state: the dict returned by ``get_state`` (with the pending decomposition's result, if any)
        """
        super().set_state(state)  # checks the class, version, keys and n before anything is changed
        eigenvalues = np.array(state["pending_eigenvalues"], dtype=np.float64)
        vectors = np.array(state["pending_vectors"], dtype=np.float64, order="F")
        self._discard_pending()
        if eigenvalues.size:
            failed = vectors.size == 0 or not np.all(np.isfinite(eigenvalues))
            self._pending = self.decomposition_executor.done(None if failed else eigenvalues, None if failed else vectors)

    def __getstate__(self) -> dict[str, Any]:
        state = self.get_state()
        if "decomposition_executor" in self.__dict__:  # a pickled strategy keeps its executor (pickled by name)
            state["decomposition_executor"] = self.decomposition_executor
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        executor = state.pop("decomposition_executor", None)
        if executor is not None:
            self.decomposition_executor = executor
        self.set_state(state)

    def _discard_pending(self) -> None:
        pending, self._pending = self.__dict__.get("_pending"), None
        if pending is not None:
            pending.release()

    def _sample(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return (z * self.D) @ self.B.T  # y = B D z, tutorial eq. (39)

    def _whiten(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.B @ ((self.B.T @ y) / self.D)  # C^{-1/2} y = B D^{-1} B^T y

    def _update_covariance(self, decay: float, vectors: NDArray[np.float64], coefficients: NDArray[np.float64]) -> None:
        a = vectors * np.sqrt(coefficients)[:, None]
        if self.n <= SMALL_N:
            # C <- decay * C + V^T diag(coefficients) V with numpy's BLAS only (mixing numpy's and
            # scipy's OpenBLAS thread pools makes both spin against each other on small matrices)
            self.C *= decay
            self.C += a.T @ a
        else:
            # lower(C) <- the same, as one in-place syrk on the Fortran array: no n x n temporary
            self.C = blas.dsyrk(1.0, np.asfortranarray(a), beta=decay, c=self.C, trans=1, lower=1, overwrite_c=1)
        if self._generation + 1 - self._eigen_generation >= self.eigen_interval:
            if self._background:
                self._adopt_and_restart()
            else:
                self._decompose()

    def _decompose(self) -> None:
        """B, D from C = B D^2 B^T (lower triangle of C), now; flags C broken if that fails."""
        self._discard_pending()
        self._eigen_generation = self._generation + 1
        if not np.all(np.isfinite(np.diag(self.C))):
            self._broken = True
            return
        try:
            if self.n <= SMALL_N:
                eigenvalues, vectors = _eigh(self.C, large=False)
            else:
                work = self.B  # syevr destroys its input: reuse the old B's buffer for the copy
                work[...] = self.C
                eigenvalues, vectors = _eigh(work, large=True)
                del work
        except (np.linalg.LinAlgError, ValueError):
            self._broken = True
            return
        self._set_decomposition(eigenvalues, vectors)

    def _adopt_and_restart(self) -> None:
        """Background mode, every I generations: adopt the decomposition started I generations ago
        (waiting for it if needed), then start one of the current C."""
        pending, self._pending = self._pending, None
        old_b = None
        if pending is not None:
            try:
                pending.join()
            finally:
                pending.release()
            if pending.eigenvalues is None or pending.vectors is None:
                self._broken = True
            else:
                old_b = self.B
                self._set_decomposition(pending.eigenvalues, pending.vectors)
        self._eigen_generation = self._generation + 1
        if not np.all(np.isfinite(np.diag(self.C))):
            self._broken = True
            return
        if old_b is not None and old_b.shape == self.C.shape and old_b.flags.f_contiguous:
            work = old_b  # the old B is no longer used: its buffer takes the snapshot
            work[...] = self.C
        else:
            work = np.array(self.C, order="F")
        self._pending = self.decomposition_executor.start(work)

    def _set_decomposition(self, eigenvalues: NDArray[np.float64], vectors: NDArray[np.float64]) -> None:
        self._broken = not (np.all(np.isfinite(eigenvalues)) and eigenvalues[0] > 0)
        self.B = vectors if vectors.flags.f_contiguous else np.asfortranarray(vectors)
        self.D = np.sqrt(np.maximum(eigenvalues, 0.0))
        self._eigen_condition = float(eigenvalues[-1] / eigenvalues[0]) if not self._broken else math.inf

    def _max_variance(self) -> float:
        return float(np.diag(self.C).max())  # the diagonal is kept in both storage layouts

    def _shape_condition(self) -> float:
        if self._broken:
            return math.inf
        diag = np.diag(self.C)
        if not np.all(np.isfinite(diag)) or diag.min() <= 0:
            return math.inf
        # between decompositions the diagonal ratio is a cheap lower bound of the condition number
        return max(float(diag.max() / diag.min()), self._eigen_condition)
