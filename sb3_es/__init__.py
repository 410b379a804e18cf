"""sb3-es: Evolution Strategies for linear policies as Stable-Baselines3 algorithms."""

from sb3_es.cma_es import CMAES
from sb3_es.common.base_es import BaseES
from sb3_es.csa_es import CSAES
from sb3_es.policies import LinearPolicy, MlpPolicy
from sb3_es.sep_cma_es import SepCMAES

__version__ = "0.1.0"

__all__ = ["CMAES", "CSAES", "BaseES", "LinearPolicy", "MlpPolicy", "SepCMAES", "__version__"]
