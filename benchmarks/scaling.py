"""Scaling of candidate evaluation: in-process vs 2 worker processes vs 2 Ray actors (local cluster).

    python benchmarks/scaling.py [--steps 300000] [--envs HalfCheetah-v4 CartPole-v1]

Population 32, one episode per candidate; in-process uses a DummyVecEnv of 16 slots, each worker
(process or Ray actor) 16 slots of its own. Prints training steps/s, the speed-up over in-process
and the bytes sent to the workers per generation. Targets on 2 cores (issue "Parallel"): 2
processes >= 1.7x in-process on HalfCheetah and >= 1.5x on CartPole; 2 Ray actors >= 1.5x on
HalfCheetah. The machine is shared: compare within one run.
"""

from __future__ import annotations

import argparse
import time
import warnings

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_es import CSAES

warnings.filterwarnings("ignore")


class _GenerationClock(BaseCallback):
    """Time and num_timesteps at the end of every generation (so worker start-up is not timed)."""

    def __init__(self) -> None:
        super().__init__()
        self.marks: list[tuple[float, int, int]] = []

    def _on_rollout_end(self) -> None:
        pool = self.model._worker_pool
        self.marks.append((time.perf_counter(), self.model.num_timesteps, pool.bytes_sent if pool else 0))

    def _on_step(self) -> bool:
        return True


def measure(env_id: str, steps: int, **kwargs) -> tuple[float, float]:
    """Steps/s of CSAES.learn between the end of its first and last generation, and bytes sent per generation."""
    model = CSAES("LinearPolicy", make_vec_env(env_id, n_envs=16, seed=0), sigma0=0.05, population_size=32, seed=0, **kwargs)
    clock = _GenerationClock()
    model.learn(steps, callback=clock)
    (t0, n0, b0), (t1, n1, b1) = clock.marks[0], clock.marks[-1]
    generations = len(clock.marks) - 1
    return (n1 - n0) / (t1 - t0), (b1 - b0) / max(generations, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300_000, help="training steps per measurement")
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v4", "CartPole-v1"])
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    variants = [("in-process (16 slots)", {}), ("2 processes", dict(n_workers=2, worker_backend="process"))]
    if not args.no_ray:
        variants.append(("2 Ray actors", dict(n_workers=2, worker_backend="ray")))
    print(f"{'env':<16}{'variant':<24}{'steps/s':>10}{'speed-up':>10}{'bytes/gen':>11}")
    for env_id in args.envs:
        base = None
        for name, kwargs in variants:
            rate, sent = measure(env_id, args.steps, **kwargs)
            base = base or rate
            print(f"{env_id:<16}{name:<24}{rate:>10.0f}{rate / base:>9.2f}x{sent:>11.0f}", flush=True)
    if not args.no_ray:
        import ray

        ray.shutdown()


if __name__ == "__main__":
    main()
