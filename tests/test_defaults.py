"""Defaults chosen to match the SB3 family (issue "read like SB3", item 2): each is pinned here; and the keywords
renamed where their names meant something else in the SB3 family or pycma (issue 28, item 2): the former names still
work, with a DeprecationWarning."""

import inspect

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from conftest import RENAMED, assert_same_training

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.common.hyperparameters import RENAMED_KEYWORDS
from sb3_es.policies import LinearPolicy

ALGOS = (CSAES, SepCMAES, CMAES)


@pytest.mark.parametrize("cls", ALGOS)
def test_policy_is_on_the_cpu_by_default_like_ars(cls):
    # the rollouts run the policy in numpy; "auto" would move it to a GPU where one exists, for nothing
    assert inspect.signature(cls.__init__).parameters["device"].default == "cpu"
    model = cls("LinearPolicy", make_vec_env("CartPole-v1", n_envs=1), population_size=4, seed=0)
    assert model.device.type == "cpu"


@pytest.mark.parametrize("cls", ALGOS)
def test_logs_are_dumped_every_generation_by_default_like_ars(cls, tmp_path):
    assert inspect.signature(cls.learn).parameters["log_interval"].default == 1
    model = cls("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), population_size=4, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1500)
    rows = (tmp_path / "progress.csv").read_text().strip().splitlines()[1:]
    assert len(rows) == model.strategy.generation >= 2


def test_unsupported_spaces_are_refused_once_with_a_clear_error():
    # checked by the policy (the model builds it at construction), with a ValueError naming what is supported
    env = make_vec_env(lambda: gym.make("Blackjack-v1"), n_envs=1)
    with pytest.raises(ValueError, match="Unsupported observation space"):
        CSAES("LinearPolicy", env, population_size=4)


def test_linear_policy_squashes_box_actions_unlike_ars_unless_told_not_to():
    # sb3-contrib's ARS LinearPolicy clips; ours squashes with tanh (the paper's networks) unless squash_output=False
    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,))
    act_space = gym.spaces.Box(-1.0, 1.0, (2,))
    weights = np.full(6, 10.0)
    obs = np.array([[0.05, 0.0, 0.0]])
    squashed = LinearPolicy(obs_space, act_space)
    clipped = LinearPolicy(obs_space, act_space, squash_output=False)
    for policy in (squashed, clipped):
        policy.set_flat_parameters(weights)
    a_squashed = squashed.predict(obs, deterministic=True)[0]
    a_clipped = clipped.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(a_squashed, np.tanh(0.5), rtol=1e-5)
    np.testing.assert_allclose(a_clipped, 0.5, rtol=1e-5)


@pytest.mark.parametrize("cls", ALGOS)
def test_renamed_keywords_are_off_by_default_and_the_former_names_are_not_in_the_signature(cls):
    parameters = inspect.signature(cls.__init__).parameters
    assert dict(RENAMED_KEYWORDS) == {old: new for old, new, _, _ in RENAMED}
    for old, new in RENAMED_KEYWORDS.items():
        assert parameters[new].default is None and old not in parameters


def _deprecations(record, old, new):
    """The DeprecationWarnings among ``record`` that tell to use ``new`` instead of ``old``."""
    message = f"{old} is deprecated, use {new}"
    return [w for w in record if issubclass(w.category, DeprecationWarning) and message in str(w.message)]


@pytest.mark.parametrize(("old", "new", "value", "extra"), RENAMED)
def test_former_keyword_warns_at_the_callers_line_and_trains_as_the_new_one(old, new, value, extra):
    kwargs = dict(population_size=4, seed=0, **extra)
    reference = CSAES("LinearPolicy", "Pendulum-v1", **kwargs, **{new: value}).learn(4000)
    plain = CSAES("LinearPolicy", "Pendulum-v1", population_size=4, seed=0).learn(4000)
    with pytest.warns(DeprecationWarning) as record:
        model = CSAES("LinearPolicy", "Pendulum-v1", **kwargs, **{old: value})
    (warning,) = _deprecations(record, old, new)
    assert warning.filename == __file__ and str(warning.message).startswith("CSAES: ")
    model.learn(4000)
    assert getattr(model, new) == value and old not in vars(model)
    assert_same_training(model, reference)
    assert model.best_fitness == reference.best_fitness
    assert not np.array_equal(model.strategy.mean, plain.strategy.mean)  # the keyword changed the training
    # the former attribute name reads and sets the new one, with a warning too
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated, use {new}"):
        assert getattr(model, old) == value
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated, use {new}"):
        setattr(model, old, None)
    assert getattr(model, new) is None


@pytest.mark.parametrize(("old", "new", "value", "extra"), RENAMED)
def test_former_keyword_of_load_warns_at_the_callers_line(old, new, value, extra, tmp_path):
    CSAES("LinearPolicy", "CartPole-v1", population_size=4, **extra, **{new: value}).save(tmp_path / "m")
    with pytest.warns(DeprecationWarning) as record:
        model = CSAES.load(tmp_path / "m", **{old: value})
    (warning,) = _deprecations(record, old, new)
    assert warning.filename == __file__ and str(warning.message).startswith("CSAES.load: ")
    assert getattr(model, new) == value and old not in vars(model)
