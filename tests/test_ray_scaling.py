"""benchmarks/ray_scaling.py at the smallest scale: it measures, prints its summary line and leaves no Ray behind."""

import re
import runpy
import sys
from pathlib import Path

import psutil
import pytest

from sb3_es.common import chunks

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "ray_scaling.py"


def _ray_children():
    found = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.name() in ("raylet", "gcs_server"):
                found.append(p.pid)
        except psutil.Error:
            pass
    return found


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_scaling_benchmark_measures_and_stops_its_ray(monkeypatch, capsys):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    args = ["--workers", "1", "2", "--envs", "humanoid", "--population-sizes", "128", "--generations", "1",
            "--episode-steps", "3", "--sleep", "0.0005", "--transfer", "both"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *args])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SCRIPT), run_name="__main__")  # in this process: its Ray would be this process's children
    assert exit_info.value.code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    rows = [line.split() for line in lines if line.startswith("humanoid ")]
    assert [(r[1], r[3], r[4]) for r in rows] == [
        (w, a, t) for w in ("1", "2") for a in ("csa_es", "sep_cma_es") for t in ("plan", "weights")]  # fmt: skip
    sent = {(r[1], r[3], r[4]): float(r[-2]) for r in rows}
    assert sent["2", "sep_cma_es", "plan"] < 120 < 6500 < sent["2", "sep_cma_es", "weights"]  # kB: O(n) against lambda n
    assert any(line.startswith("# humanoid: 2 workers, 2 actors") and "USS" in line for line in lines)
    number = r"\d+\.\d\d"
    assert re.fullmatch(rf"ray scaling: 2 workers: efficiency csa_es {number}, sep_cma_es {number}; "
                        rf"driver share csa_es {number}, sep_cma_es {number}", lines[-1])  # fmt: skip
    assert not ray.is_initialized() and _ray_children() == []
    assert chunks.SEND_SAMPLING_PLANS  # restored after the weights rows


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_scaling_benchmark_with_worker_processes_in_actors(monkeypatch, capsys):
    ray = pytest.importorskip("ray")
    args = ["--workers", "2", "3", "--processes-per-actor", "2", "--envs", "humanoid", "--population-sizes", "128",
            "--algos", "csa_es", "--generations", "1", "--episode-steps", "3", "--sleep", "0.0005"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *args])
    before = set(psutil.Process().children(recursive=True))  # earlier tests' forkserver or resource tracker
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    assert exit_info.value.code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[1] for line in lines if line.startswith("humanoid ")] == ["2", "3"]
    assert any(line.startswith("# humanoid: 3 workers in 2 actors of 2 processes") for line in lines)
    assert lines[-1].startswith("ray scaling: 3 workers: efficiency csa_es ")
    assert not ray.is_initialized() and _ray_children() == []
    assert set(psutil.Process().children(recursive=True)) - before == set()  # no worker process of the actors is left
