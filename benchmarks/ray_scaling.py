"""How the Ray path scales with the number of workers: a simulation on a local Ray cluster (127.0.0.1).

    python benchmarks/ray_scaling.py [--workers 1 2 4 8 16 32 64] [--envs humanoid halfcheetah]
        [--population-sizes 128 512] [--algos csa_es sep_cma_es] [--sleep 0.002] [--episode-steps 20]
        [--vary-episodes 0.5] [--generations 2] [--transfer plan] [--processes-per-actor 1]

Every actor evaluates ``SleepEnv-v0``, a registered gymnasium env whose ``step`` sleeps ``--sleep`` seconds instead
of computing, with the observation and action sizes of Humanoid-v4 (376, 17: a LinearPolicy of 6392 weights) or
HalfCheetah-v4 (17, 6: 102 weights), Box spaces, and episodes of ``--episode-steps`` steps (with ``--vary-episodes
f``: uniform in [(1 - f) L, (1 + f) L], drawn from the episode's seed, for stragglers). The models are set up as
the zoo's Humanoid entry: VecNormalize of the observations, ``--n-envs`` 8 slots per worker, a Monitor per slot.

With ``--processes-per-actor k`` > 1 the workers are grouped into actors of k worker processes each (the model's
``ray_processes_per_actor``): a new pool per worker count, shut down after it. Otherwise actors are started
once, more as the worker count grows (1, 2, 4, ...), and rebuilt in place for the next env size
(Ray's ``__ray_call__``): the models of one worker count share them (a pool whose ``close`` at the end of ``learn``
keeps them; W = 1 is one actor, not the in-process path). Per worker count, lambda and algorithm, after one warm-up
generation per worker count, ``--generations`` generations are timed, each one ``learn`` call, and the script
prints per generation:

* ``gen s``: wall time; ``serial s``: the part outside the pool's ``evaluate`` (ask, tell, the callbacks' replay,
  the VecNormalize merge, logs: the actors idle meanwhile); ``ideal s``: ``sleep x steps / W`` (the steps it took);
  ``eff``: ideal / gen s;
* ``driver s``: CPU seconds of the driver process (all its threads, Ray's included; ``time.process_time``),
  ``share``: driver s / gen s (near 1 the driver is the bottleneck); ``raylet s``: CPU of the local raylet and
  GCS (0 on a cluster this script did not start); ``actors s``: CPU of the actors;
* ``sent kB`` / ``recv kB``: bytes the driver serializes for the actors (the pool's ``bytes_sent``: the sampling
  plan put once and per-chunk seeds, or the chunks' weights with ``--transfer weights``) and the bytes of the
  results it gets back (pickled size of the chunks' results, measured outside the timed CPU).

``--transfer both`` measures each configuration with sampling plans and with weights (before/after).
Memory: each actor is a process of a few hundred MB (RSS about 350 MB, of which about 230 MB its own: USS). Before
growing to W actors the script compares the USS of the new ones (the mean of those running) with the memory
available and stops growing (saying so) when less than ``--reserve-gb`` would remain.
Ray is shut down at the end (also on errors and Ctrl-C): no Ray process remains. The last line is

    ray scaling: N workers: efficiency csa_es E1, sep_cma_es E2; driver share csa_es D1, sep_cma_es D2

for the Humanoid-sized policy at lambda 128 and the largest worker count measured (n/a: not measured).
The simulation itself costs CPU (policy, VecNormalize, env wrappers: the ``actors s`` column): on a machine with
fewer cores than W x (actor CPU per step) / sleep the actors, not the driver, limit the efficiency.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
import psutil
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_es import CMAES, CSAES, SepCMAES
from sb3_es.common import chunks, lifecycle, ray_pool
from sb3_es.common.workers import WorkerSpec, WorkerState

warnings.filterwarnings("ignore")

ENV_ID = "SleepEnv-v0"
#: env size name -> (observation size, action size) of the MuJoCo task it stands for
SIZES = {"humanoid": (376, 17), "halfcheetah": (17, 6)}
ALGOS = {"csa_es": CSAES, "sep_cma_es": SepCMAES, "cma_es": CMAES}
GB = 1024**3


class SleepEnv(gym.Env):
    """Observations and actions of a MuJoCo task's sizes; ``step`` sleeps instead of simulating.

    :param obs_dim: observation size
    :param act_dim: action size
    :param sleep: seconds every ``step`` sleeps
    :param episode_steps: episode length L
    :param vary: episode lengths uniform in [(1 - vary) L, (1 + vary) L], drawn from the reset seed (0: always L)
    """

    def __init__(self, obs_dim: int = 376, act_dim: int = 17, sleep: float = 0.002, episode_steps: int = 20,
                 vary: float = 0.0) -> None:  # fmt: skip
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        self.sleep, self.episode_steps, self.vary = sleep, episode_steps, vary
        # observations cycle through a fixed table: they vary (VecNormalize keeps a spread, the candidates' returns
        # differ, so tell is not a flat generation) without computing anything per step
        self._table = np.random.default_rng(0).standard_normal((61, obs_dim)).astype(np.float32)
        self._t, self._length, self._offset = 0, episode_steps, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t, self._offset = 0, int(self.np_random.integers(len(self._table)))
        low, high = round((1 - self.vary) * self.episode_steps), round((1 + self.vary) * self.episode_steps)
        self._length = int(self.np_random.integers(max(low, 1), high + 1)) if self.vary > 0 else self.episode_steps
        return self._table[self._offset].copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        time.sleep(self.sleep)
        self._t += 1
        obs = self._table[(self._offset + self._t) % len(self._table)].copy()
        return obs, float(np.sum(action)), False, self._t >= self._length, {}


def _rebuild(state: WorkerState, spec_bytes: bytes) -> int:
    """Inside an actor: build its envs and policy anew from ``spec_bytes`` (no new process); its pid."""
    state.env.close()
    WorkerState.__init__(state, spec_bytes)
    return os.getpid()


def _pid(state: WorkerState) -> int:
    return os.getpid()


class KeptActors(ray_pool.RayWorkerPool):
    """A Ray pool whose ``evaluate`` is timed (``evaluate_seconds``) and whose ``close`` (what ``learn`` calls when it
    returns) keeps the actors; :meth:`shutdown` kills them."""

    evaluate_seconds = 0.0

    def evaluate(self, *args: Any, **kwargs: Any) -> Any:
        """:meth:`RayWorkerPool.evaluate`, timed (``evaluate_seconds``).

        :param args: its arguments
        :param kwargs: its keyword arguments
        """
        start = time.perf_counter()
        try:
            return super().evaluate(*args, **kwargs)
        finally:
            self.evaluate_seconds += time.perf_counter() - start

    def close(self) -> None:
        """Keep the actors (``learn`` calls this when it returns)."""

    def shutdown(self) -> None:
        """Kill every actor."""
        super().close()


class SharedActors(KeptActors):
    """Ray actors (one per worker) started once for every env size and worker count: :meth:`grow` adds actors,
    :meth:`use` picks how many the next generations use, :meth:`rebuild` gives them another env (in the same
    processes).

    :param spec: what each actor builds (a model's worker spec)
    """

    def __init__(self, spec: WorkerSpec) -> None:
        super().__init__(1, spec)
        self.all_actors = list(self._actors)
        self.pids = self._ray.get([a.__ray_call__.remote(_pid) for a in self.all_actors])

    def grow(self, n: int) -> None:
        """Start actors until there are ``n``.

        :param n: number of actors wanted
        """
        new = [self._actor_class.remote(self._spec_ref) for _ in range(n - len(self.all_actors))]
        self._wait_running(new)
        self.all_actors += new
        self.pids += self._ray.get([a.__ray_call__.remote(_pid) for a in new])

    def rebuild(self, spec: WorkerSpec) -> None:
        """Every actor builds ``spec``'s envs and policy (and later actors too).

        :param spec: what each actor builds now
        """
        self._spec_ref = self._ray.put(cloudpickle.dumps(spec))
        self.pids = self._ray.get([a.__ray_call__.remote(_rebuild, self._spec_ref) for a in self.all_actors])

    def use(self, n: int) -> None:
        """Let the next generations run on the first ``n`` actors.

        :param n: number of actors to use
        """
        self._actors = self.all_actors[:n]
        self._sizes = [1] * n

    def processes(self) -> list[psutil.Process]:
        """The actors' processes (those on this machine)."""
        found = []
        for pid in self.pids:
            try:
                process = psutil.Process(pid)
                if process.cmdline()[:1] == ["ray::WorkerState"] or process.name().startswith("ray::"):
                    found.append(process)
            except (psutil.Error, IndexError):
                pass
        return found

    def shutdown(self) -> None:
        """Kill every actor."""
        self._actors = self.all_actors
        super().shutdown()


class GroupedActors(KeptActors):
    """``workers`` worker processes in actors of ``processes_per_actor`` each (``--processes-per-actor``), started
    for one env size and worker count.

    :param spec: what each worker builds
    :param workers: number of worker processes
    :param processes_per_actor: worker processes per actor
    """

    def __init__(self, spec: WorkerSpec, workers: int, processes_per_actor: int) -> None:
        super().__init__(workers, spec, processes_per_actor=processes_per_actor)
        self.pids = self._ray.get([a.__ray_call__.remote(_pid) for a in self._actors])

    def processes(self) -> list[psutil.Process]:
        """The actors' processes and their worker processes (those on this machine)."""
        found = []
        for pid in self.pids:
            try:
                process = psutil.Process(pid)
                found += [process, *process.children(recursive=True)]
            except psutil.Error:
                pass
        return found


class ReceivedBytes:
    """Counts the pickled size of the chunks' results the pool merges (its own CPU time kept apart)."""

    def __init__(self) -> None:
        self.bytes = 0
        self.cpu = 0.0
        self._merge = ray_pool.merge_results

    def __enter__(self) -> ReceivedBytes:
        def merge(parts: list[tuple]) -> Any:
            start = time.process_time()
            self.bytes += sum(chunks.payload_bytes(p) for p in parts)
            self.cpu += time.process_time() - start
            return self._merge(parts)

        ray_pool.merge_results = merge
        return self

    def __exit__(self, *exc: object) -> None:
        ray_pool.merge_results = self._merge


@dataclass
class Row:
    """Per-generation means of one (env, W, lambda, algo, transfer) measurement."""

    env: str
    workers: int
    lam: int
    algo: str
    transfer: str
    gen: float = 0.0
    evaluation: float = 0.0
    ideal: float = 0.0
    driver: float = 0.0
    raylet: float = 0.0
    actors: float = 0.0
    sent: float = 0.0
    received: float = 0.0
    values: list[tuple[float, ...]] = field(default_factory=list)

    @property
    def efficiency(self) -> float:
        return self.ideal / self.gen

    @property
    def share(self) -> float:
        return self.driver / self.gen


def _cpu(processes: list[psutil.Process]) -> float:
    total = 0.0
    for p in processes:
        try:
            times = p.cpu_times()
            total += times.user + times.system
        except psutil.Error:
            pass
    return total


def _ray_system() -> list[psutil.Process]:
    """The local raylet and GCS (children of this process when this script started Ray)."""
    found = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.name() in ("raylet", "gcs_server"):
                found.append(p)
        except psutil.Error:
            pass
    return found


def _memory(processes: list[psutil.Process]) -> tuple[float, float]:
    """Total RSS and USS (the memory only the process holds: what one more actor adds) of ``processes``, bytes."""
    rss = uss = 0.0
    for p in processes:
        try:
            info = p.memory_full_info()
            rss, uss = rss + info.rss, uss + info.uss
        except psutil.Error:
            pass
    return rss, uss


def make_env(size: str, args: argparse.Namespace) -> VecNormalize:
    """The training env: ``--n-envs`` Monitor-wrapped SleepEnv slots under a VecNormalize of the observations."""
    obs_dim, act_dim = SIZES[size]
    kwargs = dict(obs_dim=obs_dim, act_dim=act_dim, sleep=args.sleep, episode_steps=args.episode_steps,
                  vary=args.vary_episodes, max_episode_steps=2 * args.episode_steps + 1)  # fmt: skip
    return VecNormalize(make_vec_env(ENV_ID, n_envs=args.n_envs, seed=0, env_kwargs=kwargs), norm_obs=True, norm_reward=False)


def make_model(algo: str, size: str, lam: int, workers: int, args: argparse.Namespace) -> Any:
    # n_workers > 1 takes the workers' path; the pool given to the model decides the number of chunks (W)
    return ALGOS[algo]("LinearPolicy", make_env(size, args), sigma0=0.1, population_size=lam, seed=0,
                       n_workers=max(workers, 2), worker_backend="ray")  # fmt: skip


def one_generation(model: Any, pool: KeptActors) -> tuple[float, ...]:
    """Wall s, evaluation s, driver CPU s, raylet+GCS CPU s, actors' CPU s, steps, bytes sent, bytes received of one
    generation."""
    system, actors = _ray_system(), pool.processes()
    with ReceivedBytes() as received:
        model._worker_pool = pool  # learn uses it and "closes" it (kept) when it returns
        sent0, steps0, eval0 = pool.bytes_sent, model.num_timesteps, pool.evaluate_seconds
        sys0, act0 = _cpu(system), _cpu(actors)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        model.learn(1, reset_num_timesteps=False)  # one generation
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0 - received.cpu
        sys1, act1 = _cpu(system), _cpu(actors)
    steps, sent = model.num_timesteps - steps0, pool.bytes_sent - sent0
    return (wall, pool.evaluate_seconds - eval0, cpu, sys1 - sys0, act1 - act0, steps, sent, received.bytes)


def measure(algo: str, size: str, lam: int, workers: int, transfer: str, pool: KeptActors, args: argparse.Namespace,
            warm_up: bool) -> Row:  # fmt: skip
    chunks.SEND_SAMPLING_PLANS = transfer == "plan"
    model = make_model(algo, size, lam, workers, args)
    if warm_up:  # the first generation on new actors
        one_generation(model, pool)
    row = Row(size, workers, lam, algo, transfer)
    for _ in range(args.generations):
        row.values.append(one_generation(model, pool))
    wall, evaluation, cpu, system, actors, steps, sent, received = np.mean(row.values, axis=0)
    row.gen, row.evaluation, row.driver, row.raylet, row.actors = wall, evaluation, cpu, system, actors
    row.sent, row.received = sent, received
    row.ideal = args.sleep * steps / workers
    return row


HEADER = (f"{'env':<12}{'W':>4}{'lambda':>7} {'algo':<11}{'transfer':<9}{'gen s':>8}{'serial s':>9}{'ideal s':>8}{'eff':>6}"
          f"{'driver s':>9}{'share':>6}{'raylet s':>9}{'actors s':>9}{'sent kB':>10}{'recv kB':>10}")  # fmt: skip


def print_row(r: Row) -> None:
    print(f"{r.env:<12}{r.workers:>4}{r.lam:>7} {r.algo:<11}{r.transfer:<9}{r.gen:>8.3f}{r.gen - r.evaluation:>9.3f}"
          f"{r.ideal:>8.3f}{r.efficiency:>6.2f}"
          f"{r.driver:>9.3f}{r.share:>6.2f}{r.raylet:>9.3f}{r.actors:>9.3f}{r.sent / 1e3:>10.1f}{r.received / 1e3:>10.1f}",
          flush=True)  # fmt: skip


def sleep_overshoot(sleep: float) -> float:
    """Mean duration of ``time.sleep(sleep)`` here (the efficiency cannot exceed sleep / this)."""
    start = time.perf_counter()
    for _ in range(100):
        time.sleep(sleep)
    return (time.perf_counter() - start) / 100


def memory_allows(workers: int, have: int, per_actor: float, reserve_gb: float) -> tuple[bool, str]:
    """Whether ``workers - have`` more actors of ``per_actor`` bytes leave ``reserve_gb`` of the available memory."""
    available = psutil.virtual_memory().available
    need = (workers - have) * per_actor
    text = f"{workers - have} more actor(s) need ~{need / GB:.1f} GB, {available / GB:.1f} GB available"
    return need + reserve_gb * GB <= available, text


def run(args: argparse.Namespace) -> list[Row]:
    import ray

    transfers = ["plan", "weights"] if args.transfer == "both" else [args.transfer]
    rows: list[Row] = []
    print(f"time.sleep({args.sleep:g}) takes {sleep_overshoot(args.sleep) * 1e3:.3f} ms here; {psutil.cpu_count()} CPUs, "
          f"{psutil.virtual_memory().available / GB:.1f} GB available; Ray {ray.__version__}", flush=True)  # fmt: skip
    print(HEADER, flush=True)
    pool: SharedActors | None = None
    send_plans = chunks.SEND_SAMPLING_PLANS
    try:
        for size in args.envs:
            model = make_model(args.algos[0], size, args.population_sizes[0], 2, args)
            model._episode_bound = model._episode_step_bound()
            if args.processes_per_actor > 1:
                rows += run_grouped(size, model._worker_spec(), args, transfers)
                continue
            if pool is None:
                pool = SharedActors(model._worker_spec())
            else:
                pool.rebuild(model._worker_spec())
            for workers in sorted(args.workers):
                actors = pool.processes()
                per_actor = _memory(actors)[1] / len(actors) if actors else 0.5 * GB
                ok, text = memory_allows(workers, len(pool.all_actors), per_actor, args.reserve_gb)
                if not ok:
                    print(f"memory: not growing to {workers} workers: {text} (reserve {args.reserve_gb:g} GB)", flush=True)
                    break
                start = time.perf_counter()
                pool.grow(workers)
                pool.use(workers)
                actors = pool.processes()
                rss, uss = _memory(actors)
                print(f"# {size}: {workers} workers, {len(actors)} actors ({time.perf_counter() - start:.0f} s to start "
                      f"new ones): RSS {rss / GB:.2f} GB, USS {uss / GB:.2f} GB ({uss / max(len(actors), 1) / 1e6:.0f} MB "
                      f"each); driver RSS {_memory([psutil.Process()])[0] / 1e6:.0f} MB; "
                      f"{psutil.virtual_memory().available / GB:.1f} GB available", flush=True)  # fmt: skip
                rows += measure_all(size, workers, pool, args, transfers)
    finally:
        chunks.SEND_SAMPLING_PLANS = send_plans
        if pool is not None:
            pool.shutdown()
    return rows


def measure_all(size: str, workers: int, pool: KeptActors, args: argparse.Namespace, transfers: list[str]) -> list[Row]:
    """Every lambda, algorithm and transfer on this pool (a warm-up generation first), the rows printed."""
    rows: list[Row] = []
    for lam in args.population_sizes:
        for algo in args.algos:
            for transfer in transfers:
                rows.append(measure(algo, size, lam, workers, transfer, pool, args, not rows))
                print_row(rows[-1])
    return rows


def run_grouped(size: str, spec: WorkerSpec, args: argparse.Namespace, transfers: list[str]) -> list[Row]:
    """As :func:`run` for one env size, with actors of ``--processes-per-actor`` worker processes: a new pool per
    worker count (its start time printed), shut down after it."""
    rows: list[Row] = []
    per_process = 0.35 * GB  # USS of a worker process and its share of the actor's own, until measured
    for workers in sorted(args.workers):
        k = min(args.processes_per_actor, workers)
        ok, text = memory_allows(workers + -(-workers // k), 0, per_process, args.reserve_gb)
        if not ok:
            print(f"memory: not starting {workers} workers: {text} (reserve {args.reserve_gb:g} GB)", flush=True)
            break
        start = time.perf_counter()
        pool = GroupedActors(spec, workers, k)
        try:
            processes = pool.processes()
            rss, uss = _memory(processes)
            per_process = uss / max(len(processes), 1)
            print(f"# {size}: {workers} workers in {len(pool.pids)} actors of {k} processes ({time.perf_counter() - start:.0f}"
                  f" s to start): RSS {rss / GB:.2f} GB, USS {uss / GB:.2f} GB; "
                  f"{psutil.virtual_memory().available / GB:.1f} GB available", flush=True)  # fmt: skip
            rows += measure_all(size, workers, pool, args, transfers)
        finally:
            pool.shutdown()
    return rows


def summary(rows: list[Row]) -> str:
    humanoid = [r for r in rows if r.env == "humanoid" and r.lam == 128 and r.transfer == "plan"] or [
        r for r in rows if r.env == "humanoid" and r.lam == 128
    ]
    n = max((r.workers for r in humanoid), default=0)
    last = {r.algo: r for r in humanoid if r.workers == n}

    def cell(algo: str, value: str) -> str:
        return f"{algo} {getattr(last[algo], value):.2f}" if algo in last else f"{algo} n/a"

    return (f"ray scaling: {n} workers: efficiency {cell('csa_es', 'efficiency')}, {cell('sep_cma_es', 'efficiency')}; "
            f"driver share {cell('csa_es', 'share')}, {cell('sep_cma_es', 'share')}")  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 64])
    parser.add_argument("--envs", nargs="+", choices=list(SIZES), default=list(SIZES))
    parser.add_argument("--population-sizes", type=int, nargs="+", default=[128, 512])
    parser.add_argument("--algos", nargs="+", choices=list(ALGOS), default=["csa_es", "sep_cma_es"])
    parser.add_argument("--sleep", type=float, default=0.002, help="seconds per env step")
    parser.add_argument("--episode-steps", type=int, default=20, help="episode length L")
    parser.add_argument("--vary-episodes", type=float, default=0.0, help="lengths uniform in [(1-f) L, (1+f) L]")
    parser.add_argument("--n-envs", type=int, default=8, help="VecEnv slots per worker (the zoo's Humanoid: 8)")
    parser.add_argument("--generations", type=int, default=2, help="timed generations per configuration")
    parser.add_argument("--transfer", choices=["plan", "weights", "both"], default="plan",
                        help="CSA/sep candidates as sampling plans (default), as weights, or both")  # fmt: skip
    parser.add_argument("--reserve-gb", type=float, default=2.0, help="memory to leave free when growing")
    parser.add_argument("--processes-per-actor", type=int, default=1,
                        help="worker processes per Ray actor (ray_processes_per_actor; 1: one actor per worker)")  # fmt: skip
    parser.add_argument("--address", default=None, help="an existing Ray cluster (default: a local one on 127.0.0.1)")
    args = parser.parse_args()
    if any(w < 1 for w in args.workers):
        parser.error("--workers must be >= 1")
    if args.processes_per_actor < 1:
        parser.error("--processes-per-actor must be >= 1")
    # actors of k processes start them one after another (each imports torch and SB3): allow for it
    lifecycle.RAY_ACTOR_START_TIMEOUT = max(lifecycle.RAY_ACTOR_START_TIMEOUT, 20.0 * args.processes_per_actor)

    import ray

    gym.register(ENV_ID, entry_point=SleepEnv)
    owns = lifecycle.init_ray(ray, args.address, max(args.workers))  # shared by every pool below
    start = time.perf_counter()
    try:
        rows = run(args)
    finally:
        if owns:
            lifecycle.release_ray(ray)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    print(f"total {time.perf_counter() - start:.0f} s, driver CPU {usage.ru_utime + usage.ru_stime:.0f} s, "
          f"driver peak RSS {usage.ru_maxrss / 1e3:.0f} MB")  # fmt: skip
    print(summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
