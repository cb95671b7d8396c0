"""What every route shares: mesh validation with the server's limits, the cached solve, and the
background jobs.  No Flask here; routes parse, call this, and encode.
"""
from __future__ import annotations

import inspect
import math
import threading
import time
import uuid
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from ..core.mesh import MeshError, ValidatedMesh, validate_mesh
from ..core.options import Options, OptionsError, parse_options
from ..core.result import result_to_json
from .backends import make_executor
from .cache import Entry, ResultCache, mesh_key, result_key
from .executor import Busy, SolveExecutor, WorkerLost, engine_accepts_initial, engine_cancelled

__all__ = ["Busy", "Cancelled", "JobManager", "Outcome", "Solver", "WorkerLost"]


class JobsFull(Busy):
    """Too many jobs are waiting or running."""


class Cancelled(RuntimeError):
    """The run was cancelled before it finished."""


def _kind(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, str):
        return "a string"
    if isinstance(x, list):
        return f"a list of {len(x)}"
    if isinstance(x, dict):
        return "an object"
    return _short(x)


def mesh_arrays_from_json(vertices: Any, faces: Any) -> tuple:
    """JSON ``vertices`` / ``faces`` -> (V (n, 3) float64, F (m, k) int64 or a ragged list).

    Checks the JSON shapes before numpy sees them: every vertex a list of 3 finite numbers, every
    face a list of 3 (or, for quads, 4 or more) whole numbers; booleans, strings, nulls and
    deeper lists are refused with a :class:`MeshError` naming the first bad place, e.g.
    ``faces[12][1]``.  What remains (index ranges, quads, degenerate faces) is the one
    validator's job."""
    if not isinstance(vertices, list):
        raise MeshError("shape", f"vertices must be a list of [x, y, z] points, got {_kind(vertices)}")
    if not isinstance(faces, list):
        raise MeshError("shape", f"faces must be a list of vertex index triples, got {_kind(faces)}")
    num = (int, float)
    if not all(type(v) is list and len(v) == 3 for v in vertices) or \
            not {type(c) for v in vertices for c in v} <= set(num):
        for i, v in enumerate(vertices):
            if not isinstance(v, list):
                raise MeshError("shape", f"vertices[{i}] must be a list of 3 numbers [x, y, z], "
                                         f"got {_kind(v)}", [i], "vertex")
            if len(v) != 3:
                raise MeshError("shape", f"vertices[{i}] must have 3 coordinates [x, y, z], got "
                                         f"{len(v)}", [i], "vertex")
            for j, c in enumerate(v):
                if type(c) not in num:
                    raise MeshError("shape", f"vertices[{i}][{j}] must be a number, got "
                                             f"{_kind(c)}", [i], "vertex")
    try:
        V = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    except OverflowError:  # an integer too large for a float
        V = None
    if V is None or not np.all(np.isfinite(V)):
        bad = [i for i, v in enumerate(vertices) if not all(_finite(c) for c in v)]
        i = bad[0]
        j = next(j for j, c in enumerate(vertices[i]) if not _finite(c))
        raise MeshError("nan", f"vertices[{i}][{j}] must be a finite number, got "
                               f"{_short(vertices[i][j])}", bad, "vertex")
    if not all(type(f) is list and len(f) >= 3 for f in faces) or \
            not {type(c) for f in faces for c in f} <= set(num):
        for i, f in enumerate(faces):
            if not isinstance(f, list):
                raise MeshError("shape", f"faces[{i}] must be a list of 3 vertex indices, got "
                                         f"{_kind(f)}", [i], "face")
            if len(f) < 3:
                raise MeshError("shape", f"faces[{i}] must have 3 vertex indices, got {len(f)}",
                                [i], "face")
            for j, c in enumerate(f):
                if type(c) not in num:
                    raise MeshError("shape", f"faces[{i}][{j}] must be a vertex index (a whole "
                                             f"number), got {_kind(c)}", [i], "face")
    for i, f in enumerate(faces):
        for j, c in enumerate(f):
            if type(c) is float and not (math.isfinite(c) and c == int(c)):
                raise MeshError("index", f"faces[{i}][{j}] must be a whole number, got {_short(c)}",
                                [i], "face")
            if not -2**62 < c < 2**62:
                raise MeshError("index", f"faces[{i}][{j}] = {_short(c)} is not a vertex index (there "
                                         f"are {len(vertices)} vertices)", [i], "face")
    if faces and len({len(f) for f in faces}) == 1:
        F = np.array(faces, dtype=np.float64 if any(type(c) is float for f in faces for c in f)
                     else np.int64)
        return V, F.astype(np.int64)
    return V, [[int(c) for c in f] for f in faces]


def _short(x: Any, n: int = 40) -> str:
    if isinstance(x, float) and not math.isfinite(x):  # as JSON spells them
        return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")
    r = repr(x) if not isinstance(x, int) or abs(x) < 10**n else f"{'-' if x < 0 else ''}1e{len(str(abs(x))) - 1}"
    return r if len(r) <= n else r[:n] + "..."


def _finite(c: Any) -> bool:
    try:
        return math.isfinite(float(c))
    except OverflowError:
        return False


@dataclass
class Outcome:
    """A solve as the routes see it."""
    entry: Entry
    cached: bool
    seconds: float
    warnings: list
    time_limit: float
    #: where the CPU-heavy parts of the answer (encoding, nesting) run: the solver's executor
    executor: Any = None

    @property
    def result(self):
        return self.entry.result

    @property
    def stopped_by_time(self) -> bool:
        """The run ended at its time limit without reaching the tolerance."""
        r = self.result
        if r.converged:
            return False
        st = r.stats or {}
        reason = str(st.get("stopped") or st.get("stop_reason") or st.get("reason") or "")
        if reason:
            return "time" in reason.lower()
        if any("time limit" in str(w).lower() for w in r.warnings):
            return True
        return float(st.get("seconds", 0.0) or 0.0) >= 0.9 * self.time_limit


class Solver:
    """Validates meshes with the server's limits and runs the engine through the result cache."""

    def __init__(self, config: dict, executor: Optional[SolveExecutor] = None,
                 warm: Optional[Callable[[], Any]] = None):
        self.max_faces = int(config["EQUICLASS_MAX_FACES"])
        self.quads = config["EQUICLASS_QUADS"]
        self.max_time_limit = float(config["EQUICLASS_MAX_TIME_LIMIT"])
        self.cache = ResultCache(int(config["EQUICLASS_CACHE_SIZE"]),
                                 int(config["EQUICLASS_CACHE_FACES"]))
        if executor is None:
            executor = make_executor(int(config["EQUICLASS_WORKERS"]),
                                     config["EQUICLASS_SCHEDULER"],
                                     queue_size=config["EQUICLASS_QUEUE_SIZE"], warm=warm)
        self.executor = executor
        self.warm_starts = 0
        self._decoded: OrderedDict = OrderedDict()
        self._decoded_lock = threading.Lock()
        self.decoded_hits = 0

    #: validated meshes kept by the hash of the request's mesh item (a slider step sends the same
    #: mesh again: its rhino3dm decoding and validation are done once)
    DECODED_SIZE = 4

    def decoded(self, key) -> Optional[Any]:
        """The validated mesh of a mesh item seen before (``key``: its hash and how it was read)."""
        with self._decoded_lock:
            vm = self._decoded.get(key)
            if vm is not None:
                self._decoded.move_to_end(key)
                self.decoded_hits += 1
            return vm

    def keep_decoded(self, key, vm) -> None:
        with self._decoded_lock:
            self._decoded[key] = vm
            self._decoded.move_to_end(key)
            while len(self._decoded) > self.DECODED_SIZE:
                self._decoded.popitem(last=False)

    def validate(self, vertices: Any, faces: Any, polygons: bool = False) -> ValidatedMesh:
        """validate_mesh with this server's face limit and quad policy (MeshError otherwise);
        with ``polygons`` the polygon validator (quads and n-gons kept)."""
        if polygons:
            return validate_mesh(vertices, faces, polygons=True, max_faces=self.max_faces)
        return validate_mesh(vertices, faces, quads=self.quads, max_faces=self.max_faces)

    def check_face_count(self, n_faces: int) -> None:
        """Refuse early, before decoding, a mesh that is surely too large (quads count as 2)."""
        if n_faces > self.max_faces:
            raise MeshError("too_large", f"the mesh has {n_faces} faces; this server accepts at most "
                                         f"{self.max_faces} (equiclass serve --max-faces)")

    def options(self, raw: Any, *, time_limit: Optional[float] = None) -> Options:
        """parse_options, with the time limit capped by the server's maximum."""
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise OptionsError([f"options must be an object of name -> value, got "
                                f"{type(raw).__name__}"])
        opts = parse_options(raw)
        tl = opts.time_limit if time_limit is None else time_limit
        tl = min(float(tl), self.max_time_limit)
        if tl != opts.time_limit:
            d = opts.to_dict()
            d["time_limit"] = tl
            opts = parse_options(d)
        return opts

    def solve(self, vm: ValidatedMesh, opts: Options,
              progress: Optional[Callable[[dict], None]] = None,
              cancel: Optional[threading.Event] = None,
              nominal_time_limit: Optional[float] = None, deadline: bool = False,
              reuse: bool = True) -> Outcome:
        """Solve (or answer from the cache).  Raises :class:`Cancelled` when ``cancel`` is set.

        ``reuse`` False (Hops' "Cache On Server" unticked, ``cachesolve: false``): solve again
        even when the cache holds the answer, warm-starting from it (or from the mesh's newest
        entry); the new result replaces the cached one.

        ``nominal_time_limit`` is what the cache compares instead of ``opts.time_limit``: a Hops
        solve runs for what is left of its budget (a little less each time, as decoding varies),
        but an identical request must still find the earlier answer.  ``deadline``: the time
        limit counts from now, waiting for a free solver included (a Hops request)."""
        t0 = time.perf_counter()
        mkey = mesh_key(vm.vertices, vm.faces)
        key = result_key(vm.vertices, vm.faces, opts, mesh=mkey)
        nominal = opts.time_limit if nominal_time_limit is None else float(nominal_time_limit)
        entry = self.cache.get(key, nominal) if reuse else None
        if entry is not None:
            return Outcome(entry, True, time.perf_counter() - t0,
                           _merge_warnings(vm.warnings, entry.result.warnings), opts.time_limit,
                           self.executor)
        # the same mesh solved with other options (or, not reused, with these): a warm start
        # (vertices, labels, classes)
        initial = None
        if engine_accepts_initial():
            prev = (None if reuse else self.cache.peek(key)) or self.cache.latest_for_mesh(mkey)
            if prev is not None:
                initial = prev.result
                self.warm_starts += 1
        EngineCancelled = engine_cancelled()
        extra = {}
        if deadline and _takes_deadline(self.executor):
            extra["deadline"] = time.monotonic() + opts.time_limit
        handle = self.executor.submit(vm.vertices, vm.faces, opts.to_dict(), initial=initial,
                                      progress=progress, cancel=cancel, **extra)
        try:
            result = handle.result()
        except EngineCancelled:
            raise Cancelled("cancelled") from None
        if cancel is not None and cancel.is_set():
            raise Cancelled("cancelled")
        entry = self.cache.put(key, result, nominal, mesh=mkey)
        return Outcome(entry, False, time.perf_counter() - t0,
                       _merge_warnings(vm.warnings, result.warnings), opts.time_limit,
                       self.executor)

    def shutdown(self, wait: bool = True) -> None:
        self.executor.shutdown(wait=wait)


def _takes_deadline(executor) -> bool:
    try:
        return "deadline" in inspect.signature(executor.submit).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False


def _merge_warnings(first: list, second: list) -> list:
    out = list(first)
    for w in second:
        if w not in out:
            out.append(w)
    return out


# --------------------------------------------------------------------------------------------
# background jobs

QUEUED, RUNNING, DONE, FAILED, CANCELLED = "queued", "running", "done", "failed", "cancelled"
FINISHED = (DONE, FAILED, CANCELLED)


@dataclass
class Job:
    id: str
    vm: Optional[ValidatedMesh]
    options: Options
    state: str = QUEUED
    created: float = field(default_factory=time.time)
    started: Optional[float] = None
    finished: Optional[float] = None
    progress: dict = field(default_factory=dict)
    outcome: Optional[Outcome] = None
    error: Optional[dict] = None
    cancel: threading.Event = field(default_factory=threading.Event)

    def summary(self) -> dict:
        d = {"id": self.id, "state": self.state, "created": self.created,
             "started": self.started, "finished": self.finished,
             "progress": dict(self.progress), "links": {"self": f"/api/v1/jobs/{self.id}"}}
        if self.state == RUNNING and self.cancel.is_set():
            d["cancelling"] = True
        if self.error is not None:
            d["error"] = self.error
        if self.outcome is not None:
            d["cached"] = self.outcome.cached
            d["warnings"] = list(self.outcome.warnings)
        return d

    def to_json(self, include_result: bool = True) -> dict:
        d = self.summary()
        if self.state == DONE and self.outcome is not None and include_result:
            out = self.outcome
            d["result"] = dict(out.entry.extra("result_json", lambda: result_to_json(out.result)))
            d["result"]["warnings"] = list(out.warnings)
        return d


class JobManager:
    """Runs solves on a small thread pool; keeps a bounded history of finished jobs."""

    def __init__(self, solver: Solver, workers: int = 2, max_active: int = 16, max_kept: int = 64):
        self.solver = solver
        self.max_active = int(max_active)
        self.max_kept = int(max_kept)
        self._pool = ThreadPoolExecutor(max_workers=int(workers), thread_name_prefix="equiclass-job")
        self._jobs: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self._closed = False

    def submit(self, vm: ValidatedMesh, opts: Options) -> Job:
        job = Job(id=uuid.uuid4().hex, vm=vm, options=opts)
        with self._lock:
            if self._closed:
                raise Busy("the server is shutting down")
            active = sum(1 for j in self._jobs.values() if j.state not in FINISHED)
            if active >= self.max_active:
                raise JobsFull(f"{active} jobs are already waiting or running (limit {self.max_active}); "
                           "cancel one or try again later")
            self._jobs[job.id] = job
            self._evict()
        self._pool.submit(self._run, job)
        return job

    def _evict(self) -> None:
        finished = [j for j in self._jobs.values() if j.state in FINISHED]
        extra = len(finished) - self.max_kept
        for j in finished[:max(0, extra)]:
            del self._jobs[j.id]

    def _run(self, job: Job) -> None:
        if job.cancel.is_set():
            self._finish(job, CANCELLED)
            return
        job.state, job.started = RUNNING, time.time()

        def progress(p: dict) -> None:
            job.progress = {k: _plain_number(p.get(k)) for k in ("iteration", "classes", "max_gap")
                            if k in p}

        try:
            while True:
                try:
                    out = self.solver.solve(job.vm, job.options, progress=progress,
                                            cancel=job.cancel)
                    break
                except Busy:  # every solver is busy: a job waits its turn
                    if job.cancel.wait(0.5):
                        raise Cancelled("cancelled") from None
        except Cancelled:
            self._finish(job, CANCELLED)
        except (MeshError, OptionsError) as e:
            job.error = {"code": "bad_input", "message": str(e)}
            self._finish(job, FAILED)
        except WorkerLost as e:
            job.error = {"code": "worker_lost", "message": str(e)}
            self._finish(job, FAILED)
        except Exception as e:  # the job fails, the server keeps serving
            job.error = {"code": "internal", "message": f"{type(e).__name__}: {e}"}
            self._finish(job, FAILED)
        else:
            job.outcome = out
            st = out.result.stats or {}
            job.progress = {"iteration": _plain_number(st.get("iterations")),
                            "classes": int(out.result.n_classes),
                            "max_gap": _plain_number(st.get("max_gap"))}
            self._finish(job, DONE)

    def _finish(self, job: Job, state: str) -> None:
        job.state, job.finished = state, time.time()
        job.vm = None  # the mesh is not needed any more
        with self._lock:
            self._evict()

    def get(self, job_id: str) -> Optional[Job]:
        with self._lock:
            return self._jobs.get(job_id)

    def list(self) -> list:
        with self._lock:
            return list(self._jobs.values())

    def cancel(self, job_id: str) -> Optional[Job]:
        """Ask a job to stop; a queued job is cancelled at once, a running one at its next step."""
        job = self.get(job_id)
        if job is None:
            return None
        if job.state not in FINISHED:
            job.cancel.set()
            if job.state == QUEUED:
                # the worker will see the event; say so now
                job.state, job.finished = CANCELLED, time.time()
        return job

    def delete(self, job_id: str) -> Optional[Job]:
        """Forget a finished job."""
        with self._lock:
            return self._jobs.pop(job_id, None)

    def counts(self) -> dict:
        with self._lock:
            c: dict = {}
            for j in self._jobs.values():
                c[j.state] = c.get(j.state, 0) + 1
            return c

    def shutdown(self, wait: bool = True) -> None:
        with self._lock:
            self._closed = True
            jobs = list(self._jobs.values())
        for j in jobs:
            j.cancel.set()
        self._pool.shutdown(wait=wait, cancel_futures=True)


def _plain_number(x: Any) -> Any:
    if x is None:
        return None
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    if f != f or f in (float("inf"), float("-inf")):
        return None
    return int(f) if isinstance(x, (int,)) or (hasattr(x, "dtype") and x.dtype.kind in "iu") else f
