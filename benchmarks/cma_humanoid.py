"""Full CMA-ES at Humanoid size: CMAES vs SepCMAES training throughput, interleaved in one run.

    python benchmarks/cma_humanoid.py [--rounds 3] [--generations 20] [--variants cma sep cma_sync] [--warm-start MODEL.zip]

Humanoid-v4's linear policy has n = 376 x 17 = 6392 weights; the settings (sigma0, population 128,
n_envs, observation normalization, alive_bonus_offset) are read from hyperparams/cma_es.yml, and
training runs in-process. Each round trains every variant for ``--generations`` generations (default:
two eigendecomposition intervals of full CMA at lambda 128), one variant after the other, on its own
model that carries over between rounds; the CMA variants end each round with ``strategy.close()``
(waiting for a running background decomposition) so that no CMA work overlaps another variant's
time. Variants: ``cma`` = CMAES with the background eigendecomposition (the default at this n),
``cma_sync`` = CMAES with the decomposition computed in ``tell`` (the code before the background
thread), ``sep`` = SepCMAES. Printed per round and in total: environment steps/s, seconds spent in
the strategy (ask + tell, waits for the decomposition included) and the ratios to SepCMAES.
``--warm-start`` starts every variant from a saved Humanoid-v4 model (any of the three ES, e.g. the end of a
1e7-step campaign run): its weights become the initial mean (sigma and C fresh, as at m0 = 0) and its
``vecnormalize.pkl`` (rl-zoo3's layout: ``<folder of the zip>/Humanoid-v4/vecnormalize.pkl``, or
``--warm-vecnormalize``) the initial observation statistics, so the rounds measure the long episodes of late
training instead of the ~45-step falls of the first generations.
Target (issue 11, section 3): CMAES >= 0.8x SepCMAES. The machine is shared: only ratios within one
run are meaningful.
"""

from __future__ import annotations

import argparse
import pathlib
import time
import warnings
from dataclasses import dataclass

import yaml
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecNormalize

import sb3_es.strategies.cma as cma_module
from sb3_es.common import decomposition_thread
from sb3_es import CMAES, SepCMAES

warnings.filterwarnings("ignore")

ENV_ID = "Humanoid-v4"
HYPERPARAMS = pathlib.Path(__file__).resolve().parent.parent / "hyperparams" / "cma_es.yml"


#: seconds: each background decomposition's own duration, and the caller's waits for one
TIMES: dict[str, list[float]] = {"decomposition": [], "wait": []}


def instrument_background_decomposition() -> None:
    """Record how long every background eigendecomposition takes and how long the caller waits for one."""
    pending_class = decomposition_thread.ThreadedDecomposition
    run, join = pending_class.compute, pending_class.join

    def timed_run(self, *args):
        start = time.perf_counter()
        try:
            run(self, *args)
        finally:
            TIMES["decomposition"].append(time.perf_counter() - start)

    def timed_join(self):
        start = time.perf_counter()
        try:
            join(self)
        finally:
            TIMES["wait"].append(time.perf_counter() - start)

    pending_class.compute, pending_class.join = timed_run, timed_join


def settings() -> dict:
    with open(HYPERPARAMS) as f:
        config = dict(yaml.safe_load(f)[ENV_ID])
    normalize = config.pop("normalize", None)
    if isinstance(normalize, str):  # rl-zoo3 writes it as "dict(norm_obs=True, norm_reward=False)"
        normalize = eval(normalize, {"__builtins__": {}}, {"dict": dict})
    return {
        "n_envs": int(config["n_envs"]),
        "normalize": normalize if isinstance(normalize, dict) else ({} if normalize else None),
        "kwargs": {k: config[k] for k in ("sigma0", "population_size", "alive_bonus_offset") if k in config},
    }


@dataclass
class WarmStart:
    """A saved model's policy weights (initial mean) and VecNormalize statistics (initial observation statistics)."""

    model_zip: pathlib.Path
    vecnormalize: pathlib.Path

    def env(self, venv):
        env = VecNormalize.load(str(self.vecnormalize), venv)
        env.training = True  # the statistics keep updating, as in the run they come from
        return env

    def apply(self, model) -> None:
        _, params, _ = load_from_zip_file(self.model_zip, device="cpu")
        model.policy.load_state_dict(params["policy"])
        model.strategy.set_mean(model.policy.get_flat_parameters())


class Variant:
    """One model, trained a few generations at a time; steps, wall time and strategy time are summed."""

    def __init__(self, name: str, seed: int, warm: WarmStart | None = None) -> None:
        self.name = name
        s = settings()
        env = make_vec_env(ENV_ID, n_envs=s["n_envs"], seed=seed)
        if warm is not None:
            env = warm.env(env)
        elif s["normalize"] is not None:
            env = VecNormalize(env, **s["normalize"])
        cls = SepCMAES if name == "sep" else CMAES
        saved = cma_module.BACKGROUND_MIN_N
        if name == "cma_sync":
            cma_module.BACKGROUND_MIN_N = 10**9  # the strategy reads it once, when it is created
        try:
            self.model = cls("LinearPolicy", env, seed=seed, **s["kwargs"])
        finally:
            cma_module.BACKGROUND_MIN_N = saved
        if warm is not None:
            warm.apply(self.model)
        self.strategy_seconds = 0.0
        strategy = self.model.strategy
        ask, tell = strategy.ask, strategy.tell

        def timed_ask():
            start = time.perf_counter()
            try:
                return ask()
            finally:
                self.strategy_seconds += time.perf_counter() - start

        def timed_tell(solutions, fitness):
            start = time.perf_counter()
            try:
                tell(solutions, fitness)
            finally:
                self.strategy_seconds += time.perf_counter() - start

        strategy.ask, strategy.tell = timed_ask, timed_tell  # type: ignore[method-assign]
        self.steps = 0
        self.seconds = 0.0

    def run(self, generations: int) -> tuple[int, float, float, float]:
        """Train ``generations`` generations; returns (steps, wall seconds, strategy seconds, seconds of the
        final wait for a running decomposition) of this chunk."""
        model, strategy = self.model, self.model.strategy
        steps0, strategy0, start = model.num_timesteps, self.strategy_seconds, time.perf_counter()
        target = strategy.generation + generations
        while strategy.generation < target:
            model.learn(1, reset_num_timesteps=False)  # one generation per call
        close_start = time.perf_counter()
        if hasattr(strategy, "close"):
            strategy.close()  # no decomposition keeps running into another variant's time
        closing = time.perf_counter() - close_start
        self.strategy_seconds += closing
        seconds = time.perf_counter() - start
        steps = model.num_timesteps - steps0
        self.steps += steps
        self.seconds += seconds
        return steps, seconds, self.strategy_seconds - strategy0, closing


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--generations", type=int, default=0, help="per variant and round (0: two decomposition intervals)")
    parser.add_argument("--variants", nargs="+", default=["cma", "sep", "cma_sync"], choices=["cma", "sep", "cma_sync"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warm-start", type=pathlib.Path, default=None, help="a saved Humanoid-v4 model (.zip)")
    parser.add_argument("--warm-vecnormalize", type=pathlib.Path, default=None,
                        help="its VecNormalize statistics (default: <zip folder>/Humanoid-v4/vecnormalize.pkl)")  # fmt: skip
    args = parser.parse_args()
    warm = None
    if args.warm_start is not None:
        pkl = args.warm_vecnormalize or args.warm_start.parent / ENV_ID / "vecnormalize.pkl"
        warm = WarmStart(args.warm_start, pkl)
        print(f"warm start from {args.warm_start} and {pkl}")
    instrument_background_decomposition()
    variants = [Variant(name, args.seed, warm) for name in args.variants]
    cma = next((v for v in variants if v.name != "sep"), None)
    interval = cma.model.strategy.eigen_interval if cma is not None else 10
    generations = args.generations or 2 * interval
    # the first round is one generation shorter: every round then ends one generation before a
    # background decomposition is adopted, so the final wait is the one the next generation would
    # have had anyway (ending right after an adoption would expose a whole decomposition)
    lengths = [generations - 1 if r == 0 and generations % interval == 0 else generations for r in range(args.rounds)]
    n = variants[0].model.policy.n_params
    print(f"{ENV_ID}: n = {n}, settings {settings()}, eigendecomposition every {interval} generations")
    print(f"generations per variant and round {lengths}, order {args.variants}", flush=True)
    for r, length in enumerate(lengths):
        for v in variants:
            decompositions, waits = len(TIMES["decomposition"]), len(TIMES["wait"])
            steps, seconds, in_strategy, closing = v.run(length)
            background = ""
            if v.name == "cma":
                done, waited = TIMES["decomposition"][decompositions:], TIMES["wait"][waits:]
                background = (
                    f"; background decompositions finished {len(done)}, {sum(done) / max(1, len(done)):.0f} s each, "
                    f"waited {sum(waited):.1f} s ({closing:.1f} s at the end of the round)"
                )
            print(
                f"round {r} {v.name:<9} {steps:>7} steps {seconds:>7.1f} s {steps / seconds:>7.0f} steps/s "
                f"(strategy {in_strategy:.1f} s, {in_strategy / length:.2f} s/generation{background})",
                flush=True,
            )
    print("total:")
    rates = {v.name: v.steps / v.seconds for v in variants}
    for v in variants:
        ratio = f", {rates[v.name] / rates['sep']:.2f}x SepCMAES" if "sep" in rates else ""
        print(
            f"  {v.name:<9} {v.steps:>8} steps {v.seconds:>8.1f} s {rates[v.name]:>7.0f} steps/s, strategy "
            f"{v.strategy_seconds / v.seconds:.0%} of the time{ratio}"
        )


if __name__ == "__main__":
    main()
