"""``reevaluate_best_after``: the best candidate measured again when it has been unchanged for a while (the paper's
code: after 5 generations), its new fitness kept in place of the old; the same on workers and after a resume."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from conftest import assert_same_training, normalized_env

from sb3_es import CMAES, CSAES, SepCMAES


class _NoiseEnv(gym.Env):
    """One-step episodes whose reward is Gaussian noise from the reset seed: every candidate is equally good, so the
    best training fitness of a run is the luckiest draw."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), float(self.np_random.normal()), True, False, {}


class _BestFitness(BaseCallback):
    """``best_fitness`` at the start of every generation after the first (what the previous one left)."""

    def __init__(self):
        super().__init__()
        self.values = []

    def _on_rollout_start(self) -> None:
        if self.model.best_candidate is not None:
            self.values.append(self.model.best_fitness)

    def _on_step(self) -> bool:
        return True


def _noise_model(reevaluate_best_after, n_workers=1):
    return CSAES("LinearPolicy", make_vec_env(_NoiseEnv, n_envs=2), population_size=4, seed=0, n_workers=n_workers,
                 reevaluate_best_after=reevaluate_best_after, max_episode_steps=1)  # fmt: skip


def test_without_reevaluation_the_best_fitness_only_grows():
    model, record = _noise_model(None), _BestFitness()
    model.learn(40, callback=record)
    assert model.num_timesteps == 40  # 10 generations of 4 one-step episodes
    assert np.all(np.diff(record.values) >= 0) and model.n_best_reevaluations == 0


def test_reevaluation_replaces_a_lucky_best_fitness_and_its_steps_count():
    model, record = _noise_model(0), _BestFitness()
    model.learn(49, callback=record)
    # generation 1: 4 candidates; every later one re-evaluates the best (unchanged for > 0 generations) as a 5th row
    assert model.num_timesteps == 4 + 5 * 9 and model.n_best_reevaluations == 9
    assert len(model._last_fitness) == 4  # the re-evaluation is not one of the generation's candidates
    assert np.any(np.diff(record.values) < 0)  # a lucky draw gave way to its re-measurement


def test_the_best_is_reevaluated_after_k_unchanged_generations():
    model = CSAES("LinearPolicy", make_vec_env(_NoiseEnv, n_envs=1), population_size=4, seed=0, reevaluate_best_after=2,
                  max_episode_steps=1)  # fmt: skip
    weights = np.zeros((4, model.policy.n_params))
    model._update_best_candidate(weights, np.array([1.0, 0.0, 0.0, 0.0]), None)
    assert model.best_fitness == 1.0 and not model._best_reevaluation_due()
    model._update_best_candidate(weights, np.zeros(4), None)
    assert not model._best_reevaluation_due()
    model._update_best_candidate(weights, np.zeros(4), None)
    assert model._best_reevaluation_due()  # unchanged for 2 generations: the next one re-evaluates it
    model._update_best_candidate(weights, np.full(4, -1.0), None, reevaluated=0.5)
    assert model.best_fitness == 0.5 and not model._best_reevaluation_due()  # the new measurement replaces the old
    model._update_best_candidate(weights, np.full(4, -1.0), None)
    model._update_best_candidate(weights, np.full(4, -1.0), None)
    model._update_best_candidate(weights, np.array([-1.0, 0.7, -1.0, -1.0]), None, reevaluated=-2.0)
    assert model.best_fitness == 0.7 and model.n_best_reevaluations == 2  # a candidate beats the re-measured best
    model._update_best_candidate(weights, np.full(4, np.nan), None, reevaluated=float("nan"))
    assert model.best_fitness == -np.inf  # a non-finite re-measurement: any finite candidate replaces it
    model._update_best_candidate(weights, np.full(4, -1.0), None)
    assert model.best_fitness == -1.0


@pytest.mark.parametrize("n_workers", [1, 2])
def test_reevaluation_changes_which_candidate_is_best_but_not_the_search(n_workers):
    # Pendulum: 200-step episodes, 5 candidates; with k = 0 generations 2-5 have a 6th row: 5 generations either way
    plain = CSAES("LinearPolicy", normalized_env(), population_size=5, seed=4, n_workers=n_workers)
    plain.learn(5 * 1000)
    reevaluating = CSAES("LinearPolicy", normalized_env(), population_size=5, seed=4, n_workers=n_workers,
                         reevaluate_best_after=0)  # fmt: skip
    reevaluating.learn(1000 + 4 * 1200)
    assert reevaluating.strategy.generation == plain.strategy.generation == 5
    assert reevaluating.n_best_reevaluations == 4 and reevaluating.num_timesteps == plain.num_timesteps + 4 * 200
    np.testing.assert_array_equal(reevaluating.strategy.mean, plain.strategy.mean)
    assert reevaluating.strategy.sigma == plain.strategy.sigma
    statistics, plain_statistics = reevaluating.get_env().obs_rms, plain.get_env().obs_rms
    np.testing.assert_array_equal(statistics.mean, plain_statistics.mean)
    np.testing.assert_array_equal(statistics.var, plain_statistics.var)
    assert statistics.count == plain_statistics.count
    np.testing.assert_array_equal(reevaluating._last_fitness, plain._last_fitness)


@pytest.mark.parametrize("algo", [CSAES, SepCMAES, CMAES])
def test_reevaluation_gives_the_same_training_on_one_and_two_workers(algo):
    models = []
    for n_workers in (1, 2):  # CSA-ES and sep-CMA-ES send sampling plans to the workers, but not for the extra row
        model = algo("LinearPolicy", normalized_env(n_envs=3), population_size=6, seed=11, n_workers=n_workers,
                     reevaluate_best_after=1)  # fmt: skip
        model.learn(8000)
        models.append(model)
    assert models[0].n_best_reevaluations > 0
    assert_same_training(models[1], models[0])
    assert models[1].best_fitness == models[0].best_fitness
    assert models[1].n_best_reevaluations == models[0].n_best_reevaluations


def test_reevaluation_resumes_exactly_after_save_load(tmp_path):
    reference = SepCMAES("LinearPolicy", normalized_env(), population_size=5, seed=3, reevaluate_best_after=1)
    reference.learn(8000)
    reference.learn(8000, reset_num_timesteps=False)

    first = SepCMAES("LinearPolicy", normalized_env(), population_size=5, seed=3, reevaluate_best_after=1)
    first.learn(8000)
    first.save(tmp_path / "model.zip")
    first.get_env().save(str(tmp_path / "vecnormalize.pkl"))
    env = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), make_vec_env("Pendulum-v1", n_envs=2))
    resumed = SepCMAES.load(tmp_path / "model.zip", env=env)
    assert resumed.reevaluate_best_after == 1
    assert resumed._best_unchanged_generations == first._best_unchanged_generations
    resumed.learn(8000, reset_num_timesteps=False)

    assert reference.n_best_reevaluations > first.n_best_reevaluations > 0
    assert_same_training(resumed, reference)
    assert resumed.best_fitness == reference.best_fitness
    assert resumed.n_best_reevaluations == reference.n_best_reevaluations


@pytest.mark.parametrize("value", [-1, 2.5, "5", True])
def test_bad_reevaluate_best_after_is_refused_before_any_env_is_built(value):
    with pytest.raises(ValueError, match=r"reevaluate_best_after must be an int >= 0 or None, got"):
        CSAES("LinearPolicy", "NoSuchEnv-v0", reevaluate_best_after=value)
