"""A real Dask cluster for the tests: ``dask scheduler`` and ``dask worker`` subprocesses on ports
the OS gives them (port 0; the scheduler writes its address to a scheduler file, the workers are
found by name), always stopped (every wait bounded)."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import stop_process


def unused_address() -> str:
    """A 127.0.0.1 address where nothing listens: a port the OS gave a socket that stays bound
    (never listening) until the test session ends, so nothing else gets it meanwhile."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    _HELD.append(s)
    return f"127.0.0.1:{s.getsockname()[1]}"


_HELD: list = []


def dask_command() -> list:
    exe = Path(sys.executable).parent / ("dask.exe" if os.name == "nt" else "dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


class Cluster:
    def __init__(self, address, scheduler, workers, logs):
        self.address, self.scheduler, self.workers, self.logs = address, scheduler, workers, logs

    def worker_address(self, i: int) -> str:
        return self.workers[i][1]

    def kill_worker(self, address: str) -> None:
        for proc, addr in self.workers:
            if addr == address:
                proc.send_signal(signal.SIGKILL)
                proc.wait(10)
                return
        raise KeyError(address)

    def log_text(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                         for p in sorted(self.logs.glob("*.log")))


def _stop(proc) -> None:
    stop_process(proc, timeout=5)


def _warm_up():
    """A function sent to the workers by value (they cannot import this module): import the engine
    and solve 4 faces."""
    def warm_up() -> None:
        import numpy as np

        import equiclass
        V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0.2]], float)
        F = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
        equiclass.discretize(V, F, tolerance=1.0)
    return warm_up


@contextlib.contextmanager
def dask_cluster(tmp: Path, n_workers: int = 2, *, nanny: bool = False, preload=None,
                 scheduler_env=None, timeout: float = 60.0):
    """Start a scheduler and ``n_workers`` single-threaded workers; yield a :class:`Cluster`.

    nanny: workers under a nanny (restarted when they die) instead of bare worker processes
    preload: a Python file each worker runs at start-up (``dask worker --preload``)
    scheduler_env: extra environment of the scheduler (e.g. DASK_DISTRIBUTED__... settings)
    """
    distributed = pytest.importorskip("distributed")
    logs = tmp / "dask-logs"
    logs.mkdir(parents=True, exist_ok=True)
    procs = []
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    info = tmp / "scheduler.json"
    try:
        sched = subprocess.Popen(
            dask_command() + ["scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--scheduler-file", str(info), "--no-dashboard", "--no-show"],
            env=dict(env, **(scheduler_env or {})), stdin=subprocess.DEVNULL,
            stdout=open(logs / "scheduler.log", "wb"), stderr=subprocess.STDOUT)
        procs.append(sched)
        deadline = time.monotonic() + timeout
        address = None
        while address is None:  # the scheduler has written where it listens
            try:
                address = json.loads(info.read_text())["address"]
            except (OSError, ValueError, KeyError):
                if sched.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the dask scheduler did not start:\n" +
                                       (logs / "scheduler.log").read_text(errors="replace"))
                time.sleep(0.1)
        started = []
        for i in range(n_workers):
            cmd = dask_command() + ["worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                    "--no-dashboard", "--name", f"w{i}", "--death-timeout", "60"]
            cmd += ["--nanny"] if nanny else ["--no-nanny"]
            if preload:
                cmd += ["--preload", str(preload)]
            w = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                 stdout=open(logs / f"worker{i}.log", "wb"),
                                 stderr=subprocess.STDOUT)
            procs.append(w)
            started.append(w)
        with distributed.Client(address, timeout=timeout) as c:
            c.wait_for_workers(n_workers, timeout=timeout)
            # every worker imports the engine and loads its kernels now, so that a test's first
            # file is not the one paying for it (it has a per-file time limit)
            c.run(_warm_up())
            by_name = {w["name"]: a for a, w in c.scheduler_info(n_workers=-1)["workers"].items()}
        workers = [(w, by_name[f"w{i}"]) for i, w in enumerate(started)]
        yield Cluster(address, sched, workers, logs)
    finally:
        for p in reversed(procs):
            _stop(p)
