"""Population sizes: lambda from the ``population_size`` argument (Hansen's default, the paper's, or an int)."""

from __future__ import annotations

import math
import numbers

POPULATION_SIZE_CHOICES = ("default", "paper")
#: population sizes above this are accepted with a warning (a generation of that many episodes, and as many weight
#: vectors in memory); restarts that grow the population past it warn too
LARGE_POPULATION_SIZE = 10_000


def default_population_size(n: int) -> int:
    """lambda = 4 + floor(3 ln n), tutorial eq. (48).

    :param n: dimension of the search space (number of policy weights), >= 1
    """
    return 4 + math.floor(3 * math.log(n))


def paper_population_size(n: int) -> int:
    """lambda_def = min(128, max(32, floor(n / 2))), the paper's appendix table of ES hyperparameters.

    :param n: dimension of the search space (number of policy weights), >= 1
    """
    return min(128, max(32, n // 2))


def resolve_population_size(population_size: int | str | None, n: int) -> int:
    """Turn the ``population_size`` argument into an int (None means ``"default"``).

    :param population_size: an int >= 2, ``"default"`` (:func:`default_population_size`), ``"paper"``
        (:func:`paper_population_size`) or None; a TypeError/ValueError otherwise
    :param n: dimension of the search space (number of policy weights), >= 1
    :return: lambda
    """
    if population_size is None or (isinstance(population_size, str) and population_size == "default"):
        return default_population_size(n)
    if isinstance(population_size, str):
        if population_size == "paper":
            return paper_population_size(n)
        raise ValueError(f"population_size must be an int >= 2 or one of {POPULATION_SIZE_CHOICES}, got {population_size!r}")
    if isinstance(population_size, bool) or not isinstance(population_size, numbers.Integral):
        raise TypeError(
            f"population_size must be an int >= 2 or one of {POPULATION_SIZE_CHOICES}, "
            f"got {type(population_size).__name__} {population_size!r}"
        )
    if population_size < 2:
        raise ValueError(f"population_size must be >= 2, got {population_size}")
    return int(population_size)
