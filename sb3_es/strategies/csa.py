"""CSA-ES: (mu/mu_w, lambda)-ES with cumulative step-size adaptation and isotropic mutations (C = I).

Chotard, Auger & Hansen, "Cumulative step-size adaptation on linear functions" (PPSN 2012), with the
default constants of Hansen's tutorial (arXiv:1604.00772, eq. (55)); the path p_sigma starts at 0.
Everything is the shared template of :class:`~sb3_es.strategies.base.EvolutionStrategy`.
"""

from __future__ import annotations

from sb3_es.strategies.base import EvolutionStrategy


class CSAStrategy(EvolutionStrategy):
    """Isotropic ES that adapts only the global step size sigma (see :class:`EvolutionStrategy` for arguments)."""
