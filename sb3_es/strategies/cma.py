"""CMA-ES with a full covariance matrix and a lazily updated eigendecomposition.

Canonical (mu/mu_w, lambda)-CMA-ES of N. Hansen, "The CMA Evolution Strategy: A Tutorial"
(arXiv:1604.00772), positive recombination weights, rank-one and rank-mu update (eq. (47)).

At large n the eigendecomposition C = B D^2 B^T dominates the cost (O(n^3)). As the tutorial
recommends (Appendix B.2, "strategy internal numerical effort"), B and D are recomputed only
every max(1, ceil(1 / (10 n (c_1 + c_mu)))) generations; in between the stale B, D serve both
sampling and whitening, which keeps the two consistent. Above ``SMALL_N``, C is stored in its lower
triangle only (Fortran order) so that the rank-one + rank-mu update runs in place as one BLAS
syrk, and the eigendecomposition (LAPACK syevr, O(n) workspace) works on a copy in the old B's
buffer: peak memory is three n x n float64 matrices (C, the work copy, the new B).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.linalg import blas

from sb3_es.strategies.base import CovarianceAdaptation

#: up to this n, C takes at most 32 MiB and numpy's faster (but workspace-hungry) eigh is used
SMALL_N = 2048


class CMAStrategy(CovarianceAdaptation):
    """CMA-ES with full covariance matrix adaptation (see :class:`EvolutionStrategy` for arguments)."""

    C: NDArray[np.float64]
    B: NDArray[np.float64]
    D: NDArray[np.float64]

    def _init_shape(self) -> None:
        super()._init_shape()
        # tutorial Appendix B.2: lazy update of B and D (rounded up: pycma also updates once more
        # than 1 / (10 n (c_1 + c_mu)) generations have passed)
        self.eigen_interval = max(1, math.ceil(1 / (10 * self.n * (self.c_1 + self.c_mu))))

    def _reset_covariance(self) -> None:
        n = self.n
        self.C = np.asfortranarray(np.eye(n))  # above SMALL_N only the lower triangle is maintained
        self.B = np.asfortranarray(np.eye(n))
        self.D = np.ones(n)
        self._eigen_generation = self._generation
        self._broken = False
        self._eigen_condition = 1.0

    @property
    def covariance(self) -> NDArray[np.float64]:
        """The full symmetric covariance matrix C (a new array)."""
        lower = np.tril(self.C)
        return lower + np.tril(lower, -1).T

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
            self._decompose()

    def _decompose(self) -> None:
        """B, D from C = B D^2 B^T (lower triangle of C); flags C broken if that fails."""
        self._eigen_generation = self._generation + 1
        if not np.all(np.isfinite(np.diag(self.C))):
            self._broken = True
            return
        try:
            if self.n <= SMALL_N:
                eigenvalues, vectors = np.linalg.eigh(self.C, UPLO="L")
            else:
                work = self.B  # syevr destroys its input: reuse the old B's buffer for the copy
                work[...] = self.C
                eigenvalues, vectors = scipy.linalg.eigh(work, lower=True, overwrite_a=True, check_finite=False, driver="evr")
                del work
        except (np.linalg.LinAlgError, ValueError):
            self._broken = True
            return
        self._broken = not (np.all(np.isfinite(eigenvalues)) and eigenvalues[0] > 0)
        self.B = vectors if vectors.flags.f_contiguous else np.asfortranarray(vectors)
        self.D = np.sqrt(np.maximum(eigenvalues, 0.0))
        self._eigen_condition = float(eigenvalues[-1] / eigenvalues[0]) if not self._broken else math.inf

    def _shape_condition(self) -> float:
        if self._broken:
            return math.inf
        diag = np.diag(self.C)
        if not np.all(np.isfinite(diag)) or diag.min() <= 0:
            return math.inf
        # between decompositions the diagonal ratio is a cheap lower bound of the condition number
        return max(float(diag.max() / diag.min()), self._eigen_condition)
