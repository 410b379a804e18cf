"""Numpy strategies: convergence, constants, state round trip, degeneracy guard, input checks."""

import math
import pickle
import warnings

import numpy as np
import pytest

from conftest import minimize, sphere

from sb3_es.strategies import (
    MAX_CONDITION,
    STEP_SIZE_COLLAPSE_RATIO,
    CMAStrategy,
    CSAStrategy,
    RestartStrategy,
    SepCMAStrategy,
    default_population_size,
    paper_population_size,
)

ALL = [CSAStrategy, SepCMAStrategy, CMAStrategy]
N = 10
ROTATION = np.linalg.qr(np.random.default_rng(12345).standard_normal((N, N)))[0]


def ellipsoid(x):
    n = x.shape[1]
    return np.sum(10 ** (6 * np.arange(n) / (n - 1)) * x**2, axis=1)


def rotated_ellipsoid(x):
    return ellipsoid(x @ ROTATION.T)


def rosenbrock(x):
    return np.sum(100 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1 - x[:, :-1]) ** 2, axis=1)


# Budgets (function evaluations to f < 1e-8 at n = 10, default lambda = 10). Hansen & Ostermeier (2001,
# ECJ 9(2), Fig. 6-8) and Hansen's tutorial report about 1.1e3-1.3e3 for the sphere, 5e3-6e3 for the
# (rotated) ellipsoid with condition 1e6 and 6e3-1e4 for Rosenbrock with CMA-ES; sep-CMA-ES matches CMA
# on separable functions and is faster on the ellipsoid (Ros & Hansen 2008, Fig. 1). Each budget is
# about 2x the literature figure.
@pytest.mark.parametrize(
    ("cls", "f", "x0", "sigma0", "budget"),
    [
        (CSAStrategy, sphere, 0.5, 0.5, 2_500),
        (SepCMAStrategy, sphere, 0.5, 0.5, 2_500),
        (CMAStrategy, sphere, 0.5, 0.5, 2_500),
        (SepCMAStrategy, ellipsoid, 0.5, 0.5, 6_000),
        (CMAStrategy, ellipsoid, 0.5, 0.5, 12_000),
        (CMAStrategy, rotated_ellipsoid, 0.5, 0.5, 12_000),
        (CMAStrategy, rosenbrock, 0.0, 0.1, 20_000),
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_convergence(cls, f, x0, sigma0, budget, seed):
    es = cls(N, sigma0, mean0=np.full(N, x0), seed=seed)
    best, evals = minimize(es, f, budget)
    assert best < 1e-8, f"{cls.__name__} on {f.__name__}: f={best:.3g} after {evals} evaluations"
    assert es.n_resets == 0
    assert es.n_collapsed_generations == 0  # converging to f < 1e-8 is no collapse


def test_csa_cannot_solve_ill_conditioned_but_cma_can():
    """The adaptation of C is what matters on the ellipsoid: CSA (C = I) stalls within the same budget."""
    best_csa, _ = minimize(CSAStrategy(N, 0.5, mean0=np.full(N, 0.5), seed=0), ellipsoid, 12_000)
    best_cma, _ = minimize(CMAStrategy(N, 0.5, mean0=np.full(N, 0.5), seed=0), ellipsoid, 12_000)
    assert best_cma < 1e-8 < best_csa


@pytest.mark.parametrize(("n", "lam"), [(2, None), (10, None), (102, None), (1000, None), (8, 4), (16, 4), (3, 32), (102, 18)])
def test_constants_match_pycma(n, lam):
    """Against the learning rates pycma's update uses (``es.sm.parameters()``; ``es.sp.c1`` is only an input to cmu)."""
    cma = pytest.importorskip("cma")
    options = {"CMA_active": False, "verbose": -9, **({"popsize": lam} if lam else {})}
    ref = cma.CMAEvolutionStrategy(np.zeros(n), 0.5, options)
    sp, used = ref.sp, ref.sm.parameters()
    ours = CMAStrategy(n, 0.5, population_size=lam or "default")
    assert ours.population_size == sp.popsize
    assert ours.mu == sp.weights.mu
    np.testing.assert_allclose(ours.weights, np.asarray(sp.weights)[: sp.weights.mu], rtol=1e-12)
    np.testing.assert_allclose(ours.mu_eff, sp.weights.mueff, rtol=1e-12)
    # pycma scales c_1 by min(1, lambda / 6); ours is the tutorial's 2 / ((n + 1.3)^2 + mu_eff) for every lambda
    np.testing.assert_allclose(ours.c_1 * min(1.0, ours.population_size / 6), used["c1"], rtol=1e-12)
    np.testing.assert_allclose(ours.c_mu, used["cmu"], rtol=1e-12)
    np.testing.assert_allclose(ours.c_c, sp.cc, rtol=1e-12)
    np.testing.assert_allclose(ours.chi_n, ref.const.chiN, rtol=1e-12)
    # pycma's c_sigma is (mu_eff + 2) / (n + mu_eff + 3); the tutorial's eq. (55), used here and by the
    # cmaes library, has + 5. d_sigma has the same form in both given c_sigma.
    assert ours.c_sigma == pytest.approx((ours.mu_eff + 2) / (n + ours.mu_eff + 5))
    expected_damps = 1 + 2 * max(0, math.sqrt((ours.mu_eff - 1) / (n + 1)) - 1) + ours.c_sigma
    assert ours.d_sigma == pytest.approx(expected_damps)


@pytest.mark.parametrize("n", [10, 102])
def test_step_size_constants_match_cmaes_library(n):
    cmaes = pytest.importorskip("cmaes")
    ref = cmaes.CMA(mean=np.zeros(n), sigma=0.5)
    ours = CMAStrategy(n, 0.5)
    np.testing.assert_allclose(ours.c_sigma, ref._c_sigma, rtol=1e-12)
    np.testing.assert_allclose(ours.d_sigma, ref._d_sigma, rtol=1e-12)
    np.testing.assert_allclose(ours.c_1, ref._c1, rtol=1e-12)


def test_sep_learning_rates_are_scaled_by_n_plus_2_over_3():
    n = 50
    full, sep = CMAStrategy(n, 1.0), SepCMAStrategy(n, 1.0)
    assert sep.c_1 == pytest.approx(full.c_1 * (n + 2) / 3)
    assert sep.c_mu == pytest.approx(min(1 - sep.c_1, full.c_mu * (n + 2) / 3))
    assert sep.c_c == full.c_c and sep.c_sigma == full.c_sigma


def test_population_size_choices():
    assert CSAStrategy(8, 0.1).population_size == default_population_size(8) == 4 + math.floor(3 * math.log(8))
    assert CSAStrategy(8, 0.1, population_size="paper").population_size == 32
    assert paper_population_size(6392) == 128 and paper_population_size(102) == 51
    assert CSAStrategy(8, 0.1, population_size=4).population_size == 4


@pytest.mark.parametrize("cls", ALL)
def test_state_round_trip_gives_identical_next_ask(cls):
    es = cls(12, 0.3, seed=7)
    for _ in range(5):
        x = es.ask()
        es.tell(x, sphere(x - 1))
    copy_by_state = cls(12, 1.0, seed=99)
    copy_by_state.set_state(es.get_state())
    copy_by_pickle = pickle.loads(pickle.dumps(es))
    expected = es.ask()
    np.testing.assert_array_equal(copy_by_state.ask(), expected)
    np.testing.assert_array_equal(copy_by_pickle.ask(), expected)
    # and the updates continue identically
    for other in (copy_by_state, copy_by_pickle):
        other.tell(expected, sphere(expected - 1))
    es.tell(expected, sphere(expected - 1))
    np.testing.assert_array_equal(copy_by_state.mean, es.mean)
    assert copy_by_pickle.sigma == es.sigma and copy_by_pickle.generation == es.generation == 6


def test_state_of_other_class_or_dimension_is_refused():
    with pytest.raises(ValueError, match="CSAStrategy"):
        CMAStrategy(4, 0.1).set_state(CSAStrategy(4, 0.1).get_state())
    with pytest.raises(ValueError, match="n=5"):
        CSAStrategy(4, 0.1).set_state(CSAStrategy(5, 0.1).get_state())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n=0, sigma0=1.0), "n must be >= 1"),
        (dict(n=3, sigma0=0.0), "sigma0"),
        (dict(n=3, sigma0=-1.0), "sigma0"),
        (dict(n=3, sigma0=float("nan")), "sigma0"),
        (dict(n=3, sigma0=float("inf")), "sigma0"),
        (dict(n=3, sigma0=1.0, population_size=1), "population_size"),
        (dict(n=3, sigma0=1.0, population_size="huge"), "population_size.*'default', 'paper'"),
        (dict(n=3, sigma0=1.0, mean0=np.zeros(4)), "mean0"),
    ],
)
@pytest.mark.parametrize("cls", ALL)
def test_bad_constructor_arguments(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


@pytest.mark.parametrize("cls", ALL)
def test_bad_types(cls):
    with pytest.raises(TypeError, match="n must be an int"):
        cls(2.5, 1.0)
    with pytest.raises(TypeError, match="population_size"):
        cls(3, 1.0, population_size=4.0)


@pytest.mark.parametrize("cls", ALL)
def test_bad_tell_arguments(cls):
    es = cls(3, 1.0, population_size=6)
    x = es.ask()
    with pytest.raises(ValueError, match=r"solutions must have shape \(6, 3\)"):
        es.tell(x[:5], np.zeros(5))
    with pytest.raises(ValueError, match=r"solutions must have shape \(6, 3\)"):
        es.tell(x[:, :2], np.zeros(6))
    with pytest.raises(ValueError, match=r"fitness must have shape \(6,\)"):
        es.tell(x, np.zeros(5))
    assert es.generation == 0


@pytest.mark.parametrize("cls", ALL)
def test_non_finite_fitness_ranks_worst(cls):
    es = cls(2, 1.0, population_size=4, seed=0)
    x = es.ask()
    fitness = np.array([np.nan, 1.0, np.inf, 2.0])
    with pytest.warns(RuntimeWarning, match="non-finite fitness"):
        es.tell(x, fitness)
    # mu = 2: the finite ones (indices 1 and 3) are selected, so the mean moves towards them only
    expected = es.weights @ x[[1, 3]]
    np.testing.assert_allclose(es.mean, expected)


@pytest.mark.parametrize("cls", ALL)
def test_degenerate_sigma_is_reset_keeping_mean(cls):
    es = cls(4, 0.5, seed=0)
    x = es.ask()
    es.tell(x, sphere(x))
    es.p_sigma = np.full(4, 1e6)  # a runaway path: sigma *= exp(huge) overflows to inf
    x = es.ask()
    with pytest.warns(RuntimeWarning, match="degenerate"):
        es.tell(x, sphere(x))
    mean = es.mean  # the mean update of this generation is kept
    assert es.n_resets == 1
    assert es.sigma == es.sigma0
    assert np.all(np.isfinite(mean))
    assert np.all(es.p_sigma == 0)
    x = es.ask()  # and it keeps working from the kept mean
    es.tell(x, sphere(x))
    assert es.n_resets == 1


def test_ill_conditioned_covariance_is_reset():
    sep = SepCMAStrategy(4, 0.5, seed=0)
    sep.C_diag = np.array([1.0, 1.0, 1.0, 1e-15])
    sep._std = np.sqrt(sep.C_diag)
    x = sep.ask()
    with pytest.warns(RuntimeWarning, match="degenerate"):
        sep.tell(x, sphere(x))
    assert sep.n_resets == 1 and np.all(sep.C_diag == 1)

    full = CMAStrategy(4, 0.5, seed=0)
    full.C[3, 3] = MAX_CONDITION * 10
    x = full.ask()
    with pytest.warns(RuntimeWarning, match="degenerate"):
        full.tell(x, sphere(x))
    assert full.n_resets == 1
    np.testing.assert_array_equal(full.covariance, np.eye(4))


def test_no_reset_in_normal_operation():
    es = CMAStrategy(6, 0.5, seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        minimize(es, ellipsoid, 3000, target=0)
    assert es.n_resets == 0


def test_lazy_eigendecomposition_interval():
    n = 200
    es = CMAStrategy(n, 0.5, population_size=8, seed=0)
    expected = max(1, math.ceil(1 / (10 * n * (es.c_1 + es.c_mu))))
    assert es.eigen_interval == expected > 1
    b_history = []
    for _ in range(2 * expected + 1):
        x = es.ask()
        es.tell(x, sphere(x))
        b_history.append(es.B.copy())
    b_history.insert(0, np.eye(n))  # b_history[g] = B after generation g
    changes = [g for g in range(1, len(b_history)) if not np.array_equal(b_history[g], b_history[g - 1])]
    assert changes == [expected, 2 * expected]


def test_cma_samples_what_csa_samples_until_it_adopts_a_decomposition():
    """CMA-ES samples with B D = I until it adopts its first eigendecomposition (lazy update), and its step size
    follows the same cumulative path as CSA-ES's (one template, the same constants): with the same seed and the
    same fitness it asks for the very same candidates until then. (So a short run at large n, e.g. Atari RAM at
    n = 2304, where the first adoption comes after 8 generations, repeats CSA-ES's run exactly.)"""
    n = 200
    csa, cma = CSAStrategy(n, 0.5, population_size=8, seed=3), CMAStrategy(n, 0.5, population_size=8, seed=3)
    same = []
    for _ in range(3 * cma.eigen_interval):
        x_csa, x_cma = csa.ask(), cma.ask()
        same.append(np.array_equal(x_csa, x_cma))
        identity = np.array_equal(cma.B, np.eye(n)) and np.array_equal(cma.D, np.ones(n))
        assert same[-1] == identity
        csa.tell(x_csa, sphere(x_csa))
        cma.tell(x_cma, sphere(x_cma))
    assert same[: cma.eigen_interval] == [True] * cma.eigen_interval and not same[-1]
    cma.close()


def test_covariance_is_symmetric_positive_and_consistent_with_b_d():
    es = CMAStrategy(5, 0.5, seed=0)
    minimize(es, ellipsoid, 500, target=0)
    es._decompose()
    c = es.covariance
    np.testing.assert_allclose(c, c.T)
    np.testing.assert_allclose(es.B @ np.diag(es.D**2) @ es.B.T, c, rtol=1e-8, atol=1e-12)


def test_samples_have_the_requested_distribution():
    es = SepCMAStrategy(3, 2.0, population_size=20000, mean0=[1.0, -1.0, 0.5], seed=0)
    x = es.ask()
    np.testing.assert_allclose(x.mean(axis=0), [1.0, -1.0, 0.5], atol=0.05)
    np.testing.assert_allclose(x.std(axis=0), 2.0, rtol=0.02)


def test_large_n_code_path(monkeypatch):
    """Above SMALL_N, C lives in its lower triangle (syrk) and syevr decomposes it.

    Eigenvector signs differ between LAPACK drivers, so trajectories differ from the small-n path;
    what must hold is a consistent decomposition and the same convergence.
    """
    import sb3_es.strategies.cma as cma_module

    monkeypatch.setattr(cma_module, "SMALL_N", 0)
    es = CMAStrategy(N, 0.5, mean0=np.full(N, 0.5), seed=0)
    best, evals = minimize(es, rotated_ellipsoid, 12_000)
    assert best < 1e-8, f"large-n path: f={best:.3g} after {evals} evaluations"
    assert np.all(np.triu(es.C, 1) == 0)  # only the lower triangle was written
    assert es.C.flags.f_contiguous and es.B.flags.f_contiguous
    es._decompose()
    np.testing.assert_allclose(es.B @ np.diag(es.D**2) @ es.B.T, es.covariance, rtol=1e-7, atol=1e-20)


@pytest.mark.parametrize("cls", ALL)
def test_set_mean_and_rng_state_undo_an_ask(cls):
    es = cls(N, 0.3, population_size=6, seed=0)
    es.tell(es.ask(), np.arange(6.0))
    state, old_mean = es.rng_state, es.mean
    first = es.ask()
    es.rng_state = state  # ask() changed nothing but the RNG
    np.testing.assert_array_equal(es.ask(), first)
    es.rng_state = state
    es.set_mean(np.ones(N))  # same mutations around the new mean; sigma and C kept
    np.testing.assert_array_equal(es.mean, np.ones(N))
    np.testing.assert_allclose(es.ask(), first - old_mean + 1.0, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"mean must have shape \(10,\)"):
        es.set_mean(np.ones(3))
    with pytest.raises(ValueError, match="mean must be finite"):
        es.set_mean(np.full(N, np.nan))


@pytest.mark.parametrize("cls", ALL)
def test_flat_generation_leaves_the_distribution_and_warns_once(cls):
    es = cls(5, 0.5, population_size=6, seed=0)
    x = es.ask()
    es.tell(x, sphere(x))
    before = es.get_state()
    with pytest.warns(RuntimeWarning, match=r"flat fitness at generation 2 \(all 6 candidates have fitness 3\.0\)"):
        es.tell(es.ask(), np.full(6, 3.0))
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*flat fitness")  # once only
        warnings.filterwarnings("ignore", message=".*non-finite fitness")
        es.tell(es.ask(), np.full(6, np.nan))  # all non-finite: flat too (all rank worst)
    after = es.get_state()
    assert es.generation == 3 and es.n_flat_generations == 2
    for key, value in before.items():
        if key not in ("generation", "n_flat_generations", "rng_state"):
            np.testing.assert_array_equal(after[key], value, err_msg=key)
    x = es.ask()
    es.tell(x, sphere(x))  # a non-flat generation updates again
    assert not np.array_equal(es.mean, before["mean"]) and es.n_flat_generations == 2


@pytest.mark.parametrize("cls", ALL)
def test_non_flat_generations_are_unchanged_bit_for_bit(cls):
    # Ties without a flat generation are ranked as usual (stable order): the run equals, bit for bit, one fed
    # distinct fitness values in the same order. (An earlier form compared a digest of the state with one taken
    # before flat generations were detected; float digests differ between machines: it failed on an AVX2-only host.)
    tied, distinct = cls(6, 0.5, seed=7), cls(6, 0.5, seed=7)
    for _ in range(30):
        x, x_distinct = tied.ask(), distinct.ask()
        np.testing.assert_array_equal(x, x_distinct)
        f = sphere(x)
        f[:2] = f[2]  # ties, but not flat
        tied.tell(x, f)
        ranks = np.empty(len(f))
        ranks[np.argsort(f, kind="stable")] = np.arange(len(f))
        distinct.tell(x_distinct, ranks)
    assert tied.n_flat_generations == 0 and tied.generation == 30
    a, b = tied.get_state(), distinct.get_state()
    assert sorted(a) == sorted(b)
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


# ---------------------------------------------------------------------------- step-size collapse
def test_sep_cma_on_pure_noise_warns_once_when_its_step_size_collapses():
    """Issue "trust, second round", item 6: SepCMAStrategy(3, 0.1, 6) told pure-noise fitness shrank
    sigma * sqrt(max C) to 1e-89 in 2400 generations (median of 10 seeds) without a word; under pure noise the
    additive covariance update drifts log C downwards. Now the first generation that ends below 1e-8 sigma0 warns,
    and every such generation is counted."""
    es = SepCMAStrategy(3, 0.1, 6, seed=0)
    rng = np.random.default_rng(1000)
    collapsed = []
    with pytest.warns(RuntimeWarning, match="step size collapsed") as record:
        for _ in range(1500):
            es.tell(es.ask(), rng.random(6))
            collapsed.append(es.sigma * math.sqrt(es.C_diag.max()) < 1e-8 * 0.1)
    messages = [str(w.message) for w in record if "step size collapsed" in str(w.message)]
    first = collapsed.index(True) + 1
    assert 200 < first < 1500 and len(messages) == 1  # once
    assert messages[0].startswith(f"SepCMAStrategy: step size collapsed at generation {first}: sigma * sqrt(max C) = ")
    assert "< 1e-08 x sigma0 = 0.1" in messages[0]
    assert es.n_collapsed_generations == sum(collapsed) > 0
    assert es.step_size == es.sigma * math.sqrt(es.C_diag.max()) and STEP_SIZE_COLLAPSE_RATIO == 1e-8


@pytest.mark.parametrize("cls", ALL)
def test_step_size_collapse_is_counted_on_flat_generations_too(cls):
    es = cls(4, 0.5, population_size=6, seed=0)
    assert es.step_size == 0.5 and es.n_collapsed_generations == 0
    es._sigma = 1e-9 * 0.5  # 1e-9 sigma0: one update changes sigma by far less than 10x
    x = es.ask()
    with pytest.warns(RuntimeWarning, match=f"{cls.__name__}: step size collapsed at generation 1"):
        es.tell(x, sphere(x))
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*step size collapsed")  # once only
        warnings.filterwarnings("ignore", message=".*flat fitness")
        es.tell(es.ask(), np.zeros(6))  # flat: the distribution is kept, still collapsed
        assert es.n_collapsed_generations == 2 and es.n_flat_generations == 1
        es._sigma = 0.5
        x = es.ask()
        es.tell(x, sphere(x))
    assert es.n_collapsed_generations == 2 and es.step_size > 1e-8 * 0.5


@pytest.mark.parametrize("cls", ALL)
def test_collapsed_generation_count_is_saved_and_a_state_without_it_is_refused(cls):
    es = cls(4, 0.5, population_size=6, seed=0)
    es.n_collapsed_generations = 5
    state = es.get_state()
    assert state["n_collapsed_generations"] == 5
    restored = cls(4, 0.5, population_size=6)
    restored.set_state(state)
    assert restored.n_collapsed_generations == 5 == pickle.loads(pickle.dumps(es)).n_collapsed_generations
    older = {k: v for k, v in state.items() if k != "n_collapsed_generations"}  # a layout without the counter
    used = cls(4, 0.5, population_size=6)
    used.n_collapsed_generations = 7
    with pytest.raises(ValueError, match=r"missing keys \['n_collapsed_generations'\], unknown keys \[\]"):
        used.set_state(older)
    assert used.n_collapsed_generations == 7  # refused before anything changed


@pytest.mark.parametrize("make", [lambda: CSAStrategy(5, 0.5, seed=0), lambda: SepCMAStrategy(5, 0.5, seed=0),
                                  lambda: CMAStrategy(5, 0.5, seed=0),
                                  lambda: RestartStrategy(CMAStrategy, 3, 0.5, seed=0, regime="bipop")])  # fmt: skip
def test_state_layout_is_explicit_and_complete(make):
    """Every attribute is in the class's ``state_fields`` or ``transient_attributes`` (a new attribute must be
    given a key, or it would be lost on save); the state has exactly the layout's keys; it round-trips."""
    es = make()
    for _ in range(60):  # BIPOP on n = 3 restarts within these generations
        x = es.ask()
        es.tell(x, sphere(x))
    cls = type(es)
    assert set(vars(es)) - set(cls.transient_attributes) == set(cls.state_fields.values())
    state = es.get_state()
    own = {k for k in state if not k.startswith("inner.")} - {"inner_strategy"}
    assert own == {*cls.state_fields, *getattr(cls, "computed_state_keys", ()), "strategy", "state_version", "rng_state"}
    restored = make()
    restored.set_state(state)
    np.testing.assert_array_equal(restored.ask(), es.ask())
    with pytest.raises(ValueError, match=r"unknown keys \['bogus'\]"):
        restored.set_state({**state, "bogus": 1})
