"""CMAStrategy's ``update_rule``: "canonical" (Hansen's tutorial, the default) and "paper" (the covariance update of
the code of arXiv:2402.06912), their constants, the saved state, and CMAES's handling of the option."""

import inspect
import math
import warnings

import numpy as np
import pytest
from conftest import assert_same_training, normalized_env, sphere

from sb3_es import CMAES
from sb3_es.strategies import UPDATE_RULES, CMAStrategy, RestartStrategy
from sb3_es.strategies.cma import BACKGROUND_INTERVAL_FACTOR, BACKGROUND_MIN_N

N, LAMBDA = 102, 18  # HalfCheetah-v4's linear policy and the paper's lambda (17, rounded up to even)


def test_update_rule_constants():
    canonical, paper = (CMAStrategy(N, 0.05, population_size=LAMBDA, seed=0, update_rule=r) for r in UPDATE_RULES)
    mu_eff = canonical.mu_eff
    denominator = (N + 2) ** 2 + mu_eff  # alpha_mu mu_eff / 2 with alpha_mu = 2
    assert canonical.c_mu == pytest.approx(2 * (0.25 + mu_eff + 1 / mu_eff - 2) / denominator, rel=1e-15)
    assert paper.c_mu == pytest.approx(2 * (mu_eff + 1 / mu_eff - 2) / denominator, rel=1e-15)
    assert paper.c_mu < canonical.c_mu and paper.c_1 == canonical.c_1 and paper.c_c == canonical.c_c
    assert canonical.eigen_interval == math.ceil(1 / (10 * N * (canonical.c_1 + canonical.c_mu))) == 2
    assert paper.eigen_interval == 1  # B, D from every generation's C
    assert CMAStrategy(N, 0.05).update_rule == "canonical"


def test_paper_rule_keeps_the_lazy_schedule_in_background_mode():
    n = BACKGROUND_MIN_N
    paper = CMAStrategy(n, 0.05, population_size=8, check_memory=False, update_rule="paper")
    lazy = math.ceil(1 / (10 * n * (paper.c_1 + paper.c_mu)))  # every generation would wait for an O(n^3) eigh
    assert paper.eigen_interval == BACKGROUND_INTERVAL_FACTOR * lazy > 1


@pytest.mark.parametrize("h_sigma", [True, False])
def test_decay_of_c_adds_or_subtracts_the_h_sigma_term(h_sigma, monkeypatch):
    decays = {}
    for rule in UPDATE_RULES:
        es = CMAStrategy(6, 0.5, population_size=8, seed=1, update_rule=rule)
        record = lambda decay, vectors, coefficients, r=rule: decays.__setitem__(r, decay)  # noqa: E731
        monkeypatch.setattr(es, "_update_covariance", record)
        y = np.random.default_rng(0).standard_normal((es.mu, 6))
        es._adapt_shape(y, es.weights @ y, h_sigma)
        delta = 0.0 if h_sigma else es.c_c * (2 - es.c_c)
        sign = 1 if rule == "canonical" else -1
        assert decays[rule] == 1 + sign * es.c_1 * delta - es.c_1 - es.c_mu


def test_bad_update_rule_is_refused():
    with pytest.raises(ValueError, match=r"update_rule must be one of \('canonical', 'paper'\), got 'Paper'"):
        CMAStrategy(4, 0.5, update_rule="Paper")
    with pytest.raises(ValueError, match=r"update_rule must be one of \('canonical', 'paper'\), got None"):
        CMAES("LinearPolicy", "no-such-env-is-built-v0", update_rule=None)  # refused before the env is made


def test_update_rule_is_in_the_state_and_passed_to_every_restart():
    es = CMAStrategy(5, 0.5, seed=0, update_rule="paper")
    for _ in range(10):
        x = es.ask()
        es.tell(x, sphere(x))
    state = es.get_state()
    assert state["update_rule"] == "paper"
    restored = CMAStrategy(5, 0.5)  # canonical, overwritten by the state
    restored.set_state(state)
    assert restored.update_rule == "paper" and restored.c_mu == es.c_mu and restored.eigen_interval == 1
    np.testing.assert_array_equal(restored.ask(), es.ask())
    restarting = RestartStrategy(CMAStrategy, 3, 0.5, seed=0, regime="ipop", stagnation_generations=2,
                                 strategy_options={"update_rule": "paper"})  # fmt: skip
    while restarting.restarts < 2:
        x = restarting.ask()
        restarting.tell(x, sphere(x))
    assert restarting.inner.update_rule == "paper" and restarting.population_size > restarting.base_population_size


def test_cmaes_paper_rule_resumes_exactly_and_load_checks_the_rule(tmp_path):
    kwargs = dict(population_size=4, seed=0, update_rule="paper")
    reference = CMAES("LinearPolicy", normalized_env(), **kwargs)
    reference.learn(1200)
    assert reference.strategy.update_rule == "paper" and reference.strategy.eigen_interval == 1
    reference.save(tmp_path / "m")
    reference.get_vec_normalize_env().save(str(tmp_path / "vn.pkl"))
    reference.learn(1200, reset_num_timesteps=False)
    env = normalized_env()
    env.obs_rms = reference.get_vec_normalize_env().__class__.load(str(tmp_path / "vn.pkl"), normalized_env().venv).obs_rms
    resumed = CMAES.load(tmp_path / "m", env=env)
    assert resumed.update_rule == "paper"
    resumed.learn(1200, reset_num_timesteps=False)
    assert_same_training(resumed, reference)
    with pytest.raises(ValueError, match=r"update_rule='canonical' disagrees with the saved strategy's 'paper'"):
        CMAES.load(tmp_path / "m", update_rule="canonical")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        assert CMAES("LinearPolicy", "CartPole-v1").update_rule == "canonical"  # the default stays canonical
    assert inspect.signature(CMAES.__init__).parameters["update_rule"].default == "canonical"
