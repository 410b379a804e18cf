"""Bad input and bad numbers (issue 10, items 8 and 13-20): endless episodes, non-finite fitness and
observations, odd spaces, mismatching env factories, env objects changed after gym.make, the zoo hook."""

import csv
import inspect
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from conftest import RENAMED

from sb3_es import CMAES, CSAES, SepCMAES, zoo
from sb3_es.common import env_checks
from sb3_es.common.env_checks import DEFAULT_MAX_EPISODE_STEPS
from sb3_es.common.workers import WorkerError
from sb3_es.policies import LinearPolicy
from sb3_es.strategies import CMAStrategy, CSAStrategy, SepCMAStrategy, memory

ROOT = Path(__file__).resolve().parent.parent


class ToyEnv(gym.Env):
    """Constant observation ``ones``; an episode lasts ``length`` steps (None: never ends).

    The reward of a step is ``bad_reward`` for action 0 and 1 otherwise; the observation after a step
    with action 0 is ``bad_obs``; an action outside the action space raises.
    """

    def __init__(self, obs_space=None, action_space=None, length=5, bad_reward=1.0, bad_obs=1.0):
        self.observation_space = obs_space if obs_space is not None else spaces.Box(-10, 10, (2,), np.float32)
        self.action_space = action_space if action_space is not None else spaces.Discrete(2)
        self.length, self.bad_reward, self.bad_obs = length, bad_reward, bad_obs
        self.actions = []

    def _obs(self, value=1.0):
        return np.full(self.observation_space.shape, value, dtype=self.observation_space.dtype)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        self.actions.append(action)
        self.t += 1
        first = np.asarray(action).reshape(-1)[0] == 0
        reward = self.bad_reward if first else 1.0
        obs = self._obs(self.bad_obs if first else 1.0)
        return obs, float(reward), False, self.length is not None and self.t >= self.length, {}


def _never_ending():
    return ToyEnv(length=None, bad_reward=0.0)


# ---------------------------------------------------------------------------------------------- item 8
def test_default_episode_bound_is_used_with_a_warning():
    model = CSAES("LinearPolicy", DummyVecEnv([_never_ending]), population_size=4)
    with pytest.warns(UserWarning, match=r"no TimeLimit.*max_episode_steps=100000 steps \(the default\)"):
        assert model._episode_step_bound() == DEFAULT_MAX_EPISODE_STEPS == 100_000


@pytest.mark.timeout(40)
@pytest.mark.parametrize("n_workers", [1, 2])
def test_env_without_time_limit_does_not_hang_learn(n_workers, monkeypatch):
    monkeypatch.setattr(env_checks, "DEFAULT_MAX_EPISODE_STEPS", 1000)  # the real default, 100000, takes longer
    env = DummyVecEnv([_never_ending, _never_ending])
    factory = _never_ending if n_workers > 1 else None
    model = CSAES("LinearPolicy", env, population_size=4, seed=0, n_workers=n_workers, env_factory=factory)
    with pytest.warns(UserWarning, match=r"no TimeLimit.*max_episode_steps=1000"):
        model.learn(1000)
    assert model.num_timesteps == 4 * 1000
    assert all(ep["l"] == 1000 for ep in model.ep_info_buffer)


class SeededLengthEnv(ToyEnv):
    """Episodes of seed % 17 + 1 steps, or endless for seeds divisible by 3."""

    def reset(self, seed=None, options=None):
        self.length = None if seed % 3 == 0 else seed % 17 + 1
        return super().reset(seed=seed, options=options)


@pytest.mark.parametrize("n_envs", [1, 3, 8])
def test_bound_truncates_exactly_whatever_the_slot_schedule(n_envs):
    from sb3_es.common.evaluation import evaluate_candidates

    env = DummyVecEnv([SeededLengthEnv] * n_envs)
    policy = LinearPolicy(env.observation_space, env.action_space)
    seeds = np.arange(1, 41).reshape(10, 4)
    candidates = np.zeros((10, policy.n_params))
    result = evaluate_candidates(env, policy, candidates, seeds, record_episodes=True, max_episode_steps=12)
    expected = np.where(seeds % 3 == 0, 12, np.minimum(seeds % 17 + 1, 12))
    np.testing.assert_array_equal(result.lengths, expected)
    cut = [info["TimeLimit.truncated"] for info, seed in zip(result.final_infos, seeds.ravel(), strict=True) if seed % 3 == 0]
    assert all(cut) and len(cut) == 13  # what a TimeLimit would say


@pytest.mark.timeout(40)
def test_explicit_max_episode_steps_bounds_episodes_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model = SepCMAES("LinearPolicy", DummyVecEnv([_never_ending]), population_size=4, seed=0, max_episode_steps=30)
        model.learn(100)
    assert model.num_timesteps == 4 * 30
    # an explicit bound below the env's own TimeLimit applies too (CartPole's is 500)
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, sigma0=5.0, seed=0, max_episode_steps=7)
    model.learn(100)
    assert max(ep["l"] for ep in model.ep_info_buffer) == 7


def test_env_time_limit_is_used_without_a_warning():
    env = make_vec_env("CartPole-v1", env_kwargs=dict(max_episode_steps=9))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model = CSAES("LinearPolicy", env, population_size=4, sigma0=5.0, seed=0)
        model.learn(100)
    assert max(ep["l"] for ep in model.ep_info_buffer) == 9


def test_env_step_limit_of_each_vec_env_kind():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_es.common.env_checks import env_step_limit

    subproc = make_vec_env("CartPole-v1", n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork"))
    try:
        assert env_step_limit(VecNormalize(subproc)) is None  # not queried (the default bound applies, silently)
    finally:
        subproc.close()
    assert env_step_limit(make_vec_env("CartPole-v1", n_envs=2, env_kwargs=dict(max_episode_steps=40))) == 40
    assert env_step_limit(DummyVecEnv([_never_ending, lambda: gym.make("CartPole-v1")])) is None  # one slot unbounded


@pytest.mark.parametrize("value", [0, -1, 2.5, "100", True])
def test_bad_max_episode_steps(value):
    with pytest.raises((ValueError, TypeError), match=r"max_episode_steps must be an int >= 1 or None"):
        CSAES("LinearPolicy", "CartPole-v1", max_episode_steps=value)


# ---------------------------------------------------------------------------------------------- item 13
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_fitness_never_becomes_the_best(bad):
    # action 0 earns `bad` per step, action 1 earns 1 (5 steps): the best finite fitness is 5
    env = DummyVecEnv([lambda: ToyEnv(bad_reward=bad)])
    model = CSAES("LinearPolicy", env, population_size=8, sigma0=1.0, seed=0)
    with pytest.warns(RuntimeWarning, match="non-finite fitness"):
        model.learn(40)
    assert not np.all(np.isfinite(model._last_fitness))
    assert model.best_fitness == 5.0
    best = model.policy_from_weights(model.best_candidate)
    assert best.predict(np.ones(2, dtype=np.float32))[0] == 1


# ---------------------------------------------------------------------------------------------- item 14
def test_non_finite_observations_stay_out_of_vecnormalize_and_rank_worst(tmp_path):
    # action 0 leads to a NaN observation; action 1 earns the same reward with finite observations
    env = VecNormalize(DummyVecEnv([lambda: ToyEnv(bad_obs=math.nan)]), norm_obs=True, norm_reward=False)
    model = CSAES("LinearPolicy", env, population_size=8, sigma0=1.0, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    with pytest.warns(RuntimeWarning, match=r"non-finite observation"):
        model.learn(80, log_interval=1)
    assert np.all(np.isfinite(env.obs_rms.mean)) and np.all(np.isfinite(env.obs_rms.var))
    np.testing.assert_allclose(env.obs_rms.mean, [1.0, 1.0], rtol=1e-5)  # only the finite episodes were merged
    assert model.n_non_finite_obs_episodes > 0
    assert not np.all(np.isfinite(model._last_fitness))  # those candidates rank worst
    assert model.best_fitness == 5.0
    assert model.policy_from_weights(model.best_candidate).predict(np.ones(2, dtype=np.float32))[0] == 1
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["train/non_finite_obs_episodes"]) == model.n_non_finite_obs_episodes


def test_non_finite_observations_are_counted_the_same_on_workers():
    def make():
        return ToyEnv(bad_obs=math.inf)

    counts = []
    for n_workers in (1, 2):
        env = VecNormalize(DummyVecEnv([make]), norm_obs=True, norm_reward=False)
        model = CSAES("LinearPolicy", env, population_size=8, sigma0=1.0, seed=0, n_workers=n_workers, env_factory=make)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.learn(80)
        counts.append((model.n_non_finite_obs_episodes, env.obs_rms.mean.tolist(), model.strategy.mean.tolist()))
    assert counts[0] == counts[1] and counts[0][0] > 0


# ---------------------------------------------------------------------------------------------- item 15
@pytest.mark.parametrize(
    "action_space",
    [
        spaces.Box(-3, 3, (2,), np.int64),
        spaces.Box(0, 5, (3,), np.int32),
        spaces.Discrete(3, start=-1),
        spaces.Discrete(2, start=5),
    ],
)
def test_actions_are_inside_integer_and_shifted_spaces(action_space):
    env = ToyEnv(action_space=action_space)
    model = CSAES("LinearPolicy", DummyVecEnv([lambda: env]), population_size=8, sigma0=3.0, seed=0)
    model.learn(200)  # ToyEnv raises on an action outside its space
    taken = np.array(env.actions).reshape(len(env.actions), -1)
    low = action_space.start if isinstance(action_space, spaces.Discrete) else action_space.low[0]
    high = low + action_space.n - 1 if isinstance(action_space, spaces.Discrete) else action_space.high[0]
    assert taken.min() == low and taken.max() == high  # every end of the range is reached
    policy = model.policy_from_weights(np.random.default_rng(0).normal(0, 3, model.policy.n_params))
    obs = np.random.default_rng(1).uniform(-10, 10, (50, 2)).astype(np.float32)
    actions, _ = policy.predict(obs)
    assert all(action_space.contains(a) for a in actions)


# ---------------------------------------------------------------------------------------------- item 16
@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: gym.make("Acrobot-v1"), r"(?s)observation space Box\(.*\(6,\).*differs from the model's Box\(.*\(4,\)"),
        (lambda: ToyEnv(obs_space=spaces.Box(-np.inf, np.inf, (4,), np.float32), action_space=spaces.Discrete(3)),
         r"action space Discrete\(3\) differs from the model's Discrete\(2\)"),
    ],
)  # fmt: skip
def test_env_factory_spaces_are_checked_when_workers_start(factory, match):
    env = DummyVecEnv([lambda: ToyEnv(obs_space=spaces.Box(-np.inf, np.inf, (4,), np.float32))])
    model = CSAES("LinearPolicy", env, population_size=4, n_workers=2, env_factory=factory)
    with pytest.raises(WorkerError, match=match):
        model.learn(100)


# ---------------------------------------------------------------------------------------------- item 17
def _changed_pendulum():
    env = gym.make("Pendulum-v1")
    env.unwrapped.g = 3.0  # a spec kwarg (g=10.0), changed on the object
    return env


def _changed_cartpole():
    env = gym.make("CartPole-v1")
    env.unwrapped.length = 2.0  # no spec kwarg: only a fresh build can tell
    return env


@pytest.mark.parametrize(
    ("make", "match"), [(_changed_pendulum, r"g=3\.0.*g=10\.0"), (_changed_cartpole, r"length=2\.0.*length=0\.5")]
)
def test_env_changed_after_gym_make_warns_when_workers_rebuild_it(make, match):
    model = CSAES("LinearPolicy", DummyVecEnv([make]), population_size=4, n_workers=2, seed=0)
    with pytest.warns(UserWarning, match=rf"rebuild.*{match}.*env_factory"):
        model.learn(1)


def test_env_rebuilt_faithfully_gives_no_warning():
    env = make_vec_env("Pendulum-v1", n_envs=2, env_kwargs=dict(g=3.0))  # recorded in the spec
    model = CSAES("LinearPolicy", env, population_size=4, n_workers=2, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(1)


# ---------------------------------------------------------------------------------------------- item 18
@pytest.mark.parametrize(
    ("obs_space", "action_space", "match"),
    [
        (spaces.Box(-1, 1, shape=()), spaces.Discrete(2), r"observation space Box\(.*\(\).*scalar.*ReshapeObservation"),
        (spaces.Box(-1, 1, shape=(0,)), spaces.Discrete(2), r"observation space .* has no elements"),
        (spaces.Box(-1, 1, shape=(3,)), spaces.Box(-1, 1, shape=(0,)), r"action space .* has no elements"),
        (spaces.Box(-1, 1, shape=(3, 0)), spaces.Discrete(2), r"observation space .* has no elements"),
    ],
)
def test_scalar_and_empty_spaces_are_refused_at_construction(obs_space, action_space, match):
    with pytest.raises(ValueError, match=match):
        LinearPolicy(obs_space, action_space)
    with pytest.raises(ValueError, match=match):
        CSAES("LinearPolicy", DummyVecEnv([lambda: ToyEnv(obs_space=obs_space, action_space=action_space)]))


def test_scalar_action_space_is_supported():
    space = spaces.Box(-2.0, 2.0, shape=(), dtype=np.float32)
    env = ToyEnv(action_space=space)
    model = CSAES("LinearPolicy", DummyVecEnv([lambda: env]), population_size=4, sigma0=3.0, seed=0)
    model.learn(50)
    action, _ = model.predict(np.ones(2, dtype=np.float32))
    assert action.shape == () and space.contains(action.astype(np.float32))


# ---------------------------------------------------------------------------------------------- item 19
@pytest.mark.parametrize("algo", [CSAES, SepCMAES, CMAES])
def test_flat_fitness_is_logged_and_leaves_the_distribution(algo, tmp_path):
    # every candidate earns exactly 5 (both actions pay 1 for 5 steps): every generation is flat
    model = algo("LinearPolicy", DummyVecEnv([ToyEnv]), population_size=4, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    mean, sigma = model.strategy.mean, model.strategy.sigma
    with pytest.warns(RuntimeWarning, match="flat fitness") as record:
        model.learn(200, log_interval=1)
    assert sum("flat fitness" in str(w.message) for w in record) == 1  # once
    assert model.strategy.n_flat_generations == model.strategy.generation == 10
    np.testing.assert_array_equal(model.strategy.mean, mean)
    assert model.strategy.sigma == sigma
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["train/flat_generations"]) for r in rows] == list(range(1, 11))


# ---------------------------------------------------------------------------------------------- item 20
def _fake_zoo(folder, utils="ALGOS = {}\n", hyperparams_opt="HYPERPARAMS_SAMPLER = {}\nHYPERPARAMS_CONVERTER = {}\n"):
    package = folder / "rl_zoo3"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "utils.py").write_text(utils)
    (package / "hyperparams_opt.py").write_text(hyperparams_opt)
    manager = (
        "class ExperimentManager:\n    def __init__(self, algo, config=None):\n        self.algo = algo\n"
        "    def _preprocess_hyperparams(self, hyperparams):\n        return hyperparams\n"
    )
    (package / "exp_manager.py").write_text(manager)


def _run_with_hook(folder, code):
    path = os.pathsep.join([str(folder), str(ROOT / "startup"), str(ROOT)])
    env = dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore")
    hook = "import sb3_es_startup; sb3_es_startup.install();"
    command = [sys.executable, "-c", hook + code]
    return subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    ("broken", "order", "unpatched"),
    [
        # a future rl-zoo3 whose utils has no ALGOS; the other two modules were patched before it loaded
        (dict(utils="REGISTRY = {}\n"), "h, e, u", "None {'ppo': 1} {} {'algo': 'csa_es'}"),
        # a hyperparams_opt without the sampler table (nothing half-patched); utils was patched before it
        (dict(hyperparams_opt="HYPERPARAMS_CONVERTER = {'ppo': 1}\n"), "u, e, h", "{} None {'ppo': 1} {'algo': 'csa_es'}"),
    ],
)
def test_zoo_hook_failure_warns_once_and_leaves_rl_zoo3_as_it_was(tmp_path, broken, order, unpatched):
    files = dict(utils="ALGOS = {}\n", hyperparams_opt="HYPERPARAMS_SAMPLER = {'ppo': 1}\nHYPERPARAMS_CONVERTER = {}\n")
    files.update(broken)
    _fake_zoo(tmp_path, **files)
    modules = {"u": "rl_zoo3.utils", "h": "rl_zoo3.hyperparams_opt", "e": "rl_zoo3.exp_manager"}
    imports = "; ".join(f"import {modules[k.strip()]} as {k.strip()}" for k in order.split(","))
    code = (
        f"{imports}; print(getattr(u, 'ALGOS', None), getattr(h, 'HYPERPARAMS_SAMPLER', None),"
        " getattr(h, 'HYPERPARAMS_CONVERTER', None),"
        " e.ExperimentManager('csa_es').__dict__)"
    )
    proc = _run_with_hook(tmp_path, code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == unpatched
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sb3-es: could not register with rl-zoo3"), proc.stderr
    assert ("ALGOS" if "utils" in broken else "HYPERPARAMS_SAMPLER") in lines[0]


def test_zoo_hook_still_patches_a_compatible_rl_zoo3(tmp_path):
    _fake_zoo(tmp_path)
    code = (
        "import rl_zoo3.utils as u, rl_zoo3.hyperparams_opt as h, rl_zoo3.exp_manager as e;"
        "print(sorted(u.ALGOS), 'csa_es' in h.HYPERPARAMS_CONVERTER,"
        " e.ExperimentManager('csa_es').config.endswith('csa_es.yml'))"
    )
    proc = _run_with_hook(tmp_path, code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["['cma_es',", "'csa_es',", "'sep_cma_es']", "True", "True"]
    assert proc.stderr == ""


def test_zoo_hook_patches_an_rl_zoo3_without_the_converter_table(tmp_path):
    """rl-zoo3 2.4 and 2.5 (within our declared range) have HYPERPARAMS_SAMPLER but no HYPERPARAMS_CONVERTER (2.6 added
    it for --trial-id): the hook registers the algorithms and the sampler there (before: it refused the whole zoo)."""
    _fake_zoo(tmp_path, hyperparams_opt="HYPERPARAMS_SAMPLER = {}\n")
    code = (
        "import rl_zoo3.utils as u, rl_zoo3.hyperparams_opt as h, rl_zoo3.exp_manager as e;"
        "print(sorted(u.ALGOS), sorted(h.HYPERPARAMS_SAMPLER), hasattr(h, 'HYPERPARAMS_CONVERTER'),"
        " e.ExperimentManager('csa_es').config.endswith('csa_es.yml'))"
    )
    proc = _run_with_hook(tmp_path, code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["['cma_es',", "'csa_es',", "'sep_cma_es']"] * 2 + ["False", "True"]
    assert proc.stderr == ""


def test_flat_generation_count_survives_save_and_load(tmp_path):
    model = CSAES("LinearPolicy", DummyVecEnv([ToyEnv]), population_size=4, seed=0, max_episode_steps=10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(60)
    model.save(tmp_path / "m")
    loaded = CSAES.load(tmp_path / "m")
    assert loaded.strategy.n_flat_generations == model.strategy.n_flat_generations == 3


def test_collapsed_step_size_warns_and_its_count_survives_save_and_load(tmp_path):
    """issue "trust, second round", item 6: a step size sigma * sqrt(max C) below 1e-8 sigma0 warns once and is counted
    in ``strategy.n_collapsed_generations`` (flat generations too), which the model file keeps."""
    model = SepCMAES("LinearPolicy", DummyVecEnv([ToyEnv]), population_size=4, seed=0, max_episode_steps=10)
    model.strategy._sigma = 1e-9 * model.strategy.sigma0
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*flat fitness")
        with pytest.warns(RuntimeWarning, match="SepCMAStrategy: step size collapsed at generation 1") as record:
            model.learn(60)
    assert sum("step size collapsed" in str(w.message) for w in record) == 1
    model.save(tmp_path / "m")
    loaded = SepCMAES.load(tmp_path / "m")
    assert loaded.strategy.n_collapsed_generations == model.strategy.n_collapsed_generations == 3


@pytest.mark.parametrize(("old", "new", "value", "extra"), RENAMED)
def test_a_keyword_given_under_its_new_and_its_former_name_is_refused(old, new, value, extra, tmp_path):
    """A TypeError naming both, before any env is built: in the constructor (the new name as a keyword or
    positionally), in load, and in rl-zoo3's hyperparameters."""
    match = f"got both {new} and its deprecated former name {old}: pass {new} only"
    with pytest.raises(TypeError, match=f"CSAES {match}"):
        CSAES("LinearPolicy", "NoSuchEnv-v0", **{new: value, old: value})
    parameters = list(inspect.signature(CSAES.__init__).parameters.values())[1:]
    position = [p.name for p in parameters].index(new)
    positional = ["LinearPolicy", "NoSuchEnv-v0", *(p.default for p in parameters[2:position]), value]
    with pytest.raises(TypeError, match=match):
        CSAES(*positional, **{old: value})
    CSAES("LinearPolicy", "CartPole-v1", population_size=4, **extra, **{new: value}).save(tmp_path / "m")
    with pytest.raises(TypeError, match=f"CSAES.load {match}"):
        CSAES.load(tmp_path / "m", **{new: value, old: value})
    with pytest.raises(TypeError, match=match):
        zoo.convert_es_params({"sigma0": 0.1, new: value, old: value})


@pytest.mark.parametrize("factor", [5000.0, 1e6])
def test_restart_population_growth_is_bounded_at_construction(factor):
    """issue "trust, second round", item 4: restart_kwargs=dict(population_factor=5000.0) was accepted and the first
    restart ran one generation of 20 000 candidates; now refused before any work."""
    with pytest.raises(ValueError, match=r"population_factor must be a float in \[1, 10\] \(IPOP: 2\)"):
        CSAES("LinearPolicy", "CartPole-v1", population_size=4, restart_regime="ipop",
              restart_kwargs=dict(population_factor=factor))  # fmt: skip


# ------------------------------------------------------------- issue "trust, second round", item 2: memory
GB = 10**9


@pytest.fixture
def available_memory(monkeypatch):
    """Set the memory the strategies' check sees (bytes, or None: unknown)."""

    def set_available(nbytes):
        monkeypatch.setattr(memory, "available_memory_bytes", lambda: nbytes)

    return set_available


def test_cmaes_refuses_a_policy_whose_matrices_do_not_fit_before_allocating_them(available_memory, monkeypatch):
    """Before: CMAES on 200 000 weights died in np.eye with numpy's "Unable to allocate 298. GiB" (102 597 weights,
    an 84x84 image env: 78.4 GiB) and 20 000 weights allocated ~22 GB without a word. Now the estimate of the peak
    (seven n x n float64 matrices) is refused at construction, before any n x n array exists."""
    available_memory(8 * GB)

    def no_matrix(*args, **kwargs):
        raise AssertionError(f"np.eye{args} called before the memory check")

    monkeypatch.setattr(np, "eye", no_matrix)
    env = DummyVecEnv([lambda: ToyEnv(obs_space=spaces.Box(-1, 1, (2000,), np.float32), action_space=spaces.Discrete(100))])
    with pytest.raises(ValueError) as info:
        CMAES("LinearPolicy", env, population_size=4)
    message = str(info.value)
    assert "n=200000 weights" in message
    assert "2,240.05 GB of memory at its peak, more than the 8.00 GB available" in message  # 7 * 8 * 200000^2 + vectors
    assert "use SepCMAES (sep-CMA-ES, diagonal C) or CSAES (CSA-ES), whose memory is O(n)" in message
    monkeypatch.undo()
    available_memory(8 * GB)
    for algo in (SepCMAES, CSAES):  # the alternatives the message names: no error, no warning
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert algo("LinearPolicy", env, population_size=4).strategy.n == 200_000


def test_cma_strategy_warns_above_half_the_available_memory(available_memory):
    n = 500  # seven n x n float64 (14 MB) and (4 lambda + 16) n float64 of vectors
    assert CMAStrategy.matrices_at_peak(n) == CMAStrategy.matrices_at_peak(6392) == 7
    assert CMAStrategy.peak_memory_bytes(n, 22) == 8 * (7 * n * n + (4 * 22 + 16) * n) == 14_416_000
    available_memory(20 * 10**6)
    match = (
        r"CMAStrategy with n=500 weights and population_size=22 needs an estimated 0\.0144 GB of memory at its peak, "
        r"72% of the 0\.02 GB available: .*SepCMAES.*CSAES"
    )
    with pytest.warns(UserWarning, match=match) as record:
        es = CMAStrategy(n, 0.1, population_size=22, seed=0)
    assert len(record) == 1 and record[0].filename == __file__  # attributed to the line that built the strategy
    with warnings.catch_warnings():  # sep-CMA-ES and CSA-ES of the same size take 0.4 MB: no warning
        warnings.simplefilter("error")
        SepCMAStrategy(n, 0.1, population_size=22)
        CSAStrategy(n, 0.1, population_size=22)
    x = es.ask()
    es.tell(x, np.sum(x**2, axis=1))  # the warned strategy works


@pytest.mark.parametrize("available", [100 * 10**6, None])
def test_no_memory_warning_below_half_the_available_memory_or_when_it_is_unknown(available_memory, available):
    available_memory(available)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        CMAStrategy(500, 0.1, population_size=22)  # 14.4 MB of 100 MB
        CMAES("LinearPolicy", DummyVecEnv([ToyEnv]), population_size=4)


def test_cgroup_memory_limit_lowers_the_available_memory(tmp_path, monkeypatch):
    """In a container or a SLURM job the limit of the process's cgroup counts, not the machine's MemAvailable."""
    for version, line, names, stat in (
        ("v2", "0::/job/step", ("memory.max", "memory.current"), "inactive_file"),
        ("v1", "4:memory:/job/step", ("memory.limit_in_bytes", "memory.usage_in_bytes"), "total_inactive_file"),
    ):
        root = tmp_path / version
        mount = root if version == "v2" else root / "memory"
        step = mount / "job" / "step"
        step.mkdir(parents=True)
        (step / names[0]).write_text("max\n" if version == "v2" else f"{2**63 - 4096}\n")  # no limit on the step
        (step / names[1]).write_text(f"{3 * GB}\n")
        (mount / "job" / names[0]).write_text(f"{4 * GB}\n")  # the job's limit
        (mount / "job" / names[1]).write_text(f"{3 * GB}\n")
        (mount / "job" / "memory.stat").write_text(f"anon 1\n{stat} {GB // 2}\n")  # reclaimable page cache
        (root / "cgroup").write_text(f"{line}\n")
        monkeypatch.setattr(memory, "_CGROUP_ROOT", root)
        monkeypatch.setattr(memory, "_PROC_CGROUP", root / "cgroup")
        assert memory._cgroup_headroom() == GB + GB // 2, version
        monkeypatch.setattr(memory, "_meminfo_available", lambda: 20 * GB)
        assert memory.available_memory_bytes() == GB + GB // 2, version
    (root / "cgroup").write_text("4:cpu:/job\n")  # no memory controller: MemAvailable alone
    assert memory._cgroup_headroom() is None and memory.available_memory_bytes() == 20 * GB
