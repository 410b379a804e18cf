"""sep-CMA-ES as an SB3 algorithm."""

from sb3_es.common.base_es import BaseES
from sb3_es.strategies import SepCMAStrategy


class SepCMAES(BaseES):
    """Separable CMA-ES (Ros & Hansen 2008): diagonal covariance matrix, O(n) per candidate.

    Parameters are those of :class:`~sb3_es.common.base_es.BaseES`; the optimizer is
    :class:`~sb3_es.strategies.SepCMAStrategy`.
    """

    strategy_class = SepCMAStrategy
