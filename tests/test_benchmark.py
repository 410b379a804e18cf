"""The results harness: a tiny `run` on CartPole-v1 for two algos and two seeds, then `report`."""

import csv
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rl_zoo3")

from sb3_es.benchmark import SUMMARY_FIELDS, checkpoints, main, plot_curves, records
from sb3_es.common.callbacks import EVALUATIONS_FILE


@pytest.mark.slow
def test_run_then_report(tmp_path, capsys):
    logs, out, records = tmp_path / "logs", tmp_path / "results", tmp_path / "records"
    # its own checkpoint folder: the default is the campaign's committed one, whose runs in progress come and go
    no_checkpoints = ["--checkpoint-dir", str(tmp_path / "checkpoints")]
    args = ["run", "--algos", "csa_es", "ars_v1", "--envs", "CartPole-v1", "--seeds", "2", "--jobs", "2",
            "--budget-scale", "0.004", "--n-evaluations", "2", "--eval-episodes", "3", "--log-folder", str(logs),
            "--record-dir", str(records), *no_checkpoints, "--timings"]  # fmt: skip
    assert main(args) == 0
    done = sorted(logs.glob("*/*/seed_*/done.json"))
    assert len(done) == 4 and json.loads(done[0].read_text())["budget"] == 2000
    assert list(logs.glob("csa_es/CartPole-v1/seed_0/csa_es/CartPole-v1_1/CartPole-v1/config.yml"))  # an ordinary zoo folder
    es_evals = np.load(logs / "csa_es" / "CartPole-v1" / "seed_0" / EVALUATIONS_FILE)
    assert es_evals["results"].shape == es_evals["candidate_results"].shape == (2, 3)  # at 1000 and 2000 steps
    assert "candidate_results" not in np.load(logs / "ars_v1" / "CartPole-v1" / "seed_0" / EVALUATIONS_FILE)

    # every finished run is recorded: one CSV per run, complete, best candidates under their generation's statistics
    recorded = sorted(records.glob("*/*/seed_*.csv"))
    assert [p.relative_to(records).as_posix() for p in recorded] == [
        f"{a}/CartPole-v1/seed_{s}.csv" for a in ("ars_v1", "csa_es") for s in (0, 1)]  # fmt: skip
    with open(records / "csa_es" / "CartPole-v1" / "seed_0.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(int(r["timesteps"]) >= t for r, t in zip(rows, (1000, 2000), strict=True))
    assert {r["candidate_normalization"] for r in rows} == {"generation"} and all(r["candidate_median"] for r in rows)

    # resumable: recorded runs are skipped even without their log folder (a fresh machine); a run killed half-way
    # (neither done.json nor a record) starts again; a finished run that was not recorded is recorded, not re-run
    shutil.rmtree(logs / "ars_v1")
    (logs / "csa_es" / "CartPole-v1" / "seed_1" / "done.json").unlink()
    (records / "csa_es" / "CartPole-v1" / "seed_1.csv").unlink()
    (records / "csa_es" / "CartPole-v1" / "seed_0.csv").unlink()
    capsys.readouterr()
    assert main(args) == 0
    assert "4 runs, 3 already done, 1 to do" in capsys.readouterr().out
    assert (logs / "csa_es" / "CartPole-v1" / "seed_1" / "done.json").exists()
    assert len(list(records.glob("*/*/seed_*.csv"))) == 4

    # on a fresh machine, a legacy record (best candidate tested under the current statistics) of an ES is run again
    legacy = records / "csa_es" / "CartPole-v1" / "seed_1.csv"
    legacy.write_text(legacy.read_text().replace(",generation", ",current"))
    shutil.move(logs, tmp_path / "logs_kept")
    assert main([*args, "--dry-run"]) == 0
    assert "4 runs, 3 already done, 1 to do" in capsys.readouterr().out
    legacy.write_text(legacy.read_text().replace(",current", ",generation"))
    shutil.move(tmp_path / "logs_kept", logs)

    # --max-hours schedules only what fits by the measured costs
    assert main([*args, "--seeds", "3", "--max-hours", "1e-9", "--dry-run"]) == 0
    assert "--max-hours 1e-09: 0 of 2 runs fit" in capsys.readouterr().out

    # --dry-run plans with the measured run times and runs nothing
    dry = [*args, "--seeds", "3", "--dry-run"]  # the last --seeds wins
    assert main(dry) == 0
    printed = capsys.readouterr().out
    assert "6 runs, 4 already done, 2 to do" in printed and "estimated wall time" in printed and "never timed" not in printed
    assert not (logs / "csa_es" / "CartPole-v1" / "seed_2").exists()

    assert main(["report", "--record-dir", str(records), "--out", str(out), *no_checkpoints]) == 0
    with open(out / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == SUMMARY_FIELDS
    assert {r["algo"] for r in rows} == {"csa_es", "ars_v1"}
    assert all(r["n_seeds"] == "2" and r["env"] == "CartPole-v1" and r["threshold"] == "475" for r in rows)
    assert all(0 < float(r["max_return_mean"]) <= float(r["max_return_best_candidate_mean"]) for r in rows)
    ars = next(r for r in rows if r["algo"] == "ars_v1")  # no candidates: the paper's variant is the plain max
    assert ars["max_return_best_candidate_mean"] == ars["max_return_mean"]
    assert (out / "curves_CartPole-v1.png").stat().st_size > 1000
    assert "CSA-ES" in (out / "README.md").read_text() and "reduced" in (out / "README.md").read_text()
    assert (out / "headline.md").read_text().startswith("| env | CSA-ES | paper | ARS-V1 | paper |")
    status = (out / "README.md").read_text().split("## Campaign status: runs recorded")[1]
    cartpole = next(line for line in status.splitlines() if line.startswith("| CartPole-v1 |"))
    assert cartpole.startswith("| CartPole-v1 | 2000 (paper 5e+05) | 2, ") and cartpole.endswith("h | - | - | 2, 0.0 h | - |")
    assert "| Humanoid-v4 | 1e+07 | - | - | - | - | - |" in status and "| ALE/Pong-v5 |" in status

    # --update-docs rewrites only the generated blocks of the README and the algorithm pages
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "README.md").write_text("# intro\n<!-- headline:start -->\nold table\n<!-- headline:end -->\nkept\n")
    for algo in ("csa_es", "sep_cma_es", "cma_es"):
        (root / "docs" / f"{algo}.md").write_text(f"# {algo}\n<!-- results:start -->\nold\n<!-- results:end -->\nend\n")
    assert main(["report", "--record-dir", str(records), "--out", str(out), *no_checkpoints, "--update-docs", str(root)]) == 0
    readme = (root / "README.md").read_text()
    assert readme.startswith("# intro\n<!-- headline:start -->\n| env | CSA-ES |")
    assert readme.endswith("<!-- headline:end -->\nkept\n")
    assert "old table" not in readme and (out / "headline.md").read_text() in readme
    page = (root / "docs" / "csa_es.md").read_text()
    assert "CartPole-v1" not in page and "no runs recorded yet" in page  # the runs above are at a reduced budget
    assert page.endswith("<!-- results:end -->\nend\n") and "old" not in page
    old_page = "# csa_es\n<!-- results:start -->\nold\n<!-- results:end -->\n"
    (root / "docs" / "csa_es.md").write_text(old_page)
    (root / "docs" / "cma_es.md").write_text("no markers\n")
    with pytest.raises(ValueError, match=r"cma_es.md must contain exactly one '<!-- results:start -->'"):
        main(["report", "--record-dir", str(records), "--out", str(out), *no_checkpoints, "--update-docs", str(root)])
    assert (root / "docs" / "csa_es.md").read_text() == old_page  # every file is checked before any is written

    # the report can be regenerated from the committed compact CSV alone
    before = (out / "summary.csv").read_text()
    (out / "summary.csv").unlink()
    assert main(["report", "--record-dir", str(tmp_path / "nothing"), "--out", str(out), *no_checkpoints]) == 0
    assert (out / "summary.csv").read_text() == before


def test_cli_rejects_unknown_names(tmp_path, capsys):
    # argparse's exit, in this process (`python -m sb3_es.benchmark` itself runs in the slow tests' subprocesses)
    with pytest.raises(SystemExit) as exited:
        main(["run", "--algos", "a2c"])
    assert exited.value.code == 2 and "invalid choice: 'a2c'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown env 'Pong'"):
        main(["run", "--envs", "Pong", "--log-folder", str(tmp_path)])
    with pytest.raises(ValueError, match="--seeds must be >= 1 and --first-seed >= 0, got 0 and 0"):
        main(["run", "--seeds", "0", "--log-folder", str(tmp_path)])
    with pytest.raises(ValueError, match=r"--budget-scale must be > 0, got -1\.0"):
        main(["run", "--budget-scale", "-1", "--log-folder", str(tmp_path)])


def test_first_seed_adds_seeds(tmp_path):
    from sb3_es.benchmark import plan

    runs = plan(["csa_es"], ["CartPole-v1"], 2, 0.5, tmp_path, first_seed=3)
    assert [(r.seed, r.budget, r.folder.name) for r in runs] == [(3, 250_000, "seed_3"), (4, 250_000, "seed_4")]


def test_curves_interpolate_seeds_evaluated_at_different_timesteps(tmp_path):
    rows = [dict(env="Hopper-v4", algo=algo, seed=seed, timesteps=t + seed * 7, median=float(t) / 10)
            for algo in ("csa_es", "cma_es") for seed in range(3) for t in range(1000, 11000, 1000)]  # fmt: skip
    written = plot_curves(rows, tmp_path)
    assert written == {tmp_path / "curves_Hopper-v4.png": 2}


def _git_repo(path):
    """A new git repository at ``path``; returns a function running git in it (stdout)."""

    def git(*args):
        return subprocess.run(["git", "-C", str(path), *args], capture_output=True, text=True, check=True).stdout

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")
    return git


def test_records_are_committed_alone(tmp_path):
    """--commit commits the records folder only (other changes stay uncommitted); it is not caught by .gitignore."""
    from sb3_es.benchmark import records

    git = _git_repo(tmp_path)
    (tmp_path / "other.txt").write_text("work in progress")
    row = dict(algo="csa_es", env="ALE/Pong-v5", seed=0, budget=10, seconds=1.0, timesteps=10, median=1.0, mean=1.0,
               candidate_median=None, candidate_normalization="generation")  # fmt: skip
    path = records.record_path(tmp_path / "docs" / "results" / "runs", "csa_es", "ALE/Pong-v5", 0)
    records.write_record(path, [row])
    assert records.commit(path.parent, "results: one run")
    assert git("log", "--format=%s") == "results: one run\n"
    assert git("show", "--name-only", "--format=") == "docs/results/runs/csa_es/ALE-Pong-v5/seed_0.csv\n"
    assert "?? other.txt" in git("status", "--porcelain")
    assert records.read_record(path)[0]["candidate_median"] is None


def test_repository_does_not_ignore_the_records():
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    probe = subprocess.run(["git", "-C", str(repo), "check-ignore", "-q", "docs/results/runs/csa_es/Hopper-v4/seed_0.csv"])
    if probe.returncode == 128:
        pytest.skip("not a git checkout")
    assert probe.returncode == 1  # 1: not ignored


def test_restarts_table_lists_the_variants_beside_the_main_regime(tmp_path):
    from sb3_es.benchmark.report import restarts_table

    fields = ["env", "algo", "n_seeds", "max_return_best_candidate_mean", "max_return_best_candidate_std",
              "paper_max_return", "regime"]  # fmt: skip

    def write(path, rows):
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(dict(zip(fields, row, strict=True)) for row in rows)

    main_csv = tmp_path / "restarts" / "summary.csv"
    assert restarts_table([], main_csv) == []
    write(tmp_path / "restarts" / "bipop" / "summary.csv", [("Swimmer-v4", "cma_es", 5, 340.0, 10.0, 315, "bipop")])
    write(main_csv, [("Swimmer-v4", "cma_es", 5, 349.0, 19.0, 315, "ipop"),
                     ("Pendulum-v1", "cma_es", 5, -704.0, 88.0, -668, "ipop")])
    plain = [{"env": "Swimmer-v4", "algo": "cma_es", "n_seeds": 3, "max_return_best_candidate_mean": 333.0,
              "max_return_best_candidate_std": 38.0}]  # fmt: skip
    lines = [line for line in restarts_table(plain, main_csv) if line.startswith("| ") and "---" not in line][1:]
    assert [line.split(" | ")[:3] for line in lines] == [
        ["| Pendulum-v1", "CMA-ES", "ipop"], ["| Swimmer-v4", "CMA-ES", "ipop"],
        ["| Swimmer-v4", "CMA-ES", "bipop"]]  # fmt: skip
    assert lines[1].endswith("| 349 (19) | 333 (38) | 315 |") and lines[0].split(" | ")[5] == "-"


def test_a_single_seed_shows_no_spread_and_reads_seed_in_the_singular(tmp_path):
    from sb3_es.benchmark.doc_blocks import algo_sentence
    from sb3_es.benchmark.report import headline_table, summarize, write_readme

    rows = [dict(env="Ant-v4", algo="csa_es", seed=0, timesteps=t, median=float(t) / 1e3, candidate_median=None,
                 budget=int(1e7), wall_time=1.0) for t in range(int(1e6), int(1e7) + 1, int(1e6))]  # fmt: skip
    rows += [dict(r, algo="cma_es", seed=seed, median=r["median"] + seed) for r in rows for seed in (0, 2)]
    summary = summarize(rows)
    ant = {r["algo"]: r for r in summary}
    assert ant["csa_es"]["n_seeds"] == 1 and ant["cma_es"]["n_seeds"] == 2
    headline = headline_table(summary)
    assert "| 10000 (1 seed) |" in headline and "| 10001 ± 1 |" in headline and "± 0" not in headline
    sentence = algo_sentence(summary, "csa_es")
    assert "Ant-v4 10000 (paper 2647, 1 seed)" in sentence and "seeds)" not in sentence
    assert "Ant-v4 10001 ± 1 (paper 2819, 2 seeds)" in algo_sentence(summary, "cma_es")
    write_readme(summary, tmp_path, [])
    table = (tmp_path / "README.md").read_text()
    assert "| Ant-v4 | CSA-ES | 1 | 1e+07 | 10000 | 10000 | 2647 |" in table
    assert "| Ant-v4 | CMA-ES | 2 | 1e+07 | 10001 (1) | 10001 (1) | 2819 |" in table


def test_the_headline_lists_envs_run_only_at_a_reduced_budget_labelled():
    """The README's table has a row for every env with runs: at the paper's budget where there are any, else (Atari
    today) the reduced-budget runs, marked as such in the env's cell."""
    from sb3_es.benchmark.report import headline_table, summarize

    def runs(env, algo, budget, value):
        return [dict(env=env, algo=algo, seed=seed, timesteps=budget, median=value + 10 * seed, candidate_median=None,
                     budget=budget, wall_time=1.0) for seed in (0, 1)]  # fmt: skip

    rows = runs("Ant-v4", "csa_es", int(1e7), 3000.0) + runs("Ant-v4", "cma_es", int(1e6), 9000.0)
    rows += runs("ALE/Pong-v5", "csa_es", int(1e6), -18.0) + runs("ALE/Pong-v5", "cma_es", int(1e6), -2.0)
    rows += runs("ALE/SpaceInvaders-v5", "csa_es", int(1e6), 900.0) + runs("ALE/SpaceInvaders-v5", "cma_es", int(2e6), 800.0)
    lines = headline_table(summarize(rows)).splitlines()
    assert lines[2] == "| Ant-v4 | 3005 ± 5 | 2647 | - | 2819 |"  # its reduced CMA-ES runs are not beside the full ones
    assert lines[3] == "| ALE/Pong-v5, 1e+06 (**reduced**, 0.05x paper) | -13 ± 5 | 6 | 3 ± 5 | 7 |"
    assert lines[4].startswith("| ALE/SpaceInvaders-v5, **reduced** budgets (full tables) | 905 ± 5 |")
    assert len(lines) == 5


def test_a_never_timed_run_is_guessed_from_its_env_before_its_algo(tmp_path):
    # measured: sep-CMA-ES on Humanoid and (much slower per step) CSA-ES on an Atari game; a CSA-ES Humanoid run is
    # guessed from Humanoid, not from Atari (which made --max-hours refuse runs that fit several times over)
    from sb3_es.benchmark.runs import Run, estimate, fit_hours, run_seconds

    per_step = {("sep_cma_es", "Humanoid-v4"): 6e-4, ("cma_es", "Humanoid-v4"): 8e-4, ("csa_es", "ALE/Boxing-v5"): 3e-3,
                ("ars_v1", "ALE/Pong-v5"): 5e-3}  # fmt: skip
    humanoid = Run("csa_es", "Humanoid-v4", 0, 10_000_000, tmp_path)
    assert run_seconds(humanoid, per_step) == (pytest.approx(8000.0), False)  # the slowest algo on the env
    walker = Run("csa_es", "Walker2d-v4", 0, 2_000_000, tmp_path)
    assert run_seconds(walker, per_step) == (pytest.approx(6000.0), False)  # no env timing: the algo's slowest env
    ars = Run("ars_v2", "Walker2d-v4", 0, 2_000_000, tmp_path)
    assert run_seconds(ars, per_step) == (pytest.approx(10000.0), False)  # nothing related: the slowest of all
    assert run_seconds(Run("cma_es", "Humanoid-v4", 0, 10_000_000, tmp_path), per_step) == (pytest.approx(8000.0), True)
    assert fit_hours([humanoid], 1, per_step, 2.5) == [humanoid]
    cma = Run("cma_es", "Humanoid-v4", 0, 10_000_000, tmp_path)
    seconds, unknown = estimate([walker, cma, humanoid], 2, per_step)  # longest first: 8000 | 8000, then 6000
    assert seconds == pytest.approx(14000.0)
    assert sorted(unknown, key=lambda r: r.env) == [humanoid, walker]  # the measured CMA-ES run is not listed
    assert fit_hours([walker, cma, humanoid], 1, per_step, 3.9) == [cma, walker]  # a run that does not fit is skipped


PENDULUM = ["run", "--algos", "csa_es", "--envs", "Pendulum-v1", "--seeds", "1", "--jobs", "1", "--budget-scale", "0.1",
            "--n-evaluations", "4", "--eval-episodes", "3", "--timings"]  # fmt: skip


def _folders(root):
    return ["--log-folder", str(root / "logs"), "--record-dir", str(root / "records"), "--checkpoint-dir", str(root / "ck")]


def _start_and_interrupt(root, signal_to):
    """Start `run` (a Pendulum run of 5e4 steps) in its own process group; once it has made 4 evaluations, send
    SIGINT to ``signal_to``: "group" (a terminal's Ctrl-C) or "zoo" (its rl-zoo3 process alone), or SIGTERM to
    "group_term" (a cluster's preemption: SLURM's scancel or time limit). Returns run's exit code and output.

    A generation is 32 episodes of 200 steps: the first three evaluations (1562, 3125, 6250 steps) fall inside the
    first generation, and an ES stopped there saves its initial state (nothing to keep); the fourth (12500) comes
    after the first generation's update."""
    import os
    import signal
    import time

    runner = subprocess.Popen([sys.executable, "-m", "sb3_es.benchmark", *PENDULUM, *_folders(root)], cwd=root,
                              start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    evaluations = root / "logs" / "csa_es" / "Pendulum-v1" / "seed_0" / EVALUATIONS_FILE
    deadline = time.time() + 120
    while time.time() < deadline and runner.poll() is None:
        try:
            with np.load(evaluations) as data:
                if len(data["timesteps"]) >= 4:
                    break
        except (OSError, ValueError, KeyError, EOFError):
            pass
        time.sleep(0.05)
    assert runner.poll() is None, "the run ended before it could be interrupted"
    if signal_to in ("group", "group_term"):
        os.killpg(runner.pid, signal.SIGINT if signal_to == "group" else signal.SIGTERM)
    else:
        children = subprocess.run(["pgrep", "-P", str(runner.pid), "-f", "zoo_child"], capture_output=True, text=True)
        os.kill(int(children.stdout.split()[0]), signal.SIGINT)
    out, _ = runner.communicate(timeout=180)
    return runner.returncode, out


def _rows(root):
    return [(r["timesteps"], r["median"], r["mean"], r["candidate_median"])
            for r in records.read_record(records.record_path(root / "records", "csa_es", "Pendulum-v1", 0))]  # fmt: skip


def _final_mean(root):
    from sb3_es import CSAES

    (model,) = (root / "logs" / "csa_es" / "Pendulum-v1" / "seed_0").glob("csa_es/Pendulum-v1_*/Pendulum-v1.zip")
    return CSAES.load(model, device="cpu").strategy.mean


@pytest.mark.slow
@pytest.mark.parametrize("signal_to", ["group", "zoo", "group_term"])
def test_a_stopped_run_is_not_recorded_and_resumes_exactly_from_its_checkpoint(tmp_path, signal_to):
    """Ctrl-C (to the process group, or SIGINT to the rl-zoo3 process alone, after which rl-zoo3 saves the model and
    exits 0) or SIGTERM to the process group leaves no done.json and no record but a checkpoint; the next `run`
    continues it from there to the same evaluations and final strategy as an uninterrupted run. Before checkpoints, an
    rl-zoo3 process interrupted alone was recorded as done with 3 of its 7 evaluations; before SIGTERM was handled in
    the training process, a SIGTERM to the group killed it unsaved ("stopped before its first save: nothing kept")."""
    reference, stopped = tmp_path / "reference", tmp_path / "stopped"
    reference.mkdir()
    stopped.mkdir()
    assert main([*PENDULUM, *_folders(reference)]) == 0

    code, out = _start_and_interrupt(stopped, signal_to)
    assert code == (0 if signal_to == "zoo" else 130), out
    run_folder = stopped / "logs" / "csa_es" / "Pendulum-v1" / "seed_0"
    assert not (run_folder / "done.json").exists() and not list((stopped / "records").glob("**/*.csv")), out
    checkpoint = checkpoints.checkpoint_path(stopped / "ck", "csa_es", "Pendulum-v1", 0)
    progress = checkpoints.load(checkpoint)
    assert progress is not None and 0 < progress["num_timesteps"] < 50_000 and progress["segments"] == 1, out
    assert f"stopped; checkpoint at {progress['num_timesteps']} of 50000 steps" in out

    assert main([*PENDULUM, *_folders(stopped), "--dry-run"]) == 0
    assert main([*PENDULUM, *_folders(stopped)]) == 0
    assert _rows(stopped) == _rows(reference) and len(_rows(reference)) == 7
    assert np.array_equal(_final_mean(stopped), _final_mean(reference))
    assert not checkpoint.exists()  # recorded: the checkpoint is removed
    assert records.read_record(records.record_path(stopped / "records", "csa_es", "Pendulum-v1", 0))[0]["seconds"] > (
        progress["seconds"])  # both segments' wall time


@pytest.mark.slow
def test_stop_after_checkpoints_the_runs_in_progress_and_starts_no_more(tmp_path, capsys):
    """--stop-after stops a run in progress with a checkpoint and does not start the next."""
    args = [*PENDULUM, "--seeds", "2", "--budget-scale", "4", *_folders(tmp_path)]  # 2e6 steps: >= 1 min
    # 30 s: past rl-zoo3's start (10-15 s on a loaded machine) and the first generation; seed 1 is never started
    assert main([*args, "--stop-after", str(30 / 3600)]) == 0
    out = capsys.readouterr().out
    assert "seed 1: not started (stopped)" in out and "seed 0: stopped; checkpoint at" in out, out
    first = checkpoints.load(checkpoints.checkpoint_path(tmp_path / "ck", "csa_es", "Pendulum-v1", 0))
    assert first is not None and 0 < first["num_timesteps"] < 2_000_000
    assert main([*args, "--dry-run"]) == 0
    assert "2 to do with 1 jobs (1 from their checkpoints)" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"--stop-after must be > 0, got 0\.0"):
        main([*args, "--stop-after", "0"])


def test_checkpoints_are_replaced_only_by_more_steps_and_survive_a_half_done_save(tmp_path):
    folder, checkpoint = tmp_path / "run", tmp_path / "ck" / "csa_es" / "Pendulum-v1" / "seed_0"
    meta = {"algo": "csa_es", "env": "Pendulum-v1", "seed": 0, "budget": 100}
    assert checkpoints.save(checkpoint, folder, "Pendulum-v1", meta, 1.0) is None  # nothing saved by rl-zoo3 yet

    def zoo_save(exp_id, steps):
        model = folder / "csa_es" / f"Pendulum-v1_{exp_id}" / "Pendulum-v1.zip"
        model.parent.mkdir(parents=True, exist_ok=True)
        import zipfile

        with zipfile.ZipFile(model, "w") as archive:
            archive.writestr("data", json.dumps({"num_timesteps": steps}))

    zoo_save(1, 40)
    assert checkpoints.save(checkpoint, folder, "Pendulum-v1", meta, 2.0)["num_timesteps"] == 40
    zoo_save(2, 30)  # the newest segment (highest id) holds fewer steps: the checkpoint stays
    assert checkpoints.saved_model(folder, "Pendulum-v1")[0].parent.name == "Pendulum-v1_2"
    assert checkpoints.save(checkpoint, folder, "Pendulum-v1", meta, 3.0) is None
    zoo_save(3, 60)
    assert checkpoints.save(checkpoint, folder, "Pendulum-v1", meta, 4.0) == dict(meta, num_timesteps=60, seconds=4.0,
                                                                                    segments=2)  # fmt: skip
    checkpoint.rename(checkpoint.with_name(".seed_0.old"))  # a save stopped between its two renames
    assert checkpoints.load(checkpoint)["num_timesteps"] == 60 and checkpoint.exists()
    assert checkpoints.remove(checkpoint) and not (tmp_path / "ck" / "csa_es").exists()


def test_a_deleted_folder_is_committed_as_a_deletion(tmp_path):
    git = _git_repo(tmp_path)
    kept, gone = tmp_path / "runs" / "a.csv", tmp_path / "ck" / "seed_0" / "model.zip"
    for path in (kept, gone):
        path.parent.mkdir(parents=True)
        path.write_text("x")
    assert records.commit([kept.parent, gone.parent], "two folders")
    shutil.rmtree(gone.parent)
    kept.write_text("y")
    assert records.commit([kept.parent, gone.parent, tmp_path / "never"], "record, checkpoint removed")
    assert git("show", "--name-status", "--format=").split() == ["D", "ck/seed_0/model.zip", "M", "runs/a.csv"]


def test_a_run_that_ignores_sigint_is_killed_after_the_stop_timeout(monkeypatch, capsys):
    """A process started with SIGINT ignored (e.g. inherited from a background shell) cannot hang a stopped `run`."""
    from sb3_es.benchmark import runs

    monkeypatch.setattr(runs, "STOP_TIMEOUT", 1.0)
    code = "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
    process = subprocess.Popen([sys.executable, "-c", code, "--algo", "csa_es", "--env", "X"], stdout=subprocess.PIPE,
                               text=True)  # fmt: skip
    assert process.stdout.readline() == "ready\n"
    stop = runs.Stop(runs.threading.Event())
    stop.request()
    assert runs._wait(process, stop) == (-9, True)
    assert "did not stop 1 s after SIGINT: killed" in capsys.readouterr().out


def test_the_campaign_table_lists_the_runs_stopped_with_a_checkpoint(tmp_path):
    from sb3_es.benchmark.report import campaign_table

    rows = [dict(env="Ant-v4", algo="csa_es", seed=0, seconds=3600.0)]
    stopped = [("csa_es", 2, 4_200_000), ("csa_es", 1, 500_000), ("ars_v2", 0, 9_990_000)]
    progress = [dict(algo=a, env="Ant-v4", seed=s, budget=10_000_000, num_timesteps=n) for a, s, n in stopped]
    ant = next(line for line in campaign_table(rows, progress) if line.startswith("| Ant-v4 |"))
    # seeds in order; 99.9% is not rounded up to 100%
    assert ant == "| Ant-v4 | 1e+07 | 1, 1.0 h (seed 1 at 5%, seed 2 at 42%) | - | - | - | (seed 0 at 99%) |"
    assert "| Ant-v4 | 1e+07 | 1, 1.0 h | - | - | - | - |" in campaign_table(rows)


def test_the_campaign_table_gives_the_runs_own_budget_where_it_is_not_the_papers():
    from sb3_es.benchmark.report import campaign_table

    rows = [dict(env="Ant-v4", algo="csa_es", seed=0, seconds=3600.0, budget=1e7)]
    boxing = [dict(algo="csa_es", env="ALE/Boxing-v5", seed=0, budget=36_000_000, num_timesteps=900_000)]
    lines = campaign_table(rows, boxing)
    assert "| ALE/Boxing-v5 | 3.6e+07 (paper 2e+07) | (seed 0 at 2%) | - | - | - | - |" in lines
    assert next(line for line in lines if line.startswith("| Ant-v4 |")).startswith("| Ant-v4 | 1e+07 | 1, 1.0 h |")


def test_a_record_carries_the_training_clock_load_and_machine(tmp_path):
    """A run folder's evaluations with their training seconds and load become record columns (with the machine from
    done.json); a record made before the clock existed reads as NaN / empty."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "done.json").write_text(json.dumps(dict(algo="ppo", env="CartPole-v1", seed=0, budget=20, seconds=9.0,
                                                      machine="2 cores, test cpu", stack="numpy 9.9")))  # fmt: skip
    np.savez(folder / EVALUATIONS_FILE, timesteps=np.array([10, 20]), results=np.array([[1.0, 3.0], [5.0, 7.0]]),
             ep_lengths=np.array([[1, 1], [1, 1]]), train_seconds=np.array([1.5, 3.25]), load=np.array([1.0, 2.0]))
    path = records.record_path(tmp_path / "records", "ppo", "CartPole-v1", 0)
    records.write_record(path, records.rows_from_run_folder(folder))
    rows = records.read_record(path)
    assert [(r["timesteps"], r["median"], r["train_seconds"], r["load"], r["machine"]) for r in rows] == [
        (10, 2.0, 1.5, 1.0, "2 cores, test cpu"), (20, 6.0, 3.25, 2.0, "2 cores, test cpu")]
    assert {r["stack"] for r in rows} == {"numpy 9.9"}
    old = tmp_path / "old.csv"
    old.write_text("algo,env,seed,budget,seconds,timesteps,median,mean,candidate_median,candidate_normalization\n"
                   "csa_es,CartPole-v1,0,20,9.0,10,1.0,1.0,2.0,generation\n")  # fmt: skip
    (row,) = records.read_record(old)
    assert np.isnan(row["train_seconds"]) and np.isnan(row["load"]) and row["machine"] == "" and row["stack"] == ""
    assert "cores" in records.machine_description()
    stack = records.stack_description()
    assert stack.startswith("python ") and f"numpy {np.__version__}" in stack and "gymnasium " in stack


def test_report_puts_the_baselines_beside_the_paper_and_times_the_threshold(tmp_path):
    """PPO rows get the paper's PPO value, the headline a PPO column, and the wall-clock table the training seconds of
    the first evaluation at the threshold (fastest seed), marking a run that shared its machine."""
    from sb3_es.benchmark.report import headline_table, summarize, wall_clock_table

    def row(algo, seed, t, median, seconds, load):
        return dict(algo=algo, env="CartPole-v1", seed=seed, budget=500_000, seconds=1.0, timesteps=t, median=median,
                    mean=median, candidate_median=None, candidate_normalization="", train_seconds=seconds, load=load,
                    machine="2 cores, test cpu")  # fmt: skip

    rows = [row("ppo", 0, 1000, 100.0, 5.0, 1.0), row("ppo", 0, 2000, 480.0, 9.0, 1.0),
            row("ppo", 1, 1000, 490.0, 7.5, 2.1), row("csa_es", 0, 1000, 500.0, 0.5, 1.0),
            row("dqn", 0, 1000, 20.0, 3.0, 1.0)]  # fmt: skip
    summary = summarize(rows)
    ppo = next(r for r in summary if r["algo"] == "ppo")
    assert ppo["paper_max_return"] == 500 and ppo["n_seeds"] == 2
    headline = headline_table(summary)
    assert headline.splitlines()[0] == "| env | CSA-ES | paper | PPO | paper |"
    assert "| CartPole-v1 | 500 (1 seed) | 500 | 485 ± 5 | 500 |" in headline
    table = "\n".join(wall_clock_table(rows))
    # PPO: seed 1 reaches 475 first (7.5 s) but shared its machine; DQN never reaches it
    assert "| CartPole-v1 | 475 | CSA-ES | PPO | DQN | machine |" not in table
    assert "| env | threshold | CSA-ES | DQN | PPO | machine |" in table
    assert "| CartPole-v1 | 475 | 0.5 (1) | inf (1) | 7.5 \u2020 (2) | 2 cores, test cpu |" in table
    assert wall_clock_table([dict(r, train_seconds=float("nan")) for r in rows]) == []
    # a timing run (ES with n_workers=2, its own record folder) replaces the leaderboard's rows for its (env, algo)
    timing = [row("csa_es", 0, 1000, 500.0, 0.25, 1.0)]
    assert "| CartPole-v1 | 475 | 0.2 (1) | inf (1) | 7.5 \u2020 (2) |" in "\n".join(wall_clock_table(rows, timing))
    # its two workers load the machine by ~2 themselves: shared only above 2.5
    alone = [row("csa_es", 0, 1000, 500.0, 0.25, 2.4)]
    assert "| CartPole-v1 | 475 | 0.2 (1) | inf (1) |" in "\n".join(wall_clock_table(rows, alone))
    shared = [row("csa_es", 0, 1000, 500.0, 0.25, 2.6)]
    assert "| CartPole-v1 | 475 | 0.2 \u2020 (1) | inf (1) |" in "\n".join(wall_clock_table(rows, shared))
    # the leaderboard's one-process runs keep the plain threshold
    one_process_shared = [*rows[:3], dict(rows[3], load=2.0), rows[4]]
    assert "| CartPole-v1 | 475 | 0.5 \u2020 (1) |" in "\n".join(wall_clock_table(one_process_shared))


@pytest.mark.slow
def test_a_seed_in_progress_in_another_run_is_skipped_not_trained_twice(tmp_path, capsys):
    """Two `run`s on the same folders: a seed whose lock another process holds is skipped with a message (before, both
    trained it into the same seed folder and committed the record twice); once the lock is free it is trained, and a
    seed that the other process recorded meanwhile is not trained again."""
    import fcntl

    from sb3_es.benchmark import runs

    (run,) = runs.plan(["csa_es"], ["Pendulum-v1"], 1, 0.1, tmp_path / "logs", record_dir=tmp_path / "records")
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, sys, time; f = open(sys.argv[1], 'a+'); fcntl.flock(f, fcntl.LOCK_EX); print('locked', flush=True);"
        " time.sleep(120)"), str(run.lock_file)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    run.lock_file.parent.mkdir(parents=True, exist_ok=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main([*PENDULUM, *_folders(tmp_path)]) == 0
        out = capsys.readouterr().out
        message = f"seed 0: skipped: another process is training it in this log folder (lock {run.lock_file})"
        assert f"csa_es Pendulum-v1 {message}" in out
        assert not run.folder.exists() and not list((tmp_path / "records").glob("**/*.csv"))
    finally:
        holder.kill()
        holder.wait()
    # the lock is the kernel's: free as soon as its holder is gone (no stale lock file to remove)
    with open(run.lock_file) as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    # another process recorded the seed after this one planned it: not trained again
    row = dict(algo="csa_es", env="Pendulum-v1", seed=0, budget=run.budget, seconds=1.0, timesteps=10, median=1.0,
               mean=1.0, candidate_normalization="generation")  # fmt: skip
    records.write_record(run.record, [row])
    assert runs.execute(run, 4, 3)[1] == "already done" and not run.folder.exists()
    run.record.unlink()
    assert main([*PENDULUM, *_folders(tmp_path)]) == 0
    assert "seed 0: done in" in capsys.readouterr().out and records.read_record(run.record)


def test_the_report_links_the_leaderboard_page_from_any_depth(tmp_path):
    """A regime's or an ablation's report sits deeper than docs/results: its link to docs/leaderboard.md climbs as far
    (before: always ../leaderboard.md, broken from docs/results/restarts/ and below)."""
    from pathlib import Path

    from sb3_es.benchmark.report import leaderboard_link

    root = Path(__file__).resolve().parent.parent
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "leaderboard.md").write_text("# Leaderboard\n")
    assert leaderboard_link(tmp_path / "docs" / "results") == "../leaderboard.md"
    assert leaderboard_link(tmp_path / "docs" / "results" / "restarts") == "../../leaderboard.md"
    assert leaderboard_link(tmp_path / "docs" / "results" / "restarts" / "bipop") == "../../../leaderboard.md"
    assert leaderboard_link(tmp_path / "elsewhere") == "../leaderboard.md"  # no docs above: the docs/results layout
    for folder in ("results", "results/restarts", "results/restarts/bipop", "results/ablations/bipedal_noclip"):
        link = leaderboard_link(root / "docs" / folder)
        assert (root / "docs" / folder / link).resolve() == root / "docs" / "leaderboard.md"
        if (root / "docs" / folder / "README.md").is_file():
            assert f"[{link}]({link})" in (root / "docs" / folder / "README.md").read_text(encoding="utf-8"), folder
