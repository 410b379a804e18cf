"""Lifecycle of worker processes and of the Ray instance: safe start, no orphans, bounded waits, loopback only.

Helpers for :mod:`sb3_es.common.workers` (no evaluation logic here):

- :func:`start_method`: ``fork`` while this process runs no other thread (cheap, and scripts need no
  ``if __name__ == "__main__"`` guard), else ``forkserver`` (forking a process that runs Ray's gRPC
  threads, or any other thread, can deadlock or crash the child);
- :func:`die_with_parent`, :func:`lifeline` and the registry of parent pipe ends: a worker exits when
  the main process dies, even by SIGKILL and in the middle of an episode;
- :func:`deferred_interrupt`: Ctrl-C (SIGINT) or SIGTERM during a block that must not stop halfway (a strategy's
  ``tell`` and the model's bookkeeping after it) is delivered when the block ends;
- :func:`sigterm_as_interrupt`: SIGTERM (a cluster's preemption, ``scancel``) raises KeyboardInterrupt, as Ctrl-C
  does, so that training stops at a generation boundary with its state intact;
- :func:`init_ray` / :func:`release_ray`: a Ray instance that sb3-es starts binds to 127.0.0.1 only,
  has no dashboard and is shut down when the last pool using it closes; an address with nothing
  listening fails within :data:`RAY_CONNECT_TIMEOUT` seconds.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import glob
import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
from collections.abc import Iterator
from multiprocessing.connection import Connection
from typing import Any

#: modules the forkserver imports once, so that each worker forked from it starts fast
FORKSERVER_PRELOAD = ["sb3_es.common.process_pool", "sb3_es.policies", "stable_baselines3.common.vec_env"]
#: seconds to wait for a TCP connection to a Ray address (nothing listening fails at once)
RAY_CONNECT_TIMEOUT = 10.0
#: seconds to wait until every Ray actor runs (scheduled on a CPU, its environments built)
RAY_ACTOR_START_TIMEOUT = 120.0
LOOPBACK = ("127.0.0.1", "::1", "localhost")

_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


#: signals whose Python handlers :func:`deferred_interrupt` holds back until the end of its block
DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Run the block to its end even when SIGINT or SIGTERM arrives; the signal's handler runs afterwards.

    Only in the main thread (where Python runs signal handlers) and for signals with a Python handler (SIGINT's
    default one raises KeyboardInterrupt, SIGTERM's after :func:`sigterm_as_interrupt`); a signal left to the OS
    (SIG_DFL, SIG_IGN) is not touched. An exception of the block itself wins over a deferred KeyboardInterrupt.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handlers = {sig: signal.getsignal(sig) for sig in DEFERRED_SIGNALS}
    handlers = {sig: h for sig, h in handlers.items() if callable(h)}
    received: list[tuple[int, Any]] = []
    for sig in handlers:
        signal.signal(sig, lambda signum, frame: received.append((signum, frame)))
    try:
        yield
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    for signum, frame in received[:1]:  # one delivery: a second Ctrl-C during the block asks for the same stop
        handlers[signum](signum, frame)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside the block, the first SIGTERM raises KeyboardInterrupt (as Ctrl-C does) and a second one terminates.

    Only in the main thread and when SIGTERM has its default action (terminate at once, nothing saved); a handler
    installed by the caller is left alone. The previous handling is restored when the block ends.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return

    def on_sigterm(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # asked again: stop at once
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


# ---------------------------------------------------------------------------------------------- start method
def foreign_threads() -> list[str]:
    """Threads of this process other than the main one that make ``fork`` unsafe.

    Python threads (``threading``), and on Linux native threads that named themselves (Ray's gRPC and
    event threads do; BLAS/OpenMP pools keep the process name and are fork-safe).
    """
    found = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
    try:
        with open("/proc/self/comm") as f:
            own = f.read().strip()
        for path in glob.glob("/proc/self/task/*/comm"):
            with open(path) as f:
                name = f.read().strip()
            if name != own:
                found.append(name)
    except OSError:  # no /proc (not Linux): Python threads only
        pass
    return found


def start_method() -> str:
    """``"fork"`` when it is safe (no other thread runs), else ``"forkserver"`` (``"spawn"`` where neither exists)."""
    methods = mp.get_all_start_methods()
    if "fork" in methods and not foreign_threads():
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def get_context(method: str) -> Any:
    """The multiprocessing context for ``method``; the forkserver preloads sb3-es (when it is not running yet).

    :param method: a start method, ``"fork"``, ``"forkserver"`` or ``"spawn"`` (see :func:`start_method`)
    :return: the ``multiprocessing`` context of that start method
    """
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(FORKSERVER_PRELOAD)
    return ctx


# ---------------------------------------------------------------------------------------------- orphans
#: file descriptors of the parent ends of every live worker pipe in this process: a forked worker
#: closes them all, so that only the parent holds them and its death reaches each worker as EOF
PARENT_ENDS: set[int] = set()


_lifeline: tuple[int, Connection, Connection] | None = None  # (pid, read end, write end) of this process's lifeline pipe


def lifeline(ctx: Any) -> Connection:
    """The read end of a pipe whose write end only this process holds: it reads EOF once this process dies.

    A worker started by the forkserver is the forkserver's child, so the kernel's parent-death signal follows
    the forkserver, which in turn waits until every worker has closed its copy of the forkserver's "alive"
    pipe: a worker would outlive a SIGKILLed main process until its current chunk of episodes ended. Such a
    worker watches this pipe instead (:func:`die_with_parent`). One pipe serves every pool of the process;
    every process forked from this one closes its copy of the write end at once (:func:`os.register_at_fork`).

    :param ctx: the multiprocessing context the workers start with
    :return: the read end, to pass to the worker
    """
    global _lifeline
    if _lifeline is None or _lifeline[0] != os.getpid():  # a forked child that starts pools gets its own
        reader, writer = ctx.Pipe(duplex=False)
        _lifeline = (os.getpid(), reader, writer)
    return _lifeline[1]


def _drop_lifeline() -> None:
    """In every child forked from this process (ours or the user's): close its copy of the lifeline's write end.

    A forked child that held it (a user's logger, a data loader, a fork-started worker) would keep the pipe
    open after the main process died, and the forkserver workers would run on as long as that child lives.
    """
    if _lifeline is not None:  # always the parent's here (a child's own one is made only after the fork)
        _lifeline[2].close()  # through the Connection: it never closes the descriptor (number) again later


if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(after_in_child=_drop_lifeline)


def _exit_when_closed(conn: Connection) -> None:
    try:
        conn.recv_bytes()  # nothing is ever sent: returns (raises) only when the other end is gone
    except (EOFError, OSError):
        pass
    os._exit(1)


def die_with_parent(parent_pid: int | None, inherited_fds: tuple[int, ...], lifeline: Connection | None = None) -> None:
    """In a new worker: close inherited parent pipe ends; on Linux be SIGKILLed when the parent dies.

    :param parent_pid: pid of the process that forked this one (None: not known, e.g. forkserver)
    :param inherited_fds: descriptors inherited through ``fork`` that belong to the parent
    :param lifeline: read end from :func:`lifeline` in the main process (forkserver workers): a daemon
        thread exits this process as soon as the main process is gone, even in the middle of an episode
    """
    if lifeline is not None:
        threading.Thread(target=_exit_when_closed, args=(lifeline,), name="sb3-es-lifeline", daemon=True).start()
    for fd in inherited_fds:
        try:
            os.close(fd)
        except OSError:
            pass
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the EOF on the pipe still ends the worker
            pass
    if parent_pid is not None and os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


# ---------------------------------------------------------------------------------------------- Ray
_ray_users = 0  # pools using the Ray connection/instance that sb3-es opened (0: none, or opened by the user)


def check_ray_address(address: str, timeout: float = RAY_CONNECT_TIMEOUT) -> str | None:
    """Fail within ``timeout`` seconds when nothing accepts TCP connections at ``address`` (Ray itself would retry forever).

    :param address: ``host:port`` or ``ray://host:port`` (``"auto"`` and ``"local"`` are left to Ray)
    :param timeout: seconds to wait for the connection
    :return: the address's host (None for ``"auto"`` / ``"local"``)
    """
    if address in ("auto", "local"):
        return None
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit():
        raise ValueError(f"ray_address must be 'host:port' or 'ray://host:port', got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ConnectionError(
            f"No Ray cluster reachable at {address!r} within {timeout:g} s ({exc}). Start one there "
            "(`ray start --head --port=...`), pass the right ray_address, or unset ray_address and $RAY_ADDRESS "
            "to let sb3-es start a local Ray instance."
        ) from None
    return host


def init_ray(ray: Any, address: str | None, num_cpus: int) -> bool:
    """Connect to ``address`` (checked first), or start a local Ray instance bound to 127.0.0.1 without dashboard.

    :param ray: the ``ray`` module
    :param address: cluster address (None: start a local instance)
    :param num_cpus: CPUs of a local instance
    :return: True if this call initialized Ray (then :func:`release_ray` shuts it down)
    """
    global _ray_users
    if ray.is_initialized():
        if _ray_users > 0:  # ours: share it, shut it down with the last pool
            _ray_users += 1
            return True
        return False  # the user's: leave it alone
    handlers = _signal_handlers()
    try:
        _start_ray(ray, address, num_cpus)
    finally:
        _restore_signal_handlers(handlers)
    _ray_users = 1
    return True


def _start_ray(ray: Any, address: str | None, num_cpus: int) -> None:
    """:func:`init_ray`'s ``ray.init`` (connect, or start a local instance on 127.0.0.1)."""
    if address:
        host = check_ray_address(address)
        with _keep_loopback(host in LOOPBACK):  # a cluster on 127.0.0.1 is reached there, not at the public IP
            ray.init(address=address, log_to_driver=False)
    else:
        with _keep_loopback(True):  # every server of the new node then binds to 127.0.0.1
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
        node_ip = ray.util.get_node_ip_address()
        if node_ip not in LOOPBACK:  # pragma: no cover - a Ray version that ignores the setting
            ray.shutdown()
            raise RuntimeError(
                f"The local Ray instance would listen on {node_ip}, not only on 127.0.0.1. Start Ray yourself with "
                "the settings of your network (`ray start --head --node-ip-address=...`) and pass ray_address."
            )


def _signal_handlers() -> dict[int, Any]:
    """The Python-level handlers of SIGTERM and SIGINT (none outside the main thread, where they cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {signum: signal.getsignal(signum) for signum in (signal.SIGTERM, signal.SIGINT)}


def _restore_signal_handlers(handlers: dict[int, Any]) -> None:
    """Put back the handlers ``ray.init`` replaced: it installs a SIGTERM handler (a ``sys.exit``) that would take the
    place of :func:`sigterm_as_interrupt`'s inside ``learn`` (a SIGTERM then lost the generation instead of stopping
    it as Ctrl-C does) and that ``ray.shutdown`` leaves behind. Handlers not set from Python (None) stay as they are.

    :param handlers: the handlers from :func:`_signal_handlers` before ``ray.init``
    """
    for signum, handler in handlers.items():
        if handler is not None and signal.getsignal(signum) is not handler:
            signal.signal(signum, handler)


@contextlib.contextmanager
def _keep_loopback(active: bool) -> Iterator[None]:
    """Ray replaces a loopback node or cluster address by the machine's public one, unless multi-node
    clusters are disabled (what ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` sets): disable them meanwhile."""
    if not active:
        yield
        return
    from ray._private import ray_constants

    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def release_ray(ray: Any) -> None:
    """One pool less on the Ray instance sb3-es opened; the last one shuts it down (all its processes exit).

    :param ray: the ``ray`` module (call it only for a pool whose :func:`init_ray` returned True)
    """
    global _ray_users
    _ray_users = max(_ray_users - 1, 0)
    if _ray_users == 0 and ray.is_initialized():
        ray.shutdown()
