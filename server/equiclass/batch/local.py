"""The files of a batch in local worker processes: one process per core by default, each file
with its time limit guarded in the worker, a file whose worker died redone alone and failed when it
kills that worker too."""
from __future__ import annotations

import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable, Optional

from .jobs import STATUS_FAILED, failure_reason, grace_seconds, run_one

__all__ = ["run_local"]


def _hard_stop(marker: Optional[str], message: str) -> None:
    if marker:
        try:
            with open(marker, "w", encoding="utf-8") as fh:
                fh.write(message)
        except OSError:
            pass
    os._exit(3)


def _default_signals() -> None:
    """Workers die on SIGTERM (the parent stops them that way when interrupted), whatever
    handler they inherited from the parent process."""
    try:
        if hasattr(signal, "SIGTERM"):
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except (ValueError, OSError):
        pass


def _worker_start() -> None:
    """A local worker process starts: the compiled kernels are loaded once here, not inside the
    first file's time limit (the parent compiled them into the disk cache when it lacked them)."""
    _default_signals()
    try:
        from ..core import kernels
        kernels.warm_up()
    except Exception:  # noqa: BLE001 - the engine compiles on first use then, or the file fails
        pass


def _work(job: dict) -> dict:
    """Process one file in a local worker process; never raises (errors come back as a failed
    row).  The engine stops itself at the time limit; an engine that has not returned ``grace``
    seconds later is cancelled, then its process is stopped hard (the marker file tells the
    parent why)."""
    _default_signals()
    limit = float(job["options"]["time_limit"])
    cancel = threading.Event()
    grace = grace_seconds(job)
    # the engine stops itself at the limit and returns its best result; the cancel event (which
    # gives no result) is only for an engine that overran by half the grace period
    soft = threading.Timer(limit + 0.5 * grace, cancel.set)
    hard = threading.Timer(limit + grace, _hard_stop,
                           args=(job.get("marker"), f"time limit exceeded: stopped after "
                                                    f"{limit + grace:.0f} s"))
    soft.daemon = hard.daemon = True
    soft.start()
    hard.start()
    try:
        if job.get("marker"):
            Path(job["marker"]).unlink(missing_ok=True)
            Path(job["started"]).touch()
        return run_one(job, cancel)
    finally:
        soft.cancel()
        hard.cancel()


def compile_ahead(payload: dict) -> None:
    """The kernels compiled into the disk cache once, here, before the workers start and load
    them: the triangle kernels, and the polygon kernels when a file is solved with ``polygons``
    (each worker compiled those on its own, 20-40 s each)."""
    try:
        from ..core import backend, kernels
        kernels.ensure_compiled()
        if backend.COMPILED and any(j["options"].get("polygons") for j in payload.values()):
            from ..core import polykernels
            if not polykernels.on_disk():
                polykernels.warm_up()
    except Exception:  # noqa: BLE001 - then each worker compiles what it lacks
        pass


def run_local(payload: dict, n_workers: int, finish: Callable, fail: Callable) -> None:
    """Run the files in local worker processes; a file whose worker died is redone alone, and
    failed when it kills that worker too."""

    compile_ahead(payload)

    def run_pool(keys: list, n: int) -> list:
        """Run ``keys`` in a pool of ``n`` workers; return the keys lost to a broken pool."""
        lost = []
        ex = ProcessPoolExecutor(max_workers=n, initializer=_worker_start)
        try:
            futs = {ex.submit(_work, payload[k]): k for k in keys}
            for fut in as_completed(futs):
                k = futs[fut]
                try:
                    finish(fut.result())
                except BrokenProcessPool:
                    lost.append(k)
                except Exception as e:  # noqa: BLE001 - e.g. a result that cannot be pickled
                    finish({"file": payload[k]["display"], "output": payload[k]["output_rel"],
                            "status": STATUS_FAILED, "reason": failure_reason(e)})
        except BaseException:  # interrupted: stop the workers now; outputs are atomic
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                try:
                    proc.terminate()
                except Exception:  # noqa: BLE001 - already gone
                    pass
            for proc in procs:
                try:
                    proc.join(5)
                except Exception:  # noqa: BLE001
                    pass
            raise
        ex.shutdown(wait=True)
        return lost

    parallel, isolated = list(payload), []
    while parallel or isolated:
        alone = not parallel
        keys = [isolated.pop(0)] if alone else parallel
        if not alone:
            parallel = []
        lost = run_pool(keys, 1 if alone else n_workers)
        started_any = False
        for k in sorted(lost):
            stopped, started = Path(payload[k]["marker"]), Path(payload[k]["started"])
            if stopped.exists():
                fail(k, stopped.read_text(encoding="utf-8", errors="replace").strip())
            elif alone:
                fail(k, "the worker process crashed on this file (damaged file?)")
            elif started.exists():
                started_any = True
                isolated.append(k)  # was running when a worker died: redo it alone
            else:
                parallel.append(k)  # never started: back to the pool
        if lost and not alone and not started_any and not any(
                Path(payload[k]["marker"]).exists() for k in lost):
            for k in parallel:
                fail(k, "worker processes could not be started")
            parallel = []
