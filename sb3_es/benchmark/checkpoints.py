"""Checkpoints of unfinished benchmark runs, so that a run longer than a session resumes on another machine.

A run that ``run`` stops (its ``--stop-after`` deadline, Ctrl-C, SIGTERM) gets SIGINT; rl-zoo3 then saves the
model (for an ES the state at the start of the generation in progress, RNG included) and its VecNormalize
statistics as at the end of any training. :func:`save` copies them, the evaluations made so far and the wall time
spent into ``<checkpoint_dir>/<algo>/<env>/seed_<s>/`` (committed like the records); the next ``run`` puts them into
a fresh log folder with :func:`restore` and continues with ``rl_zoo3.train -i`` and
:class:`~sb3_es.common.callbacks.ResumeTimestepsCallback`. Once the run has finished and is recorded its
checkpoint is removed.

A checkpoint is replaced only by one holding more steps, and atomically (a new folder renamed into place), so a
stop during a save, or a resumed segment that saved nothing, leaves the previous one intact.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from sb3_es.common.callbacks import EVALUATIONS_FILE

MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
PROGRESS_FILE = "progress.json"
#: larger checkpoints (full CMA-ES at Humanoid size: a 327 MB covariance) are kept on this machine, not committed
MAX_COMMIT_MB = 50.0


def checkpoint_path(checkpoint_dir: Path, algo: str, env: str, seed: int) -> Path:
    """The folder of one run's checkpoint."""
    return Path(checkpoint_dir) / algo / env.replace("/", "-") / f"seed_{seed}"


def saved_timesteps(model_zip: Path) -> int:
    """``num_timesteps`` of an SB3 archive, read from its ``data`` member alone (no model is built)."""
    with zipfile.ZipFile(model_zip) as archive:
        return int(json.loads(archive.read("data"))["num_timesteps"])


def saved_model(run_folder: Path, env: str) -> tuple[Path, Path | None] | None:
    """The model rl-zoo3 saved last under ``run_folder`` (``<algo>/<env>_<id>/<env>.zip``, highest id) and its
    ``vecnormalize.pkl`` if any; None if no segment saved one."""
    name = env.replace("/", "-")  # rl-zoo3's EnvironmentName
    found = []
    for model in Path(run_folder).glob(f"*/{name}_*/{name}.zip"):
        suffix = model.parent.name[len(name) + 1 :]
        if suffix.isdigit():
            found.append((int(suffix), model))
    if not found:
        return None
    model = max(found)[1]
    vecnormalize = model.parent / name / VECNORMALIZE_FILE
    return model, vecnormalize if vecnormalize.exists() else None


def load(checkpoint: Path) -> dict | None:
    """The progress of a checkpoint (``algo``, ``env``, ``seed``, ``budget``, ``num_timesteps``, ``seconds``,
    ``segments``), or None if there is none."""
    checkpoint = Path(checkpoint)
    old = checkpoint.with_name(f".{checkpoint.name}.old")
    if not checkpoint.exists() and old.exists():  # a save stopped between its two renames: the previous one is back
        os.replace(old, checkpoint)
    path = checkpoint / PROGRESS_FILE
    if not (path.exists() and (Path(checkpoint) / MODEL_FILE).exists()):
        return None
    return json.loads(path.read_text())


def load_all(checkpoint_dir: Path) -> list[dict]:
    """The progress of every checkpoint under ``checkpoint_dir``."""
    found = (load(folder) for folder in sorted(Path(checkpoint_dir).glob("*/*/seed_*")) if folder.is_dir())
    return [progress for progress in found if progress is not None]


def save(checkpoint: Path, run_folder: Path, env: str, meta: dict, seconds: float) -> dict | None:
    """Store the state rl-zoo3 saved under ``run_folder`` as the checkpoint, if it holds more steps than the current
    one. ``meta``: the run's ``algo``, ``env``, ``seed``, ``budget``; ``seconds``: wall time spent in all segments.
    Returns the new progress, or None when nothing newer was saved."""
    found = saved_model(run_folder, env)
    previous = load(checkpoint)
    if found is None:
        return None
    model, vecnormalize = found
    steps = saved_timesteps(model)
    if steps <= (previous["num_timesteps"] if previous else 0):
        return None
    progress = dict(meta, num_timesteps=steps, seconds=seconds, segments=(previous["segments"] if previous else 0) + 1)
    checkpoint = Path(checkpoint)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=checkpoint.parent, prefix=f".{checkpoint.name}."))
    try:
        shutil.copyfile(model, staging / MODEL_FILE)
        if vecnormalize is not None:
            shutil.copyfile(vecnormalize, staging / VECNORMALIZE_FILE)
        evaluations = Path(run_folder) / EVALUATIONS_FILE
        if evaluations.exists():
            shutil.copyfile(evaluations, staging / EVALUATIONS_FILE)
        (staging / PROGRESS_FILE).write_text(json.dumps(progress, indent=1) + "\n")
        old = checkpoint.with_name(f".{checkpoint.name}.old")
        if checkpoint.exists():
            os.replace(checkpoint, old)
        os.replace(staging, checkpoint)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return progress


def restore(checkpoint: Path, run_folder: Path, env: str) -> tuple[Path, dict]:
    """Put a checkpoint into an empty log folder the way ``rl_zoo3.train -i`` reads it: the model as
    ``resume/<env>.zip``, its statistics as ``resume/<env>/vecnormalize.pkl``, the evaluations as the
    ScheduledEvalCallback's results file. Returns the model path and the progress."""
    progress = load(checkpoint)
    if progress is None:
        raise FileNotFoundError(f"no checkpoint in {checkpoint}")
    name = env.replace("/", "-")
    target = Path(run_folder) / "resume"
    (target / name).mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(checkpoint) / MODEL_FILE, target / f"{name}.zip")
    if (Path(checkpoint) / VECNORMALIZE_FILE).exists():
        shutil.copyfile(Path(checkpoint) / VECNORMALIZE_FILE, target / name / VECNORMALIZE_FILE)
    if (Path(checkpoint) / EVALUATIONS_FILE).exists():
        shutil.copyfile(Path(checkpoint) / EVALUATIONS_FILE, Path(run_folder) / EVALUATIONS_FILE)
    return target / f"{name}.zip", progress


def size_mb(checkpoint: Path) -> float:
    """Size of a checkpoint folder in MB."""
    return sum(f.stat().st_size for f in Path(checkpoint).iterdir() if f.is_file()) / 1e6


def remove(checkpoint: Path) -> bool:
    """Delete a finished run's checkpoint (and its empty parent folders); returns whether there was one."""
    checkpoint = Path(checkpoint)
    if not checkpoint.exists():
        return False
    shutil.rmtree(checkpoint)
    for parent in (checkpoint.parent, checkpoint.parent.parent):
        if parent.exists() and not any(parent.iterdir()):
            parent.rmdir()
    return True
