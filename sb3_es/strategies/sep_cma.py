"""sep-CMA-ES: CMA-ES with a diagonal covariance matrix.

R. Ros & N. Hansen, "A simple modification in CMA-ES achieving linear time and space complexity"
(PPSN 2008): C is kept diagonal and both learning rates c_1 and c_mu are multiplied by (n+2)/3
(their Sect. 2). Everything else is canonical CMA-ES (Hansen's tutorial, arXiv:1604.00772).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from sb3_es.strategies.base import CovarianceAdaptation


class SepCMAStrategy(CovarianceAdaptation):
    """CMA-ES restricted to a diagonal C; O(n) time and memory per sample (see :class:`EvolutionStrategy`)."""

    state_fields: ClassVar[dict[str, str]] = {**CovarianceAdaptation.state_fields, "C_diag": "C_diag", "std": "_std"}

    def _learning_rate_factor(self) -> float:
        return (self.n + 2) / 3  # Ros & Hansen 2008, Sect. 2

    def _reset_covariance(self) -> None:
        self.C_diag = np.ones(self.n)
        self._std = np.ones(self.n)

    def _sample(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return z * self._std

    def _sample_std(self) -> NDArray[np.float64]:
        return self._std.copy()

    def _whiten(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        return y / self._std

    def _update_covariance(self, decay: float, vectors: NDArray[np.float64], coefficients: NDArray[np.float64]) -> None:
        self.C_diag = decay * self.C_diag + coefficients @ (vectors * vectors)
        with np.errstate(invalid="ignore"):
            self._std = np.sqrt(self.C_diag)

    def _max_variance(self) -> float:
        return float(self.C_diag.max())

    def _shape_condition(self) -> float:
        c = self.C_diag
        if not np.all(np.isfinite(c)) or c.min() <= 0:
            return float("inf")
        return float(c.max() / c.min())
