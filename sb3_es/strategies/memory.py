"""The memory a strategy will need against the memory this process can still get (standard library only).

A strategy estimates its peak memory from n and lambda (``EvolutionStrategy.peak_memory_bytes``) and
checks it at construction, before its large arrays exist: above the available memory it refuses
(``ValueError``), above ``WARN_SHARE`` of it it warns (``UserWarning``). The available memory is
the kernel's ``MemAvailable`` (``/proc/meminfo``; elsewhere the free physical pages of ``os.sysconf``),
lowered to the headroom of the process's cgroup memory limits (containers, SLURM jobs); when neither
can be read the check is skipped.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

#: an estimated peak above this share of the available memory warns
WARN_SHARE = 0.5

_CGROUP_ROOT = Path("/sys/fs/cgroup")
_PROC_CGROUP = Path("/proc/self/cgroup")


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None  # cgroup v2 writes "max" for no limit


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def _inactive_file(folder: Path) -> int:
    """Page cache the kernel reclaims before it kills (counted in the cgroup's usage), bytes; 0 when unknown."""
    try:
        lines = (folder / "memory.stat").read_text().splitlines()
    except OSError:
        return 0
    stat = {key: int(value) for key, _, value in (line.partition(" ") for line in lines) if value.strip().isdigit()}
    return stat.get("total_inactive_file", stat.get("inactive_file", 0))  # v1: the hierarchical total, as its usage


def _cgroup_headroom() -> int | None:
    """Smallest ``limit - usage + inactive page cache`` over the process's memory cgroup and its ancestors (v1 or
    v2), bytes; None without a limit."""
    try:
        lines = _PROC_CGROUP.read_text().splitlines()
    except OSError:
        return None
    headroom: int | None = None
    for line in lines:
        fields = line.split(":", 2)
        if len(fields) != 3:
            continue
        _, controllers, group = fields
        if controllers == "":  # cgroup v2
            root, limit_name, usage_name = _CGROUP_ROOT, "memory.max", "memory.current"
        elif "memory" in controllers.split(","):  # cgroup v1
            root, limit_name, usage_name = _CGROUP_ROOT / "memory", "memory.limit_in_bytes", "memory.usage_in_bytes"
        else:
            continue
        folder = root / group.lstrip("/")
        if not folder.is_dir():  # another cgroup namespace: the mount shows only the process's own group
            folder = root
        while True:
            limit, usage = _read_int(folder / limit_name), _read_int(folder / usage_name)
            if limit is not None and usage is not None and limit < 2**60:  # v1 writes 2^63 - 4096 for no limit
                free = max(0, limit - usage + _inactive_file(folder))
                headroom = free if headroom is None else min(headroom, free)
            if folder == root or root not in folder.parents:
                break
            folder = folder.parent
    return headroom


def available_memory_bytes() -> int | None:
    """Memory this process can still allocate without swapping or an out-of-memory kill, or None when unknown.

    :return: ``MemAvailable`` (or the free physical pages), at most the headroom of the cgroup memory limits
    """
    available = _meminfo_available()
    headroom = _cgroup_headroom()
    if available is None or headroom is None:
        return headroom if available is None else available
    return min(available, headroom)


def _gigabytes(nbytes: float) -> str:
    """``nbytes`` as decimal gigabytes for messages, e.g. "2.29 GB", "2,240.05 GB", "0.0124 GB".

    :param nbytes: a number of bytes
    """
    gb = nbytes / 1e9
    return f"{gb:,.2f} GB" if gb >= 1 else f"{gb:.3g} GB"


def check_memory(what: str, peak: int, advice: str, stacklevel: int = 2) -> None:
    """Refuse (``ValueError``) an estimated ``peak`` above the available memory, warn above ``WARN_SHARE`` of it.

    :param what: the strategy and its size, e.g. "CMAStrategy with n=20000 weights (population_size 33)"
    :param peak: the estimated peak memory, bytes
    :param advice: what to use instead, appended to the message
    :param stacklevel: ``warnings.warn``'s stacklevel as seen from the caller of this function
    """
    available = available_memory_bytes()
    if available is None:
        return
    message = f"{what} needs an estimated {_gigabytes(peak)} of memory at its peak"
    if peak > available:
        raise ValueError(f"{message}, more than the {_gigabytes(available)} available: {advice}")
    if peak > WARN_SHARE * available:
        warnings.warn(
            f"{message}, {peak / available:.0%} of the {_gigabytes(available)} available: {advice}",
            UserWarning,
            stacklevel=stacklevel + 1,
        )
