"""CMA-ES as an SB3 algorithm."""

from sb3_es.common.base_es import BaseES
from sb3_es.strategies import CMAStrategy


class CMAES(BaseES):
    """CMA-ES with full covariance matrix (Hansen's tutorial), lazy eigendecomposition.

    O(n^2) memory and time per candidate: comfortable up to a few thousand weights
    (Humanoid-v4's 6392 works, at about three n x n float64 matrices of memory).
    Parameters are those of :class:`~sb3_es.common.base_es.BaseES`; the optimizer is
    :class:`~sb3_es.strategies.CMAStrategy`.
    """

    strategy_class = CMAStrategy
