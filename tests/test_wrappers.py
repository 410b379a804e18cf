"""sb3_es.wrappers.FreshBox2DWorld: a seeded BipedalWalker episode is the same whatever the env played before."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_es.common.evaluation import evaluate_candidates
from sb3_es.policies import LinearPolicy
from sb3_es.wrappers import FreshBox2DWorld

pytest.importorskip("Box2D")


def _episode(env, seed, weights, steps=300):
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(np.tanh(weights @ obs))
        total += reward
        if terminated or truncated:
            break
    return total


@pytest.mark.parametrize("wrapped", [False, True])
def test_a_seeded_bipedalwalker_episode_does_not_depend_on_the_episodes_before(wrapped):
    rng = np.random.default_rng(0)
    make = (lambda: FreshBox2DWorld(gym.make("BipedalWalker-v3"))) if wrapped else (lambda: gym.make("BipedalWalker-v3"))
    changed = 0
    for trial in range(5):
        weights, other = rng.normal(scale=0.5, size=(2, 4, 24))
        fresh = _episode(make(), 100 + trial, weights)
        used = make()
        _episode(used, 7 + trial, other)
        _episode(used, 99, other)
        changed += _episode(used, 100 + trial, weights) != fresh
    if wrapped:
        assert changed == 0
    else:  # the problem the wrapper is for; if gymnasium fixes it, FreshBox2DWorld is no longer needed
        assert changed > 0


def test_es_rollouts_on_bipedalwalker_do_not_depend_on_the_number_of_slots():
    returns = {}
    for n_envs in (1, 3):
        env = make_vec_env("BipedalWalker-v3", n_envs=n_envs, wrapper_class=FreshBox2DWorld)
        policy = LinearPolicy(env.observation_space, env.action_space)
        candidates = np.random.default_rng(1).normal(scale=0.5, size=(4, policy.n_params))
        seeds = np.arange(8).reshape(4, 2)
        returns[n_envs] = evaluate_candidates(env, policy, candidates, seeds, max_episode_steps=150).returns
    np.testing.assert_array_equal(returns[1], returns[3])


def test_fresh_box2d_world_refuses_an_env_without_a_box2d_world():
    with pytest.raises(ValueError, match=r"FreshBox2DWorld needs a Box2D env .* got CartPoleEnv"):
        FreshBox2DWorld(gym.make("CartPole-v1"))
