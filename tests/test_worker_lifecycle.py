"""Worker lifecycle under faults: orphans, start method, copies, argument checks, Ray binding/hangs, a real cluster."""

import copy
import os
import pickle
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import psutil
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from conftest import PidRecorder, alive, kill_once_factory

from sb3_es import CMAES, CSAES
from sb3_es.common import lifecycle
from sb3_es.common.workers import WorkerError

LOOPBACK_IPS = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}


def _wait_gone(pids, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def _kill(pids):
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# ---------------------------------------------------------------------------------------------- orphans (item 7)
_PARENT = """
import os, sys, threading, time
import gymnasium as gym
from sb3_es import CSAES

class Slow(gym.Wrapper):  # every chunk lasts >= 8 s (an episode has >= 8 steps): workers are mid-chunk at the kill
    def step(self, action):
        time.sleep(0.5)
        return self.env.step(action)

if __name__ == "__main__":
    if sys.argv[1] != "none":  # a running thread: workers start with forkserver
        threading.Thread(target=time.sleep, args=(3600,), daemon=True).start()
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2,
                  env_factory=lambda: Slow(gym.make("CartPole-v1")))
    pool = model._workers()
    child = []
    if sys.argv[1] == "thread+fork":  # the user's own forked child (e.g. a logger) inherits this process's pipes
        pid = os.fork()
        if pid == 0:
            time.sleep(60)
            os._exit(0)
        child.append(pid)
    print(getattr(pool, "start_method", "fork"), *pool.pids, *child, flush=True)
    model.learn(10**7)  # busy in episodes when the parent is killed
"""


@pytest.mark.parametrize(
    ("threads", "sig"),
    [
        ("none", signal.SIGKILL),
        ("none", signal.SIGTERM),
        pytest.param("thread", signal.SIGKILL, marks=pytest.mark.slow),  # forkserver: "thread+fork" has it too
        ("thread+fork", signal.SIGKILL),
    ],
)
def test_workers_exit_when_their_parent_is_killed(tmp_path, threads, sig):
    script = tmp_path / "parent.py"
    script.write_text(_PARENT)
    parent = subprocess.Popen([sys.executable, str(script), threads], stdout=subprocess.PIPE, text=True)
    pids = []
    try:
        method, *pids = parent.stdout.readline().split()
        pids = [int(p) for p in pids]
        workers, others = pids[:2], pids[2:]  # others: the user's forked child, alive after the parent's death
        assert len(workers) == 2 and len(others) == (threads == "thread+fork")
        assert method == ("fork" if threads == "none" else "forkserver")
        time.sleep(1.0)  # workers are inside their chunk's episodes
        parent.send_signal(sig)
        parent.wait(timeout=10)
        # a worker in the middle of its chunk must not finish it first (that can be minutes on a real task)
        assert _wait_gone(workers, 5) == [], "workers outlived their killed parent"
        assert all(alive(p) for p in others)
    finally:
        parent.kill()
        parent.wait()
        _kill(pids)


def test_script_without_main_guard_still_trains_on_forked_workers(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent("""
        import os
        import psutil
        from sb3_es import CSAES
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2, seed=0)
        pool = model._workers()
        assert getattr(pool, "start_method", "fork") == "fork"
        assert all(psutil.Process(pid).ppid() == os.getpid() for pid in pool.pids)
        model.learn(1000)
        print("trained", model.num_timesteps)
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("trained")


# ---------------------------------------------------------------------------------------------- start method (item 11)
def test_workers_start_with_forkserver_while_a_thread_runs_and_give_the_same_result():
    reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=4, seed=3)
    reference.learn(1200)
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=4, seed=3, n_workers=2)
        pool = model._workers()
        assert pool.start_method == "forkserver"
        # forked from the forkserver, not from this (threaded) process
        assert all(psutil.Process(pid).ppid() != os.getpid() for pid in pool.pids)
        model.learn(1200)
    finally:
        stop.set()
        thread.join()
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
    assert model.num_timesteps == reference.num_timesteps


# ---------------------------------------------------------------------------------------------- copies (item 12)
class _CopyWhileRunning(BaseCallback):
    def __init__(self):
        super().__init__()
        self.copies = []

    def _on_rollout_end(self):
        assert self.model._worker_pool is not None  # workers are live
        state = (self.model.strategy.generation, self.model.strategy.mean.copy())
        self.copies.append((copy.deepcopy(self.model), state))
        self.copies.append((pickle.loads(pickle.dumps(self.model)), state))

    def _on_step(self):
        return True


def test_deepcopy_and_pickle_of_a_model_while_its_workers_run():
    reference = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=4, seed=4)
    reference.learn(1000)
    callback = _CopyWhileRunning()
    model = CSAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=4, seed=4, n_workers=2)
    model.learn(1000, callback=callback)
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)  # the original trained on
    assert len(callback.copies) == 2 * model.strategy.generation
    for clone, (generation, mean) in callback.copies:
        assert clone._worker_pool is None and clone.strategy.generation == generation
        np.testing.assert_array_equal(clone.strategy.mean, mean)


# ---------------------------------------------------------------------------------------------- argument checks (item 10)
def test_more_workers_than_candidates_are_clamped_with_a_warning():
    with pytest.warns(UserWarning, match=r"n_workers=8 is more than population_size=2: only 2 workers are started"):
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=2, n_workers=8, seed=0)
    recorder = PidRecorder()
    model.learn(200, callback=recorder)
    assert len(recorder.pids) == 2


def test_restarts_that_can_grow_the_population_keep_every_worker(recwarn):
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=2, n_workers=3, seed=0, restart_regime="ipop")
    assert not [w for w in recwarn if "more than population_size" in str(w.message)]
    recorder = PidRecorder()
    model.learn(100, callback=recorder)
    assert len(recorder.pids) == 3


def test_more_worker_processes_than_cpus_warn(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    with pytest.warns(UserWarning, match=r"n_workers=2 worker processes on 1 CPUs"):
        CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(sigma0=1e-300), r"sigma0=1e-300 is outside"),
        (dict(sigma0=1e300), r"sigma0=1e\+300 is outside"),
        (dict(population_size=20_001), r"population_size=20001"),
        (dict(n_eval_episodes=10**7), r"n_eval_episodes=10000000"),
    ],
)
def test_extreme_settings_warn(kwargs, match):
    with pytest.warns(UserWarning, match=match):
        CSAES("LinearPolicy", "CartPole-v1", **kwargs)


# ---------------------------------------------------------------------------------------------- Ray (items 6, 9)
def _listening(procs):
    found = []
    for proc in procs:
        try:
            found += [(proc.name(), c.laddr) for c in proc.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            pass
    return found


class _RaySockets(BaseCallback):
    def __init__(self):
        super().__init__()
        self.before = {p.pid for p in psutil.Process().children(recursive=True)}  # e.g. a forkserver of earlier tests
        self.sigterm_handlers = []

    def _on_rollout_end(self):
        self.sigterm_handlers.append(signal.getsignal(signal.SIGTERM))
        me = psutil.Process()
        self.children = [p for p in me.children(recursive=True) if p.pid not in self.before]  # Ray's processes
        self.sockets = _listening([me, *self.children])

    def _on_step(self):
        return True


@pytest.mark.slow
@pytest.mark.ray
def test_local_ray_listens_on_loopback_only_and_is_shut_down_after_learn(monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized()
    probe = _RaySockets()
    handlers = lifecycle._signal_handlers()
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2, worker_backend="ray", seed=0)
    try:
        model.learn(300, callback=probe)
        assert lifecycle._signal_handlers() == handlers
    finally:
        ray.shutdown()
    # ray.init installs a SIGTERM handler (sys.exit): inside learn, learn's own (SIGTERM -> KeyboardInterrupt) stays
    assert probe.sigterm_handlers and all("sigterm_as_interrupt" in h.__qualname__ for h in probe.sigterm_handlers)
    assert len(probe.sockets) >= 3, probe.sockets  # GCS, raylet, workers
    assert {addr.ip for _, addr in probe.sockets} <= LOOPBACK_IPS, probe.sockets
    assert not any(name.startswith("dashboard") for name, _ in probe.sockets)
    assert not ray.is_initialized()  # learn shut down the instance it started
    assert _wait_gone([p.pid for p in probe.children], 15) == []


@pytest.mark.ray
@pytest.mark.timeout(60)
@pytest.mark.parametrize("how", ["argument", "environment"])
def test_ray_address_with_nothing_listening_fails_fast(monkeypatch, how):
    pytest.importorskip("ray")
    kwargs = dict(ray_address="localhost:1")
    if how == "environment":
        monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
        kwargs = {}
    model = CSAES("LinearPolicy", "CartPole-v1", population_size=4, n_workers=2, worker_backend="ray", **kwargs)
    start = time.monotonic()
    with pytest.raises(ConnectionError, match=r"No Ray cluster reachable at .*:1.*ray start --head"):
        model.learn(100)
    assert time.monotonic() - start < lifecycle.RAY_CONNECT_TIMEOUT + 5


def test_malformed_ray_address_is_refused():
    with pytest.raises(ValueError, match="ray_address must be 'host:port'"):
        lifecycle.check_ray_address("no-port-here")


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(240)
def test_too_few_ray_cpus_adapt_and_busy_cpus_time_out(monkeypatch):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)  # the user's instance
    try:
        reference = CSAES("LinearPolicy", "CartPole-v1", population_size=6, seed=1)
        reference.learn(800)
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=6, seed=1, n_workers=3, worker_backend="ray")
        with pytest.warns(UserWarning, match=r"has 2 CPUs, fewer than n_workers=3: using 2 actors"):
            model.learn(800)
        np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
        assert ray.is_initialized()  # the user's instance is left running

        blocker = ray.remote(num_cpus=1)(type("Blocker", (), {}))
        held = blocker.remote()
        ray.get(held.__ray_ready__.remote())  # one of the two CPUs is taken (the other actor may be slow to start)
        monkeypatch.setattr(lifecycle, "RAY_ACTOR_START_TIMEOUT", 5.0)
        model = CSAES("LinearPolicy", "CartPole-v1", population_size=6, n_workers=2, worker_backend="ray")
        start = time.monotonic()
        with pytest.raises(WorkerError, match=r"[12] of 2 Ray actors were not running after 5 s .*2 CPUs, 0 free"):
            model.learn(800)
        assert time.monotonic() - start < 30
        assert model._worker_pool is None and ray.is_initialized()
    finally:
        ray.shutdown()


# ---------------------------------------------------------------------------------------------- a real cluster (item 21)
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tree(popen):
    try:
        proc = psutil.Process(popen.pid)
        return [proc, *proc.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


@pytest.fixture
def two_node_ray_cluster(tmp_path):
    """A head and a worker node (1 CPU each) on 127.0.0.1, started with the ray CLI and stopped by pid."""
    pytest.importorskip("ray")
    import shutil
    import tempfile

    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="sb3es-ray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    # the `ray` CLI, except that Ray's replacement of a loopback address by the machine's public one (in
    # --node-ip-address and --address) is switched off: every server of both nodes then binds to 127.0.0.1
    ray_cli = [sys.executable, "-c", "import ray._private.services as s; s.resolve_ip_for_localhost = lambda host: host; "
               "from ray.scripts.scripts import main; main()"]  # fmt: skip
    common = ["--node-ip-address", "127.0.0.1", "--num-cpus", "1", "--block", "--disable-usage-stats"]
    nodes, seen = [], {}

    def start(args, log):
        popen = subprocess.Popen([*ray_cli, "start", *args, *common], stdout=log, stderr=subprocess.STDOUT)
        nodes.append(popen)
        return popen

    def wait_for(path, text, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and all(popen.poll() is None for popen in nodes):
            for popen in nodes:
                seen.update({p.pid: p for p in _tree(popen)})
            if text in path.read_text():
                return
            time.sleep(0.5)
        raise TimeoutError(f"ray start did not report {text!r} within {seconds} s:\n{path.read_text()}")

    head_log, node_log = tmp_path / "head.log", tmp_path / "node.log"
    try:
        with open(head_log, "w") as log:
            start(["--head", "--port", str(port), "--include-dashboard", "false", "--temp-dir", temp_dir], log)
        wait_for(head_log, "Ray runtime started", 90)
        with open(node_log, "w") as log:
            start(["--address", f"127.0.0.1:{port}"], log)
        wait_for(node_log, "Ray runtime started", 90)
        yield f"127.0.0.1:{port}", nodes, seen
    finally:
        for popen in nodes:
            seen.update({p.pid: p for p in _tree(popen)})
        for popen in reversed(nodes):  # ray start --block stops its node's processes on SIGTERM
            popen.terminate()
        for popen in nodes:
            try:
                popen.wait(timeout=30)
            except subprocess.TimeoutExpired:
                popen.kill()
        _kill([pid for pid, proc in seen.items() if alive(pid) and proc.is_running()])
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(300)
def test_two_node_cluster_survives_a_killed_actor_and_matches_in_process(two_node_ray_cluster, tmp_path):
    import ray

    address, nodes, _ = two_node_ray_cluster
    reference = CMAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=8)
    reference.learn(2000)
    marker = str(tmp_path / "killed")
    model = CMAES("LinearPolicy", make_vec_env("CartPole-v1", n_envs=2), population_size=6, seed=8, n_workers=2,
                  worker_backend="ray", ray_address=address, env_factory=kill_once_factory(marker))  # fmt: skip
    try:
        model.learn(2000)
    finally:
        ray.shutdown()
    assert os.path.exists(marker), "no actor was killed"
    np.testing.assert_array_equal(model.strategy.mean, reference.strategy.mean)
    assert model.num_timesteps == reference.num_timesteps
    # every server of both nodes listened on the loopback interface only
    sockets = _listening([p for popen in nodes for p in _tree(popen)])
    assert sockets and {addr.ip for _, addr in sockets} <= LOOPBACK_IPS, sockets
