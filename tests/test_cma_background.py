"""Full CMA-ES with the eigendecomposition in a background thread (forced on at small n here).

What must hold: the decomposition of the C of generation g is adopted at generation g + I whatever
the thread's timing, save/load and pickling while one is pending resume exactly, and no thread or
BLAS thread limit outlives the strategy.
"""

import gc
import math
import multiprocessing as mp
import pickle
import threading
import time
import warnings

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from conftest import assert_same_training, sphere

import sb3_es.strategies.cma as cma_module
from sb3_es.common.decomposition_thread import THREADS
from sb3_es.strategies import CMAStrategy, RestartStrategy

N, LAMBDA = 200, 8  # lazy interval 5; 10 in background mode (BACKGROUND_INTERVAL_FACTOR 2)


def step(es):
    x = es.ask()
    es.tell(x, sphere(x - 1))
    return x


def eigh_threads():
    return [t for t in threading.enumerate() if t.name == "sb3-es-cma-eigh"]


def blas_threads():
    return sorted(info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas")


@pytest.fixture
def background(monkeypatch):
    monkeypatch.setattr(cma_module, "BACKGROUND_MIN_N", 1)
    yield
    gc.collect()
    assert not eigh_threads()


def slow_down(monkeypatch):
    """The background eigendecomposition takes 0.2 s longer: adoption must wait for it, not skip it."""
    eigh = cma_module._eigh

    def slow(work, large):
        if threading.current_thread() is not threading.main_thread():
            time.sleep(0.2)
        return eigh(work, large)

    monkeypatch.setattr(cma_module, "_eigh", slow)


@pytest.fixture
def slow_thread(monkeypatch):
    slow_down(monkeypatch)


def trajectory(es, generations):
    b_changes, asks, b = [], [], es.B.copy()
    for _ in range(generations):
        asks.append(step(es))
        if not np.array_equal(es.B, b):
            b_changes.append(es.generation)
            b = es.B.copy()
    return asks, b_changes


def test_decomposition_is_adopted_one_interval_after_its_snapshot(background):
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=0, decomposition_executor=THREADS)
    interval = es.eigen_interval
    lazy = max(1, math.ceil(1 / (10 * N * (es.c_1 + es.c_mu))))  # the tutorial's interval, used below BACKGROUND_MIN_N
    assert es._background and lazy == 5 and interval == cma_module.BACKGROUND_INTERVAL_FACTOR * lazy == 10
    for _ in range(interval):
        step(es)
    snapshot = es.covariance  # C after generation I: the first decomposition is of this matrix
    assert es.decomposition_pending
    np.testing.assert_array_equal(es.B, np.eye(N))  # still the old B until generation 2 I
    _, changes = trajectory(es, 2 * interval)
    assert changes == [2 * interval, 3 * interval]
    # B, D adopted at 3 I decompose the C of generation 2 I; check the first one on a fresh run
    es2 = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=0, decomposition_executor=THREADS)
    for _ in range(2 * interval):
        step(es2)
    np.testing.assert_allclose(es2.B @ np.diag(es2.D**2) @ es2.B.T, snapshot, rtol=1e-10, atol=1e-14)
    es.close()
    es2.close()


def test_switch_generation_does_not_depend_on_thread_timing(background, monkeypatch):
    fast = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=3, decomposition_executor=THREADS)
    expected, changes = trajectory(fast, 4 * fast.eigen_interval)
    fast.close()
    slow_down(monkeypatch)
    slow = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=3, decomposition_executor=THREADS)
    got, slow_changes = trajectory(slow, 4 * slow.eigen_interval)
    assert slow_changes == changes
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)
    slow.close()


@pytest.mark.parametrize("how", ["state", "pickle"])
def test_save_load_while_pending_resumes_exactly(background, slow_thread, how):
    reference = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=7, decomposition_executor=THREADS)
    interval = reference.eigen_interval
    for _ in range(interval + 2):  # a decomposition started at I is pending (and its thread still running)
        step(reference)
    assert reference.decomposition_pending and eigh_threads()
    if how == "state":
        state = reference.get_state()
        assert state["pending_eigenvalues"].shape == (N,) and "_pending" not in state
        resumed = CMAStrategy(N, 1.0, population_size=LAMBDA, seed=99, decomposition_executor=THREADS)
        resumed.set_state(state)
    else:
        resumed = pickle.loads(pickle.dumps(reference))
    assert resumed.decomposition_pending
    expected, expected_changes = trajectory(reference, 3 * interval)
    got, changes = trajectory(resumed, 3 * interval)
    assert changes == expected_changes == [2 * interval, 3 * interval, 4 * interval]
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(resumed.C, reference.C)
    np.testing.assert_array_equal(resumed.B, reference.B)
    assert resumed.sigma == reference.sigma
    reference.close()
    resumed.close()


def test_no_thread_or_blas_limit_outlives_the_strategy(background, slow_thread):
    before = blas_threads()
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=0, decomposition_executor=THREADS)
    for _ in range(es.eigen_interval):
        step(es)
    assert eigh_threads() and blas_threads() == [1] * len(before)  # one BLAS thread while pending
    es.close()
    assert not eigh_threads() and es.decomposition_pending  # joined, result kept for its generation
    for _ in range(es.eigen_interval):
        step(es)  # adopts it and starts the next one
    assert eigh_threads()
    del es
    gc.collect()
    assert not eigh_threads()
    assert blas_threads() == before


def test_degeneracy_reset_drops_the_pending_decomposition(background, slow_thread):
    before = blas_threads()
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=0, decomposition_executor=THREADS)
    for _ in range(es.eigen_interval):
        step(es)
    assert es.decomposition_pending
    es.C[3, 3] = np.inf
    with pytest.warns(RuntimeWarning, match="degenerate"):
        step(es)
    assert es.n_resets == 1 and not es.decomposition_pending and not eigh_threads()
    assert blas_threads() == before
    np.testing.assert_array_equal(es.covariance, np.eye(N))


def _continue_in_child(es, generations, conn):
    conn.send([step(es) for _ in range(generations)])
    conn.close()


def test_fork_while_a_decomposition_runs(background, slow_thread):
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=5, decomposition_executor=THREADS)
    for _ in range(es.eigen_interval + 1):
        step(es)
    assert eigh_threads()
    ctx = mp.get_context("fork")
    parent_end, child_end = ctx.Pipe(duplex=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # "fork() with threads": the thread is joined first
        child = ctx.Process(target=_continue_in_child, args=(es, 2 * es.eigen_interval, child_end))
        child.start()
    child_end.close()
    got = parent_end.recv()
    child.join(timeout=30)
    assert child.exitcode == 0
    for a, b in zip(got, [step(es) for _ in range(2 * es.eigen_interval)], strict=True):
        np.testing.assert_array_equal(a, b)
    es.close()


def test_large_n_background_path(monkeypatch, background):
    """LAPACK syevr on the lower triangle in the thread, the old B's buffer reused for the snapshot."""
    monkeypatch.setattr(cma_module, "SMALL_N", 0)
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=1, decomposition_executor=THREADS)
    interval = es.eigen_interval
    for _ in range(interval):
        step(es)
    snapshot = es.covariance
    for _ in range(interval):
        step(es)
    assert es.B.flags.f_contiguous and np.all(np.triu(es.C, 1) == 0)
    np.testing.assert_allclose(es.B @ np.diag(es.D**2) @ es.B.T, snapshot, rtol=1e-10, atol=1e-14)
    es.close()


def test_cmaes_model_save_load_while_pending_resumes_exactly(background, tmp_path):
    """CMAES.learn(N), save (a decomposition pending), load, learn(M) == learn(N), learn(M)."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_es import CMAES

    def model():
        return CMAES("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=2), population_size=5, seed=3)

    reference = model()
    reference.learn(3000)
    reference.learn(3000, reset_num_timesteps=False)

    first = model()
    first.learn(3000)
    assert first.strategy._background and first.strategy.decomposition_pending
    first.save(tmp_path / "model.zip")
    resumed = CMAES.load(tmp_path / "model.zip", env=make_vec_env("Pendulum-v1", n_envs=2))
    assert resumed.strategy.decomposition_pending
    resumed.learn(3000, reset_num_timesteps=False)

    assert_same_training(resumed, reference)
    np.testing.assert_array_equal(resumed.strategy.B, reference.strategy.B)
    for m in (reference, first, resumed):
        m.strategy.close()


def test_cmaes_background_mode_gives_the_same_training_on_one_and_two_workers(background):
    """Decompositions pending across generations: 2 worker processes train exactly as the in-process path."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_es import CMAES

    models = []
    for n_workers in (1, 2):
        model = CMAES("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=2), population_size=5, seed=3, n_workers=n_workers)
        model.learn(10_000)
        assert model.strategy._background and model.strategy.generation >= 3 * model.strategy.eigen_interval
        models.append(model)
    assert_same_training(models[1], models[0])
    np.testing.assert_array_equal(models[1].strategy.B, models[0].strategy.B)
    for m in models:
        m.strategy.close()


def test_caller_keeps_running_python_while_the_decomposition_runs(background):
    """The thread's LAPACK call releases the GIL (scipy's wrappers do not: the evaluation would stop)."""
    es = CMAStrategy(1500, 0.5, population_size=LAMBDA, seed=0, decomposition_executor=THREADS)
    es.eigen_interval = 1
    start = time.perf_counter()
    step(es)  # starts the decomposition
    pending = es._pending
    assert pending is not None
    ticks = [start]
    while pending.thread is not None and pending.thread.is_alive():
        for _ in range(1000):
            pass
        ticks.append(time.perf_counter())
    ticks.append(time.perf_counter())
    total, longest_stall = ticks[-1] - start, float(np.max(np.diff(ticks)))
    # with the GIL held by the thread, the loop would stall once for the whole decomposition
    assert longest_stall < 0.5 * total, f"stalled {longest_stall:.2f} s of {total:.2f} s"
    es.close()


def test_a_restart_joins_the_finished_runs_decomposition_before_building_the_next_run(background, monkeypatch):
    """issue "trust, second round", item 2: the next run's C and B were allocated while the finished run's
    decomposition still ran (nine n x n float64 at once, above the seven the memory check estimates); now that
    decomposition is joined first. The memory check runs for the first run only (n does not change)."""
    eigh = cma_module._eigh

    def slow(work, large):  # the decomposition outlasts the generations up to the restart
        if threading.current_thread() is not threading.main_thread():
            time.sleep(1.0)
        return eigh(work, large)

    monkeypatch.setattr(cma_module, "_eigh", slow)
    built = []

    class Recording(CMAStrategy):
        def __init__(self, *args, **kwargs):
            built.append((kwargs.get("check_memory", True), len(eigh_threads())))
            super().__init__(*args, **kwargs)

    es = RestartStrategy(
        Recording, N, 0.5, population_size=LAMBDA, seed=0, stagnation_generations=13,
        strategy_options={"decomposition_executor": THREADS},
    )
    interval = es.inner.eigen_interval
    while es.restarts == 0:
        x = es.ask()
        es.tell(x, np.full(len(x), float(es.generation)) + np.arange(len(x)))  # never improves: stagnation
        if es.restarts == 0 and es.generation > interval:
            assert eigh_threads()  # the finished run's decomposition runs until the restart (slowed down)
    assert es.runs[0]["stop"] == "stagnation" and interval < es.runs[0]["generations"] < 2 * interval
    assert built == [(True, 0), (False, 0)]
    es.inner.close()


def test_the_executor_changes_where_decompositions_run_not_the_schedule(background):
    # the default executor decomposes at once in the caller; the thread executor meanwhile: same generations, and
    # the same samples given the same BLAS thread count (the thread executor runs BLAS with one thread while a
    # decomposition is pending; other thread counts change the last bits, which grow over generations)
    synchronous = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=4)
    assert synchronous.decomposition_executor is cma_module.SYNCHRONOUS
    with threadpool_limits(limits=1, user_api="blas"):
        asks_s, changes_s = trajectory(synchronous, 4 * synchronous.eigen_interval)
    assert synchronous.decomposition_pending and not eigh_threads()  # pending (done), no thread started
    threaded = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=4, decomposition_executor=THREADS)
    asks_t, changes_t = trajectory(threaded, 4 * threaded.eigen_interval)
    assert changes_s == changes_t and len(changes_t) >= 2
    np.testing.assert_array_equal(np.array(asks_s), np.array(asks_t))
    threaded.close()


def test_pickling_keeps_the_executor_and_bad_executors_are_refused(background):
    es = CMAStrategy(N, 0.5, population_size=LAMBDA, seed=2, decomposition_executor=THREADS)
    for _ in range(es.eigen_interval + 1):
        step(es)
    copy = pickle.loads(pickle.dumps(es))
    assert copy.decomposition_executor is THREADS and copy.decomposition_pending
    assert "decomposition_executor" not in es.get_state()  # no part of the saved state
    assert pickle.loads(pickle.dumps(CMAStrategy(4, 0.5))).decomposition_executor is cma_module.SYNCHRONOUS
    with pytest.raises(TypeError, match="decomposition_executor must be a DecompositionExecutor"):
        CMAStrategy(4, 0.5, decomposition_executor="threads")
    es.close()
    copy.close()


def test_the_numpy_strategies_hold_no_process_concerns():
    # issue "read like SB3", item 3: threads' BLAS limits and fork hooks live in sb3_es/common
    from pathlib import Path

    sources = (Path(cma_module.__file__).parent).glob("*.py")
    for path in sources:
        text = path.read_text()
        for concern in ("register_at_fork", "threadpoolctl", "threadpool_limits", "import threading"):
            assert concern not in text, (path.name, concern)
