"""``python -m sb3_es.benchmark report``: the paper's tables beside ours, and training curves, from the records.

Reads the committed records (:mod:`sb3_es.benchmark.records`) and, optionally, finished runs of a log folder that
are not recorded yet, and writes ``summary.csv``, ``evaluations.csv`` (all rows in one file), ``README.md`` (our
tables beside the paper's), ``headline.md`` (the top-level README's table) and one PNG of curves per env.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sb3_es.benchmark import checkpoints
from sb3_es.benchmark.doc_blocks import seeds_text, update_docs
from sb3_es.benchmark.paper import DRL_COLUMNS, PAPER, PAPER_COLUMNS, PAPER_LABELS, paper_value
from sb3_es.benchmark.records import parse_row, read_records, rows_from_run_folder

SUMMARY_FIELDS = [
    "env", "algo", "n_seeds", "budget", "max_return_mean", "max_return_std", "max_return_best_candidate_mean",
    "max_return_best_candidate_std", "paper_max_return", "threshold", "timesteps_to_threshold_min",
    "timesteps_to_threshold_best_candidate_min", "paper_timesteps_to_threshold", "legacy_candidate_seeds",
]  # fmt: skip


def load_evaluations(log_folder: Path) -> list[dict]:
    """One row per (run, evaluation) of the finished runs in ``log_folder`` (see :data:`records.RECORD_FIELDS`):
    timesteps, median and mean of the test returns of the mean policy, and ``candidate_median``: that of the best
    candidate so far (None without one)."""
    return [row for done in sorted(Path(log_folder).glob("*/*/seed_*/done.json")) for row in rows_from_run_folder(done.parent)]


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
            "env": env, "algo": algo, "n_seeds": len(seeds),
            "legacy_candidate_seeds": sum(any(r.get("candidate_normalization") == "current" for r in e)
                                          for e in seeds.values()),
            "budget": max(r["budget"] for e in seeds.values() for r in e),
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


def _mean_std(row: dict, column: str) -> str:
    """``"mean (std)"`` over seeds of a summary column (``column`` + ``_mean`` / ``_std``); one seed: the value alone."""
    mean = _fmt(float(row[f"{column}_mean"]))
    return mean if int(row["n_seeds"]) < 2 else f"{mean} ({_fmt(float(row[f'{column}_std']))})"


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
            (line,) = ax.plot(grid, median, label=f"{PAPER_LABELS.get(algo, algo)} ({seeds_text(len(seeds))})")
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


def _seeds_cell(row: dict) -> str:
    legacy = int(row.get("legacy_candidate_seeds") or 0)
    return f"{row['n_seeds']} ({legacy} legacy)" if legacy else str(row["n_seeds"])


def _budget_cell(row: dict) -> str:
    if _at_paper_budget(row):
        return _fmt(float(row["budget"]))
    budget, paper_budget = float(row["budget"]), PAPER[row["env"]]["budget"]
    return f"{_fmt(budget)} (**reduced**, {budget / paper_budget:.2g}x paper)"


def leaderboard_link(out: Path) -> str:
    """The relative link from a report folder to ``docs/leaderboard.md``: the nearest folder above ``out`` holding a
    ``leaderboard.md`` (``../../leaderboard.md`` from ``docs/results/restarts``), else ``../leaderboard.md`` (the
    layout of ``docs/results``)."""
    out = Path(out).resolve()
    for depth, folder in enumerate(out.parents, 1):
        if (folder / "leaderboard.md").is_file():
            return "../" * depth + "leaderboard.md"
    return "../leaderboard.md"


def write_readme(
    summary: list[dict], out: Path, figures: list[Path] | dict[Path, int], rows: list[dict] | None = None,
    in_progress: list[dict] | None = None, timing_rows: list[dict] | None = None,
) -> None:
    leaderboard = leaderboard_link(out)
    lines = ["# Results: sb3-es against the paper", "",
             "Generated by `python -m sb3_es.benchmark report` from the runs in `evaluations.csv` "
             f"(how to run it: [{leaderboard}]({leaderboard})).", "",
             "## Maximum episodic return (paper: Table \"stats\", mean of 5 trials)", "",
             "Per run, the maximum over evaluations of the median test return of the mean policy, and the paper's "
             "variant: per evaluation the better of the mean policy and the best candidate so far (the same for ARS, "
             "which has no candidates). Mean (std) over seeds (one seed: its value). \"vs paper\" compares the paper's "
             "variant with the paper's value, at the paper's budget only. \"(k legacy)\" after the seed count: k of the "
             "seeds are runs made before the best candidate was tested under the normalization statistics of its "
             "own generation (it was tested under the current ones); their paper's-metric value is less reliable.", "",
             "| env | algo | seeds | budget | max return, mean policy | max return, paper's metric | paper | vs paper |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in summary:
        cells = [
            row["env"], PAPER_LABELS.get(row["algo"], row["algo"]), _seeds_cell(row), _budget_cell(row),
            _mean_std(row, "max_return"), _mean_std(row, "max_return_best_candidate"),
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
    lines += restarts_table(summary, out / "restarts" / "summary.csv")
    if rows is not None:
        lines += wall_clock_table(rows, timing_rows)
        lines += campaign_table(rows, in_progress or [])
    lines += ["", "## Curves", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    notes = out / "NOTES.md"
    if notes.exists():
        lines += ["", notes.read_text()]
    (out / "README.md").write_text("\n".join(lines) + "\n")


#: the envs of the campaign: the paper's eleven classic/Box2D/MuJoCo tasks and the Atari games of its Figures 1-2
CAMPAIGN_ENVS = [*(env for env in PAPER if not env.startswith("ALE/")), "ALE/Pong-v5", "ALE/Boxing-v5", "ALE/SpaceInvaders-v5"]


def campaign_table(rows: list[dict], in_progress: list[dict] | None = None) -> list[str]:
    """README lines: per campaign env and algo, the seeds recorded and their summed wall time ("-": no run yet), and the
    runs stopped with a checkpoint (``in_progress``: their progress, :func:`sb3_es.benchmark.checkpoints.load`). The
    budget column is the paper's, or the runs' own budgets beside it where they differ (Boxing at 20 000 full-length
    episodes)."""
    runs: dict[tuple[str, str], dict[int, float]] = {}
    for r in rows:
        runs.setdefault((r["env"], r["algo"]), {})[r["seed"]] = float(r.get("seconds") or math.nan)
    stopped: dict[tuple[str, str], list[str]] = {}
    for p in sorted(in_progress or [], key=lambda p: p["seed"]):
        stopped.setdefault((p["env"], p["algo"]), []).append(f"seed {p['seed']} at {100 * p['num_timesteps'] // p['budget']}%")
    columns = [*PAPER_COLUMNS, *(a for a in DRL_COLUMNS if any(algo == a for _, algo in runs))]
    lines = ["", "## Campaign status: runs recorded", "",
             "Seeds recorded per env and algorithm, and their summed wall time on the machines that ran them "
             "(shared machines: a run's time depends on what ran beside it). \"-\": not run yet. In brackets: "
             "runs stopped with a checkpoint (`checkpoints/`), which the next `run` continues.", "",
             "| env | budget | " + " | ".join(PAPER_LABELS[a] for a in columns) + " |",
             "|---|---|" + "---|" * len(columns)]  # fmt: skip
    budgets: dict[str, set[float]] = {}
    for r in [*rows, *(in_progress or [])]:
        if r.get("budget") not in (None, ""):
            budgets.setdefault(r["env"], set()).add(float(r["budget"]))
    for env in CAMPAIGN_ENVS:
        paper_budget = PAPER[env]["budget"]
        ours = sorted(budgets.get(env, set()))
        cells = [env, _fmt(paper_budget) if ours in ([], [paper_budget])
                 else ", ".join(map(_fmt, ours)) + f" (paper {_fmt(paper_budget)})"]
        for algo in columns:
            seeds = runs.get((env, algo))
            cell = "-"
            if seeds:
                seconds = [v for v in seeds.values() if not math.isnan(v)]
                cell = f"{len(seeds)}" + (f", {sum(seconds) / 3600:.1f} h" if seconds else "")
            if (env, algo) in stopped:
                cell = ("" if cell == "-" else cell + " ") + f"({', '.join(stopped[(env, algo)])})"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return lines


#: a run whose load average (about the number of busy cores) stayed at or below this ran alone on its machine
ALONE_LOAD = 1.5
#: the ES timing runs of the wall-clock table (``docs/results/wallclock/runs``) use ``n_workers=2``
TIMING_WORKERS = 2


def _timed(rows: list[dict]) -> dict[tuple[str, str], dict[int, list[dict]]]:
    """The rows with a training clock, per (env, algo) and seed."""
    timed: dict[tuple[str, str], dict[int, list[dict]]] = {}
    for r in rows:
        if math.isfinite(float(r.get("train_seconds", math.nan))):
            timed.setdefault((r["env"], r["algo"]), {}).setdefault(r["seed"], []).append(r)
    return timed


def wall_clock_table(rows: list[dict], timing_rows: list[dict] | None = None) -> list[str]:
    """README lines: per env with a threshold and both an ES and a PPO/DQN run with a training clock, the training
    wall-clock seconds to the paper's threshold (Table "stats2"), fastest seed, per algorithm and machine; a run
    that shared its machine (mean load at its evaluations above :data:`ALONE_LOAD`, plus one for the timing runs, whose
    :data:`TIMING_WORKERS` workers keep two cores busy themselves) is marked.

    :param rows: the leaderboard's evaluation rows
    :param timing_rows: rows of runs made for this table (the ES with ``n_workers=2``, ``docs/results/wallclock/runs``); where
        an (env, algo) has such rows, they replace the leaderboard's for it
    """
    timed = _timed(rows)
    timing = _timed(timing_rows or [])
    timed.update(timing)
    es = {"csa_es", "sep_cma_es", "cma_es"}
    envs = [e for e in PAPER if PAPER[e]["threshold"] is not None
            and any((e, a) in timed for a in es) and any((e, a) in timed for a in ("ppo", "dqn", "ppo_linear", "dqn_linear"))]
    if not envs:
        return []
    lines = ["", "## Wall-clock seconds to the paper's threshold on this machine", "",
             "Training time only (evaluations excluded) until the first evaluation that reaches the threshold of "
             "Table \"stats2\" (paper's metric), fastest seed; inf: not reached within the budget. In brackets: "
             f"seeds timed. \u2020: the fastest seed shared its machine (mean load above {ALONE_LOAD}, or "
             f"{ALONE_LOAD + TIMING_WORKERS - 1} for the timing runs with {TIMING_WORKERS} workers), so its time is "
             "longer than alone. ES cells come from the timing runs with `n_workers=2` (`wallclock/runs`, the same "
             "returns as one process) where there are any, else from the leaderboard's records.", ""]  # fmt: skip
    algos = [a for a in (*PAPER_COLUMNS, *DRL_COLUMNS) if any((e, a) in timed for e in envs)]
    lines += ["| env | threshold | " + " | ".join(PAPER_LABELS.get(a, a) for a in algos) + " | machine |",
              "|---|---|" + "---|" * (len(algos) + 1)]  # fmt: skip
    for env in envs:
        threshold = PAPER[env]["threshold"]
        cells, machines = [env, _fmt(threshold)], set()
        for algo in algos:
            seeds = timed.get((env, algo))
            if not seeds:
                cells.append("-")
                continue
            # a timing run's own two workers keep ~2 cores busy: it shared the machine above one more
            alone_load = ALONE_LOAD + (TIMING_WORKERS - 1 if (env, algo) in timing else 0)
            best, shared = math.inf, False
            for evals in seeds.values():
                evals.sort(key=lambda r: r["timesteps"])
                machines.update(r["machine"] for r in evals if r.get("machine"))
                reached = [r for r in evals if _either(r) >= threshold]
                if reached and reached[0]["train_seconds"] < best:
                    best = reached[0]["train_seconds"]
                    shared = float(np.nanmean([r["load"] for r in evals])) > alone_load
            mark = " \u2020" if shared else ""
            cells.append(f"{best:.1f}{mark} ({len(seeds)})" if best < 100 else f"{_fmt(best)}{mark} ({len(seeds)})")
        cells.append("; ".join(sorted(machines)) or "-")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def restarts_table(summary: list[dict], restarts_csv: Path) -> list[str]:
    """README lines: the runs with restarts beside the paper-faithful rows, if any.

    The rows are those of ``restarts_csv`` (``restarts/summary.csv``), then those of the variants' reports in
    its subfolders (e.g. ``restarts/bipop/summary.csv``), each row with its regime.
    """
    paths = [restarts_csv, *sorted(restarts_csv.parent.glob(f"*/{restarts_csv.name}"))]
    rows = []
    for path in (p for p in paths if p.exists()):
        with open(path) as f:
            rows += list(csv.DictReader(f))
    if not rows:
        return []
    rows.sort(key=lambda r: (r["env"], r["algo"]))  # stable: per env and algo, the main regime first
    plain = {(r["env"], r["algo"]): r for r in summary}
    lines = ["", "## With restarts (beyond the paper)", "",
             "The same evaluation with `restarts` on (data in `restarts/`): the paper's "
             "metric, mean (std) over seeds, beside the paper-faithful runs above and the paper.", "",
             "| env | algo | regime | seeds | with restarts | without | paper |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        base = plain.get((row["env"], row["algo"]))
        without = "-" if base is None else _mean_std(base, "max_return_best_candidate")
        cells = [row["env"], PAPER_LABELS.get(row["algo"], row["algo"]), row.get("regime", "-"), row["n_seeds"],
                 _mean_std(row, "max_return_best_candidate"),
                 without, _fmt(row["paper_max_return"] and float(row["paper_max_return"]))]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return lines


#: the columns of the top-level README's table (those with runs): the three ES, ARS and PPO with the paper's network
HEADLINE_ALGOS = ("csa_es", "sep_cma_es", "cma_es", "ars_v1", "ars_v2", "ppo")


def headline_table(summary: list[dict]) -> str:
    """The compact table of the top-level README: paper's metric, mean +- std over seeds, beside the paper's value,
    for the runs made at the paper's budget; an env with runs at a reduced budget only (Atari) comes after them,
    its budget in its env cell."""
    algos = [a for a in HEADLINE_ALGOS if any(r["algo"] == a for r in summary)]
    cells = {(r["env"], r["algo"]): r for r in summary if _at_paper_budget(r)}
    full = {env for env, _ in cells}
    cells.update({(r["env"], r["algo"]): r for r in summary if r["env"] not in full and r["algo"] in algos})
    envs = [e for e in PAPER if e in full] + [e for e in PAPER if e not in full and any((e, a) in cells for a in algos)]
    lines = ["| env | " + " | ".join(f"{PAPER_LABELS[a]} | paper" for a in algos) + " |", "|---" * (1 + 2 * len(algos)) + "|"]
    for env in envs:
        row = [env]
        if env not in full:  # one budget for the row, or a pointer to the full tables where the algorithms' budgets differ
            budgets = {_budget_cell(cells[(env, a)]) for a in algos if (env, a) in cells}
            row = [f"{env}, {budgets.pop()}" if len(budgets) == 1 else f"{env}, **reduced** budgets (full tables)"]
        for algo in algos:
            r = cells.get((env, algo))
            if r is None:
                mean = "-"
            elif int(r["n_seeds"]) < 2:  # one seed has no spread
                mean = f"{_fmt(r['max_return_best_candidate_mean'])} ({seeds_text(r['n_seeds'])})"
            else:
                mean = f"{_fmt(r['max_return_best_candidate_mean'])} ± {_fmt(r['max_return_best_candidate_std'])}"
            row += [mean, _fmt(paper_value(env, algo, "max_return"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def collect_rows(record_dir: Path | None, log_folder: Path | None) -> list[dict]:
    """Rows of the records, plus those of finished runs in ``log_folder`` that have no record (a record wins)."""
    rows = read_records(record_dir) if record_dir is not None and record_dir.is_dir() else []
    recorded = {(r["algo"], r["env"], r["seed"]) for r in rows}
    if log_folder is not None:
        rows += [r for r in load_evaluations(log_folder) if (r["algo"], r["env"], r["seed"]) not in recorded]
    return rows


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record_dir = Path(args.record_dir) if args.record_dir else None
    rows = collect_rows(record_dir, Path(args.log_folder) if args.log_folder else None)
    evaluations_csv = out / "evaluations.csv"
    if rows:
        rows.sort(key=lambda r: (r["algo"], r["env"], r["seed"], r["timesteps"]))
        with open(evaluations_csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    elif evaluations_csv.exists():  # e.g. an ablation folder: regenerate from its evaluations.csv alone
        with open(evaluations_csv) as f:
            rows = [parse_row(r) for r in csv.DictReader(f)]
    if not rows:
        print(f"no records in {record_dir}, no finished runs under {args.log_folder} and no {evaluations_csv}",
              file=sys.stderr)  # fmt: skip
        return 1
    summary = summarize(rows)
    fields = SUMMARY_FIELDS
    if args.regime:
        fields = [*SUMMARY_FIELDS, "regime"]
        summary = [dict(row, regime=args.regime) for row in summary]
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(summary)
    figures = plot_curves(rows, out)
    checkpoint_dir = Path(args.checkpoint_dir) if getattr(args, "checkpoint_dir", "") else None
    in_progress = checkpoints.load_all(checkpoint_dir) if checkpoint_dir is not None else []
    wallclock_dir = Path(args.wallclock_dir) if getattr(args, "wallclock_dir", "") else None
    timing_rows = read_records(wallclock_dir) if wallclock_dir is not None and wallclock_dir.is_dir() else []
    write_readme(summary, out, figures, None if args.regime else rows, in_progress, timing_rows)  # a regime: its rows
    headline = headline_table(summary)
    (out / "headline.md").write_text(headline)
    if getattr(args, "update_docs", None):
        written = update_docs(Path(args.update_docs), [r for r in summary if _at_paper_budget(r)], headline)
        print("updated the generated blocks of " + ", ".join(str(p) for p in written))
    print(f"wrote {out / 'summary.csv'}, {evaluations_csv}, {out / 'README.md'} and {len(figures)} figures")
    return 0
