"""Sampling plans: a generation's candidates described in O(n), so that they can be rebuilt elsewhere, bit for bit.

``ask`` draws the standard normals of a generation with one ``standard_normal((lambda, n))`` call. The generator
fills the matrix row after row, one value after another, and keeps nothing between values that its state does not
hold: drawing the rows in consecutive segments, one call per segment, gives the same matrix to the last bit
(whatever the bit generator). :meth:`~sb3_es.strategies.base.EvolutionStrategy.ask_with_plan` does that and records
the generator's state at the first row of every segment; with the mean, sigma and, for a diagonal C, the
per-coordinate standard deviations, that is a :class:`SamplingPlan`. Segment ``i``'s candidates are
``mean + sigma * z`` (C = I, CSA-ES) or ``mean + sigma * (z * std)`` (diagonal C, sep-CMA-ES), the expressions of
``ask``, computed elementwise: the same floats in any process. A plan takes 8 n bytes (16 n with ``std``) and about
150 bytes per segment, whatever lambda. A full C (CMA-ES) has no plan: its candidates need B D, O(n^2).
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


def check_bounds(starts: Sequence[int], population_size: int) -> tuple[int, ...]:
    """Segment bounds (the starts and ``population_size``) from the first rows of contiguous segments.

    :param starts: first row of every segment, strictly increasing from 0, all below ``population_size``
    :param population_size: rows in the generation
    :return: ``(*starts, population_size)``
    """
    bounds = tuple(int(s) for s in starts)
    if not bounds or bounds[0] != 0 or any(b <= a for a, b in itertools.pairwise(bounds)) or bounds[-1] >= population_size:
        raise ValueError(
            f"segment starts must increase strictly from 0 and stay below population_size={population_size}, got {starts}"
        )
    return (*bounds, population_size)


def draw_in_segments(rng: np.random.Generator, bounds: tuple[int, ...], n: int) -> tuple[NDArray[np.float64], list[Any]]:
    """Standard normals of shape (bounds[-1], n), drawn segment by segment; the generator's state at each segment.

    The matrix equals ``rng.standard_normal((bounds[-1], n))`` (see the module docstring); the generator ends where
    that call would leave it.

    :param rng: the strategy's generator (advanced)
    :param bounds: segment bounds from :func:`check_bounds`
    :param n: columns (the dimension)
    :return: the matrix and, per segment, a copy of ``rng.bit_generator.state`` before its first row
    """
    z = np.empty((bounds[-1], n))
    states = []
    for start, stop in itertools.pairwise(bounds):
        states.append(copy.deepcopy(rng.bit_generator.state))
        rng.standard_normal(out=z[start:stop])
    return z, states


@dataclass(frozen=True)
class SamplingPlan:
    """How one ``ask`` drew its candidates, in segments of consecutive rows (see the module docstring).

    :param mean: the mean of the generation, shape (n,)
    :param sigma: its step size
    :param std: per-coordinate standard deviations sqrt(diag C), shape (n,); None for C = I
    :param states: per segment, the bit generator's state before its first row (``bit_generator.state`` dicts)
    :param bounds: segment ``i`` is rows ``bounds[i]:bounds[i + 1]`` of the generation
    """

    mean: NDArray[np.float64]
    sigma: float
    std: NDArray[np.float64] | None
    states: tuple[Any, ...]
    bounds: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.bounds) != len(self.states) + 1:
            raise ValueError(f"{len(self.states)} segment states for {len(self.bounds) - 1} segments")

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return len(self.states)

    @property
    def population_size(self) -> int:
        """Rows (candidates) in the generation the plan covers, from the first segment's start on."""
        return self.bounds[-1] - self.bounds[0]

    def segment(self, i: int) -> SamplingPlan:
        """The plan of segment ``i`` alone (what one worker needs: the mean, sigma, std and one state).

        :param i: segment index, 0 <= i < n_segments
        """
        return SamplingPlan(self.mean, self.sigma, self.std, (self.states[i],), self.bounds[i : i + 2])

    def candidates(self, i: int = 0) -> NDArray[np.float64]:
        """Rebuild segment ``i``'s candidates: rows ``bounds[i]:bounds[i + 1]`` of ``ask``'s array, bit for bit.

        :param i: segment index, 0 <= i < n_segments
        :return: array of shape (bounds[i + 1] - bounds[i], n)
        """
        if not 0 <= i < self.n_segments:
            raise IndexError(f"segment {i} of a plan with {self.n_segments} segments")
        state = self.states[i]
        bit_generator = getattr(np.random, state["bit_generator"])()
        bit_generator.state = state
        z = np.random.Generator(bit_generator).standard_normal((self.bounds[i + 1] - self.bounds[i], len(self.mean)))
        return self.transform(z)

    def transform(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Candidates from standard normals: ``mean + sigma * z``, or ``mean + sigma * (z * std)`` with ``std``.

        :param z: standard normals, shape (k, n)
        """
        if self.std is None:
            return self.mean + self.sigma * z
        return self.mean + self.sigma * (z * self.std)
