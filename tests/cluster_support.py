"""A real Dask cluster for the tests: ``dask scheduler`` and ``dask worker`` subprocesses on free
127.0.0.1 ports, always stopped (every wait bounded)."""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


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
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    try:
        sched = subprocess.Popen(
            dask_command() + ["scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard", "--no-show"],
            env=dict(env, **(scheduler_env or {})), stdin=subprocess.DEVNULL,
            stdout=open(logs / "scheduler.log", "wb"), stderr=subprocess.STDOUT)
        procs.append(sched)
        deadline = time.monotonic() + timeout
        while True:  # the scheduler accepts connections
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if sched.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the dask scheduler did not start:\n" +
                                       (logs / "scheduler.log").read_text(errors="replace"))
                time.sleep(0.1)
        workers = []
        for i in range(n_workers):
            wport = free_port()
            cmd = dask_command() + ["worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                    "--worker-port", str(wport), "--no-dashboard",
                                    "--name", f"w{i}", "--death-timeout", "60"]
            cmd += ["--nanny"] if nanny else ["--no-nanny"]
            if preload:
                cmd += ["--preload", str(preload)]
            w = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                 stdout=open(logs / f"worker{i}.log", "wb"),
                                 stderr=subprocess.STDOUT)
            procs.append(w)
            workers.append((w, f"tcp://127.0.0.1:{wport}"))
        with distributed.Client(address, timeout=timeout) as c:
            c.wait_for_workers(n_workers, timeout=timeout)
        yield Cluster(address, sched, workers, logs)
    finally:
        for p in reversed(procs):
            _stop(p)
