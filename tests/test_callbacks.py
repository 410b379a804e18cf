"""ScheduledEvalCallback: evaluations at timesteps, best-candidate tests on the same episodes, VecNormalize."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_es import CSAES, SepCMAES
from sb3_es.common.callbacks import EVALUATIONS_FILE, ResumeTimestepsCallback, ScheduledEvalCallback, geometric_schedule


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
    # the best candidate is tested under the statistics of its own generation, the mean policy under the current ones
    policy, candidate_rms = model.best_candidate_policy()
    eval_env.obs_rms = candidate_rms
    eval_env.seed(7 + 1000 * (len(timesteps) - 1))
    returns, _ = evaluate_policy(policy, eval_env, n_eval_episodes=3, return_episode_rewards=True)
    np.testing.assert_allclose(returns, data["candidate_results"][-1])
    eval_env.obs_rms = env.obs_rms.copy()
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


def test_a_reloaded_model_continues_its_count_and_drops_the_evaluations_made_after_its_save(tmp_path):
    """rl-zoo3's -i: load, then learn(n) with reset_num_timesteps=True. ResumeTimestepsCallback restores the count, so
    the run stops at the same total and ScheduledEvalCallback drops rows made after the save (a later, lost part of
    the run) and makes them again: the file equals an uninterrupted run's."""
    points = [500, 1000, 1500, 2000]

    def callback(folder):
        return ScheduledEvalCallback(points, log_path=str(folder), n_eval_episodes=2)

    reference = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    reference.learn(2000, callback=callback(tmp_path / "reference"))
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(1000, callback=callback(tmp_path / "run"))
    model.save(tmp_path / "model")
    saved_at = model.num_timesteps
    model.learn(1000, callback=callback(tmp_path / "run"), reset_num_timesteps=False)  # rows past the save, then lost
    assert len(np.load(tmp_path / "run" / EVALUATIONS_FILE)["timesteps"]) == 4
    model = CSAES.load(tmp_path / "model", env=model.get_env())
    model.learn(2000, callback=[ResumeTimestepsCallback(saved_at), callback(tmp_path / "run")])
    assert model.num_timesteps == reference.num_timesteps
    ours, theirs = np.load(tmp_path / "run" / EVALUATIONS_FILE), np.load(tmp_path / "reference" / EVALUATIONS_FILE)
    for key in ("timesteps", "results", "candidate_results"):
        assert np.array_equal(ours[key], theirs[key]), key
    with pytest.raises(ValueError, match="num_timesteps must be an int >= 0, got -1"):
        ResumeTimestepsCallback(-1)


def test_a_write_that_fails_half_way_keeps_the_previous_results_file(tmp_path, monkeypatch):
    """The results file is replaced in one step: a write cut off (disk full, a kill) leaves the last complete file,
    which a checkpoint copies and a resumed run reads (it was written in place, and a reader could see half a file)."""
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    callback = ScheduledEvalCallback([500, 10_000], log_path=str(tmp_path), n_eval_episodes=2)
    model.learn(500, callback=callback)

    def savez_cut_off(file, **arrays):
        if hasattr(file, "write"):
            file.write(b"PK half an archive")
        else:
            with open(file, "wb") as f:
                f.write(b"PK half an archive")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", savez_cut_off)
    with pytest.raises(OSError, match="No space left"):
        callback.evaluate()
    monkeypatch.undo()
    assert len(np.load(tmp_path / EVALUATIONS_FILE)["timesteps"]) == 1


class _GenerationStatistics(BaseCallback):
    """Records, at the start of every generation, the observation statistics and the best fitness so far."""

    def __init__(self):
        super().__init__()
        self.records = []

    def _on_rollout_start(self) -> None:
        rms = self.model.get_vec_normalize_env().obs_rms
        self.records.append((rms.mean.copy(), rms.var.copy(), rms.count, self.model.best_fitness))

    def _on_step(self) -> bool:
        return True


def test_best_candidate_keeps_the_statistics_of_its_generation(tmp_path):
    """Issue 9 item 9: the best candidate's fitness was measured with the statistics frozen at its generation's
    start, so those are kept with it (and saved), not the ones of the end of training."""
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0), norm_reward=False)
    model = SepCMAES("LinearPolicy", env, population_size=4, seed=3)
    recorder = _GenerationStatistics()
    model.learn(6000, callback=recorder)
    recorder._on_rollout_start()  # the statistics after the last generation
    best = [r[3] for r in recorder.records]
    found = best.index(model.best_fitness) - 1  # the generation whose end set the final best fitness
    assert 0 <= found < len(best) - 2  # not in the last generation: the statistics have moved on since
    mean, var, count, _ = recorder.records[found]
    rms = model.best_candidate_obs_rms
    np.testing.assert_array_equal(rms.mean, mean)
    np.testing.assert_array_equal(rms.var, var)
    assert rms.count == count < env.obs_rms.count
    assert not np.allclose(rms.mean, env.obs_rms.mean)

    policy, copy_rms = model.best_candidate_policy()
    np.testing.assert_allclose(policy.get_flat_parameters(), model.best_candidate, rtol=1e-6)  # float32 torch weights
    assert copy_rms is not rms and copy_rms.count == rms.count

    model.save(tmp_path / "model")
    loaded = SepCMAES.load(tmp_path / "model")
    np.testing.assert_array_equal(loaded.best_candidate_obs_rms.mean, mean)
    np.testing.assert_array_equal(loaded.best_candidate_obs_rms.var, var)
    assert loaded.best_candidate_obs_rms.count == count


def test_best_candidate_policy_before_training_is_a_clear_error():
    with pytest.raises(ValueError, match="no best candidate yet"):
        CSAES("LinearPolicy", "CartPole-v1").best_candidate_policy()


def test_without_normalization_the_best_candidate_has_no_statistics():
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(500)
    assert model.best_candidate is not None and model.best_candidate_obs_rms is None
    assert model.best_candidate_policy()[1] is None


def test_eval_env_gets_the_training_envs_wrappers():
    """VecFrameStack(VecNormalize(...)) (rl-zoo3's order): the eval env stacks too, with the training statistics."""
    from stable_baselines3.common.vec_env import VecFrameStack

    env = VecFrameStack(VecNormalize(make_vec_env("Pendulum-v1", n_envs=2), norm_reward=False), n_stack=2)
    model = CSAES("LinearPolicy", env, population_size=4, seed=0)
    callback = ScheduledEvalCallback([400], n_eval_episodes=2, n_eval_envs=1)
    model.learn(800, callback=callback)
    assert len(callback.results) == 1 and len(callback.candidate_results) == 1
    callback.evaluate()
    assert isinstance(callback.eval_env, VecFrameStack) and isinstance(callback.eval_env.venv, VecNormalize)
    np.testing.assert_array_equal(callback.eval_env.venv.obs_rms.mean, env.venv.obs_rms.mean)


def test_training_clock_excludes_evaluation_time_and_continues_after_a_resume(tmp_path):
    """Each evaluation row has the wall-clock seconds of training so far: an evaluation env that sleeps 0.05 s a step
    (CartPole episodes of ~10 steps at least, 2 episodes per policy) adds nothing to it; a continued run goes on
    from the last kept row's clock. The slow episodes end after 20 steps: a policy that balances would otherwise make
    each evaluation take minutes (6 min for this test on the oldest supported versions, whose trajectory differs)."""
    import time as time_module

    pause = 0.05

    class Slow(gym.Wrapper):
        def step(self, action):
            time_module.sleep(pause)
            return self.env.step(action)

    points = [500, 1000, 1500]
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    callback = ScheduledEvalCallback(points, log_path=str(tmp_path), n_eval_episodes=2, n_eval_envs=1,
                                     env_factory=lambda: Slow(gym.make("CartPole-v1", max_episode_steps=20)))  # fmt: skip
    started = time_module.perf_counter()
    model.learn(1000, callback=callback)
    elapsed = time_module.perf_counter() - started
    data = np.load(tmp_path / EVALUATIONS_FILE)
    clock = data["train_seconds"]
    assert len(clock) == 2 and np.all(np.diff(clock) >= 0) and clock[0] >= 0
    evaluation = 2 * 2 * 10 * pause  # at least this long per evaluation (mean policy and best candidate, 2 episodes each)
    assert elapsed - clock[-1] >= 2 * evaluation - 1e-6  # both evaluations left out of the training time
    assert clock[-1] < elapsed - 2 * evaluation + 1.0
    assert len(data["load"]) == 2 and np.all(np.isfinite(data["load"]))
    model.save(tmp_path / "model")
    model = CSAES.load(tmp_path / "model", env=model.get_env())
    model.learn(500, callback=ScheduledEvalCallback(points, log_path=str(tmp_path), n_eval_episodes=2),
                reset_num_timesteps=False)  # fmt: skip
    resumed = np.load(tmp_path / EVALUATIONS_FILE)["train_seconds"]
    assert resumed[:2].tolist() == clock.tolist() and len(resumed) == 3 and resumed[2] >= clock[1]
