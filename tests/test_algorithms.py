"""CSAES / SepCMAES / CMAES as SB3 algorithms: convergence, callbacks, logging, save/load, exact resume."""

import glob
import math
import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

from conftest import assert_same_training, normalized_env, read_progress

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.common.evaluation import RolloutResult, evaluate_candidates

ALGOS = [CSAES, SepCMAES, CMAES]


def _first_solved(algo, seed, tmp_path):
    """Paper setting for CartPole-v1 (sigma0 0.1, population 4, observation normalization):
    timesteps of the first EvalCallback evaluation (10 episodes) with mean >= 475, or None."""
    env = normalized_env("CartPole-v1", n_envs=1)
    model = algo("LinearPolicy", env, sigma0=0.1, population_size=4, seed=seed)
    eval_env = VecNormalize(make_vec_env("CartPole-v1", seed=1000 + seed), norm_reward=False, training=False)
    eval_cb = EvalCallback(
        eval_env,
        callback_on_new_best=StopTrainingOnRewardThreshold(reward_threshold=475),
        eval_freq=1000,
        n_eval_episodes=10,
        log_path=str(tmp_path / f"{algo.__name__}_{seed}"),
    )
    model.learn(20_000, callback=eval_cb)
    means = np.array(eval_cb.evaluations_results).mean(axis=1)
    timesteps = np.array(eval_cb.evaluations_timesteps)
    solved = (means >= 475) & (timesteps <= 20_000)
    return int(timesteps[np.argmax(solved)]) if solved.any() else None


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_cartpole_solved_within_20k_steps(algo, tmp_path):
    """The paper needs 2-3e3 steps in its best run. Over seeds 0-9 we measured 29 of 30 runs solved
    within 20k steps (CMAES seed 0 gets there at 26k): require 5 of the 6 seeds 0-5 for each ES."""
    first = [_first_solved(algo, seed, tmp_path) for seed in range(6)]
    assert sum(t is not None for t in first) >= 5, f"{algo.__name__}: first solved at {first}"


class CountingCallback(BaseCallback):
    def __init__(self):
        super().__init__()
        self.calls = 0
        self.rollouts = 0
        self.seen_timesteps = []

    def _on_step(self):
        self.calls += 1
        self.seen_timesteps.append(self.num_timesteps)
        assert "dones" in self.locals and "infos" in self.locals
        return True

    def _on_rollout_end(self):
        self.rollouts += 1


@pytest.mark.parametrize("n_envs", [1, 3])
def test_num_timesteps_and_on_step_per_vec_step(n_envs):
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = CSAES("LinearPolicy", env, population_size=6, seed=0, stats_window_size=10_000)
    cb = CountingCallback()
    model.learn(1500, callback=cb)
    assert model.num_timesteps >= 1500
    assert len(model.ep_info_buffer) == 6 * model.strategy.generation
    # as with PPO: num_timesteps grows by n_envs per on_step, but each generation's last callback step counts
    # only the environment steps it holds (slots idle at the end of the generation): the exact step count
    lengths = np.array([ep["l"] for ep in model.ep_info_buffer]).reshape(-1, 6)
    assert model.num_timesteps == int(lengths.sum())
    per_generation = [-(-int(gen.sum()) // n_envs) for gen in lengths]  # callback steps of each generation
    assert cb.calls == sum(per_generation)
    expected = []
    for gen, calls in zip(lengths, per_generation, strict=True):
        expected += [n_envs] * (calls - 1) + [int(gen.sum()) - (calls - 1) * n_envs]
    np.testing.assert_array_equal(np.diff([0, *cb.seen_timesteps]), expected)
    assert cb.rollouts == model.strategy.generation


def test_sb3_callbacks_and_progress_bar(tmp_path):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    eval_env = make_vec_env("CartPole-v1", seed=5)
    stop = StopTrainingOnRewardThreshold(reward_threshold=475, verbose=0)
    eval_cb = EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=250, n_eval_episodes=5, log_path=str(tmp_path))
    ckpt = CheckpointCallback(save_freq=500, save_path=str(tmp_path / "ckpt"), name_prefix="es")
    model = SepCMAES("LinearPolicy", env, population_size=4, seed=1)
    model.learn(200_000, callback=CallbackList([eval_cb, ckpt]), progress_bar=True)
    assert model.num_timesteps < 200_000, "StopTrainingOnRewardThreshold did not stop training"
    assert eval_cb.best_mean_reward >= 475
    checkpoints = sorted(glob.glob(str(tmp_path / "ckpt" / "es_*_steps.zip")))
    assert checkpoints
    loaded = SepCMAES.load(checkpoints[-1])
    assert loaded.strategy.generation <= model.strategy.generation


def test_logger_keys_and_tensorboard(tmp_path):
    model = CMAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0, tensorboard_log=str(tmp_path / "tb"))
    model.learn(600, log_interval=1, tb_log_name="cma")
    assert glob.glob(str(tmp_path / "tb" / "cma_1" / "events.out.tfevents.*"))
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(600, log_interval=1, reset_num_timesteps=False)
    keys = set(read_progress(tmp_path / "csv")[0])
    expected = {
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "train/sigma",
        "train/generation",
        "train/fitness_mean",
        "train/fitness_max",
        "train/fitness_std",
        "train/best_fitness",
        "time/fps",
    }
    assert expected <= keys


def test_predict_uses_mean_and_best_candidate_is_kept():
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=3, stats_window_size=10_000)
    model.learn(3000)
    np.testing.assert_allclose(model.policy.get_flat_parameters(), model.strategy.mean, rtol=1e-6)
    obs = np.array([0.01, 0.5, -0.02, -0.3], dtype=np.float32)
    action, _ = model.predict(obs, deterministic=True)
    expected = int(np.argmax(model.strategy.mean.reshape(2, 4) @ obs))
    assert action == expected
    assert model.best_candidate is not None and model.best_candidate.shape == (8,)
    assert not np.array_equal(model.best_candidate, model.strategy.mean)
    best = model.policy_from_weights(model.best_candidate)
    np.testing.assert_array_equal(best.get_flat_parameters(), model.best_candidate.astype(np.float32))
    np.testing.assert_allclose(model.policy.get_flat_parameters(), model.strategy.mean, rtol=1e-6)  # a copy: unchanged
    # SB3's evaluate_policy plays the best candidate's own actions, argmax(W obs), not the mean's
    returns, _ = evaluate_policy(best, make_vec_env("CartPole-v1", seed=0), n_eval_episodes=2, return_episode_rewards=True)
    env, played = gym.make("CartPole-v1"), []
    obs, _ = env.reset(seed=0)
    weights = model.best_candidate.reshape(2, 4)
    while len(played) < 2:
        steps, done = 0, False
        while not done:
            obs, _, terminated, truncated, _ = env.step(int(np.argmax(weights @ obs)))
            steps, done = steps + 1, terminated or truncated
        played.append(float(steps))
        obs, _ = env.reset()
    assert returns == played
    # one episode per candidate, no offset, the window holds them all: the best fitness is the best episode return
    assert len(model.ep_info_buffer) == model.strategy.generation * 4
    assert model.best_fitness == max(ep["r"] for ep in model.ep_info_buffer)


def test_alive_bonus_offset_changes_training_fitness_only():
    # CartPole pays +1 per step: with an offset of -1 every training fitness is exactly 0
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, alive_bonus_offset=-1.0, seed=0)
    model.learn(500)
    assert model.best_fitness == 0.0
    assert all(ep["r"] == ep["l"] > 0 for ep in model.ep_info_buffer)
    result = RolloutResult(np.array([[10.0, 20.0]]), np.array([[5, 8]]), None)
    np.testing.assert_allclose(result.fitness(-1.0), [(5 + 12) / 2])


def test_fitness_reward_clip_clips_training_fitness_only():
    # Pendulum pays -(theta^2 + 0.1 thdot^2 + 0.001 u^2) per step, up to -16.3: clipped to [-1, 1], a 200-step
    # episode's fitness is >= -200, while its true return (Monitor, ep_info_buffer) is not clipped
    model = CSAES("LinearPolicy", "Pendulum-v1", population_size=4, fitness_reward_clip=1.0, seed=0)
    model.learn(800)
    returns = [ep["r"] for ep in model.ep_info_buffer]
    assert model.strategy.generation == 1 and len(returns) == 4
    assert min(returns) < -200 <= model._last_fitness.min()
    unclipped = CSAES("LinearPolicy", "Pendulum-v1", population_size=4, seed=0)
    unclipped.learn(800)
    np.testing.assert_allclose(unclipped._last_fitness, returns)  # same seed: same episodes, fitness unclipped
    assert not np.allclose(model._last_fitness, unclipped._last_fitness)
    # clipped first, then the offset per step
    result = RolloutResult(np.array([[-300.0]]), np.array([[100]]), None, clipped_returns=np.array([[-60.0]]))
    np.testing.assert_allclose(result.fitness(-1.0), [-160.0])


def test_same_seed_same_result_different_seed_different():
    def run(seed):
        model = CMAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=5, seed=seed)
        model.learn(3000)
        return model.strategy.mean, model.num_timesteps

    (a, ta), (b, tb), (c, _) = run(4), run(4), run(5)
    np.testing.assert_array_equal(a, b)
    assert ta == tb
    assert not np.array_equal(a, c)


def test_rollouts_do_not_depend_on_earlier_calls_or_slots():
    """Each episode is seeded by its task: returns do not depend on history or on the number of slots."""
    candidates = np.random.default_rng(0).standard_normal((4, 8)) * 0.1
    seeds = np.arange(8).reshape(4, 2) + 100
    policy = CSAES("LinearPolicy", "CartPole-v1", population_size=4).policy
    results = []
    for n_envs in (1, 3, 8):
        env = make_vec_env("CartPole-v1", n_envs=n_envs)
        first = evaluate_candidates(env, policy, candidates, seeds)
        evaluate_candidates(env, policy, candidates[::-1], seeds[:, :1] + 7)
        again = evaluate_candidates(env, policy, candidates, seeds)
        np.testing.assert_array_equal(first.returns, again.returns)
        assert first.completed and first.returns.shape == (4, 2) and first.obs_moments is None
        results.append(first)
    for other in results[1:]:
        np.testing.assert_array_equal(other.returns, results[0].returns)
        np.testing.assert_array_equal(other.lengths, results[0].lengths)


def test_observation_moments_are_exact_and_slot_independent():
    candidates = np.random.default_rng(1).standard_normal((3, 3))
    seeds = np.array([[5], [6], [7]])
    policy = CSAES("LinearPolicy", "Pendulum-v1", population_size=3).policy
    moments = []
    for n_envs in (1, 2):
        env = normalized_env(n_envs=n_envs)
        before = env.obs_rms.count
        result = evaluate_candidates(env, policy, candidates, seeds)
        assert env.obs_rms.count == before and env.training  # frozen during the rollout, flag restored
        moments.append(result.obs_moments)
        np.testing.assert_array_equal(result.obs_moments[0], result.lengths.ravel())
    for a, b in zip(moments[0], moments[1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    # the moments of one task equal those computed from its raw observations
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=5)
    seen = [obs]
    for _ in range(199):
        action = np.tanh(candidates[0].reshape(1, 3) @ obs) * 2.0
        obs, *_ = env.step(action.astype(np.float32))
        seen.append(obs)
    seen = np.array(seen, dtype=np.float64)
    np.testing.assert_allclose(moments[0][1][0], seen.mean(axis=0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(moments[0][2][0], seen.var(axis=0), rtol=1e-3, atol=1e-6)


def test_unsupported_vec_env_wrapper():
    from stable_baselines3.common.vec_env import VecCheckNan

    with pytest.raises(ValueError, match=r"Unsupported VecEnv wrapper VecCheckNan.*supported: VecNormalize, VecFrameStack, "
                       r"VecTransposeImage, VecMonitor"):  # fmt: skip
        CSAES("LinearPolicy", VecCheckNan(make_vec_env("CartPole-v1")))


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_round_trip(algo, tmp_path):
    model = algo("LinearPolicy", "Pendulum-v1", population_size=6, seed=0)
    model.learn(2000)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model")  # no env: prediction only, as rl-zoo3's enjoy does
    assert loaded.get_env() is None
    np.testing.assert_array_equal(loaded.strategy.mean, model.strategy.mean)
    assert loaded.strategy.sigma == model.strategy.sigma
    assert loaded.strategy.generation == model.strategy.generation
    np.testing.assert_array_equal(loaded.strategy.ask(), model.strategy.ask())
    np.testing.assert_array_equal(loaded.best_candidate, model.best_candidate)
    obs = np.array([1.0, 0.0, 0.5], dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    assert loaded.sigma0 == model.sigma0 and loaded.population_size == 6


@pytest.mark.parametrize("algo", ALGOS)
def test_exact_resume_after_save_load(algo, tmp_path):
    """learn(N), save, load, learn(M) == learn(N), learn(M): parameters, sigma, RNG, VecNormalize stats."""
    reference = algo("LinearPolicy", normalized_env(), population_size=5, seed=3)
    reference.learn(1200)
    reference.learn(1200, reset_num_timesteps=False)

    first = algo("LinearPolicy", normalized_env(), population_size=5, seed=3)
    first.learn(1200)
    first.save(tmp_path / "model.zip")
    first.get_env().save(str(tmp_path / "vecnormalize.pkl"))
    env = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), make_vec_env("Pendulum-v1", n_envs=2))
    resumed = algo.load(tmp_path / "model.zip", env=env)
    resumed.learn(1200, reset_num_timesteps=False)

    assert_same_training(resumed, reference)


class _EpisodeLengths(BaseCallback):
    """Collects the length of every episode that ends (from the Monitor's info["episode"])."""

    def __init__(self, lengths: list):
        super().__init__()
        self.lengths = lengths

    def _on_step(self) -> bool:
        pairs = zip(self.locals["dones"], self.locals["infos"], strict=True)
        self.lengths += [info["episode"]["l"] for done, info in pairs if done]
        return True


def test_vecnormalize_statistics_update_during_rollouts():
    env = normalized_env()
    model = CSAES("LinearPolicy", env, population_size=4, seed=0)
    lengths = []
    model.learn(1000, callback=_EpisodeLengths(lengths))
    # exactly one observation per environment step of the candidate episodes (reset observation included, the
    # terminal one not), nothing else; num_timesteps is that step count too
    assert env.obs_rms.count == pytest.approx(sum(lengths) + 1e-4, abs=1e-9)
    assert model.num_timesteps == sum(lengths)
    env.training = False
    count = env.obs_rms.count
    evaluate_policy(model, env, n_eval_episodes=1)
    assert env.obs_rms.count == count


def test_mlp_policy_is_evolved_too():
    model = CMAES("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[4]), population_size=8, sigma0=0.5, seed=0)
    assert model.policy.n_params == 4 * 4 + 4 + 4 * 2 + 2
    model.learn(8000)
    assert np.linalg.norm(model.strategy.mean) > 0
    assert max(ep["r"] for ep in model.ep_info_buffer) > 100


def test_continuous_actions_stay_in_bounds():
    """Box actions are 2 tanh(W obs) on Pendulum, in both forward paths (not SB3's predict clipping)."""
    model = SepCMAES("LinearPolicy", "Pendulum-v1", sigma0=5.0, population_size=4, seed=0)
    model.learn(1000)
    obs = np.array([[1.0, 0.0, 8.0], [-1.0, 0.5, -8.0], [0.1, 0.0, 0.0]], dtype=np.float64)
    weights = np.stack([model.strategy.mean, 10 * model.strategy.mean, model.strategy.mean])
    pre = np.einsum("kn,kn->k", weights, obs)
    assert np.abs(pre).max() > 2.0  # unsquashed outputs would leave [-2, 2]
    batched = model.policy.batch_actions(model.policy.layer_views(weights), obs)
    np.testing.assert_allclose(batched, 2.0 * np.tanh(pre)[:, None], rtol=1e-12)
    model.policy.set_flat_parameters(weights[1])
    with th.no_grad():
        torch_actions = model.policy._predict(th.as_tensor(obs, dtype=th.float32)).numpy()
    expected = 2.0 * np.tanh(obs @ weights[1])[:, None]
    assert np.abs(obs @ weights[1]).max() > 2.0
    np.testing.assert_allclose(torch_actions, expected, rtol=1e-5, atol=1e-5)
    assert np.all(np.abs(batched) <= 2.0) and np.all(np.abs(torch_actions) <= 2.0)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(sigma0=0.0), ValueError, "sigma0"),
        (dict(sigma0=math.nan), ValueError, "sigma0"),
        (dict(population_size="big"), ValueError, "population_size.*'default', 'paper'"),
        (dict(population_size=1), ValueError, "population_size"),
        (dict(n_eval_episodes=0), ValueError, "n_eval_episodes"),
        (dict(alive_bonus_offset="x"), TypeError, "alive_bonus_offset"),
        (dict(fitness_reward_clip=0.0), ValueError, "fitness_reward_clip must be a finite float > 0 or None"),
        (dict(fitness_reward_clip="1"), TypeError, "fitness_reward_clip must be a float > 0 or None, got '1'"),
        (dict(clip_reward=-1.0), ValueError, "fitness_reward_clip must be a finite float > 0 or None"),  # former name
        (dict(policy_kwargs=dict(net_arch=[-1])), ValueError, "net_arch"),
    ],
)
def test_bad_hyperparameters(kwargs, error, match):
    with pytest.raises(error, match=match):
        CSAES("LinearPolicy", "CartPole-v1", **kwargs)


def test_unknown_policy_and_unsupported_env():
    with pytest.raises(ValueError, match="Policy"):
        CSAES("CnnPolicy", "CartPole-v1")
    with pytest.raises(ValueError, match=r"observation space.*supported"):
        CSAES("LinearPolicy", "FrozenLake-v1")


def test_load_with_mismatched_env(tmp_path):
    CSAES("LinearPolicy", "CartPole-v1", population_size=4).save(tmp_path / "m")
    with pytest.raises(ValueError, match=r"spaces do not match"):
        CSAES.load(tmp_path / "m", env=gym.make("Acrobot-v1"))
    with pytest.raises(ValueError, match=r"saved by CSAES, not CMAES: load it with CSAES\.load\(\)"):
        CMAES.load(tmp_path / "m")


# ---------------------------------------------------------------------------------------------- SB3 logging contract
class _SuccessIfLong(gym.Wrapper):
    """Adds info["is_success"] = (episode length > 20) at the end of every episode."""

    def reset(self, **kwargs):
        self._t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        if terminated or truncated:
            info["is_success"] = self._t > 20
        return obs, reward, terminated, truncated, info


def test_success_rate_is_logged_from_is_success(tmp_path):
    env = make_vec_env("CartPole-v1", n_envs=2, wrapper_class=_SuccessIfLong)
    model = CSAES("LinearPolicy", env, population_size=4, sigma0=0.5, seed=0, stats_window_size=10_000)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1500, log_interval=1)
    expected = [ep["l"] > 20 for ep in model.ep_info_buffer]
    assert list(model.ep_success_buffer) == expected and 0 < sum(expected) < len(expected)
    assert float(read_progress(tmp_path)[-1]["rollout/success_rate"]) == pytest.approx(np.mean(expected))


@pytest.mark.parametrize("algo", ALGOS)
def test_default_tensorboard_run_name_is_the_class_name(algo, tmp_path):
    model = algo("LinearPolicy", "CartPole-v1", population_size=4, seed=0, tensorboard_log=str(tmp_path))
    model.learn(1)
    model.learn(1)
    assert sorted(os.listdir(tmp_path)) == [f"{algo.__name__}_1", f"{algo.__name__}_2"]


@pytest.mark.parametrize("subproc", [False, True])
def test_logged_returns_are_the_monitors_and_fitness_is_the_wrapped_reward(subproc, tmp_path):
    """A reward wrapper outside Monitor (make_vec_env's wrapper_class): logs show the Monitor's episode, as
    PPO's; the ES still optimizes the reward it sees (half the return here). With a SubprocVecEnv the
    idle slot's auto-reset episodes (population 5 on 2 slots) are not logged."""
    vec = dict(vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork")) if subproc else {}
    env = make_vec_env("CartPole-v1", n_envs=2, wrapper_class=gym.wrappers.TransformReward,
                       wrapper_kwargs=dict(func=lambda r: 0.5 * r), **vec)  # fmt: skip
    model = CSAES("LinearPolicy", env, population_size=5, seed=0, stats_window_size=10_000)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    try:
        model.learn(1000, log_interval=1)
    finally:
        env.close()  # SubprocVecEnv processes must not outlive the test
    assert len(model.ep_info_buffer) == 5 * model.strategy.generation
    assert all(ep["r"] == ep["l"] for ep in model.ep_info_buffer)
    assert model.best_fitness == 0.5 * max(ep["l"] for ep in model.ep_info_buffer)
    last = read_progress(tmp_path)[-1]
    assert float(last["rollout/ep_rew_mean"]) == float(last["rollout/ep_len_mean"])


@pytest.mark.parametrize("n_envs", [1, 3])
def test_vecnormalize_count_is_exactly_the_training_steps(n_envs):
    env = normalized_env(n_envs=n_envs)
    model = CSAES("LinearPolicy", env, population_size=6, seed=0)
    initial = RunningMeanStd().count  # RunningMeanStd starts at count epsilon = 1e-4
    model.learn(1200)
    assert model.num_timesteps == 1200
    assert env.obs_rms.count == model.num_timesteps + initial
    model.learn(1200)  # reset_num_timesteps=True: no reset observations either
    assert env.obs_rms.count == 2400 + initial
