"""Training speed of the deep-RL baselines with one env against two envs in parallel, in one run.

    python benchmarks/drl_vec_env.py [--seconds 20] [--pairs ppo:CartPole-v1 dqn:LunarLander-v3 ...]

The wall-clock table of docs/results (issue "The paper's headline comparisons") puts PPO and DQN beside the ES with
``n_workers=2``; this script says which VecEnv setting is PPO's and DQN's fastest on this machine. Per (algo, env)
it builds the model through rl-zoo3's ExperimentManager from ``hyperparams/baselines/<algo>.yml`` (the campaign's
configs: ``n_envs`` 1, so a DummyVecEnv of one env) and measures training steps/s of ``learn`` three ways:

- ``dummy x1``: the config as the campaign runs it;
- ``dummy x2``: ``n_envs=2`` in one process;
- ``subproc x2``: ``n_envs=2`` in a SubprocVecEnv (``--vec-env subproc`` of the zoo), one process per env, so
  the two envs step on the two cores in parallel.

``n_envs=2`` is not the same algorithm: PPO collects ``2 x n_steps`` transitions per update, and DQN's
``train_freq``/``gradient_steps`` count vector steps, so it makes half the gradient steps per transition. The
speed-ups below are therefore an upper bound on what parallel envs give at equal learning. Each measurement is
``throughput.learn_steps_per_second``: a warm-up ``learn(2000)`` (past DQN's ``learning_starts`` of 100, and at least
one PPO rollout and its update), then one ``learn`` stopped by a callback, so that the timed steps include the updates.
The machine is shared: compare ratios within one run, not absolute figures across runs.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
import warnings
from pathlib import Path

from throughput import learn_steps_per_second  # this folder's script: one learn call stopped by a callback

warnings.filterwarnings("ignore")

#: the campaign's baseline configs
CONFIGS = Path(__file__).resolve().parents[1] / "hyperparams" / "baselines"
#: the pairs measured by default: the discrete tasks of the campaign (PPO and DQN) and one MuJoCo task (PPO)
PAIRS = ["ppo:CartPole-v1", "dqn:CartPole-v1", "ppo:LunarLander-v3", "dqn:LunarLander-v3", "ppo:Hopper-v4"]
#: setting label -> (n_envs, rl-zoo3 vec_env_type)
SETTINGS = {"dummy x1": (1, "dummy"), "dummy x2": (2, "dummy"), "subproc x2": (2, "subproc")}


def steps_per_second(algo: str, env_id: str, n_envs: int, vec_env_type: str, seconds: float) -> float:
    """Training steps/s of ``algo`` on ``env_id`` with the campaign's config and ``n_envs`` envs of ``vec_env_type``."""
    from rl_zoo3.exp_manager import ExperimentManager

    with tempfile.TemporaryDirectory() as folder:
        manager = ExperimentManager(
            argparse.Namespace(), algo, env_id, folder, n_timesteps=10**9, eval_freq=-1, hyperparams=dict(n_envs=n_envs),
            seed=0, verbose=0, vec_env_type=vec_env_type, device="cpu", config=str(CONFIGS / f"{algo}.yml"),
        )  # fmt: skip
        with contextlib.redirect_stdout(io.StringIO()):  # the manager prints its hyperparameters and log path
            model, _ = manager.setup_experiment()
        try:
            return learn_steps_per_second(lambda: model, seconds)
        finally:
            model.get_env().close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="measuring time per setting")
    parser.add_argument("--pairs", nargs="+", default=PAIRS, help="algo:env pairs (algo from hyperparams/baselines)")
    args = parser.parse_args()
    for pair in args.pairs:
        if ":" not in pair:
            raise ValueError(f"--pairs takes algo:env items, e.g. ppo:CartPole-v1; got {pair!r}")
    print(f"{'algo':<6} {'env':<16} " + " ".join(f"{label:>12}" for label in SETTINGS) + "   fastest")
    for pair in args.pairs:
        algo, env_id = pair.split(":", 1)
        rates = {label: steps_per_second(algo, env_id, n, vt, args.seconds) for label, (n, vt) in SETTINGS.items()}
        base = rates["dummy x1"]
        cells = [f"{r:>8.0f} /s" if label == "dummy x1" else f"{r:>6.0f} {r / base:4.2f}x" for label, r in rates.items()]
        print(f"{algo:<6} {env_id:<16} " + " ".join(f"{c:>12}" for c in cells) + f"   {max(rates, key=rates.__getitem__)}")


if __name__ == "__main__":
    main()
