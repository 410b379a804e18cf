"""Reproduce the paper's results tables and curves with rl-zoo3: ``python -m sb3_es.benchmark run|report``.

``run`` trains every (algo, env, seed) through ``python -m rl_zoo3.train`` (so rl-zoo3's
ExperimentManager, our YAML for the ES and ``hyperparams/baselines`` for ARS), up to ``--jobs`` at
a time, each in its own ordinary zoo log folder ``<log-folder>/<algo>/seed_<s>/``. A finished run
leaves ``done.json``; runs with it are skipped, others (never started or killed) start afresh.

``report`` reads those folders and writes ``summary.csv``, ``evaluations.csv`` (the compact
per-run evaluation data, enough to regenerate everything), ``README.md`` (our tables beside the
paper's) and one PNG of training curves per environment into ``--out`` (``docs/results``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_es.common.callbacks import EVALUATIONS_FILE, geometric_schedule
from sb3_es.zoo import ZOO_ALGOS, hyperparams_dir

#: label -> (rl-zoo3 algo, config file or None for our default YAML)
ALGORITHMS: dict[str, tuple[str, str | None]] = {
    **{key: (key, None) for key in ZOO_ALGOS},
    "ars_v1": ("ars", "baselines/ars_v1.yml"),
    "ars_v2": ("ars", "baselines/ars_v2.yml"),
}
PAPER_LABELS = {"csa_es": "CSA-ES", "cma_es": "CMA-ES", "sep_cma_es": "sep-CMA-ES", "ars_v1": "ARS-V1", "ars_v2": "ARS-V2"}

#: the paper's Table "stats" (maximum episodic return, mean of 5 trials) and Table "stats2" (lowest
#: timesteps to the threshold in any trial; inf = never). Budget in timesteps. Columns: csa, cma, sep, ars1, ars2.
_INF = math.inf
PAPER: dict[str, dict] = {
    "CartPole-v1": dict(
        budget=5e5, threshold=475, max_return=(500, 500, 500, 500, 500), to_threshold=(3e3, 2e3, 3e3, 1e3, 560)
    ),
    "Acrobot-v1": dict(
        budget=5e5, threshold=-100, max_return=(-75, -73, -75, -69, -69), to_threshold=(4e3, 5e3, 4e3, 7e3, 1e4)
    ),
    "Pendulum-v1": dict(budget=5e5, threshold=-100, max_return=(-669, -668, -731, -898, -964), to_threshold=(_INF,) * 5),
    "LunarLander-v3": dict(
        budget=5e5, threshold=200, max_return=(268, 273, 269, 204, 263), to_threshold=(5e4, 7e4, 6e4, 2e5, 2e5)
    ),
    "BipedalWalker-v3": dict(
        budget=2e6, threshold=300, max_return=(228, 237, 190, 3, 104), to_threshold=(2e6, 2e6, 5e6, _INF, _INF)
    ),
    "Swimmer-v4": dict(
        budget=5e5, threshold=360, max_return=(281, 315, 273, 345, 15), to_threshold=(4e5, 3e5, 7e5, _INF, _INF)
    ),
    "HalfCheetah-v4": dict(
        budget=3e6, threshold=4800, max_return=(4873, 4705, 4623, 677, 4296), to_threshold=(2e6, 1e6, 2e6, _INF, 2e6)
    ),
    "Hopper-v4": dict(
        budget=1e6, threshold=3000, max_return=(2594, 2913, 2721, 1128, 2292), to_threshold=(4e5, 3e5, 1e6, _INF, 1e6)
    ),
    "Walker2d-v4": dict(
        budget=2e6, threshold=3000, max_return=(1924, 2359, 2545, 1296, 2288), to_threshold=(6e6, 9e5, 1e6, _INF, 2e6)
    ),
    "Ant-v4": dict(
        budget=1e7, threshold=5000, max_return=(2647, 2819, 2684, 994, 2457), to_threshold=(3e7, 3e7, 2e7, _INF, _INF)
    ),
    "Humanoid-v4": dict(
        budget=1e7, threshold=6000, max_return=(821, None, 830, 955, 1574), to_threshold=(_INF, None, 5e7, _INF, _INF)
    ),
}
#: the paper's Table "atari" (average maximum score per trial, from RAM): no threshold; the ES were trained for
#: 20,000 episodes there, our YAML uses the 2e7 steps the paper gave DQN as the step budget.
_ATARI = {
    "Atlantis": (84690, 87100, 88580, 53880, 61930), "BeamRider": (2215, 1967, 2222, 1190, 1152),
    "Boxing": (96.0, 96.8, 95.1, 62.6, 83.2), "CrazyClimber": (36170, 29290, 32940, 8020, 20070),
    "Enduro": (65.1, 58.9, 69.0, 104.2, 83.5), "Pong": (5.7, 7.4, 7.1, -13.9, -11.5),
    "Qbert": (7355, 5732, 7385, 760, 3390), "Seaquest": (959, 948, 954, 526, 814),
    "SpaceInvaders": (1640, 1972, 1488, 432, 914),
}  # fmt: skip
PAPER.update({f"ALE/{game}-v5": dict(budget=2e7, threshold=None, max_return=scores, to_threshold=(None,) * 5)
              for game, scores in _ATARI.items()})  # fmt: skip
_COLUMNS = ("csa_es", "cma_es", "sep_cma_es", "ars_v1", "ars_v2")
SUMMARY_FIELDS = [
    "env", "algo", "n_seeds", "budget", "max_return_mean", "max_return_std", "max_return_best_candidate_mean",
    "max_return_best_candidate_std", "paper_max_return", "threshold", "timesteps_to_threshold_min",
    "timesteps_to_threshold_best_candidate_min", "paper_timesteps_to_threshold",
]  # fmt: skip


def paper_value(env: str, algo: str, key: str) -> float | None:
    row = PAPER.get(env)
    return None if row is None or algo not in _COLUMNS else row[key][_COLUMNS.index(algo)]


@dataclass
class Run:
    algo: str
    env: str
    seed: int
    budget: int
    folder: Path

    @property
    def done_file(self) -> Path:
        return self.folder / "done.json"


def plan(
    algos: list[str], envs: list[str], seeds: int, budget_scale: float, log_folder: Path, first_seed: int = 0
) -> list[Run]:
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
                runs.append(Run(algo, env, seed, max(1, int(budget * budget_scale)), folder))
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


def execute(run: Run, n_evaluations: int, eval_episodes: int, params: list[str] | None = None) -> tuple[Run, bool, float]:
    """Train one run from scratch (a folder left by a killed run is removed first)."""
    if run.folder.exists():
        shutil.rmtree(run.folder)
    run.folder.mkdir(parents=True)
    start = time.time()
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    with open(run.folder / "train.log", "w") as log:
        command = _command(run, n_evaluations, eval_episodes, params)
        code = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT, env=env)
    seconds = time.time() - start
    if code == 0:
        run.done_file.write_text(json.dumps({"algo": run.algo, "env": run.env, "seed": run.seed, "budget": run.budget,
                                             "seconds": seconds}))  # fmt: skip
    return run, code == 0, seconds


def measured_seconds(log_folder: Path, timings_csv: Path | None) -> dict[tuple[str, str], float]:
    """Seconds per step of budget for each (algo, env), from finished runs in ``log_folder`` and a results CSV."""
    per_step: dict[tuple[str, str], list[float]] = {}
    for done in log_folder.glob("*/*/seed_*/done.json"):
        meta = json.loads(done.read_text())
        per_step.setdefault((meta["algo"], meta["env"]), []).append(meta["seconds"] / meta["budget"])
    if timings_csv is not None and timings_csv.exists():
        with open(timings_csv) as f:
            runs = {(r["algo"], r["env"], r["seed"]): r for r in csv.DictReader(f) if r.get("seconds")}
        for r in runs.values():
            per_step.setdefault((r["algo"], r["env"]), []).append(float(r["seconds"]) / float(r["budget"]))
    return {key: float(np.mean(values)) for key, values in per_step.items()}


def estimate(runs: list[Run], jobs: int, per_step: dict[tuple[str, str], float]) -> tuple[float, list[Run]]:
    """Estimated wall time (s) of ``runs`` on ``jobs`` parallel jobs (longest first), and the runs without a timing."""
    known = sorted((per_step[(r.algo, r.env)] * r.budget for r in runs if (r.algo, r.env) in per_step), reverse=True)
    lanes = [0.0] * max(1, jobs)
    for seconds in known:
        lanes[lanes.index(min(lanes))] += seconds
    return max(lanes), [r for r in runs if (r.algo, r.env) not in per_step]


def cmd_run(args: argparse.Namespace) -> int:
    runs = plan(args.algos, args.envs, args.seeds, args.budget_scale, Path(args.log_folder), args.first_seed)
    todo = [r for r in runs if not r.done_file.exists()]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to do with {args.jobs} jobs", flush=True)
    per_step = measured_seconds(Path(args.log_folder), Path(args.timings) if args.timings else None)
    seconds, unknown = estimate(todo, args.jobs, per_step)
    print(f"estimated wall time {seconds / 60:.0f} min from measured runs"
          + (f" (+ {len(unknown)} runs never timed: {sorted({(r.algo, r.env) for r in unknown})})" if unknown else ""),
          flush=True)  # fmt: skip
    if args.dry_run:
        return 0
    todo.sort(key=lambda r: -per_step.get((r.algo, r.env), math.inf) * r.budget)  # longest first: the jobs end together
    failed = 0
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(execute, r, args.n_evaluations, args.eval_episodes, args.params) for r in todo]
        for i, future in enumerate(as_completed(futures), 1):
            run, ok, seconds = future.result()
            failed += not ok
            status = "done" if ok else f"FAILED (see {run.folder / 'train.log'})"
            print(f"[{i}/{len(todo)}] {run.algo} {run.env} seed {run.seed}: {status} in {seconds:.0f} s", flush=True)
    return 1 if failed else 0


# ---------------------------------------------------------------------------------------------- report
def load_evaluations(log_folder: Path) -> list[dict]:
    """One row per (run, evaluation): algo, env, seed, budget, seconds, timesteps, median and mean of the test
    returns of the mean policy, and ``candidate_median``: that of the best candidate so far (None without one)."""
    rows = []
    for done in sorted(log_folder.glob("*/*/seed_*/done.json")):
        meta = json.loads(done.read_text())
        # runs made before ScheduledEvalCallback have only rl-zoo3's evaluations.npz of the mean policy
        found = [done.parent / EVALUATIONS_FILE] if (done.parent / EVALUATIONS_FILE).exists() else []
        found = found or sorted(done.parent.glob("**/evaluations.npz"))
        if not found:
            continue
        with np.load(found[0]) as data:
            candidates = data["candidate_results"] if "candidate_results" in data else [None] * len(data["timesteps"])
            for t, results, c_results in zip(data["timesteps"], data["results"], candidates, strict=True):
                c_median = None if c_results is None or np.isnan(c_results).all() else float(np.median(c_results))
                rows.append(dict(meta, timesteps=int(t), median=float(np.median(results)), mean=float(np.mean(results)),
                                 candidate_median=c_median))  # fmt: skip
    return rows


def _either(row: dict) -> float:
    """The better of the mean policy and the best candidate so far (the mean policy alone without candidates)."""
    candidate = row.get("candidate_median")
    return row["median"] if candidate is None else max(row["median"], candidate)


def _first_reaching(evals: list[dict], threshold: float | None, value: Callable[[dict], float]) -> float:
    reached = [r["timesteps"] for r in evals if threshold is not None and value(r) >= threshold]
    return reached[0] if reached else math.inf


def summarize(rows: list[dict]) -> list[dict]:
    """One row per (env, algo). The paper's variant of the max return takes, per evaluation, the better of the
    mean policy and the best candidate so far; for an algorithm without candidates (ARS) it is the plain one."""
    by_key: dict[tuple[str, str], dict[int, list[dict]]] = {}
    for row in rows:
        by_key.setdefault((row["env"], row["algo"]), {}).setdefault(row["seed"], []).append(row)
    summary = []
    for (env, algo), seeds in sorted(by_key.items()):
        threshold = PAPER.get(env, {}).get("threshold")
        max_returns, max_either, firsts, firsts_either = [], [], [], []
        for evals in seeds.values():
            evals.sort(key=lambda r: r["timesteps"])
            max_returns.append(max(r["median"] for r in evals))
            max_either.append(max(_either(r) for r in evals))
            firsts.append(_first_reaching(evals, threshold, lambda r: r["median"]))
            firsts_either.append(_first_reaching(evals, threshold, _either))
        summary.append({
            "env": env, "algo": algo, "n_seeds": len(seeds), "budget": max(r["budget"] for e in seeds.values() for r in e),
            "max_return_mean": float(np.mean(max_returns)), "max_return_std": float(np.std(max_returns)),
            "max_return_best_candidate_mean": float(np.mean(max_either)),
            "max_return_best_candidate_std": float(np.std(max_either)),
            "paper_max_return": paper_value(env, algo, "max_return"), "threshold": threshold,
            "timesteps_to_threshold_min": min(firsts), "timesteps_to_threshold_best_candidate_min": min(firsts_either),
            "paper_timesteps_to_threshold": paper_value(env, algo, "to_threshold"),
        })  # fmt: skip
    return summary


def _fmt(value: object) -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf"
        return f"{value:.3g}" if abs(value) >= 1e5 else f"{value:.0f}"
    return str(value)


def plot_curves(rows: list[dict], out: Path) -> dict[Path, int]:
    """One PNG per env: median over seeds (shaded std) per algo; returns each file and its number of curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: dict[Path, int] = {}
    for env in sorted({r["env"] for r in rows}):
        fig, ax = plt.subplots(figsize=(6, 4))
        n_curves = 0
        for algo in sorted({r["algo"] for r in rows if r["env"] == env}):
            seeds: dict[int, dict[int, float]] = {}
            for r in rows:
                if r["env"] == env and r["algo"] == algo:
                    seeds.setdefault(r["seed"], {})[r["timesteps"]] = r["median"]
            # seeds evaluate at slightly different timesteps: interpolate them onto one grid
            start = max(min(s) for s in seeds.values())
            stop = min(max(s) for s in seeds.values())
            if stop <= start:
                continue
            grid = np.linspace(start, stop, 100)
            curves = np.array([np.interp(grid, sorted(s), [s[t] for t in sorted(s)]) for s in seeds.values()])
            median, std = np.median(curves, axis=0), np.std(curves, axis=0)
            (line,) = ax.plot(grid, median, label=f"{PAPER_LABELS.get(algo, algo)} ({len(seeds)} seeds)")
            ax.fill_between(grid, median - std, median + std, color=line.get_color(), alpha=0.2)
            n_curves += 1
        ax.set_title(env)
        ax.set_xlabel("timesteps")
        ax.set_ylabel("episodic return (median of test episodes)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"curves_{env.replace('/', '-')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written[path] = n_curves
    return written


def _at_paper_budget(row: dict) -> bool:
    """Whether a summary row was run at (not below) the paper's budget for its env."""
    paper_budget = PAPER.get(row["env"], {}).get("budget")
    return paper_budget is None or float(row["budget"]) >= paper_budget


def _gap(row: dict) -> str:
    """Our paper-metric max return relative to the paper's (only at the paper's budget)."""
    paper = row["paper_max_return"]
    if paper in (None, "") or not _at_paper_budget(row) or float(paper) == 0:
        return "-"
    return f"{(float(row['max_return_best_candidate_mean']) - float(paper)) / abs(float(paper)):+.0%}"


def _budget_cell(row: dict) -> str:
    if _at_paper_budget(row):
        return _fmt(float(row["budget"]))
    budget, paper_budget = float(row["budget"]), PAPER[row["env"]]["budget"]
    return f"{_fmt(budget)} (**reduced**, {budget / paper_budget:.2g}x paper)"


def write_readme(summary: list[dict], out: Path, figures: list[Path] | dict[Path, int]) -> None:
    lines = ["# Results: sb3-es against the paper", "",
             "Generated by `python -m sb3_es.benchmark report` from the runs in `evaluations.csv` "
             "(how to run it: [../leaderboard.md](../leaderboard.md)).", "",
             "## Maximum episodic return (paper: Table \"stats\", mean of 5 trials)", "",
             "Per run, the maximum over evaluations of the median test return of the mean policy, and the paper's "
             "variant: per evaluation the better of the mean policy and the best candidate so far (the same for ARS, "
             "which has no candidates). Mean (std) over seeds. \"vs paper\" compares the paper's variant with the "
             "paper's value, at the paper's budget only.", "",
             "| env | algo | seeds | budget | max return, mean policy | max return, paper's metric | paper | vs paper |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in summary:
        cells = [
            row["env"], PAPER_LABELS.get(row["algo"], row["algo"]), str(row["n_seeds"]), _budget_cell(row),
            f"{_fmt(row['max_return_mean'])} ({_fmt(row['max_return_std'])})",
            f"{_fmt(row['max_return_best_candidate_mean'])} ({_fmt(row['max_return_best_candidate_std'])})",
            _fmt(row["paper_max_return"]), _gap(row),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Timesteps to the threshold (paper: Table \"stats2\", lowest over trials)", "",
              "The first evaluation whose median reaches the threshold, lowest over seeds (inf: never). Evaluations "
              "come at budget/n steps and at halvings of that down to 1000 steps, so early times are within a factor 2.",
              "", "| env | threshold | algo | mean policy | paper's metric | paper |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for row in summary:
        if row["threshold"] in (None, ""):
            continue
        cells = [
            row["env"], _fmt(row["threshold"]), PAPER_LABELS.get(row["algo"], row["algo"]),
            _fmt(row["timesteps_to_threshold_min"]), _fmt(row["timesteps_to_threshold_best_candidate_min"]),
            _fmt(row["paper_timesteps_to_threshold"]),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Curves", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    notes = out / "NOTES.md"
    if notes.exists():
        lines += ["", notes.read_text()]
    (out / "README.md").write_text("\n".join(lines) + "\n")


def headline_table(summary: list[dict]) -> str:
    """The compact table of the top-level README: paper's metric, mean +- std over seeds, beside the paper's value,
    for the runs made at the paper's budget."""
    algos = [a for a in ("csa_es", "sep_cma_es", "cma_es", "ars_v1", "ars_v2") if any(r["algo"] == a for r in summary)]
    cells = {(r["env"], r["algo"]): r for r in summary if _at_paper_budget(r)}
    envs = [e for e in PAPER if any((e, a) in cells for a in algos)]
    lines = ["| env | " + " | ".join(f"{PAPER_LABELS[a]} | paper" for a in algos) + " |", "|---" * (1 + 2 * len(algos)) + "|"]
    for env in envs:
        row = [env]
        for algo in algos:
            r = cells.get((env, algo))
            if r is None:
                mean = "-"
            else:
                mean = f"{_fmt(r['max_return_best_candidate_mean'])} ± {_fmt(r['max_return_best_candidate_std'])}"
            row += [mean, _fmt(paper_value(env, algo, "max_return"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = load_evaluations(Path(args.log_folder)) if args.log_folder else []
    evaluations_csv = out / "evaluations.csv"
    if rows:
        with open(evaluations_csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    elif evaluations_csv.exists():  # regenerate from the committed compact data, without the logs
        with open(evaluations_csv) as f:
            rows = [dict(r, seed=int(r["seed"]), budget=int(float(r["budget"])), timesteps=int(r["timesteps"]),
                         median=float(r["median"]), mean=float(r["mean"]),
                         candidate_median=float(r["candidate_median"]) if r.get("candidate_median") else None)
                    for r in csv.DictReader(f)]  # fmt: skip
    if not rows:
        print(f"no finished runs under {args.log_folder} and no {evaluations_csv}", file=sys.stderr)
        return 1
    summary = summarize(rows)
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        writer.writeheader()
        writer.writerows(summary)
    figures = plot_curves(rows, out)
    write_readme(summary, out, figures)
    (out / "headline.md").write_text(headline_table(summary))
    print(f"wrote {out / 'summary.csv'}, {evaluations_csv}, {out / 'README.md'} and {len(figures)} figures")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_es.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train (algo, env, seed) runs with rl-zoo3")
    run.add_argument("--algos", nargs="+", default=list(_COLUMNS), choices=sorted(ALGORITHMS))
    run.add_argument("--envs", nargs="+", default=["CartPole-v1"], help=f"from {sorted(PAPER)}")
    run.add_argument("--seeds", type=int, default=5, help="number of seeds: first-seed .. first-seed + N - 1")
    run.add_argument("--first-seed", type=int, default=0,
                     help="first seed (add seeds to a log folder while another run works on the first ones)")  # fmt: skip
    run.add_argument("--jobs", type=int, default=2, help="runs at the same time")
    run.add_argument("--budget-scale", type=float, default=1.0, help="multiply every paper budget (quick looks)")
    run.add_argument("--n-evaluations", type=int, default=50, help="evaluations per run")
    run.add_argument("--eval-episodes", type=int, default=10, help="test episodes per evaluation (paper's code: 10)")
    run.add_argument("--log-folder", default="logs/benchmark")
    run.add_argument("--dry-run", action="store_true", help="print the plan and its estimated wall time, run nothing")
    run.add_argument("--timings", default="docs/results/evaluations.csv",
                     help="results CSV whose run times (with the log folder's) give the estimate")  # fmt: skip
    run.add_argument("--params", nargs="+", default=[], metavar="KEY:VALUE",
                     help="hyperparameter overrides passed to rl-zoo3's -params (ablations), e.g. sigma0:0.5")  # fmt: skip
    report = sub.add_parser("report", help="write summary.csv, README.md and curves")
    report.add_argument("--log-folder", default="logs/benchmark")
    report.add_argument("--out", default="docs/results")
    args = parser.parse_args(argv)
    return cmd_run(args) if args.command == "run" else cmd_report(args)


if __name__ == "__main__":
    sys.exit(main())
