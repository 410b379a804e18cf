"""Restarts around any :class:`~sb3_es.strategies.base.EvolutionStrategy`: IPOP and BIPOP.

:class:`RestartStrategy` owns one inner strategy (a "run") and replaces it by a fresh one when the
run stagnates; to its caller it is one strategy with the same ``ask``/``tell``/``get_state``/
``set_state``. Regimes:

* ``"ipop"``: A. Auger & N. Hansen, "A Restart CMA Evolution Strategy With Increasing Population
  Size" (CEC 2005): every restart multiplies the population size by ``population_factor`` (2).
* ``"bipop"``: N. Hansen, "Benchmarking a BI-Population CMA-ES on the BBOB-2009 Function Testbed"
  (GECCO 2009 workshop): after the first run, each restart chooses the regime that has used fewer
  evaluations so far (the first run counts for neither, ties go to the large regime). The large
  regime is IPOP (lambda_def * 2^k, sigma0). A small run takes
  lambda_s = floor(lambda_def * (lambda_l / (2 lambda_def))^(U1^2)) with lambda_l = 2 x the latest
  large population size (the next large one, as in DEAP's implementation of Hansen (2009); pycma's
  ``bipop`` gives the same range lambda_def..latest large), sigma = sigma0 * 10^(-2 U2) (U1, U2
  uniform on [0, 1]) and at most half the evaluations of the latest large run.

A run ends (and the next starts) on the first of these criteria, all checked after each ``tell``:

* ``"degeneracy"``: the inner strategy's degeneracy guard fired (condition of C > 1e14, non-finite
  sigma or C): the ConditionCov criterion of Hansen (2009) and pycma's ``tolconditioncov = 1e14``;
* ``"sigma_collapse"``: sigma < ``min_sigma_ratio`` (1e-12) times the run's initial sigma: the TolX
  criterion of Hansen (2009), on sigma alone;
* ``"step_size_collapse"``: the step size sigma * sqrt(max_i C_ii) < ``min_step_size_ratio`` (1e-12) times the
  run's initial sigma (C0 = I): Hansen (2009)'s TolX on the standard deviations of all coordinates (without its
  sigma p_c part): under noisy fitness C can shrink while sigma does not. The inner strategy warns before, at
  ``STEP_SIZE_COLLAPSE_RATIO`` (1e-8);
* ``"flat_fitness"``: the current population's fitness values, and the best fitness values of the
  last ``flat_fitness_generations`` generations, each lie within ``flat_fitness_tolerance`` (1e-11):
  pycma's ``tolfun``, Hansen (2009)'s TolHistFun with EqualFunValues;
* ``"stagnation"``, with ``stagnation_test="best"`` (default): the run's best-so-far fitness has not
  improved for ``stagnation_generations``; with ``stagnation_test="median"``: over the last
  ``stagnation_generations`` generations, the median of the newest 30% of the per-generation best
  fitness values is not better than the median of the oldest 30%, and the same holds for the
  per-generation median fitness (the Stagnation criterion of Hansen (2009), on a fixed window), meant to end
  only runs whose population stopped improving, not runs that have not beaten one lucky noisy evaluation;
* ``"budget"``: a BIPOP small run used its evaluations.

The flat-fitness window defaults to 10 + ceil(30 n / lambda) generations for the run's lambda: the
history length of the TolHistFun and EqualFunValues criteria of Hansen (2009) and of pycma's
``tolfun``. The stagnation window defaults to 120 + ceil(30 n / lambda), the shortest window of
Hansen (2009)'s Stagnation criterion (which compares medians over 20% of the run, at least that
long): a shorter one ends runs that are still converging, whose lucky early candidate, sampled while sigma
was large, stays unbeaten for many generations. docs/restarts.md has the measurements behind these defaults.

With ``target_fitness`` set, no run is started once a fitness <= ``target_fitness`` has been told: the
current run goes on (pycma's ``ftarget`` and Hansen (2009) end the restarts at the target; on RL tasks
with a capped return, e.g. CartPole's 500, it keeps a solved run from restarting when its fitness is flat).

A new run starts at ``mean0`` (``restart_from="mean0"``: the first run's mean, the paper's m0 = 0
for policies) or at the best solution told so far (``restart_from="best"``), with a fresh sigma0.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sb3_es.strategies.base import LARGE_POPULATION_SIZE, EvolutionStrategy, resolve_population_size
from sb3_es.strategies.restart_options import (
    DEFAULT_FLAT_FITNESS_TOLERANCE,
    DEFAULT_MAX_RESTARTS,
    DEFAULT_MIN_SIGMA_RATIO,
    DEFAULT_MIN_STEP_SIZE_RATIO,
    DEFAULT_POPULATION_FACTOR,
    MAX_POPULATION_FACTOR,
    RESTART_FROM,
    RESTART_OPTIONS,
    RESTART_REGIMES,
    STAGNATION_FRACTION,
    STAGNATION_TESTS,
    STOP_REASONS,
    check_restart_options,
    default_history_length,
    default_stagnation_generations,
)
from sb3_es.strategies.sampling import SamplingPlan
from sb3_es.strategies.restart_rules import RestartRules
from sb3_es.strategies.state import apply_state, check_state, collect_state, generator_from_state

__all__ = [  # the options' names, importable from here as before the split
    "DEFAULT_FLAT_FITNESS_TOLERANCE",
    "DEFAULT_MAX_RESTARTS",
    "DEFAULT_MIN_SIGMA_RATIO",
    "DEFAULT_MIN_STEP_SIZE_RATIO",
    "DEFAULT_POPULATION_FACTOR",
    "MAX_POPULATION_FACTOR",
    "RESTART_FROM",
    "RESTART_OPTIONS",
    "RESTART_REGIMES",
    "STAGNATION_FRACTION",
    "STAGNATION_TESTS",
    "STOP_REASONS",
    "RestartStrategy",
    "check_restart_options",
    "default_history_length",
    "default_stagnation_generations",
]

_INNER = "inner."


class RestartStrategy(RestartRules):
    """An :class:`EvolutionStrategy` that restarts itself, IPOP or BIPOP (see the module docstring).

    The first run is exactly ``strategy_class(n, sigma0, population_size, mean0, seed)``: until the
    first restart the candidates equal those of the plain strategy with the same seed. The seeds of
    later runs and the BIPOP draws come from the wrapper's own generator, kept in its state.

    :param strategy_class: the inner strategy, e.g. :class:`~sb3_es.strategies.CMAStrategy`
    :param n: dimension of the search space, >= 1
    :param sigma0: initial step size of every (large-population) run
    :param population_size: lambda of the first run (int, ``"default"``, ``"paper"`` or None)
    :param mean0: initial mean of the first run (zeros by default)
    :param seed: seed of the first run and of the wrapper's generator
    :param regime: ``"ipop"`` or ``"bipop"``
    :param restart_from: ``"mean0"`` (every run starts at ``mean0``) or ``"best"`` (at the best solution so far)
    :param max_restarts: at most this many large-population restarts (BIPOP small runs do not count)
    :param population_factor: factor of lambda per large restart (IPOP: 2)
    :param stagnation_generations: generations without improvement of the run's best fitness that end
        a run; None: 120 + ceil(30 n / lambda)
    :param flat_fitness_generations: a run ends when the current fitness values and the best values of
        this many last generations are flat; None: 10 + ceil(30 n / lambda)
    :param flat_fitness_tolerance: values are flat when max - min <= this
    :param min_sigma_ratio: a run ends when sigma < this times its initial sigma
    :param min_step_size_ratio: a run ends when its step size sigma * sqrt(max_i C_ii) < this times its initial sigma
        (0 turns the criterion off; the inner strategy warns at ``STEP_SIZE_COLLAPSE_RATIO`` = 1e-8)
    :param restart_on_degeneracy: a run ends when the inner strategy's degeneracy guard fires
    :param target_fitness: no restart once a fitness <= this has been told (None: no target)
    :param stagnation_test: ``"best"`` (no improvement of the run's best fitness) or ``"median"`` (Hansen
        (2009)'s medians of the per-generation best and median fitness), over ``stagnation_generations``
    :param strategy_options: further keywords for every run's ``strategy_class`` (not part of the saved state,
        kept by pickling), e.g. ``{"decomposition_executor": THREADS}`` for :class:`~sb3_es.strategies.CMAStrategy`
    """

    #: version of the layout of :meth:`get_state` (:mod:`sb3_es.strategies.state`)
    state_version: ClassVar[int] = 1
    #: the wrapper's state keys -> attributes; the current run's state follows under ``"inner."`` keys
    state_fields: ClassVar[dict[str, str]] = {
        "n": "n", "sigma0": "sigma0", "regime": "regime", "options": "options",
        "base_population_size": "base_population_size", "mean0": "_mean0", "restarts": "restarts",
        "large_restarts": "_large_restarts", "budget_small": "_budget_small", "budget_large": "_budget_large",
        "last_large_evaluations": "_last_large_evaluations", "generation": "_generation",
        "finished_resets": "_finished_resets", "finished_flat": "_finished_flat",
        "finished_collapsed": "_finished_collapsed", "best_fitness": "_best_f", "best_solution": "_best_x",
        "runs": "runs", "run_best_fitness": "_run_best_f", "stagnant_generations": "_stagnant_generations",
        "best_history": "_best_history", "stagnation_history": "_stagnation_history",
    }  # fmt: skip
    #: no state: the current run (saved under ``"inner."`` keys), the RNG (saved as its state) and the
    #: constructor's class and options (the caller's, given again when the state is restored)
    transient_attributes: ClassVar[tuple[str, ...]] = ("_inner", "_rng", "strategy_class", "strategy_options")

    strategy_class: type[EvolutionStrategy]
    n: int
    sigma0: float
    regime: str
    base_population_size: int
    restarts: int
    runs: list[dict[str, Any]]
    _inner: EvolutionStrategy
    _rng: np.random.Generator
    _run_best_f: float
    _stagnant_generations: int
    _best_history: list[float]
    _stagnation_history: list[tuple[float, float]]

    def __init__(
        self,
        strategy_class: type[EvolutionStrategy],
        n: int,
        sigma0: float,
        population_size: int | str | None = None,
        mean0: ArrayLike | None = None,
        seed: int | None = None,
        *,
        regime: str = "ipop",
        restart_from: str = "mean0",
        max_restarts: int = DEFAULT_MAX_RESTARTS,
        population_factor: float = DEFAULT_POPULATION_FACTOR,
        stagnation_generations: int | None = None,
        flat_fitness_generations: int | None = None,
        flat_fitness_tolerance: float = DEFAULT_FLAT_FITNESS_TOLERANCE,
        min_sigma_ratio: float = DEFAULT_MIN_SIGMA_RATIO,
        min_step_size_ratio: float = DEFAULT_MIN_STEP_SIZE_RATIO,
        restart_on_degeneracy: bool = True,
        target_fitness: float | None = None,
        stagnation_test: str = "best",
        strategy_options: dict[str, Any] | None = None,
    ) -> None:
        if not (isinstance(strategy_class, type) and issubclass(strategy_class, EvolutionStrategy)):
            raise TypeError(f"strategy_class must be an EvolutionStrategy subclass, got {strategy_class!r}")
        options = check_restart_options(
            regime,
            {
                "restart_from": restart_from,
                "max_restarts": max_restarts,
                "population_factor": population_factor,
                "stagnation_generations": stagnation_generations,
                "flat_fitness_generations": flat_fitness_generations,
                "flat_fitness_tolerance": flat_fitness_tolerance,
                "min_sigma_ratio": min_sigma_ratio,
                "min_step_size_ratio": min_step_size_ratio,
                "restart_on_degeneracy": restart_on_degeneracy,
                "target_fitness": target_fitness,
                "stagnation_test": stagnation_test,
            },
        )
        self.strategy_class = strategy_class
        self.strategy_options = dict(strategy_options or {})
        extra = self.strategy_options
        self._inner = strategy_class(n, sigma0, population_size=population_size, mean0=mean0, seed=seed, **extra)
        self.n = self._inner.n
        self.sigma0 = self._inner.sigma0
        self.regime = regime
        self.options = options
        self.base_population_size = resolve_population_size(population_size, self.n)
        self._mean0 = self._inner.mean
        # the wrapper's generator is independent of the first run's (which is seeded with ``seed`` itself)
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self.restarts = 0
        self._large_restarts = 0
        self._budget_small = 0
        self._budget_large = 0
        self._last_large_evaluations = 0
        self._generation = 0
        self._finished_resets = 0
        self._finished_flat = 0  # flat generations of the finished runs
        self._finished_collapsed = 0  # generations with a collapsed step size, of the finished runs
        self._best_f = math.inf
        self._best_x: NDArray[np.float64] | None = None
        self.runs = []
        self._start_run("first", self._inner, budget=None)

    # ------------------------------------------------------------------ the strategy interface
    @property
    def inner(self) -> EvolutionStrategy:
        """The strategy of the current run."""
        return self._inner

    @property
    def population_size(self) -> int:
        """lambda of the current run."""
        return self._inner.population_size

    @property
    def mean(self) -> NDArray[np.float64]:
        """Mean of the current run (a copy)."""
        return self._inner.mean

    @property
    def sigma(self) -> float:
        """Step size of the current run."""
        return self._inner.sigma

    @property
    def generation(self) -> int:
        """``tell`` calls over all runs."""
        return self._generation

    @property
    def step_size(self) -> float:
        """Step size sigma * sqrt(max_i C_ii) of the current run."""
        return self._inner.step_size

    @property
    def n_resets(self) -> int:
        """Degeneracy-guard resets over all runs."""
        return self._finished_resets + self._inner.n_resets

    @property
    def n_flat_generations(self) -> int:
        """Flat generations (the distribution was kept) over all runs."""
        return self._finished_flat + self._inner.n_flat_generations

    @property
    def n_collapsed_generations(self) -> int:
        """Generations that ended with a collapsed step size (see ``STEP_SIZE_COLLAPSE_RATIO``) over all runs."""
        return self._finished_collapsed + self._inner.n_collapsed_generations

    @property
    def best_fitness(self) -> float:
        """Lowest fitness told so far (inf before the first ``tell``)."""
        return self._best_f

    @property
    def best_solution(self) -> NDArray[np.float64] | None:
        """The solution of :attr:`best_fitness` (a copy), None before the first ``tell``."""
        return None if self._best_x is None else self._best_x.copy()

    @property
    def rng_state(self) -> dict[str, Any]:
        """State of the current run's random generator, the only state ``ask`` changes (a copy)."""
        return self._inner.rng_state

    @rng_state.setter
    def rng_state(self, state: dict[str, Any]) -> None:
        """Restore the current run's random generator state.

        :param state: a state read from ``rng_state``
        """
        self._inner.rng_state = state

    def set_mean(self, mean: ArrayLike) -> None:
        """Move the current run's mean (e.g. a warm start); later restarts start as configured.

        :param mean: array of shape (n,), finite
        """
        self._inner.set_mean(mean)

    def ask(self) -> NDArray[np.float64]:
        """Candidates of the current run, shape (population_size, n)."""
        return self._inner.ask()

    @property
    def has_sampling_plan(self) -> bool:
        """Whether the current run's ``ask_with_plan`` gives a sampling plan (its strategy class's)."""
        return self._inner.has_sampling_plan

    def ask_with_plan(self, starts: Sequence[int] = (0,)) -> tuple[NDArray[np.float64], SamplingPlan | None]:
        """The current run's :meth:`~sb3_es.strategies.base.EvolutionStrategy.ask_with_plan`.

        :param starts: first row of every segment, increasing from 0
        """
        return self._inner.ask_with_plan(starts)

    def tell(self, solutions: ArrayLike, fitness: ArrayLike) -> None:
        """Tell the current run; then start the next run if one of the stop criteria holds.

        :param solutions: array of shape (population_size, n), as returned by ``ask``
        :param fitness: array of shape (population_size,), lower is better
        """
        inner = self._inner
        resets_before = inner.n_resets
        inner.tell(solutions, fitness)  # checks the shapes
        x = np.asarray(solutions, dtype=np.float64)
        f = np.asarray(fitness, dtype=np.float64)
        f = np.where(np.isfinite(f), f, np.inf)
        run = self.runs[-1]
        self._generation += 1
        run["generations"] += 1
        run["evaluations"] += len(f)
        if run["kind"] == "large":
            self._budget_large += len(f)
        elif run["kind"] == "small":
            self._budget_small += len(f)
        best = int(np.argmin(f))
        if f[best] < self._best_f:
            self._best_f = float(f[best])
            self._best_x = x[best].copy()
        if f[best] < self._run_best_f:
            self._run_best_f = float(f[best])
            self._stagnant_generations = 0
        else:
            self._stagnant_generations += 1
        self._best_history.append(float(f[best]))
        del self._best_history[: -self._window("flat_fitness_generations")]
        if self.options["stagnation_test"] == "median":
            self._stagnation_history.append((float(f[best]), float(np.median(f))))
            del self._stagnation_history[: -self._window("stagnation_generations")]
        reason = self._stop_reason(run, inner.n_resets > resets_before, self._flat(f))
        if reason is not None:
            self._restart(reason)

    def get_state(self) -> dict[str, Any]:
        """Flat state dict: the wrapper's :attr:`state_fields`, its RNG, the inner strategy's class name
        (``"inner_strategy"``) and the current run's state under ``"inner."`` keys."""
        state = collect_state(self, self.state_fields, self.state_version, self._rng)
        state["inner_strategy"] = self.strategy_class.__name__
        for key, value in self._inner.get_state().items():
            state[_INNER + key] = value
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by ``get_state`` (same inner strategy class, layout version and dimension).

        :param state: the dict returned by ``get_state``
        """
        state = dict(state)
        inner_state = {k[len(_INNER) :]: state.pop(k) for k in list(state) if k.startswith(_INNER)}
        inner_name = state.pop("inner_strategy", None)
        state = check_state(state, type(self).__name__, self.state_version, self.state_fields)
        if inner_name != self.strategy_class.__name__:
            raise ValueError(f"state restarts {inner_name!r}, this RestartStrategy restarts {self.strategy_class.__name__}")
        if state["n"] != self.n:
            raise ValueError(f"state has n={state['n']}, this strategy has n={self.n}")
        if "sigma0" not in inner_state or "population_size" not in inner_state:
            raise ValueError("RestartStrategy state has no inner strategy state (its 'inner.' keys)")
        inner = self.strategy_class(  # n was checked when this wrapper was built
            self.n, float(inner_state["sigma0"]), population_size=int(inner_state["population_size"]), check_memory=False,
            **self.strategy_options,
        )  # fmt: skip
        inner.set_state(inner_state)
        apply_state(self, self.state_fields, state)
        self._rng = generator_from_state(state["rng_state"])
        self._inner = inner

    def __getstate__(self) -> dict[str, Any]:
        state = self.get_state()
        state["strategy_class"] = self.strategy_class
        state["strategy_options"] = self.strategy_options
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        self.strategy_class = state.pop("strategy_class")
        self.strategy_options = state.pop("strategy_options", {})
        self.n = state["n"]
        self.set_state(state)

    def __repr__(self) -> str:
        return (
            f"RestartStrategy({self.strategy_class.__name__}, regime={self.regime!r}, n={self.n}, "
            f"restarts={self.restarts}, population_size={self.population_size}, generation={self._generation})"
        )

    # ------------------------------------------------------------------ restarts
    def _restart(self, reason: str) -> None:
        finished = self.runs[-1]
        if finished["kind"] == "large":
            self._last_large_evaluations = finished["evaluations"]
        nxt = self._next_run()
        if nxt is None:
            return  # no restart left: the current run goes on
        kind, lam, sigma, budget = nxt
        if lam > LARGE_POPULATION_SIZE:
            warnings.warn(
                f"restart {self.restarts + 1} grows the population to {lam} (> {LARGE_POPULATION_SIZE}: that many episodes "
                f"per generation); population_factor={self.options['population_factor']:g} and "
                f"max_restarts={self.options['max_restarts']} bound the growth",
                RuntimeWarning,
                stacklevel=3,
            )
        finished["stop"] = reason
        if kind == "large":
            self._large_restarts += 1
        self._finished_resets += self._inner.n_resets
        self._finished_flat += self._inner.n_flat_generations
        self._finished_collapsed += self._inner.n_collapsed_generations
        start = self._mean0 if self.options["restart_from"] == "mean0" or self._best_x is None else self._best_x
        seed = int(self._rng.integers(2**63 - 1))
        self.restarts += 1
        self._finish_inner()
        # n, and with it the memory of the matrices, is that of the first run, checked at construction; the
        # population's share grows by population_factor <= 10 per restart and warns past LARGE_POPULATION_SIZE
        inner = self.strategy_class(
            self.n, sigma, population_size=lam, mean0=start, seed=seed, check_memory=False, **self.strategy_options
        )
        self._start_run(kind, inner, budget)

    def _finish_inner(self) -> None:
        """Let the finished run's strategy end its background work before the next run's arrays exist.

        CMA-ES above ``BACKGROUND_MIN_N``: a running eigendecomposition holds four n x n matrices besides C, B
        and the snapshot (seven, the estimated peak); joined here, the next run's C and B join the finished run's
        C, B and eigenvectors (five n x n) instead of those seven (nine). Its result and errors are of no use any more.
        """
        close = getattr(self._inner, "close", None)
        if close is not None:
            try:
                close()
            except Exception:
                pass

    def _start_run(self, kind: str, inner: EvolutionStrategy, budget: int | None) -> None:
        self._inner = inner
        self._run_best_f = math.inf
        self._stagnant_generations = 0
        self._best_history = []
        self._stagnation_history = []
        self.runs.append(
            {
                "kind": kind,
                "population_size": int(inner.population_size),
                "sigma0": float(inner.sigma0),
                "budget": budget,
                "generations": 0,
                "evaluations": 0,
                "stop": None,
            }
        )
