"""CSA-ES as an SB3 algorithm."""

from sb3_es.common.base_es import BaseES
from sb3_es.strategies import CSAStrategy


class CSAES(BaseES):
    """Cumulative Step-size Adaptation ES: isotropic mutations, only sigma adapts (C = I).

    O(n) time and memory per candidate; the paper's default choice for large policies.
    Parameters are those of :class:`~sb3_es.common.base_es.BaseES`; the optimizer is
    :class:`~sb3_es.strategies.CSAStrategy`.
    """

    strategy_class = CSAStrategy
