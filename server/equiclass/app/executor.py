"""Where solves run: worker processes (the default), the calling thread, or a Dask cluster.

The server's request threads only decode, queue and encode; the engine runs behind a
:class:`SolveExecutor`:

* :class:`ProcessExecutor` -- a pool of worker processes (one per core by default), started with
  ``spawn`` (as on Windows and macOS), each with one numerical-library thread so that busy workers
  do not fight over the cores.  Solves wait in a bounded queue; past it :class:`Busy`.  Progress
  and cancellation cross the process boundary; a worker that dies is replaced and its request gets
  :class:`WorkerLost`.
* :class:`InlineExecutor` -- the engine in the calling thread (tests, debugging).
* ``equiclass.app.dask_executor.DaskExecutor`` -- a Dask cluster (``pip install "equiclass[dask]"``).

Every backend runs the engine through :func:`run_solve`, a module-level (picklable) function.
``equiclass.app.backends.make_executor`` picks one by name:

    ex = make_executor(workers=2)
    h = ex.submit(vertices, faces, options.to_dict(), progress=print, cancel=threading.Event())
    result = h.result()          # core Result; Cancelled / WorkerLost / Busy / the engine's error
"""
from __future__ import annotations

import functools
import inspect
import logging
import multiprocessing as mp
import os
import pickle
import queue
import threading
import time
import traceback
from concurrent.futures import Future
from typing import Any, Callable, Optional

log = logging.getLogger("equiclass.server")

#: environment of a worker process: one thread per numerical library (a worker is one core)
WORKER_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1"}


class Busy(RuntimeError):
    """Every worker is busy and the waiting queue is full.  ``retry_after``: suggested seconds."""

    def __init__(self, message: str, retry_after: float = 5.0):
        super().__init__(message)
        self.retry_after = float(retry_after)


class WorkerLost(RuntimeError):
    """The process (or cluster worker) running a solve died before answering."""


def engine_cancelled():
    """The engine's ``Cancelled`` exception class."""
    from ..core.pipeline import Cancelled
    return Cancelled


@functools.lru_cache(maxsize=None)
def engine_accepts_initial() -> bool:
    """Whether ``core.pipeline.discretize`` takes ``initial=`` (a same-mesh warm start)."""
    from ..core.pipeline import discretize
    try:
        return "initial" in inspect.signature(discretize).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False


def run_solve(vertices, faces, options: dict, initial=None,
              progress_sink: Optional[Callable[[dict], None]] = None,
              cancel_probe: Optional[Callable[[], bool]] = None):
    """The engine call every backend makes: ``discretize(vertices, faces, **options)``.

    vertices : (n, 3) float, faces : (m, 3) int (already validated by the server)
    options  : the plain dict of ``Options.to_dict()``
    initial  : a previous Result of the same mesh (warm start), passed when the engine takes it
    progress_sink : called with the engine's progress dicts
    cancel_probe  : a callable returning True (or an Event) once the run must stop: the engine
                    then raises its ``Cancelled``
    Returns the core Result.
    """
    from ..core.pipeline import discretize
    kwargs = dict(options)
    if initial is not None and engine_accepts_initial():
        kwargs["initial"] = initial
    return discretize(vertices, faces, progress=progress_sink, cancel=cancel_probe, **kwargs)


# --------------------------------------------------------------------------------------------
# the protocol


class SolveHandle:
    """One submitted solve.  ``result(timeout)`` waits for the core Result or raises."""

    def __init__(self, cancel: Optional[threading.Event] = None):
        self._future: Future = Future()
        self.cancel_event = cancel if cancel is not None else threading.Event()
        self._lock = threading.Lock()
        self._started = False

    def result(self, timeout: Optional[float] = None):
        """The core Result; raises the engine's Cancelled, WorkerLost, Busy, the engine's own
        exception, or TimeoutError when ``timeout`` seconds pass first (the solve goes on)."""
        return self._future.result(timeout)

    def done(self) -> bool:
        return self._future.done()

    def cancel(self) -> None:
        """Stop the solve: a waiting one at once, a running one at the engine's next step."""
        self.cancel_event.set()
        with self._lock:
            if not self._started and not self._future.done():
                self._future.set_exception(engine_cancelled()("cancelled"))

    # for executors
    def _start(self) -> bool:
        """Mark as running; False when it was cancelled (or finished) before it started."""
        with self._lock:
            if self._future.done():
                return False
            if self.cancel_event.is_set():
                self._future.set_exception(engine_cancelled()("cancelled"))
                return False
            self._started = True
            return True

    def _set_result(self, value) -> None:
        if not self._future.done():
            self._future.set_result(value)

    def _set_exception(self, exc: BaseException) -> None:
        if not self._future.done():
            self._future.set_exception(exc)


class SolveExecutor:
    """Base class of the backends (see the module docstring)."""
    name: str = "base"
    workers: int = 1

    def submit(self, vertices, faces, options: dict, *, initial=None,
               progress: Optional[Callable[[dict], None]] = None,
               cancel: Optional[threading.Event] = None) -> SolveHandle:
        raise NotImplementedError

    def shutdown(self, wait: bool = True) -> None:
        pass

    def call(self, fn: Callable, *args) -> Any:
        """``fn(*args)`` where the solves run, for the CPU-heavy parts of an answer (nesting,
        encoding); ``fn`` is a module-level function.  This base runs it in the calling thread."""
        return fn(*args)

    def start(self) -> None:
        """Start the workers now rather than at the first solve (optional)."""

    def stats(self) -> dict:
        """What ``/health`` shows about the backend."""
        return {"name": self.name, "workers": self.workers}


def _safe_progress(progress: Optional[Callable[[dict], None]]) -> Optional[Callable[[dict], None]]:
    if progress is None:
        return None

    def call(d: dict) -> None:
        try:
            progress(d)
        except Exception:  # a broken progress callback must not break the solve
            log.exception("progress callback failed")
    return call


class InlineExecutor(SolveExecutor):
    """The engine in the calling thread: ``submit`` returns when the solve is over."""
    name = "inline"

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))

    def submit(self, vertices, faces, options: dict, *, initial=None, progress=None,
               cancel=None) -> SolveHandle:
        h = SolveHandle(cancel)
        if not h._start():
            return h
        Cancelled = engine_cancelled()
        try:
            r = run_solve(vertices, faces, options, initial, _safe_progress(progress),
                          h.cancel_event.is_set)
        except Cancelled as e:
            h._set_exception(e)
        except Exception as e:
            h._set_exception(e)
        else:
            if h.cancel_event.is_set():
                h._set_exception(Cancelled("cancelled"))
            else:
                h._set_result(r)
        return h


# --------------------------------------------------------------------------------------------
# worker processes


def exception_state(e: BaseException) -> tuple:
    """(class, args, attributes) of an exception: pickles faithfully even when ``__init__`` takes
    other arguments than ``args`` (``OptionsError(problems)``, ``MeshError(problem, message)``)."""
    return type(e), tuple(e.args), dict(getattr(e, "__dict__", {}))


def rebuild_exception(state: tuple) -> BaseException:
    """The exception of :func:`exception_state`, without calling its ``__init__``."""
    cls, args, attrs = state
    exc = cls.__new__(cls, *args)
    exc.args = args
    exc.__dict__.update(attrs)
    return exc


def _worker_main(conn, cancel_flag, warm: Optional[Callable[[], Any]] = None) -> None:
    """A worker process: solve what the server sends, answer on the same pipe.

    Messages in:  ("solve", vertices, faces, options, initial) | ("call", fn, args) | ("stop",)
    Messages out: ("ready", pid) | ("progress", dict) | ("done", Result)
                  | ("error", pickled exception or None, type name, message, traceback text)
    ``cancel_flag`` (a multiprocessing Event) is set by the server to stop the current solve;
    ``warm()`` runs before "ready" (the server's output builders, loaded once here rather than in
    the first answer)."""
    try:
        from ..core import (
            kernels,
            pipeline,  # noqa: F401  (import the engine once, before the first solve)
        )
        kernels.warm_up()  # compiled kernels loaded (or compiled) before "ready", not in a solve
        if warm is not None:
            try:
                warm()
            except Exception:   # a warm-up is an optimisation: the first call pays instead
                log.exception("a solver process's warm-up failed")
        conn.send(("ready", os.getpid()))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return
            if not msg or msg[0] not in ("solve", "call"):
                return

            def sink(d: dict) -> None:
                conn.send(("progress", d))
            try:
                if msg[0] == "call":
                    r = msg[1](*msg[2])
                else:
                    _, V, F, options, initial = msg
                    r = run_solve(V, F, options, initial, sink, cancel_flag.is_set)
            except BaseException as e:  # noqa: B902 - every failure is reported to the server
                try:
                    blob = pickle.dumps(exception_state(e))
                except Exception:
                    blob = None
                conn.send(("error", blob, type(e).__name__, str(e),
                           "".join(traceback.format_exception(type(e), e, e.__traceback__))))
                if isinstance(e, (KeyboardInterrupt, SystemExit)):
                    return
            else:
                conn.send(("done", r))
    except (EOFError, OSError, BrokenPipeError):
        return


_SPAWN_LOCK = threading.Lock()


class _Task:
    __slots__ = ("handle", "message", "progress", "time_limit", "deadline")

    def __init__(self, handle, message, progress, time_limit, deadline=None):
        self.handle, self.message, self.progress = handle, message, progress
        self.time_limit = time_limit
        self.deadline = deadline

    def start_message(self) -> tuple:
        """The message to send now: a solve that waited runs only for what is left before its
        deadline (a Hops request must answer before Hops gives up), at least half a second."""
        if self.deadline is None or not self.is_solve:
            return self.message
        left = max(0.5, self.deadline - time.monotonic())
        if left >= self.time_limit:
            return self.message
        kind, V, F, options, initial = self.message
        self.time_limit = left
        return (kind, V, F, dict(options, time_limit=left), initial)

    @property
    def is_solve(self) -> bool:
        return self.message[0] == "solve"


class _Slot:
    """One worker process and the server thread that feeds it."""

    def __init__(self, pool: "ProcessExecutor", index: int):
        self.pool = pool
        self.index = index
        self.proc = None
        self.conn = None
        self.flag = None
        self.busy_since: Optional[float] = None
        self.ready = False
        self.solves = 0
        self.thread = threading.Thread(target=self._loop, name=f"equiclass-solver-{index}",
                                       daemon=True)

    # -- the process
    def spawn(self) -> None:
        ctx = self.pool.ctx
        parent, child = ctx.Pipe(duplex=True)
        flag = ctx.Event()
        proc = ctx.Process(target=_worker_main, args=(child, flag, self.pool.warm),
                           name=f"equiclass-worker-{self.index}", daemon=True)
        with _SPAWN_LOCK:  # the child inherits the environment it is started with
            saved = {k: os.environ.get(k) for k in WORKER_THREAD_ENV}
            os.environ.update(WORKER_THREAD_ENV)
            try:
                proc.start()
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        child.close()
        self.proc, self.conn, self.flag = proc, parent, flag
        # wait for the engine import, so that a solve's time is not the import's
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            if parent.poll(0.1):
                try:
                    msg = parent.recv()
                except (EOFError, OSError):
                    break
                if msg and msg[0] == "ready":
                    self.ready = True
                    return
            if not proc.is_alive():
                break
        code = proc.exitcode
        self.kill()
        raise WorkerLost(f"a solver process could not start (exit code {code})")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.is_alive()

    def kill(self) -> None:
        p, c = self.proc, self.conn
        self.proc = self.conn = None
        self.ready = False
        if c is not None:
            try:
                c.close()
            except OSError:
                pass
        if p is not None:
            if p.is_alive():
                p.kill()
            p.join(5)

    def stop(self) -> None:
        if self.conn is not None and self.alive():
            try:
                self.conn.send(("stop",))
            except (OSError, ValueError):
                pass
            self.proc.join(2)
        self.kill()

    # -- the feeding thread
    def _loop(self) -> None:
        pool = self.pool
        try:
            self.spawn()
        except WorkerLost:
            if not pool._closed:
                log.exception("could not start solver process %d", self.index)
        while True:
            _, _, task = pool._tasks.get()
            if task is None:
                self.stop()
                return
            if task.is_solve:
                pool._dequeued()
            if not task.handle._start():
                continue
            try:
                if not self.alive():
                    self.kill()
                    self.spawn()
                self._run(task)
            except WorkerLost as e:
                task.handle._set_exception(e)
            except Exception as e:  # pragma: no cover - a bug here must not stall the pool
                log.exception("solver slot %d failed", self.index)
                task.handle._set_exception(e)
            finally:
                self.busy_since = None
            if not self.alive() and not pool._closed:  # replace a lost process now, while idle
                try:
                    self.kill()
                    self.spawn()
                except WorkerLost:
                    if not pool._closed:
                        log.exception("could not start a replacement solver process")

    def _run(self, task: _Task) -> None:
        h = task.handle
        self.flag.clear()
        self.busy_since = time.monotonic()
        self.solves += 1
        pid = self.proc.pid
        try:
            self.conn.send(task.start_message())
        except (OSError, ValueError, pickle.PicklingError) as e:
            if isinstance(e, pickle.PicklingError):
                raise
            self._lost(h, pid, "before the solve started")
            return
        # past the engine's own time limit (plus slack), the solve is asked to stop; if it does
        # not, the process is ended
        soft = self.busy_since + 1.1 * task.time_limit + 30.0
        hard = soft + 30.0
        forwarded = False
        while True:
            if not forwarded and h.cancel_event.is_set():
                self.flag.set()
                forwarded = True
            now = time.monotonic()
            if now > soft and not forwarded:
                log.warning("solver process %d is past its time limit; asking it to stop", pid)
                self.flag.set()
                forwarded = True
            if now > hard:
                log.error("solver process %d did not stop; ending it", pid)
                self.kill()
                h._set_exception(WorkerLost(
                    f"the solver process {pid} did not stop at its time limit "
                    f"({task.time_limit:g} s) and was ended; a new one replaces it"))
                return
            try:
                ready = self.conn.poll(0.05)
            except (OSError, ValueError, EOFError):
                ready = False
                if self.alive():
                    self.kill()
            if not ready:
                if not self.alive():
                    self._lost(h, pid, "during the solve")
                    return
                continue
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self._lost(h, pid, "during the solve")
                return
            kind = msg[0]
            if kind == "progress":
                if task.progress is not None:
                    task.progress(msg[1])
            elif kind == "done":
                if h.cancel_event.is_set():
                    h._set_exception(engine_cancelled()("cancelled"))
                else:
                    h._set_result(msg[1])
                return
            elif kind == "error":
                _, blob, tname, text, tb = msg
                exc = None
                if blob is not None:
                    try:
                        exc = rebuild_exception(pickle.loads(blob))
                    except Exception:
                        exc = None
                if exc is None:
                    exc = RuntimeError(f"{tname}: {text}")
                if not isinstance(exc, (engine_cancelled(), ValueError)):
                    log.error("solver process %d: %s: %s\n%s", pid, tname, text, tb)
                h._set_exception(exc)
                return

    def _lost(self, h: SolveHandle, pid: int, when: str) -> None:
        code = self.proc.exitcode if self.proc is not None else None
        self.kill()
        log.error("solver process %d died %s (exit code %s); starting a new one", pid, when, code)
        h._set_exception(WorkerLost(
            f"the solver process {pid} died {when} (exit code {code}); a new process replaces "
            "it, send the request again"))


class ProcessExecutor(SolveExecutor):
    """A pool of ``workers`` solver processes fed from a queue of at most ``queue_size`` waiting
    solves (default: 4 per worker).  Processes start at the first solve (or :meth:`start`), and
    each runs ``warm()`` (a picklable function, e.g. ``app.runner.warm_outputs``) before its first
    task."""
    name = "process"

    def __init__(self, workers: Optional[int] = None, queue_size: Optional[int] = None,
                 start_method: str = "spawn", warm: Optional[Callable[[], Any]] = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.queue_size = int(4 * self.workers if queue_size is None else queue_size)
        if self.queue_size < 0:
            raise ValueError(f"queue_size must be >= 0, got {queue_size!r}")
        self.ctx = mp.get_context(start_method)
        self.warm = warm
        # the slots take tasks as they free up, so the queue holds only waiting solves; the
        # bound is enforced in submit (a Queue of maxsize 0 would be unbounded)
        # (priority, sequence, task): calls (short, they finish an answer) before waiting solves
        self._tasks: queue.PriorityQueue = queue.PriorityQueue()
        self._seq = 0
        self._waiting = 0
        self._lock = threading.Lock()
        self._started = False
        self._closed = False
        self._slots = [_Slot(self, i) for i in range(self.workers)]
        self.refused = 0

    def start(self) -> None:
        with self._lock:
            if self._started or self._closed:
                return
            self._started = True
        for s in self._slots:
            s.thread.start()
    def waiting(self) -> int:
        """Solves waiting for a free worker."""
        return self._waiting

    def _dequeued(self) -> None:
        with self._lock:
            self._waiting -= 1

    def _put(self, priority: int, task: Optional[_Task]) -> None:
        self._seq += 1
        self._tasks.put((priority, self._seq, task))

    def busy(self) -> int:
        return sum(1 for s in self._slots if s.busy_since is not None)

    def submit(self, vertices, faces, options: dict, *, initial=None, progress=None,
               cancel=None, deadline: Optional[float] = None) -> SolveHandle:
        """As :meth:`SolveExecutor.submit`; ``deadline`` (``time.monotonic()`` seconds): a solve
        that waits in the queue has its time limit cut to what is left at its start."""
        h = SolveHandle(cancel)
        with self._lock:
            if self._closed:
                h._set_exception(Busy("the server is shutting down", retry_after=30))
                return h
            started = self._started
        if not started:
            self.start()
        with self._lock:
            idle = self.workers - self.busy()
            if self._waiting >= self.queue_size + max(0, idle):
                self.refused += 1
                h._set_exception(Busy(
                    f"all {self.workers} solver processes are busy and {self._waiting} "
                    f"solves are waiting (limit {self.queue_size}); try again in a few seconds",
                    retry_after=self._retry_after()))
                return h
            tl = float(options.get("time_limit") or 600.0)
            self._waiting += 1
            self._put(1, _Task(h, ("solve", vertices, faces, options, initial),
                               _safe_progress(progress), tl, deadline))
        return h

    def call(self, fn: Callable, *args) -> Any:
        """``fn(*args)`` in a worker process, ahead of the waiting solves."""
        h = SolveHandle()
        with self._lock:
            closed, started = self._closed, self._started
        if closed:
            return fn(*args)
        if not started:
            self.start()
        with self._lock:
            self._put(0, _Task(h, ("call", fn, args), None, 120.0))
        return h.result()

    def _retry_after(self) -> float:
        now = time.monotonic()
        running = [now - s.busy_since for s in self._slots if s.busy_since is not None]
        typical = max(1.0, sum(running) / len(running)) if running else 1.0
        return float(min(60, max(1, round(typical))))

    def pids(self) -> list:
        """Process ids of the live workers (for tests and /health)."""
        return [s.proc.pid for s in self._slots if s.ready and s.alive()]

    def stats(self) -> dict:
        return {"name": self.name, "workers": self.workers, "busy": self.busy(),
                "waiting": self.waiting(), "queue_size": self.queue_size,
                "refused": self.refused, "alive": len(self.pids())}

    def shutdown(self, wait: bool = True) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            started = self._started
        # fail what is still waiting, stop what runs
        while True:
            try:
                _, _, t = self._tasks.get_nowait()
            except queue.Empty:
                break
            if t is not None:
                t.handle._set_exception(engine_cancelled()("cancelled: the server is stopping"))
        for s in self._slots:
            if s.flag is not None and s.busy_since is not None:
                s.flag.set()
        if not started:
            return
        with self._lock:
            for _ in self._slots:
                self._put(2, None)
        if wait:
            for s in self._slots:
                s.thread.join(10)
        for s in self._slots:
            if not wait or s.thread.is_alive():
                s.kill()
