"""RestartStrategy (IPOP, BIPOP): restarts where they help, none where they do not, exact resume, schedules."""

import itertools
import math
import pickle
import warnings

import numpy as np
import pytest

from conftest import assert_same_training, minimize, normalized_env, read_progress, sphere

from sb3_es.strategies import (
    RESTART_OPTIONS,
    CMAStrategy,
    CSAStrategy,
    RestartStrategy,
    SepCMAStrategy,
    check_restart_options,
    default_history_length,
    default_stagnation_generations,
)

ALL = [CSAStrategy, SepCMAStrategy, CMAStrategy]
TARGET = 1e-8  # conftest.minimize's default target
#: the runs below end in flat fitness, collapsed step sizes and degenerate distributions on purpose: their RuntimeWarnings
#: are expected (pytest.warns still sees them where a test asks for one)
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def rastrigin(x):
    return 10 * x.shape[1] + np.sum(x**2 - 10 * np.cos(2 * np.pi * x), axis=1)


def rastrigin_start(seed, n=10):
    """x0 of benchmarks/restarts_rastrigin.py for this seed."""
    return np.random.default_rng(1000 + seed).uniform(-4, 4, n)


# ---------------------------------------------------------------------------- where restarts help
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ipop_solves_rastrigin_where_a_single_run_fails(seed):
    """Rastrigin n = 10 from x0 ~ U[-4, 4]^10, sigma0 = 2: one CMA-ES run ends in a local optimum
    (its first restart criterion fires above f = 1), IPOP reaches f < 1e-8 within 2e5 evaluations."""
    x0 = rastrigin_start(seed)
    first = RestartStrategy(CMAStrategy, 10, 2.0, mean0=x0, seed=seed)
    best_first, _ = minimize(first, rastrigin, 200_000, until_restart=True)
    assert first.restarts == 1 and best_first > 1.0  # the first run failed; the restart fired
    ipop = RestartStrategy(CMAStrategy, 10, 2.0, mean0=x0, seed=seed)
    best, evals = minimize(ipop, rastrigin, 200_000)
    assert best < TARGET, f"seed {seed}: f={best:.3g} after {evals} evaluations and {ipop.restarts} restarts"
    assert ipop.restarts >= 1
    assert ipop.population_size == 10 * 2**ipop.restarts


@pytest.mark.slow
def test_ipop_success_rate_at_least_pycma_fmin2():
    """The same seeds, x0, sigma0, target and budget as ``cma.fmin2(..., restarts=9, incpopsize=2)``."""
    cma = pytest.importorskip("cma")
    seeds, budget = range(5), 200_000
    ours = pycma = 0
    for seed in seeds:
        best, _ = minimize(RestartStrategy(CMAStrategy, 10, 2.0, mean0=rastrigin_start(seed), seed=seed), rastrigin, budget)
        ours += best < TARGET
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, es = cma.fmin2(
                lambda x: float(rastrigin(np.asarray(x)[None])[0]),
                rastrigin_start(seed),
                2.0,
                {"ftarget": TARGET, "maxfevals": budget, "seed": seed + 1, "verbose": -9},
                restarts=9,
                incpopsize=2,
            )
        pycma += es.result.fbest < TARGET
    assert ours >= pycma, (ours, pycma)


# ---------------------------------------------------------------------------- where they must not fire
@pytest.mark.parametrize("regime", ["ipop", "bipop"])
@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("seed", [0, 1])
def test_no_restart_on_the_sphere_before_the_target(cls, regime, seed):
    es = RestartStrategy(cls, 10, 0.5, mean0=np.full(10, 0.5), seed=seed, regime=regime)
    best, _ = minimize(es, sphere, 5_000)
    assert best < TARGET
    assert es.restarts == 0 and es.runs[0]["stop"] is None


def test_first_run_is_the_plain_strategy():
    """Until the first restart, a RestartStrategy asks exactly what the plain strategy with its seed asks."""
    plain = CMAStrategy(6, 0.3, population_size=8, seed=11)
    wrapped = RestartStrategy(CMAStrategy, 6, 0.3, population_size=8, seed=11, regime="bipop")
    for _ in range(20):
        x = plain.ask()
        np.testing.assert_array_equal(wrapped.ask(), x)
        plain.tell(x, sphere(x - 1))
        wrapped.tell(x, sphere(x - 1))
    np.testing.assert_array_equal(wrapped.mean, plain.mean)
    assert wrapped.sigma == plain.sigma and wrapped.generation == plain.generation == 20 and wrapped.restarts == 0


# ---------------------------------------------------------------------------- schedules
def flat(x):
    return np.zeros(len(x))


def test_a_restart_past_the_large_population_size_warns():
    """The constructor warns for population_size > 10000; a restart that grows the population past it warns too
    (before: population_factor=5000 made lambda 20000 on the first restart without a word)."""
    es = RestartStrategy(CSAStrategy, 2, 1.0, population_size=1500, seed=0, flat_fitness_generations=2,
                         population_factor=10.0)  # fmt: skip
    with pytest.warns(RuntimeWarning, match=r"restart 1 grows the population to 15000 \(> 10000.*population_factor=10"):
        while es.restarts == 0:
            x = es.ask()
            es.tell(x, flat(x))
    assert es.restarts == 1 and es.population_size == 15000


@pytest.mark.parametrize("regime", ["ipop", "bipop"])
def test_no_restart_once_the_target_fitness_is_reached(regime):
    """A flat fitness at the target (a solved task with a capped return) keeps the run; short of the target it restarts."""
    options = dict(regime=regime, seed=0, flat_fitness_generations=3)
    for target, restarts in ((0.0, 0), (-1.0, 3)):
        es = RestartStrategy(SepCMAStrategy, 4, 1.0, population_size=5, target_fitness=target, max_restarts=3, **options)
        minimize(es, flat, 2_000, target=-1)
        assert es.restarts >= restarts if restarts else es.restarts == 0
        assert es.runs[0]["stop"] == (None if target == 0.0 else "flat_fitness")


def test_ipop_population_schedule_and_flat_fitness_criterion():
    es = RestartStrategy(CSAStrategy, 4, 1.0, population_size=5, seed=0, flat_fitness_generations=3, max_restarts=4)
    minimize(es, flat, 10_000, target=-1)
    assert [run["population_size"] for run in es.runs] == [5, 10, 20, 40, 80]
    assert [run["generations"] for run in es.runs[:-1]] == [3, 3, 3, 3]
    assert [run["stop"] for run in es.runs] == ["flat_fitness"] * 4 + [None]  # max_restarts reached: the last run goes on
    assert es.restarts == 4 and es.runs[-1]["generations"] > 3
    assert all(run["sigma0"] == 1.0 and run["kind"] in ("first", "large") for run in es.runs)


def test_bipop_population_schedule_and_budget_split():
    """Hansen (2009): after the first run the regime with fewer evaluations so far runs; small runs get
    lambda_def * (lambda_l / (2 lambda_def))^(U^2) (lambda_l: the next large lambda), sigma0 * 10^(-2U)
    and half the latest large run's evaluations."""
    base, sigma0 = 6, 1.0
    es = RestartStrategy(CSAStrategy, 4, sigma0, population_size=base, seed=3, regime="bipop", flat_fitness_generations=4)
    minimize(es, flat, 40_000, target=-1)
    runs = es.runs
    assert es.restarts == len(runs) - 1 > 10
    assert runs[0]["kind"] == "first" and runs[1]["kind"] == "large"  # the first run counts for neither budget
    small_budget = large_budget = 0
    latest_large = None
    for previous, run in itertools.pairwise(runs):
        if previous["kind"] == "large":
            large_budget += previous["evaluations"]
            latest_large = previous
        elif previous["kind"] == "small":
            small_budget += previous["evaluations"]
        assert run["kind"] == ("small" if small_budget < large_budget else "large")
        if run["kind"] == "large":
            assert run["population_size"] == 2 * (latest_large["population_size"] if latest_large else base)
            assert run["sigma0"] == sigma0 and run["budget"] is None
        else:
            assert base <= run["population_size"] <= latest_large["population_size"]
            assert sigma0 / 100 <= run["sigma0"] <= sigma0
            assert run["budget"] == latest_large["evaluations"] // 2
            if run["stop"] is not None:
                assert run["stop"] in ("flat_fitness", "budget")
                assert run["evaluations"] <= max(run["budget"] + run["population_size"] - 1, 4 * run["population_size"])
    kinds = [run["kind"] for run in runs]
    assert kinds.count("small") >= 4 and kinds.count("large") >= 4
    assert len({run["population_size"] for run in runs if run["kind"] == "small"}) > 1  # lambda_s is drawn
    assert es.runs[-1]["kind"] != "large" or es.runs[-1]["population_size"] <= base * 2**9


def test_stagnation_and_sigma_collapse_criteria():
    # no improvement of the run's best for G generations (fitness grows with the generation count)
    counter = iter(range(10**6))
    es = RestartStrategy(SepCMAStrategy, 3, 0.5, population_size=4, seed=0, stagnation_generations=5)
    minimize(es, lambda x: np.full(len(x), float(next(counter))) + np.arange(len(x)), 200, target=-1, until_restart=True)
    assert es.runs[0] == {**es.runs[0], "stop": "stagnation", "generations": 6}  # best set in gen 1, 5 without improvement
    # sigma below min_sigma_ratio * sigma0
    es = RestartStrategy(CSAStrategy, 3, 1.0, seed=0, min_sigma_ratio=0.5)
    minimize(es, sphere, 10_000, target=-1, until_restart=True)
    assert es.runs[0]["stop"] == "sigma_collapse" and es.restarts == 1


def _pure_noise(es, until, rng, limit=3000):
    """Uniform random fitness until ``until(es)`` or ``limit`` generations; return how many generations had every
    candidate equal to the mean (the steps lost in float64)."""
    frozen = 0
    while not until(es) and es.generation < limit:
        x = es.ask()
        frozen += bool(np.all(x == es.mean))
        es.tell(x, rng.random(es.population_size))
    return frozen


@pytest.mark.parametrize("regime", ["ipop", "bipop"])
def test_step_size_collapse_on_pure_noise_restarts(regime):
    """Issue "trust, second round", item 6: sep-CMA-ES (n = 3, lambda = 6) on pure noise shrank sigma * sqrt(max C)
    by 1e-89 in 2400 generations (median of 10 seeds) while sigma shrank less; the test on sigma alone (TolX,
    1e-12 sigma0) fired only after the steps had vanished in float64 (x_k == m). Now TolX on the step size ends the
    run before that, and ``min_step_size_ratio=1e-8`` ends it where the strategy warns."""
    plain, rng = SepCMAStrategy(3, 0.1, 6, seed=0), np.random.default_rng(1000)
    with pytest.warns(RuntimeWarning, match="step size collapsed"):
        frozen = _pure_noise(plain, lambda es: es.n_collapsed_generations > 0, rng)
    warned = plain.generation
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        frozen += _pure_noise(plain, lambda es: es.step_size < 1e-12 * 0.1, rng)
    tolx = plain.generation
    assert 0 < warned < tolx < 3000 and plain.sigma > 1e-12 * 0.1 and frozen == 0

    def run(**options):
        es = RestartStrategy(SepCMAStrategy, 3, 0.1, population_size=6, seed=0, regime=regime, stagnation_generations=10**6,
                             **options)  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            frozen = _pure_noise(es, lambda es: es.restarts > 0, np.random.default_rng(1000))
        return es, frozen

    es, frozen = run()
    assert es.restarts == 1 and es.runs[0]["stop"] == "step_size_collapse" and es.runs[0]["generations"] == tolx
    assert es.runs[1]["kind"] == "large" and es.population_size == 12 and es.step_size == es.sigma == 0.1 and frozen == 0
    assert es.n_collapsed_generations == tolx - warned + 1 and es.inner.n_collapsed_generations == 0
    early, _ = run(min_step_size_ratio=1e-8)
    assert early.runs[0]["stop"] == "step_size_collapse" and early.runs[0]["generations"] == warned
    off, frozen = run(min_step_size_ratio=0.0)  # as before: sigma alone falls below 1e-12 sigma0 after the steps vanished
    assert off.runs[0]["stop"] == "sigma_collapse" and off.runs[0]["generations"] > tolx and frozen > 0
    # the counter of finished runs is saved; a state of a layout without it is refused
    state = es.get_state()
    restored = RestartStrategy(SepCMAStrategy, 3, 0.1, population_size=6, regime=regime)
    restored.set_state(state)
    count = es.n_collapsed_generations
    assert restored.n_collapsed_generations == count == pickle.loads(pickle.dumps(es)).n_collapsed_generations
    older = {k: v for k, v in state.items() if k != "finished_collapsed"}
    with pytest.raises(ValueError, match=r"RestartStrategy state does not match its layout: missing keys \[.finished_coll"):
        restored.set_state(older)
    assert restored.n_collapsed_generations == count  # refused before anything changed


def test_median_stagnation_test_keeps_a_noisy_improving_run_and_ends_a_flat_one():
    """One lucky early evaluation: the best-so-far test ends a run whose fitness still improves; Hansen (2009)'s
    medians of the per-generation best and median do not. On flat noisy fitness both end the run."""

    def noisy(slope, lucky_generation=2):
        rng, generation = np.random.default_rng(0), itertools.count(1)

        def f(x):
            t = next(generation)
            values = 100.0 - slope * t + rng.normal(0.0, 5.0, len(x))
            if t == lucky_generation:
                values[0] = -1000.0
            return values

        return f

    stops = {}
    for test, slope in itertools.product(("best", "median"), (1.0, 0.0)):
        es = RestartStrategy(SepCMAStrategy, 3, 0.5, population_size=8, seed=0, stagnation_generations=10,
                             stagnation_test=test)  # fmt: skip
        minimize(es, noisy(slope), 8 * 60, target=-math.inf, until_restart=True)
        stops[test, slope] = (es.runs[0]["stop"], es.runs[0]["generations"])
    assert stops["best", 1.0] == ("stagnation", 12)  # the lucky value of generation 2, then 10 without improvement
    assert stops["median", 1.0] == (None, 60)  # improving: never
    assert stops["best", 0.0][0] == stops["median", 0.0][0] == "stagnation" and stops["median", 0.0][1] < 60


@pytest.mark.parametrize("cls", ALL)
def test_degeneracy_guard_condition_restarts(cls):
    def degenerate(es):
        es.inner.p_sigma = np.full(4, 1e6)  # a runaway path: sigma overflows, the inner guard fires
        x = es.ask()
        with pytest.warns(RuntimeWarning, match="degenerate"):
            es.tell(x, sphere(x))

    es = RestartStrategy(cls, 4, 1.0, population_size=6, seed=0)
    degenerate(es)
    assert es.runs[0]["stop"] == "degeneracy" and es.restarts == 1 and es.n_resets == 1
    assert es.population_size == 12 and es.inner.n_resets == 0
    off = RestartStrategy(cls, 4, 1.0, population_size=6, seed=0, restart_on_degeneracy=False)
    degenerate(off)
    assert off.restarts == 0 and off.n_resets == 1


def test_default_windows():
    assert default_history_length(10, 10) == 40 and default_stagnation_generations(10, 10) == 150
    es = RestartStrategy(CSAStrategy, 10, 1.0, seed=0, population_size=10)
    assert es._window("flat_fitness_generations") == 40 and es._window("stagnation_generations") == 150
    es = RestartStrategy(CSAStrategy, 10, 1.0, seed=0, population_size=10, stagnation_generations=7)
    assert es._window("stagnation_generations") == 7


@pytest.mark.parametrize("restart_from", ["mean0", "best"])
def test_restart_from(restart_from):
    mean0 = np.full(3, 2.0)
    es = RestartStrategy(CSAStrategy, 3, 0.1, mean0=mean0, seed=0, restart_from=restart_from, stagnation_generations=2)
    minimize(es, sphere, 1000, target=-1, until_restart=True)
    expected = mean0 if restart_from == "mean0" else es.best_solution
    np.testing.assert_array_equal(es.mean, expected)
    assert es.sigma == 0.1 and es.runs[1]["sigma0"] == 0.1
    assert es.best_fitness == float(sphere(es.best_solution[None])[0]) < sphere(mean0[None])[0]


# ---------------------------------------------------------------------------- state
@pytest.mark.parametrize("regime", ["ipop", "bipop", "ipop-median"])
@pytest.mark.parametrize("cls", ALL)
def test_exact_resume_across_restarts(cls, regime):
    """Copies by state (at every generation) continue exactly as the original, through several restarts."""

    def f(x):
        return rastrigin(x) + 0.0

    def run(es, generations, copies=None):
        history = []
        for g in range(generations):
            if copies is not None and g % 7 == 3:  # swap in a copy made from the state, every 7 generations
                other = RestartStrategy(cls, 4, 1.0, seed=99, regime="ipop")
                other.set_state(es.get_state())
                es = pickle.loads(pickle.dumps(other)) if g % 2 else other
            x = es.ask()
            es.tell(x, f(x))
            history.append(x)
        return es, history

    regime, _, test = regime.partition("-")
    options = dict(regime=regime, stagnation_generations=4, flat_fitness_generations=3, stagnation_test=test or "best")
    reference, expected = run(RestartStrategy(cls, 4, 1.0, population_size=4, seed=5, **options), 60)
    resumed, got = run(RestartStrategy(cls, 4, 1.0, population_size=4, seed=5, **options), 60, copies=True)
    assert reference.restarts >= 3
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a, b)
    assert resumed.runs == reference.runs and resumed.generation == reference.generation == 60
    np.testing.assert_array_equal(resumed.mean, reference.mean)


def test_state_of_other_strategies_is_refused():
    es = RestartStrategy(CSAStrategy, 3, 1.0)
    with pytest.raises(ValueError, match="state is of strategy 'CSAStrategy'"):
        es.set_state(CSAStrategy(3, 1.0).get_state())
    with pytest.raises(ValueError, match="restarts 'CMAStrategy'"):
        es.set_state(RestartStrategy(CMAStrategy, 3, 1.0).get_state())
    with pytest.raises(ValueError, match="n=4"):
        es.set_state(RestartStrategy(CSAStrategy, 4, 1.0).get_state())
    with pytest.raises(ValueError, match="state is of strategy 'RestartStrategy'"):
        CSAStrategy(3, 1.0).set_state(es.get_state())


# ---------------------------------------------------------------------------- input checks
@pytest.mark.parametrize(
    ("regime", "options", "error", "match"),
    [
        ("pop", {}, ValueError, r"regime must be one of \('ipop', 'bipop'\), got 'pop'"),
        (None, {}, ValueError, "regime must be one of"),
        ("ipop", {"restart_from": "zero"}, ValueError, r"restart_from must be one of \('mean0', 'best'\)"),
        ("ipop", {"max_restarts": -1}, ValueError, "max_restarts"),
        ("ipop", {"max_restarts": 2.0}, ValueError, "max_restarts"),
        ("ipop", {"population_factor": 0.5}, ValueError, "population_factor"),
        ("ipop", {"population_factor": 5000.0}, ValueError, r"population_factor must be a float in \[1, 10\] .*got 5000.0"),
        ("bipop", {"population_factor": 1e6}, ValueError, r"population_factor must be a float in \[1, 10\]"),
        ("ipop", {"stagnation_generations": 0}, ValueError, "stagnation_generations"),
        ("bipop", {"flat_fitness_generations": True}, ValueError, "flat_fitness_generations"),
        ("ipop", {"flat_fitness_tolerance": -1.0}, ValueError, "flat_fitness_tolerance"),
        ("ipop", {"min_sigma_ratio": math.nan}, ValueError, "min_sigma_ratio"),
        ("ipop", {"min_step_size_ratio": -1e-8}, ValueError, "min_step_size_ratio must be a finite float >= 0"),
        ("ipop", {"restart_on_degeneracy": 1}, TypeError, "restart_on_degeneracy"),
        ("ipop", {"target_fitness": math.inf}, ValueError, "target_fitness must be None"),
        ("ipop", {"stagnation_test": "mean"}, ValueError, r"stagnation_test must be one of \('best', 'median'\)"),
        ("bipop", {"target_fitness": "0"}, ValueError, "target_fitness must be None"),
        ("ipop", {"patience": 3}, TypeError, r"unknown restart option\(s\) \['patience'\]; allowed"),
    ],
)
def test_bad_options(regime, options, error, match):
    with pytest.raises(error, match=match):
        check_restart_options(regime, options)
    if regime is not None and "patience" not in options:
        with pytest.raises(error, match=match):
            RestartStrategy(CSAStrategy, 3, 1.0, regime=regime, **options)


def test_bad_inner_class_and_defaults():
    with pytest.raises(TypeError, match="strategy_class"):
        RestartStrategy(dict, 3, 1.0)
    assert check_restart_options("ipop") == RESTART_OPTIONS
    with pytest.raises(ValueError, match=r"solutions must have shape \(7, 3\)"):
        es = RestartStrategy(CSAStrategy, 3, 1.0, population_size=7)
        es.tell(np.zeros((6, 3)), np.zeros(6))


# ---------------------------------------------------------------------------- in the SB3 algorithms
def _algorithms():
    from sb3_es import CMAES, CSAES, SepCMAES

    return [CSAES, SepCMAES, CMAES]


#: criteria that fire within a few Pendulum generations
QUICK = dict(stagnation_generations=1)


@pytest.mark.parametrize("algo", _algorithms())
def test_algorithm_without_firing_restarts_equals_the_plain_algorithm(algo):
    """restart_regime="ipop" whose criteria never fire trains exactly like restart_regime=None (its first run)."""
    plain = algo("LinearPolicy", "Pendulum-v1", population_size=5, seed=4)
    plain.learn(3000)
    wrapped = algo("LinearPolicy", "Pendulum-v1", population_size=5, seed=4, restart_regime="ipop",
                   restart_kwargs=dict(stagnation_generations=10**6, flat_fitness_generations=10**6))  # fmt: skip
    wrapped.learn(3000)
    assert wrapped.strategy.restarts == 0
    np.testing.assert_array_equal(wrapped.strategy.mean, plain.strategy.mean)
    np.testing.assert_array_equal(wrapped.best_candidate, plain.best_candidate)
    assert wrapped.num_timesteps == plain.num_timesteps and wrapped.strategy.sigma == plain.strategy.sigma


@pytest.mark.parametrize("regime", ["ipop", "bipop"])
def test_restarts_are_logged_and_the_best_candidate_is_kept(regime, tmp_path):
    from stable_baselines3.common.logger import configure

    from sb3_es import CSAES

    model = CSAES("LinearPolicy", "Pendulum-v1", population_size=4, seed=0, restart_regime=regime, restart_kwargs=QUICK,
                  stats_window_size=10**6)  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(16_000, log_interval=1)
    rows = read_progress(tmp_path)
    restarts = [int(float(row["train/restarts"])) for row in rows]
    sizes = [int(float(row["train/population_size"])) for row in rows]
    assert restarts[-1] == model.strategy.restarts >= 2 and restarts == sorted(restarts)
    assert sizes[0] == 4 and sizes[-1] == model.strategy.population_size and len(set(sizes)) > 1
    # every candidate episode was run (len(candidates) episodes per generation, whatever lambda)
    assert model._episode_num == sum(run["evaluations"] for run in model.strategy.runs)
    returns = [ep["r"] for ep in model.ep_info_buffer]
    assert len(returns) == model._episode_num
    # the best over all runs, not the current one's (logged returns are the Monitor's, rounded to 6 decimals)
    assert model.best_fitness == pytest.approx(max(returns), abs=1e-6)
    np.testing.assert_array_equal(model.best_candidate, model.strategy.best_solution)


@pytest.mark.parametrize(("algo", "regime"), list(zip(_algorithms(), ["ipop", "bipop", "ipop"], strict=True)))
def test_exact_resume_after_save_load_across_restarts(algo, regime, tmp_path):
    """learn(N), save, load, learn(M) == learn(N), learn(M) with restarts before and after the save."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    kwargs = dict(population_size=4, seed=3, restart_regime=regime, restart_kwargs=QUICK)
    reference = algo("LinearPolicy", normalized_env(), **kwargs)
    reference.learn(4000)
    reference.learn(4000, reset_num_timesteps=False)

    first = algo("LinearPolicy", normalized_env(), **kwargs)
    first.learn(4000)
    assert first.strategy.restarts >= 1
    first.save(tmp_path / "model.zip")
    first.get_env().save(str(tmp_path / "vecnormalize.pkl"))
    env = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), make_vec_env("Pendulum-v1", n_envs=2))
    resumed = algo.load(tmp_path / "model.zip", env=env)
    assert resumed.strategy.runs == first.strategy.runs and resumed.strategy.population_size == first.strategy.population_size
    resumed.learn(4000, reset_num_timesteps=False)

    assert resumed.strategy.restarts > first.strategy.restarts  # restarts after the load too
    assert resumed.strategy.runs == reference.strategy.runs
    assert_same_training(resumed, reference)
    np.testing.assert_array_equal(resumed.best_candidate, reference.best_candidate)


def test_restarts_on_two_workers_match_in_process():
    from sb3_es import SepCMAES

    results = []
    for n_workers in (1, 2):
        model = SepCMAES("LinearPolicy", normalized_env(), population_size=4, seed=1, n_workers=n_workers,
                         restart_regime="ipop", restart_kwargs=QUICK)  # fmt: skip
        model.learn(8000)
        results.append(model)
    a, b = results
    assert a.strategy.restarts >= 1 and a.strategy.runs == b.strategy.runs
    np.testing.assert_array_equal(a.strategy.mean, b.strategy.mean)
    assert a.num_timesteps == b.num_timesteps and a.best_fitness == b.best_fitness


def test_target_return_keeps_a_solved_cartpole_run(tmp_path):
    """On CartPole every candidate earns 500 once solved: the flat fitness restarts the run unless target_return is
    set; with it the solved run goes on, and the target survives save/load."""
    from sb3_es import CSAES

    runs = {}
    for target in (None, 500):
        kwargs = dict(flat_fitness_generations=3) | ({} if target is None else dict(target_return=target))
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0, restart_regime="ipop", restart_kwargs=kwargs)
        model.learn(30_000)
        assert model.best_fitness == 500
        runs[target] = [run["stop"] for run in model.strategy.runs]
    assert runs[None][0] == "flat_fitness" and runs[500] == [None]
    model.save(tmp_path / "model")
    loaded = CSAES.load(tmp_path / "model")
    assert loaded.strategy.options["target_fitness"] == -500.0 and loaded.restart_kwargs == dict(kwargs)


def test_restart_model_refuses_a_plain_state(tmp_path):
    from sb3_es import CSAES

    CSAES("LinearPolicy", "CartPole-v1", population_size=4).save(tmp_path / "plain")
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, restart_regime="ipop")
    model.save(tmp_path / "restarts")
    assert CSAES.load(tmp_path / "restarts").strategy.regime == "ipop"
    assert CSAES.load(tmp_path / "plain").restart_regime is None
    with pytest.raises(ValueError, match="state is of strategy 'RestartStrategy'"):
        CSAES.load(tmp_path / "restarts", custom_objects={"restart_regime": None, "restart_kwargs": {}})


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(restart_regime="ipop2"), ValueError, r"restart_regime must be None or one of \('ipop', 'bipop'\)"),
        (dict(restart_regime=3), ValueError, r"restart_regime must be None or one of .*got 3"),
        (dict(restart_kwargs=dict(max_restarts=3)), ValueError, r"restart_kwargs \['max_restarts'\] need restart_regime="),
        (dict(restart_regime="bipop", restart_kwargs=dict(G=3)), TypeError, r"unknown restart option\(s\) \['G'\]"),
        (dict(restart_regime="ipop", restart_kwargs="dict(restart_from='best')"), TypeError, "restart_kwargs must be a dict"),
        (dict(restart_regime="ipop", restart_kwargs=dict(target_fitness=-500)), TypeError, "takes target_return"),
        (dict(restart_regime="ipop", restart_kwargs=dict(target_return=math.nan)), ValueError, "target_return must be None"),
    ],
)
def test_bad_restart_arguments_fail_before_the_env_is_built(kwargs, error, match):
    from sb3_es import CMAES

    with pytest.raises(error, match=match):
        CMAES("LinearPolicy", "NoSuchEnv-v0", **kwargs)


def test_optuna_sampler_offers_restarts():
    optuna = pytest.importorskip("optuna")
    from sb3_es import zoo

    trial = optuna.trial.FixedTrial({"sigma0": 0.1, "population_size": 8, "restart_regime": "bipop", "restart_from": "best"})
    assert zoo.sample_es_params(trial, 1, 1, {}) == {
        "sigma0": 0.1, "population_size": 8, "restart_regime": "bipop",
        "restart_kwargs": {"restart_from": "best"}}  # fmt: skip
    trial = optuna.trial.FixedTrial({"sigma0": 0.2, "population_size": 4, "restart_regime": "none"})
    assert zoo.sample_es_params(trial, 1, 1, {}) == {"sigma0": 0.2, "population_size": 4}
    assert zoo.convert_es_params(trial.params) == {"sigma0": 0.2, "population_size": 4}
    assert zoo.RESTART_CHOICES == ["none", "ipop", "bipop"]
