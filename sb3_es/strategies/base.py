"""The template every Evolution Strategy here follows: ask, rank, recombine, adapt.

Notation and constants follow N. Hansen, "The CMA Evolution Strategy: A Tutorial",
arXiv:1604.00772 (2016), cited below as "tutorial eq. (k)". All strategies *minimize*.

A strategy subclass supplies only what differs between CSA-ES, sep-CMA-ES and CMA-ES:

* ``_sample(z)``: map standard normal vectors ``z`` to steps ``y ~ N(0, C)``;
* ``_whiten(y)``: apply ``C^{-1/2}`` to one step (for the sigma path);
* ``_adapt_shape(y_sel, y_w, h_sigma)``: update ``C`` (nothing for CSA);
* ``_shape_condition()`` and ``_reset_shape()``: for the degeneracy guard;
* ``_max_variance()``: max_i C_ii, for the step size ``sigma * sqrt(max_i C_ii)``.
"""

from __future__ import annotations

import copy
import math
import numbers
import sys
import warnings
from collections.abc import Sequence
from types import FrameType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sb3_es.strategies import memory, sampling
from sb3_es.strategies.population import (  # noqa: F401  (importable from here, as before the split)
    LARGE_POPULATION_SIZE,
    POPULATION_SIZE_CHOICES,
    default_population_size,
    paper_population_size,
    resolve_population_size,
)
from sb3_es.strategies.sampling import SamplingPlan
from sb3_es.strategies.state import apply_state, check_state, collect_state, generator_from_state

#: condition number of C above which the strategy is reset (issue "Core", degeneracy guard)
MAX_CONDITION = 1e14
#: the step size sigma * sqrt(max_i C_ii) has collapsed below this times its initial value sigma0 * sqrt(max_i C0_ii)
#: = sigma0 (C0 = I): warned once and counted in ``n_collapsed_generations`` (a RestartStrategy ends the run at its
#: ``min_step_size_ratio``, 1e-12 by default). 1e-8 is below float32's resolution (1.2e-7, the policies' dtype)
#: relative to weights of the size of sigma0, so the candidates are nearly one policy, and 8 orders above the point
#: where float64 loses the steps (below about 1e-16 |m_i|, x_k == m; sigma and C then shrink geometrically until
#: they underflow). Under pure-noise fitness the additive covariance update drifts log C downwards
#: (docs/sep_cma_es.md): sep-CMA-ES with n = 3, lambda = 6 got here after 520 to 1900 generations (10 seeds)
STEP_SIZE_COLLAPSE_RATIO = 1e-8


def _constructor_stacklevel(obj: object) -> int:
    """``warnings.warn``'s stacklevel, seen from ``EvolutionStrategy.__init__``, of the line that constructed ``obj``
    (past the ``__init__`` frames of its subclasses)."""
    frame: FrameType | None = sys._getframe(2)  # the caller of EvolutionStrategy.__init__
    level = 2
    while frame is not None and frame.f_code.co_name == "__init__" and frame.f_locals.get("self") is obj:
        frame, level = frame.f_back, level + 1
    return level


class EvolutionStrategy:
    """(mu/mu_w, lambda)-ES with cumulative step-size adaptation; subclasses add covariance adaptation.

    :param n: dimension of the search space (number of policy weights), >= 1
    :param sigma0: initial step size, finite and > 0
    :param population_size: lambda, an int >= 2, ``"default"`` (4 + floor(3 ln n)) or ``"paper"``
        (min(128, max(32, floor(n/2)))); None means ``"default"``
    :param mean0: initial mean, shape (n,); zeros by default (the paper's m0 = 0)
    :param seed: seed of the strategy's own ``np.random.Generator`` (kept in its state)
    :param check_memory: before any array of size n or more exists, compare :meth:`peak_memory_bytes` with the
        memory available to the process (:func:`~sb3_es.strategies.memory.check_memory`): ``ValueError`` above
        it, ``UserWarning`` above half of it. ``RestartStrategy`` skips it for the runs after the first (same n)
    """

    #: what to do when the memory check fails (appended to its message)
    memory_advice: str = "use a smaller population_size (the candidates take population_size x n float64)"
    #: version of the layout of :meth:`get_state` (:mod:`sb3_es.strategies.state`)
    state_version: ClassVar[int] = 1
    #: the state's keys -> attributes; the constants derived from n and lambda are kept too, so that a state
    #: restores bit for bit whatever the code computing them
    state_fields: ClassVar[dict[str, str]] = {
        "n": "n", "sigma0": "sigma0", "population_size": "population_size", "mu": "mu", "weights": "weights",
        "mu_eff": "mu_eff", "c_m": "c_m", "c_sigma": "c_sigma", "d_sigma": "d_sigma", "chi_n": "chi_n", "mean": "_mean",
        "sigma": "_sigma", "p_sigma": "p_sigma", "generation": "_generation", "n_resets": "n_resets",
        "n_flat_generations": "n_flat_generations", "n_collapsed_generations": "n_collapsed_generations",
    }  # fmt: skip
    #: keys of the state that hold no attribute (computed by :meth:`get_state`)
    computed_state_keys: ClassVar[tuple[str, ...]] = ()
    #: attributes that are no state (kept out of :meth:`get_state`)
    transient_attributes: ClassVar[tuple[str, ...]] = ("_rng",)
    #: whether :meth:`ask_with_plan` gives a :class:`~sb3_es.strategies.sampling.SamplingPlan` (C = I or diagonal)
    has_sampling_plan: ClassVar[bool] = True

    n: int
    sigma0: float
    population_size: int
    mu: int
    weights: NDArray[np.float64]
    mu_eff: float
    c_m: float
    c_sigma: float
    d_sigma: float
    chi_n: float
    p_sigma: NDArray[np.float64]
    n_resets: int
    n_flat_generations: int
    n_collapsed_generations: int
    _mean: NDArray[np.float64]
    _sigma: float
    _generation: int
    _rng: np.random.Generator

    def __init__(
        self,
        n: int,
        sigma0: float,
        population_size: int | str | None = None,
        mean0: ArrayLike | None = None,
        seed: int | None = None,
        *,
        check_memory: bool = True,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, numbers.Integral):
            raise TypeError(f"n must be an int >= 1, got {type(n).__name__} {n!r}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if isinstance(sigma0, bool) or not isinstance(sigma0, numbers.Real):
            raise TypeError(f"sigma0 must be a finite float > 0, got {type(sigma0).__name__} {sigma0!r}")
        if not (math.isfinite(sigma0) and sigma0 > 0):
            raise ValueError(f"sigma0 must be a finite float > 0, got {sigma0!r}")
        self.n = int(n)
        self.sigma0 = float(sigma0)
        self.population_size = resolve_population_size(population_size, self.n)
        if check_memory:
            memory.check_memory(
                f"{type(self).__name__} with n={self.n} weights and population_size={self.population_size}",
                self.peak_memory_bytes(self.n, self.population_size),
                self.memory_advice,
                stacklevel=_constructor_stacklevel(self),
            )
        if mean0 is None:
            mean = np.zeros(self.n)
        else:
            mean = np.array(mean0, dtype=np.float64).reshape(-1)
            if mean.shape != (self.n,):
                raise ValueError(f"mean0 must have shape ({self.n},), got {np.shape(mean0)}")
            if not np.all(np.isfinite(mean)):
                raise ValueError("mean0 must be finite")
        self._rng = np.random.default_rng(seed)

        n_, lam = self.n, self.population_size
        # Selection and recombination, tutorial eq. (49) restricted to the mu positive weights
        self.mu = lam // 2
        w = math.log((lam + 1) / 2) - np.log(np.arange(1, self.mu + 1))
        self.weights = w / w.sum()
        self.mu_eff = float(1.0 / np.sum(self.weights**2))  # tutorial eq. (8)
        self.c_m = 1.0  # learning rate of the mean, tutorial eq. (54)
        # Step-size control, tutorial eq. (55)
        self.c_sigma = (self.mu_eff + 2) / (n_ + self.mu_eff + 5)
        self.d_sigma = 1 + 2 * max(0.0, math.sqrt((self.mu_eff - 1) / (n_ + 1)) - 1) + self.c_sigma
        # E||N(0, I)|| approximation, tutorial eq. (44) text
        self.chi_n = math.sqrt(n_) * (1 - 1 / (4 * n_) + 1 / (21 * n_**2))

        self._mean = mean
        self._sigma = self.sigma0
        self.p_sigma = np.zeros(n_)
        self._generation = 0
        self.n_resets = 0
        self.n_flat_generations = 0
        self.n_collapsed_generations = 0
        self._init_shape()

    # ------------------------------------------------------------------ public API
    @classmethod
    def peak_memory_bytes(cls, n: int, population_size: int) -> int:
        """Estimated peak memory of the strategy's arrays during ``ask`` and ``tell``, in bytes.

        Vectors: ``ask`` holds the standard normals, two temporaries and the candidates, while the caller
        may still hold the previous generation's (4 lambda n float64); ``tell`` needs about 2 (mu + 1) n;
        mean, paths and the diagonal of C take a few n. Subclasses add their matrices.

        :param n: dimension of the search space
        :param population_size: lambda
        """
        return 8 * (4 * population_size + 16) * n

    @property
    def mean(self) -> NDArray[np.float64]:
        """Current mean of the search distribution (a copy)."""
        return self._mean.copy()

    @property
    def sigma(self) -> float:
        """Current global step size."""
        return self._sigma

    @property
    def generation(self) -> int:
        """Number of completed ``tell`` calls."""
        return self._generation

    @property
    def step_size(self) -> float:
        """sigma * sqrt(max_i C_ii): the largest coordinate-wise standard deviation of the sampling distribution
        (sigma0 at the start, C0 = I)."""
        variance = self._max_variance()
        return self._sigma * math.sqrt(variance) if variance >= 0 else math.nan

    def set_mean(self, mean: ArrayLike) -> None:
        """Move the mean of the search distribution (e.g. a warm start); sigma, paths and C are kept.

        :param mean: array of shape (n,), finite
        """
        m = np.array(mean, dtype=np.float64).reshape(-1)
        if m.shape != (self.n,):
            raise ValueError(f"mean must have shape ({self.n},), got {np.shape(mean)}")
        if not np.all(np.isfinite(m)):
            raise ValueError("mean must be finite")
        self._mean = m

    @property
    def rng_state(self) -> dict[str, Any]:
        """State of the strategy's random generator (a copy); ``ask`` changes nothing else."""
        return dict(copy.deepcopy(self._rng.bit_generator.state))

    @rng_state.setter
    def rng_state(self, state: dict[str, Any]) -> None:
        """Restore the random generator's state (a copy is set).

        :param state: a state read from ``rng_state``
        """
        self._rng.bit_generator.state = copy.deepcopy(state)

    def ask(self) -> NDArray[np.float64]:
        """Sample ``population_size`` candidates x_k = m + sigma * y_k, y_k ~ N(0, C) (tutorial eq. (38)).

        Only the random generator advances: restoring ``rng_state`` undoes an ``ask``.

        :return: array of shape (population_size, n)
        """
        z = self._rng.standard_normal((self.population_size, self.n))
        return self._mean + self._sigma * self._sample(z)

    def ask_with_plan(self, starts: Sequence[int] = (0,)) -> tuple[NDArray[np.float64], SamplingPlan | None]:
        """:meth:`ask`'s candidates (the same, bit for bit, and the same generator state after it), drawn in segments
        of rows, with the :class:`~sb3_es.strategies.sampling.SamplingPlan` that rebuilds each segment's candidates
        from O(n) numbers; for a strategy without plans (full C, ``has_sampling_plan`` False) ``ask()`` and None.

        :param starts: first row of every segment, increasing from 0 (e.g. the first candidate of every worker's chunk)
        :return: array of shape (population_size, n) and the plan
        """
        if not self.has_sampling_plan:
            return self.ask(), None
        bounds = sampling.check_bounds(starts, self.population_size)
        z, states = sampling.draw_in_segments(self._rng, bounds, self.n)
        plan = SamplingPlan(self._mean.copy(), self._sigma, self._sample_std(), tuple(states), bounds)
        return plan.transform(z), plan

    def tell(self, solutions: ArrayLike, fitness: ArrayLike) -> None:
        """Update the distribution from evaluated candidates (lower fitness is better).

        :param solutions: array of shape (population_size, n), as returned by ``ask``
        :param fitness: array of shape (population_size,); NaN/inf rank as worst (with a warning)

        A *flat* generation (every candidate has the same fitness, all non-finite included) carries
        no ranking information: the distribution (mean, sigma, paths, C) is left unchanged, the
        generation is counted in ``generation`` and ``n_flat_generations`` (warning the first time).

        A generation after which :attr:`step_size` is below ``STEP_SIZE_COLLAPSE_RATIO`` (1e-8) times sigma0 is
        counted in ``n_collapsed_generations`` (warning the first time); nothing else changes.
        """
        x, f = self._check_tell(solutions, fitness)
        if f[0] == f.max() == f.min():
            self._flat_generation(f[0])
            self._check_step_size()
            return
        order = np.argsort(f, kind="stable")
        y_sel = (x[order[: self.mu]] - self._mean) / self._sigma
        y_w = self.weights @ y_sel  # tutorial eq. (41)
        mean = self._mean + self.c_m * self._sigma * y_w  # tutorial eq. (42)
        if np.all(np.isfinite(mean)):
            self._mean = mean  # else: keep the last finite mean; the guard below resets the rest

        c_s = self.c_sigma
        self.p_sigma = (1 - c_s) * self.p_sigma + math.sqrt(c_s * (2 - c_s) * self.mu_eff) * self._whiten(y_w)  # eq. (43)
        norm_p = float(np.linalg.norm(self.p_sigma))
        # Heaviside h_sigma, tutorial Appendix A (stalls p_c when ||p_sigma|| is large); g+1 counts this update
        h_sigma = norm_p / math.sqrt(1 - (1 - c_s) ** (2 * (self._generation + 1))) < (1.4 + 2 / (self.n + 1)) * self.chi_n
        self._adapt_shape(y_sel, y_w, h_sigma)
        with np.errstate(over="ignore"):  # an overflow to inf is caught by the degeneracy guard
            self._sigma *= float(np.exp((c_s / self.d_sigma) * (norm_p / self.chi_n - 1)))  # eq. (44)
        self._generation += 1
        self._guard_degeneracy()
        self._check_step_size()

    def _check_step_size(self) -> None:
        """Count (and the first time warn about) a generation that ends with a collapsed step size."""
        step = self.step_size
        if not step < STEP_SIZE_COLLAPSE_RATIO * self.sigma0:
            return
        self.n_collapsed_generations += 1
        if self.n_collapsed_generations == 1:
            warnings.warn(
                f"{type(self).__name__}: step size collapsed at generation {self._generation}: sigma * sqrt(max C) = "
                f"{step:.3g} < {STEP_SIZE_COLLAPSE_RATIO:g} x sigma0 = {self.sigma0:g} (counted in "
                "n_collapsed_generations). The candidates barely differ from the mean: the fitness carries no signal "
                "at this scale (noise, a plateau) or the run has converged. On fitness without signal the covariance "
                "update drifts C down (fastest in small dimensions); restart_regime='ipop' or 'bipop' end such a run (at "
                "min_step_size_ratio, 1e-12 by default)",
                RuntimeWarning,
                stacklevel=3,
            )

    def _flat_generation(self, value: float) -> None:
        """Keep the distribution on a flat generation.

        Any selection among equal fitness values is arbitrary: the update would be a random walk
        of the mean and of log(sigma) (sigma drifts by orders of magnitude over many flat
        generations) that takes a policy off a task it solves at a bounded maximum return. Keeping
        the distribution is the update's expectation under random tie-breaking (to first order),
        without its noise. pycma stops on
        flat fitness (its ``tolflatfitness`` termination criterion, cma 4.x) and Hansen's reference
        cmaes.m increases sigma to escape plateaus; here the strategy samples again from the same
        distribution, so a later non-flat generation continues exactly as the canonical algorithm.
        """
        self._generation += 1
        self.n_flat_generations += 1
        if self.n_flat_generations == 1:
            warnings.warn(
                f"{type(self).__name__}: flat fitness at generation {self._generation} (all {self.population_size} "
                f"candidates have fitness {float(value)!r}): the distribution is left unchanged on flat generations "
                "(counted in n_flat_generations). Many flat generations: the task is solved at a bounded "
                "maximum, or sigma0 is too small (or too large) for the fitness to tell candidates apart",
                RuntimeWarning,
                stacklevel=4,
            )

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this strategy is, RNG included.

        The keys are those of :attr:`state_fields` and :data:`~sb3_es.strategies.state.HEADER_KEYS`
        (:mod:`sb3_es.strategies.state`); the values are numpy arrays, numbers, lists and dicts (deep copies).
        """
        return collect_state(self, self.state_fields, self.state_version, self._rng)

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by ``get_state`` of the same strategy class, layout version and dimension.

        :param state: the dict returned by ``get_state``
        """
        state = check_state(state, type(self).__name__, self.state_version, self.state_fields, self.computed_state_keys)
        if "n" in self.__dict__ and state["n"] != self.n:
            raise ValueError(f"state has n={state['n']}, this strategy has n={self.n}")
        apply_state(self, self.state_fields, state)
        self._rng = generator_from_state(state["rng_state"])

    def __getstate__(self) -> dict[str, Any]:
        return self.get_state()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.set_state(state)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n={self.n}, population_size={self.population_size}, "
            f"sigma={self._sigma:.4g}, generation={self._generation})"
        )

    # ------------------------------------------------------------------ steps that differ
    def _init_shape(self) -> None:
        """Create the covariance state (CSA: none, C = I)."""

    def _sample(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Map rows of standard normals to N(0, C) (CSA: C = I)."""
        return z

    def _sample_std(self) -> NDArray[np.float64] | None:
        """sqrt(diag C) for a sampling plan: ``_sample(z)`` is ``z * _sample_std()`` (CSA: None, ``_sample`` is z)."""
        return None

    def _whiten(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return C^{-1/2} y (CSA: y)."""
        return y

    def _adapt_shape(self, y_sel: NDArray[np.float64], y_w: NDArray[np.float64], h_sigma: bool) -> None:
        """Update C from the mu selected steps (CSA: nothing)."""

    def _shape_condition(self) -> float:
        """Condition number of C, or inf/NaN when C is broken (CSA: 1)."""
        return 1.0

    def _max_variance(self) -> float:
        """max_i C_ii, NaN when C is broken (CSA: 1)."""
        return 1.0

    def _reset_shape(self) -> None:
        """Reset C and its evolution path (CSA: nothing)."""

    # ------------------------------------------------------------------ shared helpers
    def _check_tell(self, solutions: ArrayLike, fitness: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x = np.asarray(solutions, dtype=np.float64)
        if x.shape != (self.population_size, self.n):
            raise ValueError(f"solutions must have shape ({self.population_size}, {self.n}), got {x.shape}")
        f = np.asarray(fitness, dtype=np.float64)
        if f.shape != (self.population_size,):
            raise ValueError(f"fitness must have shape ({self.population_size},), got {np.shape(fitness)}")
        bad = ~np.isfinite(f)
        if bad.any():
            warnings.warn(f"{int(bad.sum())} non-finite fitness value(s) ranked as worst", RuntimeWarning, stacklevel=3)
            f = np.where(bad, np.inf, f)
        return x, f

    def _guard_degeneracy(self) -> None:
        """Reset C and the paths (keeping the mean) when sigma or C has degenerated."""
        sigma_ok = math.isfinite(self._sigma) and self._sigma > 0
        cond = self._shape_condition()
        finite = np.all(np.isfinite(self.p_sigma)) and np.all(np.isfinite(self._mean))
        if sigma_ok and finite and math.isfinite(cond) and cond <= MAX_CONDITION:
            return
        warnings.warn(
            f"{type(self).__name__}: degenerate distribution at generation {self._generation} "
            f"(sigma={self._sigma!r}, condition={cond!r}); resetting C and the evolution paths",
            RuntimeWarning,
            stacklevel=3,
        )
        self.n_resets += 1
        if not sigma_ok:
            self._sigma = self.sigma0
        self.p_sigma = np.zeros(self.n)
        self._reset_shape()


class CovarianceAdaptation(EvolutionStrategy):
    """Shared part of sep-CMA-ES and CMA-ES: the rank-one path p_c and the rank-one + rank-mu update.

    Subclasses say how ``C`` is stored (diagonal or full) through ``_update_covariance``.
    """

    state_fields: ClassVar[dict[str, str]] = {
        **EvolutionStrategy.state_fields, "c_c": "c_c", "c_1": "c_1", "c_mu": "c_mu", "p_c": "p_c",
    }  # fmt: skip

    c_c: float
    c_1: float
    c_mu: float
    p_c: NDArray[np.float64]

    def _learning_rate_factor(self) -> float:
        """Factor applied to c_1 and c_mu (1 for full C; Ros & Hansen 2008 use (n+2)/3 for diagonal C)."""
        return 1.0

    def _rank_mu_offset(self) -> float:
        """The 1/4 in the numerator of c_mu, tutorial eq. (58)."""
        return 0.25

    def _h_sigma_term_sign(self) -> float:
        """+1: the decay of C adds c_1 delta(h_sigma) back (tutorial eq. (47) with Appendix A's delta)."""
        return 1.0

    def _init_shape(self) -> None:
        n, mu_eff = self.n, self.mu_eff
        self.c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)  # tutorial eq. (56)
        alpha_cov = 2.0  # tutorial eq. (57)
        c_1 = alpha_cov / ((n + 1.3) ** 2 + mu_eff)  # tutorial eq. (57)
        offset = self._rank_mu_offset()  # tutorial eq. (58):
        c_mu = min(1 - c_1, alpha_cov * (offset + mu_eff + 1 / mu_eff - 2) / ((n + 2) ** 2 + alpha_cov * mu_eff / 2))
        factor = self._learning_rate_factor()
        self.c_1 = min(1.0, c_1 * factor)
        self.c_mu = min(1 - self.c_1, c_mu * factor)
        self._reset_shape()

    def _reset_shape(self) -> None:
        self.p_c = np.zeros(self.n)
        self._reset_covariance()

    def _adapt_shape(self, y_sel: NDArray[np.float64], y_w: NDArray[np.float64], h_sigma: bool) -> None:
        c_c = self.c_c
        self.p_c = (1 - c_c) * self.p_c + h_sigma * math.sqrt(c_c * (2 - c_c) * self.mu_eff) * y_w  # tutorial eq. (45)
        delta_h = (1 - h_sigma) * c_c * (2 - c_c)  # delta(h_sigma), tutorial Appendix A
        decay = 1 + self._h_sigma_term_sign() * self.c_1 * delta_h - self.c_1 - self.c_mu  # tutorial eq. (47), weights > 0
        vectors = np.vstack([self.p_c[None, :], y_sel])
        coefficients = np.concatenate([[self.c_1], self.c_mu * self.weights])
        self._update_covariance(decay, vectors, coefficients)

    # --- storage-specific steps
    def _reset_covariance(self) -> None:
        raise NotImplementedError

    def _update_covariance(self, decay: float, vectors: NDArray[np.float64], coefficients: NDArray[np.float64]) -> None:
        """C <- decay * C + sum_k coefficients[k] * vectors[k] vectors[k]^T (diagonal part only for sep)."""
        raise NotImplementedError
