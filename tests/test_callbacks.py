"""ScheduledEvalCallback: evaluations at timesteps, best-candidate tests on the same episodes, VecNormalize."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_es import CSAES, SepCMAES
from sb3_es.common.callbacks import EVALUATIONS_FILE, ScheduledEvalCallback, geometric_schedule


def test_geometric_schedule():
    assert geometric_schedule(500_000, 20) == [1562, 3125, 6250, 12500, *range(25_000, 500_001, 25_000)]
    assert geometric_schedule(2000, 2, first=1000) == [1000, 2000]
    assert geometric_schedule(10, 20, first=1) == list(range(1, 11))  # rounding duplicates collapse
    with pytest.raises(ValueError, match="n_evaluations"):
        geometric_schedule(1000, 0)


@pytest.mark.parametrize("bad", [[], [5, 5], [10, 3], [0, 4]])
def test_rejects_bad_schedule(bad):
    with pytest.raises(ValueError, match="eval_timesteps must be strictly increasing"):
        ScheduledEvalCallback(bad)


def test_rejects_bad_episode_count():
    with pytest.raises(ValueError, match="n_eval_episodes must be an int >= 1, got 0"):
        ScheduledEvalCallback([10], n_eval_episodes=0)
    with pytest.raises(ValueError, match=r"n_eval_envs must be an int in \[1, n_eval_episodes=3\], got 4"):
        ScheduledEvalCallback([10], n_eval_episodes=3, n_eval_envs=4)


def test_mean_policy_and_best_candidate_at_the_scheduled_timesteps(tmp_path):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=4, seed=0), norm_reward=False)
    model = CSAES("LinearPolicy", env, population_size=4, seed=0)
    callback = ScheduledEvalCallback([1, 1500, 1600, 3000], log_path=str(tmp_path), n_eval_episodes=3, seed=7)
    model.learn(3000, callback=callback)

    data = np.load(tmp_path / EVALUATIONS_FILE)
    timesteps = data["timesteps"]
    # one evaluation per passed point; several points passed within one step give one evaluation
    assert len(timesteps) == len(data["results"]) == len(data["candidate_results"]) >= 3
    assert timesteps[0] >= 1 and np.all(np.diff(timesteps) > 0) and timesteps[-1] >= 3000
    assert data["results"].shape[1] == data["candidate_results"].shape[1] == 3
    # the first evaluation comes before the first generation ends: no candidate yet
    assert np.isnan(data["candidate_results"][0]).all() and not np.isnan(data["candidate_results"][-1]).any()

    # an evaluation is reproducible: same policy, same (training) normalization, same episode seeds
    callback.evaluate()  # now, with the final statistics and candidate
    data = np.load(tmp_path / EVALUATIONS_FILE)
    timesteps = data["timesteps"]
    eval_env = VecNormalize(DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))] * 3), training=False, norm_reward=False)
    eval_env.obs_rms = env.obs_rms.copy()
    eval_env.seed(7 + 1000 * (len(timesteps) - 1))
    returns, _ = evaluate_policy(model.policy_from_weights(model.best_candidate), eval_env, n_eval_episodes=3,
                                 return_episode_rewards=True)  # fmt: skip
    np.testing.assert_allclose(returns, data["candidate_results"][-1])
    eval_env.seed(7 + 1000 * (len(timesteps) - 1))
    returns, _ = evaluate_policy(model, eval_env, n_eval_episodes=3, return_episode_rewards=True)
    np.testing.assert_allclose(returns, data["results"][-1])


def test_without_best_candidate_and_without_log_path():
    model = SepCMAES("LinearPolicy", "Pendulum-v1", population_size=4, seed=1)
    callback = ScheduledEvalCallback([400], n_eval_episodes=2, n_eval_envs=1, eval_best_candidate=False)
    model.learn(800, callback=callback)
    assert len(callback.results) == 1 and callback.candidate_results == []
    assert all(r < 0 for r in callback.results[0])  # Pendulum returns are negative


def test_evaluate_without_model_is_a_clear_error():
    with pytest.raises(RuntimeError, match=r"pass the callback to model.learn\(\) first"):
        ScheduledEvalCallback([10]).evaluate()


def test_continued_training_appends_to_the_recorded_evaluations(tmp_path):
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(1000, callback=ScheduledEvalCallback([500, 1000, 1500, 2000], log_path=str(tmp_path), n_eval_episodes=2))
    first = np.load(tmp_path / EVALUATIONS_FILE)["timesteps"]
    assert len(first) == 2 and first[-1] >= 1000
    model.save(tmp_path / "model")
    model = CSAES.load(tmp_path / "model", env=model.get_env())
    callback = ScheduledEvalCallback([500, 1000, 1500, 2000], log_path=str(tmp_path), n_eval_episodes=2)
    model.learn(1000, callback=callback, reset_num_timesteps=False)
    data = np.load(tmp_path / EVALUATIONS_FILE)
    assert data["timesteps"][:2].tolist() == first.tolist() and len(data["timesteps"]) == 4  # 1500, 2000 added
    assert data["results"].shape == data["candidate_results"].shape == (4, 2)
