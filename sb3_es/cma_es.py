"""CMA-ES as an SB3 algorithm."""

import inspect
from typing import Any

from sb3_es.common.base_es import BaseES
from sb3_es.common.decomposition_thread import THREADS
from sb3_es.strategies import CMAStrategy
from sb3_es.strategies.cma import check_update_rule


class CMAES(BaseES):
    """CMA-ES with full covariance matrix (Hansen's tutorial), lazy eigendecomposition.

    O(n^2) memory and time per candidate: comfortable up to a few thousand weights
    (Humanoid-v4's 6392 works, at up to seven n x n float64 matrices, 2.3 GB, of memory). Construction
    refuses (``ValueError``) a policy whose estimated peak exceeds the available memory and warns above half of it
    (:meth:`~sb3_es.strategies.CMAStrategy.peak_memory_bytes`).
    Parameters are those of :class:`~sb3_es.common.base_es.BaseES`, plus ``update_rule``; the optimizer is
    :class:`~sb3_es.strategies.CMAStrategy`.

    :param policy: as :class:`~sb3_es.common.base_es.BaseES`
    :param env: as :class:`~sb3_es.common.base_es.BaseES`
    :param args: the further positional parameters of :class:`~sb3_es.common.base_es.BaseES`
    :param update_rule: ``"canonical"`` (default, Hansen's tutorial as pycma) or ``"paper"`` (the covariance update of
        the paper's code: c_mu without the 1/4 of the tutorial's eq. (58), the h_sigma term of the decay
        subtracted, B and D from every generation's C), see :class:`~sb3_es.strategies.CMAStrategy` and
        docs/cma_es.md; saved with the model
    :param kwargs: the further keyword parameters of :class:`~sb3_es.common.base_es.BaseES`
    """

    strategy_class = CMAStrategy

    def __init__(self, policy: Any, env: Any, *args: Any, update_rule: str = "canonical", **kwargs: Any) -> None:
        self.update_rule = check_update_rule(update_rule)  # before any env is built
        super().__init__(policy, env, *args, **kwargs)

    # the signature shown (help, inspect, rl-zoo3): BaseES's parameters and update_rule
    _base_signature = inspect.signature(BaseES.__init__)
    __init__.__signature__ = _base_signature.replace(  # type: ignore[attr-defined]
        parameters=[
            *_base_signature.parameters.values(),
            inspect.Parameter("update_rule", inspect.Parameter.KEYWORD_ONLY, default="canonical", annotation=str),
        ]
    )
    del _base_signature

    def _strategy_options(self) -> dict[str, Any]:
        """The ``update_rule``; from ``BACKGROUND_MIN_N`` weights on, the eigendecompositions run in a thread while the
        next generations are evaluated (:mod:`sb3_es.common.decomposition_thread`); the results are those of the
        schedule alone."""
        return {"decomposition_executor": THREADS, "update_rule": self.update_rule}

    def _restore_strategy(self, state: dict[str, Any], meta: dict[str, Any]) -> None:
        """As :meth:`BaseES._restore_strategy`, and the model's ``update_rule`` must be the saved strategy's.

        :param state: the strategy state read from the file
        :param meta: the other JSON values read from the file
        """
        super()._restore_strategy(state, meta)
        saved = getattr(self.strategy, "inner", self.strategy).update_rule
        if saved != self.update_rule:
            raise ValueError(
                f"update_rule={self.update_rule!r} disagrees with the saved strategy's {saved!r}: a strategy state is built "
                "for its update rule. Load without update_rule (or with the saved value) to continue, or train a new model."
            )
