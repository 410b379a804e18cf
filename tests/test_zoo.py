"""rl-zoo3 plugin: the real CLIs in subprocesses, the startup hook, and our YAML files."""

import importlib.metadata
import inspect
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("rl_zoo3")

from sb3_es import zoo
from sb3_es.common.hyperparameters import RENAMED_KEYWORDS
from sb3_es.strategies import RestartStrategy, resolve_population_size

ALGOS = list(zoo.ZOO_ALGOS)
#: (major, minor) of the installed rl-zoo3: CI also tests the oldest we declare (2.4)
ZOO_VERSION = tuple(int(part) for part in importlib.metadata.version("rl_zoo3").split(".")[:2])
HYPERPARAMS = Path(zoo.hyperparams_dir())
#: keys the zoo consumes itself (rl_zoo3.exp_manager._preprocess_hyperparams and create_envs)
ZOO_KEYS = {"n_timesteps", "policy", "n_envs", "normalize", "env_wrapper", "env_kwargs", "frame_stack", "callback"}


#: this checkout's startup hook, ahead of the installed copy (which is only as new as the last install)
STARTUP = Path(zoo.__file__).resolve().parent.parent / "startup"


def run(args, cwd, timeout=600, check=True, env=None):
    pythonpath = os.pathsep.join(p for p in (str(STARTUP), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONWARNINGS="ignore", PYTHONPATH=pythonpath, **(env or {}))
    proc = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{args} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Train each ES on CartPole-v1 through ``python -m rl_zoo3.train`` with the flags users pass."""
    folder = tmp_path_factory.mktemp("zoo")
    for algo in ALGOS:
        run(
            ["-m", "rl_zoo3.train", "--algo", algo, "--env", "CartPole-v1", "-n", "3000", "--eval-freq", "1000",
             "--eval-episodes", "3", "--save-freq", "1000", "--seed", "3", "-tb", "tb", "-P", "--vec-env", "dummy",
             "-params", "sigma0:0.2"],
            cwd=folder,
        )  # fmt: skip
    return folder


@pytest.mark.parametrize("algo", ALGOS)
def test_train_writes_what_the_zoo_writes(trained, algo):
    run_dir = trained / "logs" / algo / "CartPole-v1_1"
    assert (run_dir / "CartPole-v1.zip").is_file()
    assert (run_dir / "best_model.zip").is_file()
    assert list(run_dir.glob("rl_model_*_steps.zip"))
    evaluations = np.load(run_dir / "evaluations.npz")
    assert len(evaluations["timesteps"]) >= 2 and evaluations["results"].shape[1] == 3
    assert (run_dir / "CartPole-v1" / "vecnormalize.pkl").is_file()
    config = dict(yaml.load((run_dir / "CartPole-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert config["sigma0"] == 0.2 and config["population_size"] == 4 and config["policy"] == "LinearPolicy"
    assert list((trained / "tb" / "CartPole-v1").glob(f"{algo.upper()}_*")) or list((trained / "tb").rglob("events.*"))
    model = zoo.ZOO_ALGOS[algo].load(run_dir / "CartPole-v1.zip")
    assert model.sigma0 == 0.2 and model.strategy.generation > 0


#: enjoy runs the same code for every ES: the first in the default run, the others with the slow tests
@pytest.mark.parametrize("algo", [ALGOS[0], *(pytest.param(algo, marks=pytest.mark.slow) for algo in ALGOS[1:])])
def test_enjoy_loads_and_plays(trained, algo):
    out = run(["-m", "rl_zoo3.enjoy", "--algo", algo, "--env", "CartPole-v1", "-f", "logs", "-n", "1200", "--no-render"],
              cwd=trained).stdout  # fmt: skip
    assert "Mean reward" in out or "Atari Episode Score" in out or "Episode Reward" in out
    run(["-m", "rl_zoo3.enjoy", "--algo", algo, "--env", "CartPole-v1", "-f", "logs", "-n", "100", "--no-render",
         "--load-best"], cwd=trained)  # fmt: skip


def test_continue_training_resumes_the_strategy(trained):
    source = trained / "logs" / "csa_es" / "CartPole-v1_1" / "CartPole-v1.zip"
    before = zoo.ZOO_ALGOS["csa_es"].load(source)
    # the strategy state belongs to the trained sigma0: the same -params as for training (else a clear ValueError)
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "CartPole-v1", "-n", "1000", "-i", str(source), "-f", "cont",
         "-params", "sigma0:0.2"], cwd=trained)  # fmt: skip
    after = zoo.ZOO_ALGOS["csa_es"].load(trained / "cont" / "csa_es" / "CartPole-v1_1" / "CartPole-v1.zip")
    assert after.strategy.generation > before.strategy.generation  # continued, not restarted at generation 0
    assert after.best_fitness >= before.best_fitness


@pytest.mark.slow
def test_plots_over_our_logs(trained):
    run(["-m", "rl_zoo3.plots.all_plots", "-a", *ALGOS, "-e", "CartPole-v1", "-f", "logs/", "-o", "all", "--no-display"],
        cwd=trained)  # fmt: skip
    assert (trained / "all.pkl").is_file()
    run(["-m", "rl_zoo3.plots.plot_train", "-a", "csa_es", "-e", "CartPole-v1", "-f", "logs/"], cwd=trained)


@pytest.mark.slow
def test_zoo_benchmark_without_hub(trained):
    (trained / "bench").mkdir(exist_ok=True)
    run(["-m", "rl_zoo3.benchmark", "--no-hub", "--log-dir", "logs", "--benchmark-dir", "bench", "-n", "1200"],
        cwd=trained)  # fmt: skip
    table = (trained / "bench" / "benchmark.md").read_text()
    for algo in ALGOS:
        assert re.search(rf"\|{algo}\s*\|CartPole-v1\s*\|", table), table


#: runs an rl-zoo3 script (argv[1], its flags after it) with the Hugging Face Hub replaced by the folder "pushed/"
HUB_STUB = """
import runpy, shutil, sys
from pathlib import Path
import huggingface_hub, huggingface_sb3

pushed = Path("pushed").resolve()
huggingface_hub.HfApi.create_repo = lambda self, repo_id, **kwargs: f"https://hub.invalid/{repo_id}"
huggingface_hub.HfApi.snapshot_download = lambda self, repo_id, local_dir, **kwargs: Path(local_dir).mkdir(parents=True)
huggingface_hub.HfApi.upload_folder = lambda self, repo_id, folder_path, **kw: shutil.copytree(folder_path, pushed / repo_id)
huggingface_sb3.load_from_hub = lambda repo_id, filename: str(pushed / repo_id / filename)
sys.argv = sys.argv[1:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


@pytest.mark.slow
def test_push_to_hub_and_load_from_hub(trained, tmp_path):
    """The files push_to_hub would upload (no network: the Hub API is stubbed), its model card, and the way back."""
    shutil.copytree(trained / "logs" / "csa_es" / "CartPole-v1_1", tmp_path / "logs" / "csa_es" / "CartPole-v1_1")
    run(["-c", HUB_STUB, "rl_zoo3.push_to_hub", "--algo", "csa_es", "--env", "CartPole-v1", "-f", "logs", "-orga", "me",
         "--no-render"], cwd=tmp_path)  # fmt: skip
    repo = tmp_path / "pushed" / "me" / "csa_es-CartPole-v1"
    files = {p.name for p in repo.iterdir()}
    assert files == {".gitattributes", "README.md", "args.yml", "config.yml", "env_kwargs.yml", "results.json",
                     "train_eval_metrics.zip", "vec_normalize.pkl", "csa_es-CartPole-v1.zip",
                     "csa_es-CartPole-v1"}  # fmt: skip
    card = (repo / "README.md").read_text()
    assert "pip install sb3-es rl_zoo3" in card and "`CSAES` (`--algo csa_es`)" in card
    assert "pip install rl_zoo3\n" not in card and "- sb3-es" in card.split("---")[1]  # tags in the card's metadata
    source = zoo.ZOO_ALGOS["csa_es"].load(tmp_path / "logs" / "csa_es" / "CartPole-v1_1" / "CartPole-v1.zip")
    uploaded = zoo.ZOO_ALGOS["csa_es"].load(repo / "csa_es-CartPole-v1.zip")
    np.testing.assert_array_equal(uploaded.strategy.mean, source.strategy.mean)
    assert uploaded.strategy.generation == source.strategy.generation

    run(["-c", HUB_STUB, "rl_zoo3.load_from_hub", "--algo", "csa_es", "--env", "CartPole-v1", "-orga", "me", "-f", "hub_logs"],
        cwd=tmp_path)  # fmt: skip
    downloaded = tmp_path / "hub_logs" / "csa_es" / "CartPole-v1_1"
    assert (downloaded / "CartPole-v1" / "vecnormalize.pkl").is_file()
    downloaded_model = zoo.ZOO_ALGOS["csa_es"].load(downloaded / "CartPole-v1.zip")
    np.testing.assert_array_equal(downloaded_model.strategy.mean, source.strategy.mean)
    run(["-m", "rl_zoo3.enjoy", "--algo", "csa_es", "--env", "CartPole-v1", "-f", "hub_logs", "-n", "50", "--no-render"],
        cwd=tmp_path)  # fmt: skip


def test_model_card_for_our_algos_only(monkeypatch):
    import importlib

    hub = importlib.import_module("huggingface_sb3.push_to_hub")
    metadata = zoo.hub_metadata("CSAES", "CartPole-v1", 500.0, 0.0)
    assert metadata["library_name"] == "stable-baselines3" and "CartPole-v1" in metadata["tags"] and "model-index" in metadata
    monkeypatch.setattr(hub, "generate_metadata", lambda *args: {"tags": list(args[:2])}, raising=False)
    assert zoo.hub_metadata("CSAES", "CartPole-v1", 1.0, 0.0) == {"tags": ["CSAES", "CartPole-v1"]}  # huggingface-sb3 <= 3.0

    def upstream(algo_name, algo_class_name, organization, env_id, mean_reward, std_reward, hyperparams, env_kwargs):
        return f"# {algo_class_name}\nintro\n## Usage\npip install rl_zoo3\n", {"tags": ["x"]}

    card, meta = zoo.sb3_es_model_card(upstream)("cma_es", "CMAES", "me", "Pendulum-v1", 0.0, 0.0, {}, {})
    assert card.startswith("# CMAES\nintro\n## Install\n") and "pip install sb3-es rl_zoo3" in card  # upstream text changed
    assert meta["tags"] == ["x", "sb3-es", "evolution-strategies"]
    ppo = ("ppo", "PPO", "me", "Pendulum-v1", 0.0, 0.0, {}, {})
    assert zoo.sb3_es_model_card(upstream)(*ppo) == upstream(*ppo)  # other algorithms keep upstream's card


@pytest.mark.slow
def test_record_training_and_record_video(tmp_path):
    """record_training runs record_video for the final model and every checkpoint, then joins the videos with ffmpeg."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    ffmpeg = shutil.which("ffmpeg") or pytest.importorskip("imageio_ffmpeg").get_ffmpeg_exe()
    (bin_dir / "ffmpeg").symlink_to(ffmpeg)
    (bin_dir / "python").write_text("#!/bin/sh\nexit 3\n")  # a `python` on PATH that is not this interpreter
    (bin_dir / "python").chmod(0o755)
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "CartPole-v1", "-n", "100", "--save-freq", "100",
         "-params", "n_envs:1"], cwd=tmp_path)  # fmt: skip
    run_dir = tmp_path / "logs" / "csa_es" / "CartPole-v1_1"
    n_checkpoints = len(list(run_dir.glob("rl_model_*_steps.zip")))
    assert n_checkpoints >= 1
    run(["-m", "rl_zoo3.record_training", "--algo", "csa_es", "--env", "CartPole-v1", "-f", "logs", "-n", "20"],
        cwd=tmp_path, env={"PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"})  # fmt: skip
    videos = run_dir / "videos"
    assert len(list(videos.glob("checkpoint-*.mp4"))) == n_checkpoints and len(list(videos.glob("final-model-*.mp4"))) == 1
    assert (videos / "training.mp4").stat().st_size > 1000


@pytest.mark.slow
def test_track_with_wandb_offline(tmp_path):
    """--track: W&B (offline, nothing leaves the machine) receives our TensorBoard scalars."""
    pytest.importorskip("wandb")
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "CartPole-v1", "-n", "200", "--track", "--log-interval", "1"],
        cwd=tmp_path, env={"WANDB_MODE": "offline", "WANDB_SILENT": "true"})  # fmt: skip
    (records,) = tmp_path.glob("wandb/offline-run-*/run-*.wandb")
    data = records.read_bytes()
    assert b"train/sigma" in data and b"rollout/ep_rew_mean" in data and b"csa_es" in data


@pytest.mark.slow
def test_optimize_samples_sigma0_and_population_size(tmp_path):
    out = run(["-m", "rl_zoo3.train", "--algo", "sep_cma_es", "--env", "CartPole-v1", "-n", "3000", "-optimize",
               "--n-trials", "3", "--sampler", "random", "--pruner", "none", "--n-evaluations", "2", "--seed", "5"],
              cwd=tmp_path).stderr  # fmt: skip
    trials = re.findall(r"Trial \d+ finished with value: ([-\d.]+) and parameters: (\{.*?\})", out)
    assert len(trials) == 3, out[-2000:]
    params = [eval(p) for _, p in trials]
    assert all(set(p) - {"restart_from"} == {"sigma0", "population_size", "restart_regime"} for p in params)
    assert all(p["restart_regime"] in zoo.RESTART_CHOICES and ("restart_from" in p) == (p["restart_regime"] != "none")
               for p in params)  # fmt: skip
    assert len({p["sigma0"] for p in params}) == 3


@pytest.mark.slow
def test_restarts_from_the_command_line(tmp_path):
    """-params restart_regime:"'ipop'" restart_kwargs:"dict(...)" reaches the algorithm; the saved model has restarted."""
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "Pendulum-v1", "-n", "6000", "--vec-env", "dummy", "--seed", "1",
         "-params", "restart_regime:'ipop'", "restart_kwargs:dict(stagnation_generations=1, restart_from='best')",
         "population_size:4"], cwd=tmp_path)  # fmt: skip
    model = zoo.ZOO_ALGOS["csa_es"].load(tmp_path / "logs" / "csa_es" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.restart_regime == "ipop" and model.restart_kwargs == {"stagnation_generations": 1, "restart_from": "best"}
    assert model.strategy.restarts >= 1 and model.strategy.population_size == 4 * 2**model.strategy.restarts


@pytest.mark.slow
def test_explicit_registration_entry_point(tmp_path):
    run(["-m", "sb3_es.train", "--algo", "cma_es", "--env", "CartPole-v1", "-n", "500"], cwd=tmp_path)
    assert (tmp_path / "logs" / "cma_es" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


@pytest.mark.slow
def test_conf_flag_still_overrides(tmp_path):
    conf = tmp_path / "mine.yml"
    conf.write_text("CartPole-v1:\n  n_timesteps: 400\n  policy: 'LinearPolicy'\n  sigma0: 0.7\n  population_size: 6\n")
    out = run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "CartPole-v1", "-conf", str(conf)], cwd=tmp_path).stdout
    assert f"Loading hyperparameters from: {conf}" in out
    model = zoo.ZOO_ALGOS["csa_es"].load(tmp_path / "logs" / "csa_es" / "CartPole-v1_1" / "CartPole-v1.zip")
    assert model.sigma0 == 0.7 and model.strategy.population_size == 6


@pytest.mark.slow
def test_atari_ram_is_not_wrapped_for_pixels(tmp_path):
    pytest.importorskip("ale_py")
    # --env-kwargs replaces the YAML's env_kwargs as a whole (rl-zoo3 behaviour), so repeat the RAM settings
    env_kwargs = ["obs_type:'ram'", "frameskip:4", "repeat_action_probability:0.0", "max_num_frames_per_episode:200"]
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "ALE/Pong-v5", "-n", "200", "--env-kwargs", *env_kwargs,
         "-params", "population_size:2", "n_envs:1"], cwd=tmp_path)  # fmt: skip
    model = zoo.ZOO_ALGOS["csa_es"].load(tmp_path / "logs" / "csa_es" / "ALE-Pong-v5_1" / "ALE-Pong-v5.zip")
    assert model.observation_space == gym.spaces.Box(-1.0, 1.0, (128,), np.float32)
    assert model.policy.n_params == 128 * 6


@pytest.mark.slow
@pytest.mark.skipif(ZOO_VERSION < (2, 8), reason="rl-zoo3 reads a YAML's default: entry from 2.8 on (older: 'not found')")
def test_default_entry_trains_any_env(tmp_path):
    """An env without an entry of its own trains with the YAML's ``default:`` (rl-zoo3 stopped before)."""
    out = run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "MountainCarContinuous-v0", "-n", "2000"],
              cwd=tmp_path).stdout  # fmt: skip
    assert "Using 'default' hyperparameters" in out
    run_dir = tmp_path / "logs" / "csa_es" / "MountainCarContinuous-v0_1"
    model = zoo.ZOO_ALGOS["csa_es"].load(run_dir / "MountainCarContinuous-v0.zip")
    assert model.policy.n_params == 2 and model.strategy.population_size == 4 + int(3 * np.log(2)) == 6
    assert model.sigma0 == 0.1 and model.strategy.generation >= 1
    assert (run_dir / "MountainCarContinuous-v0" / "vecnormalize.pkl").is_file()


@pytest.mark.slow
def test_eval_env_gets_the_yaml_env_kwargs(tmp_path):
    """The plain Atari command: eval env, ``args.yml`` and so ``enjoy`` use the YAML's ``obs_type: ram``."""
    pytest.importorskip("ale_py")
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "ALE/Pong-v5", "-n", "1", "--eval-freq", "500",
         "--eval-episodes", "1", "-params", "population_size:2", "n_envs:1"], cwd=tmp_path)  # fmt: skip
    run_dir = tmp_path / "logs" / "csa_es" / "ALE-Pong-v5_1"
    assert len(np.load(run_dir / "evaluations.npz")["timesteps"]) >= 1
    args = dict(yaml.load((run_dir / "ALE-Pong-v5" / "args.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert args["env_kwargs"] == {"obs_type": "ram", "frameskip": 4, "repeat_action_probability": 0.0}
    run(["-m", "rl_zoo3.enjoy", "--algo", "csa_es", "--env", "ALE/Pong-v5", "-f", "logs", "-n", "50", "--no-render"],
        cwd=tmp_path)  # fmt: skip


def test_atari_fallback_and_env_kwargs_sharing_in_process(tmp_path):
    """Games without an entry get ``atari:``; the eval env's kwargs follow the YAML unless given on the CLI."""
    pytest.importorskip("ale_py")
    import argparse

    zoo.register()
    import rl_zoo3.import_envs  # noqa: F401  (registers the ALE envs)
    from rl_zoo3.exp_manager import ExperimentManager

    ram = {"obs_type": "ram", "frameskip": 4, "repeat_action_probability": 0.0}
    manager = ExperimentManager(argparse.Namespace(env_kwargs=None), "csa_es", "ALE/Breakout-v5", str(tmp_path))
    hyperparams, _ = manager.read_hyperparameters()
    assert hyperparams["env_wrapper"] == "sb3_es.wrappers.RamScaleWrapper" and hyperparams["sigma0"] == 1.0
    manager._preprocess_hyperparams(hyperparams)
    assert manager.env_kwargs == manager.eval_env_kwargs == manager.args.env_kwargs == ram
    mine = {"obs_type": "ram"}
    manager = ExperimentManager(argparse.Namespace(env_kwargs=None), "csa_es", "ALE/Breakout-v5", str(tmp_path),
                                eval_env_kwargs=mine)  # fmt: skip
    manager._preprocess_hyperparams(manager.read_hyperparameters()[0])
    assert manager.eval_env_kwargs == mine and manager.env_kwargs == ram


def test_startup_hook_is_lazy_and_idempotent(tmp_path):
    code = (
        "import sys, sb3_es_startup; sb3_es_startup.install(); sb3_es_startup.install();"
        "print(sum(type(f).__name__ == 'ZooFinder' for f in sys.meta_path),"
        " 'torch' in sys.modules, 'rl_zoo3' in sys.modules, 'sb3_es' in sys.modules)"
    )
    assert run(["-c", code], cwd=tmp_path).stdout.split() == ["1", "False", "False", "False"]
    code = (
        "import rl_zoo3.utils as u, rl_zoo3.hyperparams_opt as h;"
        "print(*sorted(set(u.ALGOS) & {'csa_es', 'sep_cma_es', 'cma_es'}), 'csa_es' in h.HYPERPARAMS_SAMPLER)"
    )
    assert run(["-c", code], cwd=tmp_path).stdout.split() == ["cma_es", "csa_es", "sep_cma_es", "True"]


def _entries():
    for algo in ALGOS:
        for env_id, params in yaml.safe_load((HYPERPARAMS / f"{algo}.yml").read_text()).items():
            yield algo, env_id, params


def test_every_yaml_key_is_accepted():
    for algo, env_id, params in _entries():
        cls = zoo.ZOO_ALGOS[algo]
        accepted = set(inspect.signature(cls.__init__).parameters) | ZOO_KEYS
        unknown = set(params) - accepted
        assert not unknown, f"{algo}.yml {env_id}: unknown keys {unknown}"
        assert not set(params) & set(RENAMED_KEYWORDS), f"{algo}.yml {env_id}: a deprecated key"
        assert params["policy"] in cls.policy_aliases
        assert params["sigma0"] > 0
        resolve_population_size(params["population_size"], 8)
        if "normalize" in params:
            assert eval(params["normalize"]) == {"norm_obs": True, "norm_reward": False}


def test_every_env_id_exists():
    pytest.importorskip("ale_py")
    import ale_py

    gym.register_envs(ale_py)
    expected = {"CartPole-v1", "Acrobot-v1", "Pendulum-v1", "LunarLander-v3", "BipedalWalker-v3", "Humanoid-v4"}
    seen = set()
    for _, env_id, _ in _entries():
        if env_id in ("default", "atari"):  # rl-zoo3's fallbacks, not env ids
            continue
        assert env_id in gym.registry, env_id
        seen.add(env_id)
    assert expected <= seen
    assert sum(e.startswith("ALE/") for e in seen) == 9


#: keys of one algorithm's YAML that the others do not have (with the comment lines right above them): CMA-ES's update
#: rule on HalfCheetah, the clipped (identity) output of CSA-ES and sep-CMA-ES on BipedalWalker
OWN_KEYS = {"cma_es": ("  update_rule: ",), "csa_es": ("  policy_kwargs: ",), "sep_cma_es": ("  policy_kwargs: ",)}


def _without_own_keys(algo, body):
    """A YAML body without ``algo``'s own keys (:data:`OWN_KEYS`) and the comment lines right above them."""
    kept = []
    for line in body.splitlines(keepends=True):
        if line.startswith(OWN_KEYS[algo]):
            while kept and kept[-1].startswith("  # "):
                kept.pop()
            continue
        kept.append(line)
    return "".join(kept)


def test_three_yaml_files_share_the_paper_settings():
    bodies = [_without_own_keys(algo, (HYPERPARAMS / f"{algo}.yml").read_text().split("\n", 1)[1]) for algo in ALGOS]
    assert bodies[0] == bodies[1] == bodies[2]


def test_bipedalwalker_output_is_clipped_for_csa_and_sep_and_tanh_for_cma():
    # identity-and-clip (the paper's code) measured better for CSA-ES and sep-CMA-ES, not for CMA-ES (NOTES.md)
    for algo in ALGOS:
        entries = yaml.safe_load((HYPERPARAMS / f"{algo}.yml").read_text())
        clipped = {env_id for env_id, params in entries.items() if "squash_output=False" in params.get("policy_kwargs", "")}
        assert clipped == (set() if algo == "cma_es" else {"BipedalWalker-v3"}), algo


def test_cma_es_uses_the_paper_update_on_halfcheetah_only():
    # the paper's update beat the canonical one on HalfCheetah-v4 and was level on Hopper, Walker2d and
    # BipedalWalker (docs/cma_es.md): the canonical update (CMAES's default) stays there and everywhere else
    entries = yaml.safe_load((HYPERPARAMS / "cma_es.yml").read_text())
    paper = {env_id for env_id, params in entries.items() if "update_rule" in params}
    assert paper == {"HalfCheetah-v4", "HalfCheetah-v5"}
    assert {entries[env_id]["update_rule"] for env_id in paper} == {"paper"}
    assert inspect.signature(zoo.ZOO_ALGOS["cma_es"].__init__).parameters["update_rule"].default == "canonical"


def test_fallback_entries():
    for algo in ALGOS:
        params = yaml.safe_load((HYPERPARAMS / f"{algo}.yml").read_text())
        assert params["default"] == {"n_timesteps": 1e6, "policy": "LinearPolicy", "sigma0": 0.1, "population_size": "default",
                                     "n_envs": 4, "normalize": "dict(norm_obs=True, norm_reward=False)"}  # fmt: skip
        assert params["atari"] == params["ALE/Pong-v5"]


def test_paper_budgets_and_offsets():
    params = yaml.safe_load((HYPERPARAMS / "csa_es.yml").read_text())
    assert params["HalfCheetah-v4"]["n_timesteps"] == 3e6 and params["Hopper-v4"]["n_timesteps"] == 1e6
    assert params["Humanoid-v5"]["alive_bonus_offset"] == -5.0 and params["Ant-v4"]["alive_bonus_offset"] == -1.0
    assert "alive_bonus_offset" not in params["HalfCheetah-v4"]
    for algo in ("csa_es", "sep_cma_es", "cma_es"):  # the paper's code clips BipedalWalker's training reward
        entries = yaml.safe_load((HYPERPARAMS / f"{algo}.yml").read_text())
        assert entries["BipedalWalker-v3"]["fitness_reward_clip"] == 1.0
        assert "fitness_reward_clip" not in entries["Walker2d-v4"]
    assert params["ALE/Pong-v5"]["env_kwargs"] == {"obs_type": "ram", "frameskip": 4, "repeat_action_probability": 0.0}


def test_atari_entries_state_the_games_own_episode_bound():
    """ALE v5 has no TimeLimit but ends episodes after max_num_frames_per_episode frames: the YAML says so, so that
    training neither warns about an unbounded env nor cuts episodes shorter than the game does."""
    pytest.importorskip("ale_py")
    import ale_py

    gym.register_envs(ale_py)
    for algo, env_id, params in _entries():
        if env_id == "atari" or env_id.startswith("ALE/"):
            spec = gym.spec("ALE/Pong-v5" if env_id == "atari" else env_id)
            assert spec.max_episode_steps is None
            frames = spec.kwargs["max_num_frames_per_episode"]
            assert params["max_episode_steps"] == frames // params["env_kwargs"]["frameskip"] == 27000, (algo, env_id)


def test_zoo_takes_restart_regime_and_still_the_former_restarts_key(tmp_path):
    """YAML / -params hyperparameters (in process, as rl_zoo3.train builds the model) and a stored optuna trial: the
    new key as is, the former one renamed with a DeprecationWarning."""
    import argparse
    import warnings

    from rl_zoo3.exp_manager import ExperimentManager

    zoo.register()
    for key in ("restart_regime", "restarts"):
        manager = ExperimentManager(argparse.Namespace(env_kwargs=None), "csa_es", "Pendulum-v1", str(tmp_path / key),
                                    hyperparams={key: "ipop", "population_size": 4}, verbose=0)  # fmt: skip
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            model, _ = manager.setup_experiment()
        deprecations = [w for w in record if "restarts is deprecated, use restart_regime" in str(w.message)]
        assert [w.category for w in deprecations] == [DeprecationWarning] * (key == "restarts")
        assert model.restart_regime == "ipop" and isinstance(model.strategy, RestartStrategy)
        model.get_env().close()
    converted = {"sigma0": 0.1, "restart_regime": "bipop", "restart_kwargs": {"restart_from": "best"}}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        assert zoo.convert_es_params({"sigma0": 0.1, "restart_regime": "bipop", "restart_from": "best"}) == converted
    with pytest.warns(DeprecationWarning, match="the optuna trial's params: restarts is deprecated, use restart_regime"):
        assert zoo.convert_es_params({"sigma0": 0.1, "restarts": "bipop", "restart_from": "best"}) == converted


def test_ram_wrapper_scales_and_refuses_pixels():
    pytest.importorskip("ale_py")
    import ale_py

    from sb3_es.wrappers import RamScaleWrapper

    gym.register_envs(ale_py)
    env = RamScaleWrapper(gym.make("ALE/Pong-v5", obs_type="ram", frameskip=4, repeat_action_probability=0.0))
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (128,) and -1 <= obs.min() <= obs.max() <= 1
    np.testing.assert_allclose(env.observation(np.array([0, 255] * 64, dtype=np.uint8))[:2], [-1.0, 1.0])
    with pytest.raises(ValueError, match="obs_type='ram'"):
        RamScaleWrapper(gym.make("ALE/Pong-v5"))


@pytest.mark.parametrize("game", ["Boxing", "Pong", "SpaceInvaders", "Seaquest", "Qbert"])
def test_ale_episodes_without_sticky_actions_depend_on_neither_seed_nor_history(game):
    # what lets RamScaleWrapper seed the ALE only once: the same actions give the same observations and rewards
    # after reset(seed=1), reset(seed=2) and an unseeded reset that follows other episodes
    pytest.importorskip("ale_py")
    import ale_py

    gym.register_envs(ale_py)
    env = gym.make(f"ALE/{game}-v5", obs_type="ram", frameskip=4, repeat_action_probability=0.0)
    actions = np.random.default_rng(0).integers(env.action_space.n, size=400)

    def episode(seed):
        trace = [env.reset(seed=seed)[0]]
        for action in actions:
            obs, reward, terminated, truncated, _ = env.step(action)
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                break
        return np.concatenate(trace)

    first = episode(1)
    np.testing.assert_array_equal(episode(2), first)
    np.testing.assert_array_equal(episode(None), first)
    env.close()


def test_ram_wrapper_seeds_a_deterministic_ale_once(monkeypatch):
    pytest.importorskip("ale_py")
    import ale_py

    from sb3_es.wrappers import RamScaleWrapper

    gym.register_envs(ale_py)
    loads = {}
    for sticky in (0.0, 0.25):
        env = RamScaleWrapper(gym.make("ALE/Pong-v5", obs_type="ram", frameskip=4, repeat_action_probability=sticky))
        load_game = env.unwrapped.load_game
        loads[sticky] = 0

        def counting_load_game(sticky=sticky, load_game=load_game):
            loads[sticky] += 1
            load_game()

        monkeypatch.setattr(env.unwrapped, "load_game", counting_load_game)
        assert env.seed_once == (sticky == 0.0)
        observations = [env.reset(seed=seed)[0] for seed in (3, 4, 5)]
        np.testing.assert_array_equal(observations[0], observations[2])
        env.close()
    # the ROM reload of a seeded reset (0.3-0.4 s) happens once without sticky actions, at every seed with them
    assert loads == {0.0: 1, 0.25: 3}
    stochastic_skip = RamScaleWrapper(gym.make("ALE/Pong-v5", obs_type="ram", frameskip=(2, 5), repeat_action_probability=0.0))
    assert not stochastic_skip.seed_once


def test_ram_wrapper_is_rebuilt_for_workers_and_evaluation():
    # the zoo's Atari setting: the evaluation callback and the workers rebuild the env from its spec
    pytest.importorskip("ale_py")
    from stable_baselines3.common.env_util import is_wrapped, make_vec_env

    from sb3_es.common.workers import make_env_factory
    from sb3_es.wrappers import RamScaleWrapper

    kwargs = {"obs_type": "ram", "frameskip": 4, "repeat_action_probability": 0.0}
    venv = make_vec_env("ALE/Pong-v5", n_envs=1, env_kwargs=kwargs, wrapper_class=RamScaleWrapper)
    env = make_env_factory(venv, None)()
    assert is_wrapped(env, RamScaleWrapper)
    assert env.observation_space == venv.observation_space
    np.testing.assert_array_equal(env.reset(seed=3)[0], venv.envs[0].reset(seed=3)[0])
    env.close()
    venv.close()


@pytest.mark.slow
def test_wheel_ships_the_hook_and_the_yaml(tmp_path):
    import zipfile

    root = Path(zoo.__file__).parent.parent
    run(["-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(root)], cwd=tmp_path)
    (wheel,) = tmp_path.glob("sb3_es-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {"sb3_es.pth", "sb3_es.start", "sb3_es_startup.py", *(f"sb3_es/hyperparams/{a}.yml" for a in ALGOS)}
    assert expected <= names
    with zipfile.ZipFile(wheel) as z:
        assert z.read("sb3_es.start").decode().strip() == "sb3_es_startup:install"
        assert z.read("sb3_es.pth").decode().startswith("import sb3_es_startup")


BASELINES = {"ars_v1": "ars", "ars_v2": "ars", "dqn": "dqn", "dqn_linear": "dqn", "ppo": "ppo", "ppo_linear": "ppo",
             "sac": "sac", "sac_linear": "sac"}  # fmt: skip


@pytest.mark.parametrize("name", list(BASELINES))
def test_baseline_configs_are_accepted(name):
    from rl_zoo3.utils import ALGOS as ZOO

    cls = ZOO[BASELINES[name]]
    config = yaml.safe_load((HYPERPARAMS / "baselines" / f"{name}.yml").read_text())
    assert "CartPole-v1" in config or "Pendulum-v1" in config
    accepted = set(inspect.signature(cls.__init__).parameters) | ZOO_KEYS | {"policy_kwargs"}
    for env_id, params in config.items():
        assert env_id in gym.registry or env_id.startswith("ALE/"), env_id
        assert not set(params) - accepted, f"{name} {env_id}: {set(params) - accepted}"
        assert isinstance(params["n_timesteps"], float) and params["n_timesteps"] >= 5e5
        if "policy_kwargs" in params:
            from torch import nn  # noqa: F401  (the zoo evaluates policy_kwargs with nn in scope)

            assert isinstance(eval(params["policy_kwargs"]), dict)


@pytest.mark.slow
def test_ars_baseline_runs_through_the_zoo(tmp_path):
    conf = HYPERPARAMS / "baselines" / "ars_v2.yml"
    run(["-m", "rl_zoo3.train", "--algo", "ars", "--env", "CartPole-v1", "-n", "2000", "-conf", str(conf)], cwd=tmp_path)
    assert (tmp_path / "logs" / "ars" / "CartPole-v1_1" / "CartPole-v1" / "vecnormalize.pkl").is_file()


@pytest.mark.slow
def test_workers_from_the_zoo_command_line(tmp_path):
    run(["-m", "rl_zoo3.train", "--algo", "csa_es", "--env", "CartPole-v1", "-n", "1000", "-params", "n_workers:2"],
        cwd=tmp_path)  # fmt: skip
    run_dir = tmp_path / "logs" / "csa_es" / "CartPole-v1_1"
    config = dict(yaml.load((run_dir / "CartPole-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert config["n_workers"] == 2
    model = zoo.ZOO_ALGOS["csa_es"].load(run_dir / "CartPole-v1.zip")
    assert model.strategy.generation > 0
    assert model.n_workers == 1  # a runtime setting: not saved with the model (pass it to load again)
