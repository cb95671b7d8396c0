"""Running equiclass on a Dask distributed cluster (the optional extra ``equiclass[dask]``).

One connection helper serves the batch (``equiclass batch --scheduler``) and the server
(``equiclass serve --scheduler``, see :mod:`equiclass.app.dask_executor`):

- ``"tcp://host:8786"`` (or ``tls://``): a scheduler that is already running, with workers started
  by hand, by dask-kubernetes or by dask-jobqueue (docs/cluster.md);
- ``"local:N"``: a LocalCluster of N single-threaded worker processes on this machine, started for
  the run and stopped after it.

:func:`connect` waits for a first worker and refuses workers with another equiclass version (the
task functions are sent by name: a worker must run the same code).  Files are read by the client
and sent as bytes; their outputs come back as bytes and are written by the client, so the workers
need no shared file system.  A worker that dies mid-file loses nothing: the scheduler runs the
file again on another worker; a file that kills every worker it touches is failed by the
scheduler after ``distributed.scheduler.allowed-failures`` deaths (3 by default) and the other
files complete.
"""
from __future__ import annotations

import logging
import os
import re
import tempfile
import threading
import time
import uuid
import warnings
from importlib import metadata
from pathlib import Path
from typing import Callable, Optional

from .. import __version__
from .jobs import STATUS_FAILED, failure_reason, grace_seconds, run_one

__all__ = ["ClusterError", "Session", "connect", "parse_address", "remote_work", "INSTALL_HINT",
           "check_versions", "client_version"]

INSTALL_HINT = 'pip install "equiclass[dask]"'
_ADDRESS_RE = re.compile(r"^(tcp|tls)://\[?[A-Za-z0-9_.:-]+\]?:\d{1,5}$")


class ClusterError(ValueError):
    """The cluster cannot be used: Dask missing, scheduler unreachable, no workers, or workers
    with another equiclass version.  The message says what to do."""


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ClusterError(f"Dask distributed is not installed: {INSTALL_HINT}") from None
    return distributed


def parse_address(address: str) -> tuple:
    """``"local:N"`` -> ("local", N); ``"tcp://host:port"`` / ``"tls://..."`` -> ("remote",
    address).  Raises ClusterError for anything else."""
    a = str(address).strip()
    m = re.fullmatch(r"local:(\d+)", a)
    if m:
        n = int(m.group(1))
        if not 1 <= n <= 512:
            raise ClusterError(f"local:N needs 1 <= N <= 512 worker processes, got {a!r}")
        return "local", n
    if _ADDRESS_RE.match(a):
        return "remote", a
    raise ClusterError(f"the scheduler address must be tcp://HOST:PORT (a running Dask "
                       f"scheduler) or local:N (N local worker processes), got {a!r}")


def client_version() -> str:
    """The equiclass version of this process, as the workers report theirs (the installed
    distribution's version; the package's own when run from a source tree)."""
    try:
        return metadata.version("equiclass")
    except metadata.PackageNotFoundError:
        return __version__


def check_versions(client, expected: Optional[str] = None) -> dict:
    """Ask every worker for its installed equiclass version; raise ClusterError naming the
    workers that have none or another one.  Returns {worker address: version}."""
    expected = expected or client_version()
    # importlib.metadata.version is sent by name and exists on every worker, with or without
    # equiclass: the check itself cannot fail to unpickle on a worker
    got = client.run(metadata.version, "equiclass", on_error="return")
    bad = []
    for addr, v in sorted(got.items()):
        if isinstance(v, BaseException):
            bad.append(f"{addr}: equiclass is not installed")
        elif v != expected:
            bad.append(f"{addr}: equiclass {v}")
    if bad:
        raise ClusterError(f"the Dask workers must run the same equiclass version as this client "
                           f"({expected}); install it on them (pip install equiclass=={expected}) "
                           f"and restart them. Refused: " + "; ".join(bad))
    return got


def connect(address: str, *, timeout: float = 30.0, worker_timeout: float = 60.0,
            allowed_failures: Optional[int] = None, check: bool = True) -> "Session":
    """Connect to the cluster at ``address`` (see :func:`parse_address`).

    timeout        : seconds to reach the scheduler
    worker_timeout : seconds to wait for a first worker (and, during a batch, how long the
                     cluster may have no worker at all before the remaining files are failed)
    allowed_failures: local:N only, worker deaths a task may cause before it is failed
                     (Dask's ``distributed.scheduler.allowed-failures``; a running scheduler
                     keeps its own setting)
    check          : refuse workers with another equiclass version
    """
    kind, arg = parse_address(address)
    distributed = _distributed()
    cluster = None
    try:
        if kind == "local":
            import dask
            cfg: dict = {}
            if allowed_failures is not None:
                cfg["distributed.scheduler.allowed-failures"] = int(allowed_failures)
            with dask.config.set(cfg):
                cluster = distributed.LocalCluster(
                    n_workers=arg, threads_per_worker=1, processes=True, host="127.0.0.1",
                    scheduler_port=0, dashboard_address=None, worker_dashboard_address=None,
                    silence_logs=logging.ERROR)
            client = distributed.Client(cluster, timeout=timeout)
        else:
            client = distributed.Client(arg, timeout=timeout)
    except ClusterError:
        raise
    except Exception as e:  # noqa: BLE001 - OSError, TimeoutError, CommClosedError...
        if cluster is not None:
            cluster.close()
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: "
                           f"{type(e).__name__}: {e}") from None
    session = Session(client, cluster, address, worker_timeout=worker_timeout)
    try:
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except Exception:  # noqa: BLE001 - TimeoutError of one flavour or another
            raise ClusterError(f"the Dask scheduler at {address} has no workers (waited "
                               f"{worker_timeout:g} s); start some with `dask worker "
                               f"{address} --nthreads 1`") from None
        if check:
            check_versions(client)
    except BaseException:
        session.close()
        raise
    return session


class Session:
    """A Dask client (and the LocalCluster behind it for ``local:N``)."""

    def __init__(self, client, cluster=None, address: str = "", *, worker_timeout: float = 60.0):
        self.client = client
        self.cluster = cluster
        self.address = address
        self.worker_timeout = float(worker_timeout)
        self.version = client_version()

    def nthreads(self) -> int:
        """Worker threads in the cluster now (0 when it has none or cannot be asked)."""
        return int(sum(self.worker_threads().values()))

    def worker_threads(self) -> dict:
        """{worker address: threads} now ({} when the scheduler cannot be asked)."""
        try:
            return dict(self.client.nthreads())
        except Exception:  # noqa: BLE001 - scheduler gone: as good as no workers
            return {}

    def close(self) -> None:
        for thing in (self.client, self.cluster):
            if thing is None:
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    thing.close()
            except Exception:  # noqa: BLE001 - closing what is already gone
                pass
        self.client = self.cluster = None

    # -----------------------------------------------------------------------------------------
    # batch

    def run_batch(self, payload: dict, finish: Callable[[dict], None], *,
                  window: Optional[int] = None) -> None:
        """Run the batch files ``payload`` (key -> job dict of :mod:`equiclass.batch.jobs`) on the
        cluster and call ``finish(row)`` in this thread as each file ends (the row carries the
        output bytes in ``files``).  At most ``window`` files (default twice the worker threads)
        are on the cluster at once, so neither this process nor the scheduler holds every input
        in memory.  Interrupting (KeyboardInterrupt) cancels the files still running."""
        distributed = _distributed()
        client = self.client
        run_id = uuid.uuid4().hex[:10]
        topic = f"equiclass-batch-{run_id}"
        started: dict = {}           # key -> monotonic time its current attempt started
        attempts: dict = {}          # key -> workers that started it, in order
        wake = threading.Event()

        def on_event(event) -> None:  # in the client's event loop
            msg = event[1] if isinstance(event, (tuple, list)) else event
            if isinstance(msg, dict) and msg.get("key") in payload:
                started[msg["key"]] = time.monotonic()
                attempts.setdefault(msg["key"], []).append(str(msg.get("worker", "")))

        try:   # the workers there now load the kernels before the first file's clock starts
            client.run(warm_worker)
        except Exception:  # noqa: BLE001 - a worker that cannot: its first file loads them
            pass
        client.subscribe_topic(topic, on_event)
        pending = list(payload)
        running: dict = {}           # future -> key
        resent: dict = {}            # key -> times sent again after other files' crashes

        def failed(k: str, reason: str) -> dict:
            return {"file": payload[k]["display"], "output": payload[k]["output_rel"],
                    "status": STATUS_FAILED, "reason": reason}

        def submit(k: str) -> None:
            job = payload[k]
            try:
                data = Path(job["source"]).read_bytes()
            except OSError as e:
                finish(failed(k, f"cannot read the file: {e.strerror or e}"))
                return
            remote = {"key": k, "topic": topic, "version": self.version, "data": data,
                      "source_name": Path(job["source"]).name,
                      "output_name": Path(job["output"]).name,
                      "extra_names": [Path(p).name for p in job["extra_outputs"]],
                      **{f: job[f] for f in ("display", "output_rel", "options", "layer",
                                             "name", "quads", "grace")}}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "large graph": the file's bytes
                fut = client.submit(remote_work, remote,
                                    key=f"equiclass-batch-{run_id}-{k}-{resent.get(k, 0)}",
                                    pure=False)
            running[fut] = k
            fut.add_done_callback(lambda _f: wake.set())

        def limit(k: str) -> float:
            job = payload[k]
            return float(job["options"]["time_limit"]) + grace_seconds(job)

        no_workers_since = None
        last_check = 0.0
        threads = 0
        try:
            while pending or running:
                now = time.monotonic()
                if now - last_check >= 1.0 or not running:
                    last_check = now
                    alive = self.worker_threads()
                    threads = sum(alive.values())
                    for k in list(started):
                        if attempts.get(k) and attempts[k][-1] not in alive:
                            # its worker is gone: the file waits for another one, and its time
                            # limit counts again from when that one starts it
                            started.pop(k, None)
                    if threads == 0:
                        no_workers_since = no_workers_since or now
                        if now - no_workers_since > self.worker_timeout:
                            reason = (f"no Dask workers left at {self.address} (waited "
                                      f"{self.worker_timeout:g} s)")
                            for fut, k in list(running.items()):
                                fut.cancel()
                                finish(failed(k, reason))
                            running.clear()
                            for k in pending:
                                finish(failed(k, reason))
                            pending = []
                            break
                    else:
                        no_workers_since = None
                # refill at once as files end (the thread count is asked once a second)
                size = window or max(2, 2 * max(threads, 1))
                while pending and len(running) < size:
                    submit(pending.pop(0))
                wake.wait(0.25)
                wake.clear()
                for fut in [f for f in running if f.done()]:
                    k = running.pop(fut)
                    started.pop(k, None)
                    if self._collateral(fut, attempts.get(k, []), distributed) and \
                            resent.get(k, 0) < 2:
                        # the scheduler gave up on the file because workers holding it died,
                        # but it did not run on each of them: another file killed them; again
                        resent[k] = resent.get(k, 0) + 1
                        fut.release()
                        pending.insert(0, k)
                        continue
                    row = self._row(fut, k, failed, failure_reason, distributed)
                    if attempts.get(k):  # where it ran (a worker that died shows up here)
                        row["workers"] = list(attempts[k])
                    finish(row)
                    fut.release()
                now = time.monotonic()
                for fut, k in list(running.items()):
                    t = started.get(k)
                    if t is not None and now - t > limit(k):
                        running.pop(fut)
                        fut.cancel()
                        finish(failed(k, f"time limit exceeded: stopped after "
                                         f"{limit(k):.0f} s"))
        finally:
            if running:
                try:
                    client.cancel(list(running), force=True)
                except Exception:  # noqa: BLE001 - scheduler gone
                    pass
            try:
                client.unsubscribe_topic(topic)
            except Exception:  # noqa: BLE001
                pass

    @staticmethod
    def _collateral(fut, workers: list, distributed) -> bool:
        """Whether ``fut`` failed with KilledWorker without having started on as many workers
        as died with it: it was waiting on workers that another file brought down (Dask counts
        every task a dying worker held).  A file whose result was lost with the worker that held
        it (status "lost", or an error without an exception) is collateral too."""
        if fut.status == "lost":
            return True
        if fut.status != "error":
            return False
        try:
            exc = fut.exception()
        except Exception:  # noqa: BLE001
            return False
        if exc is None:
            return True
        if not isinstance(exc, distributed.KilledWorker):
            return False
        deaths = int(getattr(exc, "allowed_failures", 0) or 0) + 1
        return len(workers) < deaths

    @staticmethod
    def _row(fut, k: str, failed: Callable, reason_of: Callable, distributed) -> dict:
        if fut.status == "finished":
            try:
                return fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. the result cannot be unpickled here
                return failed(k, reason_of(e))
        if fut.status == "cancelled":
            return failed(k, "the scheduler dropped the file (scheduler restarted or lost?)")
        try:
            exc = fut.exception()
        except Exception as e:  # noqa: BLE001
            exc = e
        if isinstance(exc, distributed.KilledWorker):
            n = getattr(exc, "allowed_failures", None)
            times = f"{n + 1} " if isinstance(n, int) else ""
            return failed(k, f"the worker process died on this file {times}times (damaged "
                             f"file?); the other files went on")
        if isinstance(exc, (ModuleNotFoundError, AttributeError, ImportError)):
            return failed(k, f"the worker cannot run equiclass {client_version()} ({exc}); "
                             "install the same version on every worker")
        return failed(k, reason_of(exc))


# ---------------------------------------------------------------------------------------------
# on the worker

class TaskCancel:
    """What the engine polls (``is_set()``) on a cluster worker: set when ``event`` is, or when
    the scheduler has dropped the running task (the client cancelled it or gave up on it), read
    from the worker's own task state: no network round trip per poll."""

    def __init__(self, event: Optional[threading.Event] = None):
        self.event = event if event is not None else threading.Event()
        self.worker = self.key = None
        try:
            from distributed import get_worker
            self.worker = get_worker()
            self.key = self.worker.get_current_task()
        except Exception:  # noqa: BLE001 - not in a Dask task: only the event counts
            pass

    def is_set(self) -> bool:
        if self.event.is_set():
            return True
        if self.worker is None or self.key is None:
            return False
        ts = self.worker.state.tasks.get(self.key)
        return ts is None or ts.state in ("cancelled", "released", "forgotten")

    def set(self) -> None:
        self.event.set()


def warm_worker() -> None:
    """On a worker: load the engine's compiled kernels (compile them when its disk cache lacks
    them), once per worker process."""
    from ..core import kernels  # numba: on the workers, not in the client
    kernels.warm_up()


def remote_work(job: dict) -> dict:
    """One batch file on a cluster worker: the input arrives as bytes, the outputs go back as
    bytes (``row["files"]``: extra outputs, then the primary one).  Never raises for a bad
    file: it comes back as a failed row, like in the local batch.  The engine stops itself at
    the time limit; it is cancelled half the grace period later (the client gives up on the
    file at the end of the grace period)."""
    try:
        from distributed import get_worker
        w = get_worker()
        w.log_event(job["topic"], {"key": job["key"], "worker": w.address})
    except Exception:  # noqa: BLE001 - not on a worker (tests), or no scheduler: no signal
        pass
    mine = client_version()
    if job.get("version") and job["version"] != mine:
        return {"file": job["display"], "output": job["output_rel"], "status": STATUS_FAILED,
                "reason": f"a worker runs equiclass {mine}, this client {job['version']}: "
                          "install the same version on every worker", "seconds": 0.0}
    limit = float(job["options"]["time_limit"])
    cancel = TaskCancel()
    soft = threading.Timer(limit + 0.5 * grace_seconds(job), cancel.set)
    soft.daemon = True
    soft.start()
    try:
        with tempfile.TemporaryDirectory(prefix="equiclass-") as tmp:
            d_in, d_out = Path(tmp) / "in", Path(tmp) / "out"
            d_in.mkdir()
            d_out.mkdir()
            src = d_in / job["source_name"]
            src.write_bytes(job["data"])
            out = d_out / job["output_name"]
            extra = [d_out / n for n in job["extra_names"]]
            local = {k: v for k, v in job.items() if k != "data"}
            local.update({"source": str(src), "output": str(out),
                          "extra_outputs": [str(p) for p in extra]})
            row = run_one(local, cancel)
            row["reason"] = str(row.get("reason", "")).replace(tmp + os.sep, "")
            if row.get("status") != STATUS_FAILED:
                row["files"] = [p.read_bytes() if p.exists() else b"" for p in extra + [out]]
    finally:
        soft.cancel()
    return row
