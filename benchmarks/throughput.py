"""Training throughput: sb3-es vs raw DummyVecEnv stepping vs sb3-contrib ARS, in one run.

    python benchmarks/throughput.py [--seconds 8] [--envs CartPole-v1 Swimmer-v4 HalfCheetah-v4 ALE/Boxing-v5]

For every env it prints steps/s of (1) raw stepping of a DummyVecEnv with the same ``n_envs``
and constant actions, (2) CSAES / SepCMAES / CMAES ``learn`` on that VecEnv, (3) sb3-contrib
ARS ``learn`` (its default single-env evaluation), and the ratios. Targets (issue "Core"):
training >= 0.8x raw on each env, >= 5x ARS on CartPole and >= 2x ARS on HalfCheetah.

ALE/Boxing-v5 is the Atari-from-RAM setting of ``hyperparams/*.yml`` (``obs_type="ram"``, frameskip 4, no
sticky actions, :class:`sb3_es.wrappers.RamScaleWrapper`, VecNormalize of the observations, 8 envs), raw
stepping of the same wrapped VecEnv beside it. Its population is 16 here, not the YAML's 128, so that a
generation (about 1 800 steps per episode) fits in the measuring time; the cost per step does not depend
on the population size.
The machine is shared: compare ratios within one run, not absolute figures across runs.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.wrappers import RamScaleWrapper

warnings.filterwarnings("ignore")

#: env id -> (n_envs, population_size, sigma0) used for both raw stepping and training
SETTINGS = {
    "CartPole-v1": (8, 16, 0.1),
    "Swimmer-v4": (8, 16, 0.1),
    "HalfCheetah-v4": (8, 16, 0.05),
    "ALE/Boxing-v5": (8, 16, 1.0),
}

#: env id -> how the YAML builds it (make_vec_env keywords, VecNormalize of the observations)
ATARI_RAM = dict(
    env_kwargs=dict(obs_type="ram", frameskip=4, repeat_action_probability=0.0), wrapper_class=RamScaleWrapper
)
BUILD = {"ALE/Boxing-v5": (ATARI_RAM, True)}


def make_env(env_id: str, n_envs: int) -> VecEnv:
    """The VecEnv of ``env_id`` as training uses it (the same for raw stepping and for ``learn``)."""
    if env_id.startswith("ALE/"):
        import ale_py
        import gymnasium as gym

        gym.register_envs(ale_py)
    kwargs, normalize = BUILD.get(env_id, ({}, False))
    env = make_vec_env(env_id, n_envs=n_envs, seed=0, **kwargs)
    return VecNormalize(env, norm_reward=False) if normalize else env


def raw_steps_per_second(env_id: str, n_envs: int, seconds: float) -> float:
    env = make_env(env_id, n_envs)
    action = np.stack([env.action_space.sample() * 0 for _ in range(n_envs)])
    env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            env.step(action)
        steps += 100 * n_envs
    return steps / (time.perf_counter() - start)


class _TimeUp(Exception):
    pass


class _StopAfter(BaseCallback):
    """Stop ``learn`` once ``seconds`` have passed since the first step; remember steps and time at that step.

    :param seconds: measuring time
    :param raise_when_done: raise :class:`_TimeUp` instead of returning False (sb3-contrib's ARS ignores the
        return value of ``on_step``)
    """

    def __init__(self, seconds: float, raise_when_done: bool = False) -> None:
        super().__init__()
        self.seconds, self.raise_when_done = seconds, raise_when_done
        self.start: float | None = None
        self.steps_at_start = 0
        self.last = 0.0  # time and step count at the latest step
        self.last_steps = 0

    def steps_per_second(self) -> float:
        """Steps/s between the first and the latest step seen (an ES drops an unfinished generation's steps from
        ``num_timesteps`` when ``learn`` stops inside it, so the count is taken here, while they run)."""
        assert self.start is not None
        return (self.last_steps - self.steps_at_start) / (self.last - self.start)

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if self.start is None:
            self.start, self.steps_at_start = now, self.model.num_timesteps
        self.last, self.last_steps = now, self.model.num_timesteps
        if now - self.start < self.seconds:
            return True
        if self.raise_when_done:
            raise _TimeUp
        return False


def learn_steps_per_second(make_model, seconds: float, raise_when_done: bool = False) -> float:
    """Steps/s of one ``learn`` call stopped by a callback after ``seconds`` (setup before its first step excluded).

    One call, as a user trains: chunks of ``learn(5000)`` would add a ``learn`` setup (a seeded reset of every env)
    per chunk and cut generations that are longer than a chunk (a Boxing generation of 16 is ~28 000 steps).
    """
    model = make_model()
    model.learn(2000)  # warm-up (imports, first allocations)
    stop = _StopAfter(seconds, raise_when_done)
    try:
        model.learn(10**12, callback=stop, reset_num_timesteps=False)
    except _TimeUp:
        pass
    return stop.steps_per_second()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="measuring time per entry")
    parser.add_argument("--envs", nargs="+", default=list(SETTINGS))
    parser.add_argument("--algos", nargs="+", default=["csa_es", "sep_cma_es", "cma_es"])
    args = parser.parse_args()
    algos = {"csa_es": CSAES, "sep_cma_es": SepCMAES, "cma_es": CMAES}
    try:
        from sb3_contrib import ARS
    except ImportError:  # pragma: no cover
        ARS = None

    print(f"{'env':<16}{'n_envs':>7}{'raw':>10}  " + "".join(f"{a:>12}" for a in args.algos) + f"{'ARS':>10}")
    rows = []
    for env_id in args.envs:
        n_envs, pop, sigma0 = SETTINGS.get(env_id, (8, 16, 0.1))
        raw = raw_steps_per_second(env_id, n_envs, args.seconds)
        es = {}
        for name in args.algos:
            cls = algos[name]
            es[name] = learn_steps_per_second(
                lambda cls=cls, env_id=env_id, n_envs=n_envs, sigma0=sigma0, pop=pop: cls(
                    "LinearPolicy", make_env(env_id, n_envs), sigma0=sigma0, population_size=pop, seed=0
                ),
                args.seconds,
            )
        ars = float("nan")
        if ARS is not None:
            ars = learn_steps_per_second(lambda env_id=env_id: ARS("LinearPolicy", make_env(env_id, 1), seed=0, verbose=0),
                                         args.seconds, raise_when_done=True)  # fmt: skip
        rows.append((env_id, n_envs, raw, es, ars))
        print(f"{env_id:<16}{n_envs:>7}{raw:>10.0f}  " + "".join(f"{es[a]:>12.0f}" for a in args.algos) + f"{ars:>10.0f}")
    print("\nratios (training / raw, training / ARS):")
    for env_id, _, raw, es, ars in rows:
        cells = "  ".join(f"{a}: {es[a] / raw:.2f}x raw, {es[a] / ars:.1f}x ARS" for a in args.algos)
        print(f"  {env_id:<16}{cells}")


if __name__ == "__main__":
    main()
