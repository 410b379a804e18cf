"""Save/load and the SB3 parameter API: warm starts, foreign files, load-time hyperparameters,
exact resume from every save (inside a generation, after an interrupt), atomic and complete archives,
runtime settings kept out of the file, and the strategy-state format check."""

import importlib
import io
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import warnings
import zipfile

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from conftest import assert_same_training, normalized_env

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.common import obs_statistics
from sb3_es.common.base_es import STRATEGY_STATE_FILE

ALGOS = [CSAES, SepCMAES, CMAES]
DATA = pathlib.Path(__file__).parent / "data"


# ---------------------------------------------------------------------------------------------- SB3 parameter API
def test_set_parameters_moves_the_strategy_mean(tmp_path):
    source = CSAES("LinearPolicy", "CartPole-v1", population_size=4, sigma0=0.5, seed=1)
    source.learn(1000)
    source.save(tmp_path / "source")
    weights = source.policy.get_flat_parameters()
    obs = np.array([0.01, 0.5, -0.02, -0.3], dtype=np.float32)
    for given in (str(tmp_path / "source.zip"), source.get_parameters()):
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=2)
        model.set_parameters(given)
        np.testing.assert_array_equal(model.strategy.mean, weights)  # the next ask() samples around it
        assert model.predict(obs, deterministic=True)[0] == source.predict(obs, deterministic=True)[0]
        model.save(tmp_path / "warm")
        np.testing.assert_array_equal(CSAES.load(tmp_path / "warm").strategy.mean, weights)
        model.learn(1)  # one generation from the new mean: the policy follows the strategy
        np.testing.assert_array_equal(model.policy.get_flat_parameters(), model.strategy.mean.astype(np.float32))
        assert np.linalg.norm(model.strategy.mean - weights) < np.linalg.norm(weights)


# ---------------------------------------------------------------------------------------------- foreign files, kwargs
def test_loading_a_zip_of_another_algorithm_names_it(tmp_path):
    PPO("MlpPolicy", "CartPole-v1", n_steps=64).save(tmp_path / "ppo")
    with pytest.raises(ValueError, match=r"saved by another algorithm.*ActorCriticPolicy"):
        CSAES.load(tmp_path / "ppo")
    CMAES("LinearPolicy", "CartPole-v1", population_size=4).save(tmp_path / "cma")
    with pytest.raises(ValueError, match=r"saved by CMAES.*CMAES\.load"):
        CSAES.load(tmp_path / "cma")


def test_load_kwargs_for_the_strategy_must_agree_with_the_saved_state(tmp_path):
    CSAES("LinearPolicy", "CartPole-v1", population_size=4, sigma0=0.1, seed=0).learn(200).save(tmp_path / "m")
    with pytest.raises(ValueError, match=r"population_size=16.*saved strategy.*4"):
        CSAES.load(tmp_path / "m", population_size=16)
    with pytest.raises(ValueError, match=r"sigma0=0.5.*saved.*0.1"):
        CSAES.load(tmp_path / "m", sigma0=0.5)
    with pytest.raises(ValueError, match="n_eval_episodes"):
        CSAES.load(tmp_path / "m", n_eval_episodes=0)
    # what rl-zoo3 -i passes: the YAML hyperparameters, equal to the saved ones; the others apply
    model = CSAES.load(tmp_path / "m", population_size=4, sigma0=0.1, n_eval_episodes=2, alive_bonus_offset=-1.0)
    assert model.population_size == model.strategy.population_size == 4
    assert model.sigma0 == model.strategy.sigma0 == 0.1
    assert model.n_eval_episodes == 2 and model.alive_bonus_offset == -1.0
    with pytest.raises(ValueError, match="fitness_reward_clip must be a finite float > 0"):
        CSAES.load(tmp_path / "m", fitness_reward_clip=-1.0)
    CSAES("LinearPolicy", "CartPole-v1", population_size=4, fitness_reward_clip=1.0).save(tmp_path / "c")
    assert CSAES.load(tmp_path / "c").fitness_reward_clip == 1.0 and model.fitness_reward_clip is None
    # "default" resolves to the saved strategy's lambda (4 + floor(3 ln 8) = 10)
    CSAES("LinearPolicy", "CartPole-v1", seed=0).save(tmp_path / "d")
    assert CSAES.load(tmp_path / "d", population_size=10).strategy.population_size == 10


# ---------------------------------------------------------------------------------------------- exact resume
def _resume_and_compare(algo, path, vecnormalize_path, reference, n_workers, total):
    env = VecNormalize.load(str(vecnormalize_path), make_vec_env("Pendulum-v1", n_envs=2))
    resumed = algo.load(path, env=env, n_workers=n_workers)
    assert resumed.strategy.generation < reference.strategy.generation
    resumed.learn(total - resumed.num_timesteps, reset_num_timesteps=False)
    assert_same_training(resumed, reference)


@pytest.mark.parametrize(("algo", "n_workers"), [(CSAES, 1), (CMAES, 1), (SepCMAES, 2)])
def test_checkpoint_inside_a_generation_resumes_exactly(algo, n_workers, tmp_path):
    """CheckpointCallback saves inside a generation (5 x 200 = 1000 steps each): load, continue == uninterrupted."""
    total = 3000
    reference = algo("LinearPolicy", normalized_env(), population_size=5, seed=4, n_workers=n_workers)
    checkpoint = CheckpointCallback(save_freq=350, save_path=str(tmp_path), name_prefix="es", save_vecnormalize=True)
    reference.learn(total, callback=checkpoint)
    saved_at = sorted(int(p.name.split("_")[1]) for p in tmp_path.glob("es_*_steps.zip"))
    steps = next(s for s in saved_at if 1000 < s < 2000)  # inside the second generation
    path = tmp_path / f"es_{steps}_steps.zip"
    loaded = algo.load(path)
    assert loaded.num_timesteps == 1000 and loaded.strategy.generation == 1  # the state at the generation's start
    _resume_and_compare(algo, path, tmp_path / f"es_vecnormalize_{steps}_steps.pkl", reference, n_workers, total)


class _Stop(BaseCallback):
    def __init__(self, at, how):
        super().__init__()
        self.at, self.how = at, how

    def _on_step(self):
        if self.num_timesteps >= self.at:
            if self.how == "interrupt":
                raise KeyboardInterrupt
            if self.how == "sigterm":  # a cluster's preemption: delivered at the next bytecode, mid-generation
                self.how = "sent"
                os.kill(os.getpid(), signal.SIGTERM)
                return True
            return self.how == "sent"
        return True


@pytest.mark.parametrize(
    ("how", "n_workers"), [("interrupt", 1), ("interrupt", 2), ("callback", 1), ("callback", 2), ("sigterm", 1)]
)
def test_save_after_an_interrupted_generation_resumes_exactly(how, n_workers, tmp_path):
    total = 2400
    reference = SepCMAES("LinearPolicy", normalized_env(), population_size=4, seed=7, n_workers=n_workers)
    reference.learn(total)
    model = SepCMAES("LinearPolicy", normalized_env(), population_size=4, seed=7, n_workers=n_workers)
    if how in ("interrupt", "sigterm"):  # SIGTERM: learn turns it into KeyboardInterrupt (before: the process died)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
        with pytest.raises(KeyboardInterrupt):
            model.learn(total, callback=_Stop(1000, how))
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # put back
    else:
        model.learn(total, callback=_Stop(1000, how))
    assert model.num_timesteps == 800 and model.strategy.generation == 1  # the dropped generation never happened
    model.save(tmp_path / "model")
    model.get_env().save(str(tmp_path / "vecnormalize.pkl"))
    _resume_and_compare(SepCMAES, tmp_path / "model.zip", tmp_path / "vecnormalize.pkl", reference, n_workers, total)
    # continuing the interrupted model itself (no save) is exact too
    model.learn(total - model.num_timesteps, reset_num_timesteps=False)
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)


@pytest.mark.parametrize(("where", "signum"), [("tell", signal.SIGINT), ("obs_statistics", signal.SIGINT),
                                              ("tell", signal.SIGTERM)])  # fmt: skip
def test_ctrl_c_inside_the_update_finishes_it_then_stops(where, signum, tmp_path, monkeypatch):
    """SIGINT while the generation's results are applied must not leave a half-applied generation: not in the
    strategy's update (between the mean and the covariance update), and not between the VecNormalize statistics and
    the strategy (before, SIGINT right after the statistics merged dropped the generation but kept its observations in
    VecNormalize, so a benchmark run stopped there resumed to other evaluations). The update ends, then learn raises
    KeyboardInterrupt, and training resumes exactly."""
    total = 2400
    reference = SepCMAES("LinearPolicy", normalized_env(), population_size=4, seed=7)
    reference.learn(total)
    model = SepCMAES("LinearPolicy", normalized_env(), population_size=4, seed=7)

    def interrupting(step):  # SIGINT at the end of the step's second call (in the second generation)
        calls = []

        def wrapped(*args):
            result = step(*args)
            calls.append(None)
            if len(calls) == 2:
                os.kill(os.getpid(), signum)  # the default SIGINT handler raises KeyboardInterrupt at once
            return result

        return wrapped

    if where == "tell":
        model.strategy._adapt_shape = interrupting(model.strategy._adapt_shape)
    else:
        monkeypatch.setattr(obs_statistics, "merge_obs_moments", interrupting(obs_statistics.merge_obs_moments))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job starts with SIGINT ignored
    try:
        with pytest.raises(KeyboardInterrupt):
            model.learn(total)
    finally:
        restored = signal.signal(signal.SIGINT, previous)
        monkeypatch.undo()
    assert model.strategy.generation == 2 and model.num_timesteps == 1600  # the second generation was completed
    assert restored is signal.default_int_handler  # learn put the handler back
    model.strategy.__dict__.pop("_adapt_shape", None)
    model.save(tmp_path / "model")
    model.get_env().save(str(tmp_path / "vecnormalize.pkl"))
    _resume_and_compare(SepCMAES, tmp_path / "model.zip", tmp_path / "vecnormalize.pkl", reference, 1, total)


# ---------------------------------------------------------------------------------------------- archives
def _assert_same_model(loaded, model):
    np.testing.assert_array_equal(loaded.strategy.mean, model.strategy.mean)
    np.testing.assert_array_equal(loaded.strategy.ask(), model.strategy.ask())
    assert loaded.num_timesteps == model.num_timesteps


def test_save_to_an_open_file_object_is_complete(tmp_path):
    model = CMAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(300)
    with open(tmp_path / "m.zip", "wb") as f:  # write-only, not readable
        model.save(f)
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        assert {"data", "policy.pth", STRATEGY_STATE_FILE} <= set(archive.namelist())
    _assert_same_model(CMAES.load(tmp_path / "m.zip"), model)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    _assert_same_model(CMAES.load(buffer), model)


_DISK_FULL = textwrap.dedent(
    """
    import resource, signal, sys
    from sb3_es import CMAES
    path, limit = sys.argv[1], int(sys.argv[2])
    model = CMAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0)
    model.learn(300)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead of killing us
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    try:
        model.save(path)
    except OSError as e:
        print("save failed:", e)
        sys.exit(3)
    """
)


def test_failed_save_keeps_the_previous_checkpoint(tmp_path):
    path = tmp_path / "model.zip"
    good = CMAES("LinearPolicy", "CartPole-v1", population_size=4, seed=1)
    good.save(path)
    before = path.read_bytes()
    with zipfile.ZipFile(path) as archive:  # fail while the strategy state is written, after SB3's members
        limit = sum(info.compress_size for info in archive.infolist() if info.filename != STRATEGY_STATE_FILE) + 200
    result = subprocess.run([sys.executable, "-c", _DISK_FULL, str(path), str(limit)], capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}, timeout=120)  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert "File too large" in result.stdout
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["model.zip"]  # no temporary file left behind
    _assert_same_model(CMAES.load(path), good)


def test_save_to_a_folder_fails_before_writing_anything(tmp_path):
    (tmp_path / "model.zip").mkdir()
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4)
    with pytest.raises(ValueError, match=r"model\.zip' is a folder"):
        model.save(tmp_path / "model.zip")
    assert sorted(os.listdir(tmp_path)) == ["model.zip"] and os.listdir(tmp_path / "model.zip") == []


# ---------------------------------------------------------------------------------------------- runtime settings
_FACTORY_MODULE = """
import gymnasium as gym

def make_env():
    return gym.make("CartPole-v1")
"""


def test_model_with_an_env_factory_loads_where_the_factory_is_missing(tmp_path, monkeypatch):
    name = "sb3_es_test_factory_module"
    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / f"{name}.py").write_text(_FACTORY_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path / "mod"))
    module = importlib.import_module(name)
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0, n_workers=2, env_factory=module.make_env,
                  ray_address="127.0.0.1:1")  # fmt: skip
    model.learn(100)
    model.save(tmp_path / "new")
    model.save(tmp_path / "legacy", include=["env_factory", "ray_address", "n_workers"])  # SB3's include=
    sys.path.remove(str(tmp_path / "mod"))
    del sys.modules[name]
    importlib.invalidate_caches()
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(name)
    obs = np.array([0.01, 0.5, -0.02, -0.3], dtype=np.float32)
    loaded = CSAES.load(tmp_path / "new")
    assert loaded.env_factory is None and loaded.ray_address is None and loaded.n_workers == 1
    assert loaded.predict(obs)[0] == model.predict(obs)[0]
    with pytest.warns(UserWarning, match=r"runtime settings.*env_factory.*not restored"):
        legacy = CSAES.load(tmp_path / "legacy")
    assert legacy.env_factory is None and legacy.n_workers == 1
    np.testing.assert_array_equal(legacy.strategy.mean, model.strategy.mean)
    factory = lambda: __import__("gymnasium").make("CartPole-v1")  # noqa: E731
    for name in ("new", "legacy"):  # given to load, they replace what the file stored (never unpickled)
        again = CSAES.load(tmp_path / name, n_workers=2, env_factory=factory)
        assert again.n_workers == 2 and again.env_factory is factory
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a model file"):
        CSAES.load(tmp_path / "junk.zip")


# ---------------------------------------------------------------------------------------------- state format
def _rewrite_state(src, dst, edit):
    """Copy the zip ``src`` to ``dst`` with ``edit(meta, arrays)`` applied to its strategy state."""
    with zipfile.ZipFile(src) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    with np.load(io.BytesIO(members[STRATEGY_STATE_FILE])) as data:
        arrays = {k: data[k] for k in data.files if k != "__meta__"}
        meta = json.loads(str(data["__meta__"]))
    edit(meta, arrays)
    buffer = io.BytesIO()
    np.savez(buffer, __meta__=np.array(json.dumps(meta)), **arrays)
    members[STRATEGY_STATE_FILE] = buffer.getvalue()
    with zipfile.ZipFile(dst, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)


def test_strategy_state_format_is_checked(tmp_path):
    CMAES("LinearPolicy", "CartPole-v1", population_size=4, seed=0).learn(200).save(tmp_path / "m.zip")
    cases = {
        "missing": (lambda meta, arrays: arrays.pop("C"), r"missing.*'C'"),
        "missing_meta": (lambda meta, arrays: meta["strategy"].pop("n_resets"), r"missing.*'n_resets'"),
        "unknown": (lambda meta, arrays: arrays.update(bogus=np.zeros(2)), r"unknown.*'bogus'"),
        "no_version": (lambda meta, arrays: meta.pop("format_version"), r"format version None.*supported: 2"),
        "future": (lambda meta, arrays: meta.update(format_version=99), r"format version 99.*supported: 2"),
        "development": (lambda meta, arrays: meta.update(format_version=1), r"format version 1.*supported: 2.*development"),
        "layout": (lambda meta, arrays: meta["strategy"].update(state_version=0), r"state_version 0.*reads 1"),
        "no_rng": (lambda meta, arrays: meta["extra"].pop("episode_rng"), r"missing.*'episode_rng'"),
    }
    for name, (edit, match) in cases.items():
        _rewrite_state(tmp_path / "m.zip", tmp_path / f"{name}.zip", edit)
        with pytest.raises(ValueError, match=match):
            CMAES.load(tmp_path / f"{name}.zip")


@pytest.mark.skipif(int(np.__version__.split(".")[0]) < 2, reason="the fixture was pickled under numpy 2, which numpy 1.x "
                    "cannot unpickle (no numpy._core.numeric); CI's oldest-versions env has numpy 1.x")
def test_committed_fixture_still_loads():
    """tests/data/csaes_cartpole_format2.zip (made by tests/data/make_fixtures.py): a file of format 2 loads and
    continues as the saving model would have; the .expected.npz holds what the saving model had."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model = CSAES.load(DATA / "csaes_cartpole_format2.zip")
    with np.load(DATA / "csaes_cartpole_format2.expected.npz") as expected:
        assert model.strategy.generation == expected["generation"] == 3
        assert model.num_timesteps == expected["num_timesteps"]
        assert model.strategy.sigma == expected["sigma"]
        np.testing.assert_array_equal(model.strategy.mean, expected["mean"])
        np.testing.assert_array_equal(model.strategy.ask(), expected["next_ask"])
    np.testing.assert_array_equal(model.policy.get_flat_parameters(), model.strategy.mean.astype(np.float32))


def test_a_file_stores_the_new_keyword_names_and_load_renames_the_former_ones(tmp_path):
    """A saved model stores ``restart_regime`` and ``fitness_reward_clip``; ``load`` given a former name renames it
    with a DeprecationWarning (files of the development versions before the renames are refused by their format)."""
    model = CSAES("LinearPolicy", "Pendulum-v1", population_size=4, seed=0, restart_regime="ipop",
                  restart_kwargs=dict(stagnation_generations=1), fitness_reward_clip=1.0)  # fmt: skip
    model.learn(400)
    model.save(tmp_path / "m")
    saved = json.loads(zipfile.ZipFile(tmp_path / "m.zip").read("data"))
    assert (saved["restart_regime"], saved["fitness_reward_clip"]) == ("ipop", 1.0)
    assert "restarts" not in saved and "clip_reward" not in saved
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = CSAES.load(tmp_path / "m")
    assert (loaded.restart_regime, loaded.fitness_reward_clip) == ("ipop", 1.0)
    assert CSAES.load(tmp_path / "m", fitness_reward_clip=2.0).fitness_reward_clip == 2.0
    with pytest.warns(DeprecationWarning, match="CSAES.load: clip_reward is deprecated"):
        assert CSAES.load(tmp_path / "m", clip_reward=3.0).fitness_reward_clip == 3.0


def test_checkpoint_of_a_restarting_strategy_resumes_exactly(tmp_path):
    """IPOP restarts (the population grows): a checkpoint inside a generation after a restart resumes exactly."""
    kwargs = dict(population_size=4, seed=1, restart_regime="ipop", restart_kwargs=dict(stagnation_generations=1))
    total = 4000
    reference = CSAES("LinearPolicy", normalized_env(), **kwargs)
    checkpoint = CheckpointCallback(save_freq=150, save_path=str(tmp_path), name_prefix="es", save_vecnormalize=True)
    reference.learn(total, callback=checkpoint)
    assert reference.strategy.restarts > 0 and reference.strategy.population_size > 4
    steps = max(int(p.name.split("_")[1]) for p in tmp_path.glob("es_*_steps.zip") if int(p.name.split("_")[1]) < 3000)
    path = tmp_path / f"es_{steps}_steps.zip"
    assert CSAES.load(path).num_timesteps < steps  # saved inside a generation: the state at its start
    _resume_and_compare(CSAES, path, tmp_path / f"es_vecnormalize_{steps}_steps.pkl", reference, 1, total)
