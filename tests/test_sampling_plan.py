"""Sampling plans: ``ask_with_plan`` gives ``ask``'s candidates, and a plan's segments rebuild them bit for bit."""

import pickle

import numpy as np
import pytest

from sb3_es.strategies import CMAStrategy, CSAStrategy, RestartStrategy, SamplingPlan, SepCMAStrategy
from sb3_es.strategies.sampling import check_bounds, draw_in_segments

STARTS = [[0], [0, 1], [0, 3, 4, 9], list(range(13))]


def _same_state(a, b):
    """Bit generator states are equal (MT19937's holds an array)."""
    return pickle.dumps(a) == pickle.dumps(b)


def _generations(strategy, n_generations, seed=0):
    """Tell random fitness ``n_generations`` times (sigma, the mean and sep-CMA's C move away from their start)."""
    rng = np.random.default_rng(seed)
    for _ in range(n_generations):
        x = strategy.ask()
        strategy.tell(x, rng.standard_normal(strategy.population_size) + x[:, 0])


@pytest.mark.parametrize("bit_generator", ["PCG64", "MT19937", "Philox", "SFC64"])
@pytest.mark.parametrize("starts", STARTS)
def test_segments_draw_the_one_call_matrix(bit_generator, starts):
    rng = np.random.Generator(getattr(np.random, bit_generator)(3))
    state = rng.bit_generator.state
    reference, after = rng.standard_normal((13, 29)), rng.bit_generator.state
    rng.bit_generator.state = state
    z, states = draw_in_segments(rng, check_bounds(starts, 13), 29)
    assert z.tobytes() == reference.tobytes() and _same_state(rng.bit_generator.state, after)
    assert len(states) == len(starts) and _same_state(states[0], state)


@pytest.mark.parametrize("cls", [CSAStrategy, SepCMAStrategy])
@pytest.mark.parametrize("starts", STARTS)
def test_ask_with_plan_gives_ask_and_its_segments_rebuild_it(cls, starts):
    strategy = cls(41, 0.3, population_size=13, seed=5)
    _generations(strategy, 3)
    for _ in range(3):
        state = strategy.rng_state
        reference, after = strategy.ask(), strategy.rng_state
        strategy.rng_state = state
        candidates, plan = strategy.ask_with_plan(starts)
        assert candidates.tobytes() == reference.tobytes() and strategy.rng_state == after
        assert plan.bounds == (*starts, 13) and plan.n_segments == len(starts) and plan.population_size == 13
        for i, (a, b) in enumerate(zip(plan.bounds[:-1], plan.bounds[1:], strict=True)):
            shipped = pickle.loads(pickle.dumps(plan.segment(i)))  # what a worker gets
            assert shipped.candidates().tobytes() == reference[a:b].tobytes()
            assert plan.candidates(i).tobytes() == reference[a:b].tobytes()
        strategy.tell(candidates, candidates.sum(axis=1))
    if cls is SepCMAStrategy:
        assert not np.all(plan.std == 1.0)  # C moved away from I: the rebuild applies the diagonal
    else:
        assert plan.std is None


def test_plans_travel_in_o_n_whatever_lambda():
    sizes = []
    for lam in (16, 512):
        _, plan = SepCMAStrategy(6392, 0.01, population_size=lam, seed=0).ask_with_plan(range(0, lam, lam // 8))
        sizes.append(len(pickle.dumps(plan.segment(3))))
    assert sizes[0] == sizes[1] < 2 * 8 * 6392 + 1000  # mean and std, one generator state: lambda does not enter


def test_full_cma_has_no_plan_and_asks_as_ask():
    strategy = CMAStrategy(7, 0.5, population_size=6, seed=1)
    state = strategy.rng_state
    reference = strategy.ask()
    strategy.rng_state = state
    candidates, plan = strategy.ask_with_plan([0, 3])
    assert plan is None and not CMAStrategy.has_sampling_plan
    np.testing.assert_array_equal(candidates, reference)


def test_restart_strategy_plans_follow_the_current_run():
    strategy = RestartStrategy(CSAStrategy, 5, 0.5, population_size=6, seed=2, stagnation_generations=2)
    sizes = set()
    rng = np.random.default_rng(0)
    for _ in range(12):
        state = strategy.rng_state
        reference = strategy.ask()
        strategy.rng_state = state
        candidates, plan = strategy.ask_with_plan([0, strategy.population_size // 2])
        assert strategy.has_sampling_plan and candidates.tobytes() == reference.tobytes()
        assert plan.candidates(1).tobytes() == reference[plan.bounds[1] :].tobytes()
        sizes.add(strategy.population_size)
        strategy.tell(candidates, rng.standard_normal(len(candidates)) ** 2 + 1.0)
    assert len(sizes) > 1  # a restart changed lambda (IPOP), the plans followed
    assert not RestartStrategy(CMAStrategy, 5, 0.5, seed=0).has_sampling_plan


@pytest.mark.parametrize("starts", [[], [1], [0, 0], [0, 5, 3], [0, 13]])
def test_bad_segment_starts_are_refused(starts):
    with pytest.raises(ValueError, match="segment starts"):
        CSAStrategy(4, 0.1, population_size=13).ask_with_plan(starts)


def test_plan_checks_its_segments():
    with pytest.raises(ValueError, match="segment states"):
        SamplingPlan(np.zeros(3), 1.0, None, ({},), (0, 2, 4))
    _, plan = CSAStrategy(3, 0.1, population_size=4, seed=0).ask_with_plan([0, 2])
    with pytest.raises(IndexError):
        plan.candidates(2)
