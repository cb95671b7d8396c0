"""The server's solves on a Dask cluster: ``equiclass serve --scheduler ADDRESS``.

The same :class:`~equiclass.app.executor.SolveExecutor` interface as the local worker processes,
so the server stays one code path: it decodes, queues, caches and encodes; the engine runs on the
cluster's workers through the shared :func:`~equiclass.app.executor.run_solve`.

- Progress: the worker sends the engine's progress dicts as Dask events (``log_event`` on a topic
  of this executor); the client calls each solve's ``progress`` in this process.
- Cancel: the server's ``threading.Event`` is forwarded to a Dask ``Event`` named after the
  solve, and the task is cancelled; on the worker the engine polls both (a watcher thread turns
  the Dask Event into a local one; the task's state is read from the worker's memory).
- A worker that dies mid-solve: the scheduler runs the solve again on another worker; a mesh
  that kills every worker it touches fails with :class:`WorkerLost` after the scheduler's
  ``allowed-failures``; a cluster left without workers fails its solves with WorkerLost after
  ``worker_timeout`` seconds.
- Time limits: the engine stops itself at ``time_limit``; a solve still running 1.1 x the limit +
  30 s after a worker started it is cancelled, and given up (WorkerLost) 30 s later.
"""
from __future__ import annotations

import logging
import threading
import time
import uuid
from typing import Any, Callable, Optional

from ..batch import cluster
from .executor import Busy, SolveExecutor, SolveHandle, WorkerLost, _safe_progress, engine_cancelled, run_solve

__all__ = ["DaskExecutor", "dask_solve"]

log = logging.getLogger("equiclass.server")


def _plain(x: Any) -> Any:
    """Progress dicts as msgpack-able plain values (numpy scalars and arrays included)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist"):
        return x.tolist()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


def dask_solve(vertices, faces, options: dict, initial, topic: str, want_progress: bool,
               solve_id: str, cancel_name: str, version: str):
    """On a cluster worker: :func:`run_solve` with progress sent back as events and the cancel
    event of the solve watched."""
    from distributed import Event, get_worker
    mine = cluster.client_version()
    if version and version != mine:
        raise WorkerLost(f"a Dask worker runs equiclass {mine}, the server {version}: install the "
                         "same version on every worker")
    worker = get_worker()
    stop, done = threading.Event(), threading.Event()
    # the engine polls both: the solve's Dask Event (set by the server) and the task's own state
    # on this worker (the server also cancels the task)
    probe = cluster.TaskCancel(stop)

    def watch() -> None:
        try:
            remote = Event(cancel_name)
        except Exception:  # noqa: BLE001 - no scheduler: the task state still counts
            return
        while not done.is_set():
            try:
                if remote.wait(timeout=0.5):
                    stop.set()
                    return
            except Exception:  # noqa: BLE001 - scheduler unreachable: keep solving
                time.sleep(0.5)

    watcher = threading.Thread(target=watch, name=f"equiclass-cancel-{solve_id}", daemon=True)
    watcher.start()

    worker.log_event(topic, {"id": solve_id, "started": True})  # the time limit counts from now
    sink = None
    if want_progress:
        def sink(d: dict) -> None:
            worker.log_event(topic, {"id": solve_id, "progress": _plain(d)})
    try:
        return run_solve(vertices, faces, options, initial, sink, probe.is_set)
    finally:
        done.set()


class _Solve:
    __slots__ = ("handle", "future", "progress", "cancel_name", "started", "time_limit",
                 "forwarded", "id", "workers")

    def __init__(self, handle, progress, cancel_name, time_limit, solve_id):
        self.handle, self.progress, self.cancel_name = handle, progress, cancel_name
        self.future = None
        self.started: Optional[float] = None  # when a worker started it (its latest attempt)
        self.workers: list = []               # the workers that started it, in order
        self.time_limit = time_limit
        self.forwarded = False
        self.id = solve_id


class DaskExecutor(SolveExecutor):
    """Solves on the Dask cluster at ``scheduler`` ("tcp://host:port" or "local:N").

    queue_size : solves sent to the cluster beyond one per worker thread before ``Busy``
                 (default 4 per worker thread)
    warm       : run once in a background thread of this process (``app.runner.warm_outputs``)
    Raises :class:`equiclass.batch.cluster.ClusterError` (a ValueError) when the cluster cannot be
    used: no Dask, unreachable scheduler, no workers, or workers with another equiclass version.
    """
    name = "dask"

    def __init__(self, scheduler: str, *, queue_size: Optional[int] = None,
                 timeout: float = 30.0, worker_timeout: float = 60.0,
                 warm: Optional[Callable[[], Any]] = None):
        self.session = cluster.connect(scheduler, timeout=timeout, worker_timeout=worker_timeout)
        self.client = self.session.client
        self.scheduler = scheduler
        self.queue_size = queue_size
        self.worker_timeout = float(worker_timeout)
        self.topic = f"equiclass-progress-{uuid.uuid4().hex[:12]}"
        self._solves: dict = {}
        self._to_clear: list = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.refused = 0
        self.lost = 0
        self._threads = self.session.nthreads()
        self.client.subscribe_topic(self.topic, self._on_event)
        self._watcher = threading.Thread(target=self._watch, name="equiclass-dask-watch",
                                         daemon=True)
        self._watcher.start()
        self.warmed = threading.Event()
        threading.Thread(target=self._warm, args=(warm,), name="equiclass-dask-warm",
                         daemon=True).start()

    def _warm(self, warm: Optional[Callable[[], Any]]) -> None:
        """``warm()`` here, once: the answers' outputs are built in this process (:meth:`call`),
        so their builders load at start, not in the first answer."""
        try:
            if warm is not None:
                warm()
        except Exception:  # noqa: BLE001 - an optimisation: the first answer pays instead
            log.exception("the warm-up of the outputs failed")
        finally:
            self.warmed.set()

    # -- the interface

    @property
    def workers(self) -> int:
        return max(1, self._threads)

    def submit(self, vertices, faces, options: dict, *, initial=None,
               progress: Optional[Callable[[dict], None]] = None,
               cancel: Optional[threading.Event] = None) -> SolveHandle:
        h = SolveHandle(cancel)
        if self._closed.is_set():
            h._set_exception(Busy("the server is shutting down", retry_after=30))
            return h
        limit = 4 * self.workers if self.queue_size is None else int(self.queue_size)
        with self._lock:
            if len(self._solves) >= self.workers + max(0, limit):
                self.refused += 1
                h._set_exception(Busy(
                    f"the Dask cluster at {self.scheduler} has {len(self._solves)} solves for "
                    f"{self.workers} worker threads (limit {self.workers + limit}); try again "
                    "in a few seconds", retry_after=5.0))
                return h
            if not h._start():
                return h
            sid = uuid.uuid4().hex
            s = _Solve(h, _safe_progress(progress), f"equiclass-cancel-{sid}",
                       float(options.get("time_limit") or 600.0), sid)
            self._solves[sid] = s
        try:
            s.future = self.client.submit(
                dask_solve, vertices, faces, options, initial, self.topic,
                progress is not None, sid, s.cancel_name,
                self.session.version, key=f"equiclass-solve-{sid}", pure=False)
        except Exception as e:  # noqa: BLE001 - e.g. the scheduler is gone
            self._forget(sid)
            h._set_exception(WorkerLost(f"cannot send the solve to the Dask scheduler at "
                                        f"{self.scheduler}: {e}"))
            return h
        s.future.add_done_callback(lambda fut, _sid=sid: self._done(_sid, fut))
        return h

    def call(self, fn: Callable, *args) -> Any:
        """``fn(*args)`` here: the parts of an answer after the solve (geometry, nesting) are
        quick next to the solve and their inputs are here already."""
        return fn(*args)

    def running_on(self) -> dict:
        """{solve id: the workers that started it, in order} of the solves not answered yet."""
        with self._lock:
            return {sid: list(s.workers) for sid, s in self._solves.items()}

    def stats(self) -> dict:
        with self._lock:
            running = len(self._solves)
        return {"name": self.name, "scheduler": self.scheduler, "workers": self.workers,
                "solves": running, "refused": self.refused, "lost": self.lost}

    def shutdown(self, wait: bool = True) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        with self._lock:
            solves = list(self._solves.values())
        Cancelled = engine_cancelled()
        for s in solves:
            s.handle.cancel_event.set()
            self._forward_cancel(s)
            s.handle._set_exception(Cancelled("cancelled: the server is stopping"))
            if s.future is not None:
                try:
                    s.future.cancel()
                except Exception:  # noqa: BLE001
                    pass
        try:
            self.client.unsubscribe_topic(self.topic)
        except Exception:  # noqa: BLE001
            pass
        self._watcher.join(2 if wait else 0)
        self.session.close()

    # -- inside

    def _on_event(self, event) -> None:  # in the client's event loop: keep it short
        msg = event[1] if isinstance(event, (tuple, list)) and len(event) == 2 else event
        if not isinstance(msg, dict):
            return
        s = self._solves.get(msg.get("id"))
        if s is None or s.handle.done():
            return
        if msg.get("started"):
            s.started = time.monotonic()
            s.workers.append(str(msg.get("worker", "")))
        elif s.progress is not None:
            s.progress(msg.get("progress") or {})

    def _forget(self, sid: str) -> Optional[_Solve]:
        with self._lock:
            return self._solves.pop(sid, None)

    def _forward_cancel(self, s: _Solve) -> None:
        if s.forwarded:
            return
        s.forwarded = True
        try:
            from distributed import Event
            Event(s.cancel_name, client=self.client).set()
        except Exception:  # noqa: BLE001 - the scheduler is gone: nothing to stop
            pass

    def _clear_cancel(self, s: _Solve) -> None:
        """Remove a cancel event from the scheduler a little later, once the worker surely saw
        it (a set event stays on the scheduler until cleared)."""
        if s.forwarded:
            with self._lock:
                self._to_clear.append((time.monotonic() + 10.0, s.cancel_name))

    def _done(self, sid: str, fut) -> None:  # in a callback thread of the client
        s = self._forget(sid)
        if s is None:
            return
        h = s.handle
        Cancelled = engine_cancelled()
        try:
            if fut.status == "finished":
                r = fut.result()
                if h.cancel_event.is_set():
                    h._set_exception(Cancelled("cancelled"))
                else:
                    h._set_result(r)
            elif fut.status == "cancelled":
                h._set_exception(Cancelled("cancelled") if h.cancel_event.is_set() else
                                 WorkerLost(f"the Dask scheduler at {self.scheduler} dropped "
                                            "the solve"))
            else:
                exc = fut.exception()
                import distributed
                if isinstance(exc, distributed.KilledWorker):
                    self.lost += 1
                    h._set_exception(WorkerLost(
                        f"the Dask workers running this solve died "
                        f"{getattr(exc, 'allowed_failures', 0) + 1} times (the scheduler gave "
                        "up on it); send the request again or check the workers' logs"))
                else:
                    h._set_exception(exc)
        except BaseException as e:  # noqa: BLE001 - e.g. the result cannot be fetched
            h._set_exception(e if isinstance(e, Exception) else WorkerLost(str(e)))
        finally:
            self._clear_cancel(s)
            try:
                fut.release()
            except Exception:  # noqa: BLE001
                pass

    def _watch(self) -> None:
        """Forward cancels, enforce time limits, notice a cluster without workers."""
        no_workers_since = None
        last_count = 0.0
        while not self._closed.wait(0.1):
            now = time.monotonic()
            if now - last_count > 2.0:
                last_count = now
                threads = self.session.nthreads() if self.session.client is not None else 0
                if threads:
                    self._threads = threads
                    no_workers_since = None
                else:
                    no_workers_since = no_workers_since or now
            with self._lock:
                solves = list(self._solves.values())
            with self._lock:
                clear = [c for c in self._to_clear if c[0] < now]
                self._to_clear = [c for c in self._to_clear if c[0] >= now]
            for _, name in clear:
                try:
                    from distributed import Event
                    Event(name, client=self.client).clear()
                except Exception:  # noqa: BLE001
                    pass
            for s in solves:
                if s.handle.cancel_event.is_set() and not s.forwarded:
                    # the worker's engine stops at its next step; the request is answered now
                    self._forward_cancel(s)
                    if s.future is not None:
                        try:
                            self.client.cancel([s.future])
                        except Exception:  # noqa: BLE001
                            pass
                soft = (s.started + 1.1 * s.time_limit + 30.0) if s.started is not None \
                    else float("inf")
                if now > soft and not s.forwarded:
                    log.warning("solve %s is past its time limit on the cluster; asking it to "
                                "stop", s.id)
                    self._forward_cancel(s)
                if now > soft + 30.0 or (no_workers_since is not None and
                                         now - no_workers_since > self.worker_timeout):
                    if self._forget(s.id) is None:
                        continue
                    self.lost += 1
                    why = (f"no Dask workers at {self.scheduler} for {self.worker_timeout:g} s"
                           if now <= soft + 30.0 else
                           f"the solve did not stop at its time limit ({s.time_limit:g} s)")
                    s.handle._set_exception(WorkerLost(why))
                    self._forward_cancel(s)
                    if s.future is not None:
                        try:
                            self.client.cancel([s.future], force=True)
                        except Exception:  # noqa: BLE001
                            pass
