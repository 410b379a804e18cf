"""``python -m sb3_es.benchmark run``: train (algo, env, seed) runs with rl-zoo3, resumable across sessions and machines.

Every run is an ordinary ``python -m rl_zoo3.train`` in its own log folder ``<log-folder>/<algo>/<env>/seed_<s>/``
(our YAML for the ES, ``hyperparams/baselines`` for ARS). When it finishes, its evaluations are written as a record
under ``--record-dir`` (:mod:`sb3_es.benchmark.records`, committed with ``--commit``), so what is done survives the
machine. ``--max-hours`` schedules only what fits by the measured per-run costs, longest first, and starts no run
after the deadline; an interrupted run leaves no record and starts afresh next time.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_es.benchmark import records
from sb3_es.benchmark.paper import PAPER
from sb3_es.common.callbacks import geometric_schedule
from sb3_es.zoo import ZOO_ALGOS, hyperparams_dir

#: label -> (rl-zoo3 algo, config file or None for our default YAML)
ALGORITHMS: dict[str, tuple[str, str | None]] = {
    **{key: (key, None) for key in ZOO_ALGOS},
    "ars_v1": ("ars", "baselines/ars_v1.yml"),
    "ars_v2": ("ars", "baselines/ars_v2.yml"),
}


@dataclass
class Run:
    algo: str
    env: str
    seed: int
    budget: int
    folder: Path
    record: Path | None = None

    @property
    def done_file(self) -> Path:
        return self.folder / "done.json"


def plan(
    algos: list[str],
    envs: list[str],
    seeds: int,
    budget_scale: float,
    log_folder: Path,
    first_seed: int = 0,
    record_dir: Path | None = None,
) -> list[Run]:
    """Every (env, algo, seed) run with its budget, log folder and record path."""
    if seeds < 1 or first_seed < 0:
        raise ValueError(f"--seeds must be >= 1 and --first-seed >= 0, got {seeds} and {first_seed}")
    if not budget_scale > 0:
        raise ValueError(f"--budget-scale must be > 0, got {budget_scale}")
    runs = []
    for env in envs:
        if env not in PAPER:
            raise ValueError(f"unknown env {env!r}; known: {sorted(PAPER)}")
        budget = PAPER[env]["budget"]
        for algo in algos:
            if algo not in ALGORITHMS:
                raise ValueError(f"unknown algo {algo!r}; choose from {sorted(ALGORITHMS)}")
            for seed in range(first_seed, first_seed + seeds):
                folder = log_folder / algo / env.replace("/", "-") / f"seed_{seed}"
                record = None if record_dir is None else records.record_path(record_dir, algo, env, seed)
                runs.append(Run(algo, env, seed, max(1, int(budget * budget_scale)), folder, record))
    return runs


def _command(run: Run, n_evaluations: int, eval_episodes: int, params: list[str] | None = None) -> list[str]:
    """rl-zoo3's own EvalCallback is off (it counts callback calls, not timesteps); our ScheduledEvalCallback
    tests the mean policy and, for an ES, the best candidate on the same episodes at ``geometric_schedule``."""
    zoo_algo, conf = ALGORITHMS[run.algo]
    callback = {"sb3_es.common.callbacks.ScheduledEvalCallback": {
        "eval_timesteps": geometric_schedule(run.budget, n_evaluations, first=min(1000, run.budget)),
        "log_path": str(run.folder), "n_eval_episodes": eval_episodes, "seed": 1000 * (run.seed + 1),
    }}  # fmt: skip
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", zoo_algo, "--env", run.env, "--seed", str(run.seed),
           "-n", str(run.budget), "-f", str(run.folder), "--eval-freq", "-1", "--log-interval", "-1",
           "-params", f"callback:{[callback]!r}", *(params or [])]  # fmt: skip
    if conf is not None:
        cmd += ["-conf", str(hyperparams_dir() / conf)]
    return cmd


#: rl-zoo3 processes of the runs in progress (terminated when ``run`` is interrupted)
_RUNNING: set[subprocess.Popen] = set()
_LOCK = threading.Lock()


def execute(
    run: Run, n_evaluations: int, eval_episodes: int, params: list[str] | None = None, deadline: float = math.inf
) -> tuple[Run, bool | None, float]:
    """Train one run from scratch (a folder left by a killed run is removed first). Returns (run, ok, seconds);
    ok is None when the run was not started because ``deadline`` (a ``time.time()``) had passed."""
    if time.time() >= deadline:
        return run, None, 0.0
    if run.folder.exists():
        shutil.rmtree(run.folder)
    run.folder.mkdir(parents=True)
    start = time.time()
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    with open(run.folder / "train.log", "w") as log:
        process = subprocess.Popen(_command(run, n_evaluations, eval_episodes, params), stdout=log,
                                   stderr=subprocess.STDOUT, env=env)  # fmt: skip
        with _LOCK:
            _RUNNING.add(process)
        try:
            code = process.wait()
        finally:
            with _LOCK:
                _RUNNING.discard(process)
    seconds = time.time() - start
    if code == 0:
        meta = {"algo": run.algo, "env": run.env, "seed": run.seed, "budget": run.budget, "seconds": seconds,
                "candidate_normalization": records.CANDIDATE_NORMALIZATION}  # fmt: skip
        run.done_file.write_text(json.dumps(meta))
    return run, code == 0, seconds


def _finished_in_folder(run: Run) -> bool:
    """A finished run in the log folder made by this version (an ES run from before the best-candidate fix is not)."""
    if not run.done_file.exists():
        return False
    meta = json.loads(run.done_file.read_text())
    return run.algo not in ZOO_ALGOS or meta.get("candidate_normalization") == records.CANDIDATE_NORMALIZATION


def is_done(run: Run) -> bool:
    """Recorded with current data, or finished in the log folder (then recorded now, if a record dir is set)."""
    if run.record is not None and records.is_current(run.record):
        return True
    if not _finished_in_folder(run):
        return False
    if run.record is not None:  # finished, but the session that ran it stopped before recording it
        records.write_record(run.record, records.rows_from_run_folder(run.folder))
    return True


def measured_seconds(log_folder: Path, timings: list[Path]) -> dict[tuple[str, str], float]:
    """Seconds per step of budget for each (algo, env), from finished runs in ``log_folder``, records and results CSVs
    (``timings``: CSV files or record folders)."""
    per_run: dict[tuple[str, str, int], float] = {}
    for done in log_folder.glob("*/*/seed_*/done.json"):
        meta = json.loads(done.read_text())
        per_run[(meta["algo"], meta["env"], int(meta["seed"]))] = meta["seconds"] / meta["budget"]
    for source in timings:
        if source.is_dir():
            rows = records.read_records(source)
        elif source.exists():
            with open(source) as f:
                rows = [records.parse_row(r) for r in csv.DictReader(f) if r.get("seconds")]
        else:
            continue
        for r in rows:
            if math.isfinite(r["seconds"]):
                per_run.setdefault((r["algo"], r["env"], r["seed"]), r["seconds"] / r["budget"])
    per_step: dict[tuple[str, str], list[float]] = {}
    for (algo, env, _), value in per_run.items():
        per_step.setdefault((algo, env), []).append(value)
    return {key: float(np.mean(values)) for key, values in per_step.items()}


def run_seconds(run: Run, per_step: dict[tuple[str, str], float]) -> tuple[float, bool]:
    """Estimated seconds of one run and whether it was measured for its (algo, env); a never-timed pair is guessed
    (per step) from the slowest algo measured on the same env (the env's stepping dominates), else from the slowest env
    measured for the same algo, else from the slowest of all."""
    if (run.algo, run.env) in per_step:
        return per_step[(run.algo, run.env)] * run.budget, True
    same_env = [v for (_, e), v in per_step.items() if e == run.env]
    same_algo = [v for (a, _), v in per_step.items() if a == run.algo]
    return max(same_env or same_algo or list(per_step.values()) or [1e-3]) * run.budget, False


def _pack(
    runs: list[Run], jobs: int, per_step: dict[tuple[str, str], float], limit: float = math.inf
) -> tuple[list[float], list[tuple[Run, bool]]]:
    """Put ``runs`` longest first, each on the least-loaded of ``jobs`` lanes, skipping a run that would take its lane
    past ``limit`` seconds. Returns the lanes' estimated seconds and the (run, measured) pairs placed."""
    lanes, placed = [0.0] * max(1, jobs), []
    for seconds, measured, run in sorted(((*run_seconds(r, per_step), r) for r in runs), key=lambda t: -t[0]):
        lane = lanes.index(min(lanes))
        if lanes[lane] + seconds <= limit:
            lanes[lane] += seconds
            placed.append((run, measured))
    return lanes, placed


def estimate(runs: list[Run], jobs: int, per_step: dict[tuple[str, str], float]) -> tuple[float, list[Run]]:
    """Estimated wall time (s) of ``runs`` on ``jobs`` parallel jobs (longest first), and the runs without a timing."""
    lanes, placed = _pack(runs, jobs, per_step)
    return max(lanes), [run for run, measured in placed if not measured]


def fit_hours(runs: list[Run], jobs: int, per_step: dict[tuple[str, str], float], hours: float) -> list[Run]:
    """The runs (taken longest first) that fit into ``hours`` of wall time on ``jobs`` lanes by their estimates."""
    return [run for run, _ in _pack(runs, jobs, per_step, hours * 3600)[1]]


def _terminate_running() -> None:
    with _LOCK:
        processes = list(_RUNNING)
    for process in processes:
        process.terminate()
    for process in processes:
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()


def cmd_run(args: argparse.Namespace) -> int:
    record_dir = Path(args.record_dir) if args.record_dir else None
    log_folder = Path(args.log_folder)
    runs = plan(args.algos, args.envs, args.seeds, args.budget_scale, log_folder, args.first_seed, record_dir)
    todo = [r for r in runs if not is_done(r)]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to do with {args.jobs} jobs", flush=True)
    timings = [Path(t) for t in (args.timings or [])] + ([record_dir] if record_dir is not None else [])
    per_step = measured_seconds(log_folder, timings)
    if args.max_hours is not None:
        if not args.max_hours > 0:
            raise ValueError(f"--max-hours must be > 0, got {args.max_hours}")
        fitting = fit_hours(todo, args.jobs, per_step, args.max_hours)
        print(f"--max-hours {args.max_hours:g}: {len(fitting)} of {len(todo)} runs fit by their estimates", flush=True)
        todo = fitting
    seconds, unknown = estimate(todo, args.jobs, per_step)
    guessed = sorted({(r.algo, r.env) for r in unknown})
    print(f"estimated wall time {seconds / 60:.0f} min from measured runs"
          + (f" (+ {len(unknown)} runs never timed, guessed: {guessed})" if unknown else ""), flush=True)  # fmt: skip
    if args.dry_run:
        return 0
    todo.sort(key=lambda r: -run_seconds(r, per_step)[0])  # longest first: the jobs end together
    deadline = time.time() + args.max_hours * 3600 if args.max_hours is not None else math.inf
    failed = 0

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() else None
    pool = ThreadPoolExecutor(max_workers=args.jobs)
    futures: list = []
    try:
        futures = [pool.submit(execute, r, args.n_evaluations, args.eval_episodes, args.params, deadline) for r in todo]
        for i, future in enumerate(as_completed(futures), 1):
            run, ok, seconds = future.result()
            if ok is None:
                print(f"[{i}/{len(todo)}] {run.algo} {run.env} seed {run.seed}: not started (--max-hours reached)", flush=True)
                continue
            failed += not ok
            if ok and run.record is not None:
                records.write_record(run.record, records.rows_from_run_folder(run.folder))
                if args.commit:
                    records.commit(run.record.parent, f"results: {run.algo} {run.env} seed {run.seed} ({seconds:.0f} s)")
            status = "done" if ok else f"FAILED (see {run.folder / 'train.log'})"
            print(f"[{i}/{len(todo)}] {run.algo} {run.env} seed {run.seed}: {status} in {seconds:.0f} s", flush=True)
    except KeyboardInterrupt:
        print("interrupted: stopping the runs in progress (they leave no record)", flush=True)
        for future in futures:
            future.cancel()
        _terminate_running()
        return 130
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 1 if failed else 0
