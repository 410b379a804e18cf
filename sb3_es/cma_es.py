"""CMA-ES as an SB3 algorithm."""

from typing import Any

from sb3_es.common.base_es import BaseES
from sb3_es.common.decomposition_thread import THREADS
from sb3_es.strategies import CMAStrategy


class CMAES(BaseES):
    """CMA-ES with full covariance matrix (Hansen's tutorial), lazy eigendecomposition.

    O(n^2) memory and time per candidate: comfortable up to a few thousand weights
    (Humanoid-v4's 6392 works, at up to seven n x n float64 matrices, 2.3 GB, of memory). Construction
    refuses (``ValueError``) a policy whose estimated peak exceeds the available memory and warns above half of it
    (:meth:`~sb3_es.strategies.CMAStrategy.peak_memory_bytes`).
    Parameters are those of :class:`~sb3_es.common.base_es.BaseES`; the optimizer is
    :class:`~sb3_es.strategies.CMAStrategy`.
    """

    strategy_class = CMAStrategy

    def _strategy_options(self) -> dict[str, Any]:
        """From ``BACKGROUND_MIN_N`` weights on, the eigendecompositions run in a thread while the next generations
        are evaluated (:mod:`sb3_es.common.decomposition_thread`); the results are those of the schedule alone."""
        return {"decomposition_executor": THREADS}
