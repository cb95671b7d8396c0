"""Solves in worker processes behind a real server: progress and DELETE cancel across the process
boundary, a worker killed mid-solve (a JSON 503 naming it, a replacement, the next request
succeeds), the bounded queue (a JSON 503 with Retry-After), and the executor seam itself."""
from __future__ import annotations

import functools
import json
import os
import signal
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from answer_checks import check_answer, diagonal
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.app import create_app
from equiclass.app.backends import make_executor
from equiclass.app.executor import (
    Busy,
    InlineExecutor,
    ProcessExecutor,
    engine_accepts_initial,
    engine_cancelled,
)
from equiclass.core.options import parse_options
from hops_emulator import HopsEmulator, LiveServer, grid_mesh, http_transport, rhino_mesh

# a solve that runs for seconds (a tight tolerance on a jittered grid), and a quick one
V_SLOW, F_SLOW = grid_mesh(14, seed=1)
SLOW = {"tolerance": 0.0005, "max_classes": 400, "time_limit": 60}
V_FAST, F_FAST = grid_mesh(3)
FAST = {"tolerance": 1.0, "max_classes": 4}


def _post(url: str, body, headers=None, timeout=120):
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST",
                                 headers={"Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, dict(r.headers), json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), json.loads(e.read())


def _get(url: str):
    with urllib.request.urlopen(url, timeout=30) as r:
        return json.loads(r.read())


def _delete(url: str):
    req = urllib.request.Request(url, method="DELETE")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _wait(cond, timeout: float, what: str, step: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def one_worker():
    """A server with one solver process and no waiting room: a second solve is refused."""
    s = LiveServer(create_app({"EQUICLASS_WORKERS": 1, "EQUICLASS_QUEUE_SIZE": 0,
                               "EQUICLASS_HOPS_TIME_BUDGET": 30.0}))
    s.executor = s.app.extensions["equiclass"].executor
    yield s
    s.close()


def _slow_job(server) -> str:
    st, _, job = _post(server.url + "/api/v1/jobs", {"vertices": V_SLOW.tolist(),
                                                     "faces": F_SLOW.tolist(), "options": SLOW})
    assert st == 202, job
    return job["id"]


def _running_with_progress(server, job_id):
    j = _get(f"{server.url}/api/v1/jobs/{job_id}?result=false")
    return j if j["state"] == "running" and j["progress"] else None


def test_a_job_in_a_worker_process_reports_progress_and_is_cancelled(one_worker):
    s = one_worker
    assert s.executor.name == "process"
    job_id = _slow_job(s)
    # the engine's progress dicts cross the process boundary
    j = _wait(lambda: _running_with_progress(s, job_id), 60, "progress of the running job")
    assert set(j["progress"]) >= {"iteration", "classes"}
    assert _get(s.url + "/health")["solvers"]["busy"] == 1
    st, body = _delete(f"{s.url}/api/v1/jobs/{job_id}")
    assert st == 202 and body.get("cancelling")
    t0 = time.monotonic()
    _wait(lambda: _get(f"{s.url}/api/v1/jobs/{job_id}")["state"] == "cancelled", 30,
          "the job to stop")
    assert time.monotonic() - t0 < 30
    # the worker is free again and the same process solves the next request
    pids = s.executor.pids()
    _wait(lambda: s.executor.busy() == 0, 10, "the worker to be free")
    st, _, out = _post(s.url + "/api/v1/discretize", {"vertices": V_FAST.tolist(),
                                                      "faces": F_FAST.tolist(), "options": FAST})
    assert st == 200 and len(out["labels"]) == len(F_FAST)
    assert s.executor.pids() == pids


def test_a_full_queue_answers_a_json_503_with_retry_after(one_worker):
    s = one_worker
    job_id = _slow_job(s)
    _wait(lambda: s.executor.busy() == 1, 30, "the job to take the worker")
    try:
        st, headers, body = _post(s.url + "/api/v1/discretize",
                                  {"vertices": V_FAST.tolist(), "faces": F_FAST.tolist(),
                                   "options": dict(FAST, tolerance=0.9)})
        assert st == 503 and body["error"]["code"] == "busy", body
        assert "busy" in body["error"]["message"] and int(headers["Retry-After"]) >= 1
        # Hops shows the message: the Hops envelope, same status
        h = HopsEmulator(http_transport(), s.url + "/discretize")
        r = h.solve({"Mesh": rhino_mesh(V_FAST, F_FAST), "Tolerance": 0.8, "MaxClasses": 4})
        assert r.status == 503 and "busy" in r.errors[0] and r.body["values"] == []
        assert _get(s.url + "/health")["solvers"]["refused"] >= 2
    finally:
        _delete(f"{s.url}/api/v1/jobs/{job_id}")
    _wait(lambda: _get(f"{s.url}/api/v1/jobs/{job_id}")["state"] == "cancelled", 30, "cancel")


def test_a_worker_killed_mid_solve_gives_a_json_503_and_is_replaced(one_worker):
    s = one_worker
    st, _, _ = _post(s.url + "/api/v1/discretize", {"vertices": V_FAST.tolist(),
                                                    "faces": F_FAST.tolist(),
                                                    "options": dict(FAST, tolerance=0.97)})
    assert st == 200
    _wait(lambda: s.executor.busy() == 0 and s.executor.pids(), 30, "an idle worker")
    [pid] = s.executor.pids()
    answer = {}

    def request():
        answer["r"] = _post(s.url + "/api/v1/discretize",
                            {"vertices": V_SLOW.tolist(), "faces": F_SLOW.tolist(),
                             "options": dict(SLOW, tolerance=0.00051)})
    t = threading.Thread(target=request)
    t.start()
    _wait(lambda: s.executor.busy() == 1, 30, "the solve to start")
    time.sleep(0.3)
    os.kill(pid, signal.SIGKILL)
    t.join(60)
    st, headers, body = answer["r"]
    assert st == 503 and body["error"]["code"] == "worker_lost", body
    assert str(pid) in body["error"]["message"] and "died" in body["error"]["message"]
    assert "Retry-After" in headers
    # a new process takes its place and the next request succeeds
    new = _wait(lambda: [p for p in s.executor.pids() if p != pid], 60, "a replacement worker")
    assert pid not in new
    st, _, out = _post(s.url + "/api/v1/discretize", {"vertices": V_FAST.tolist(),
                                                      "faces": F_FAST.tolist(),
                                                      "options": dict(FAST, tolerance=0.95)})
    assert st == 200 and len(out["labels"]) == len(F_FAST)
    assert _get(s.url + "/health")["status"] == "ok"


# --------------------------------------------------------------------------------------------
# the executor seam on its own


def test_process_and_inline_executors_give_the_same_result():
    opts = parse_options(FAST).to_dict()
    inline = InlineExecutor().submit(V_FAST, F_FAST, opts).result()
    ex = make_executor(1)
    try:
        assert isinstance(ex, ProcessExecutor) and ex.workers == 1
        seen = []
        r = ex.submit(V_FAST, F_FAST, opts, progress=seen.append).result(60)
        assert seen and all(isinstance(p, dict) for p in seen)
        np.testing.assert_array_equal(r.labels, inline.labels)
        np.testing.assert_allclose(r.vertices, inline.vertices)
        # an engine error comes back as itself
        with pytest.raises(Exception) as e:
            ex.submit(V_FAST, F_FAST, dict(opts, tolerance=-1)).result(60)
        assert "tolerance" in str(e.value)
        # a waiting solve cancelled before it starts never runs
        c = threading.Event()
        c.set()
        with pytest.raises(engine_cancelled()):
            ex.submit(V_FAST, F_FAST, opts, cancel=c).result(10)
    finally:
        ex.shutdown()
    # after shutdown: refused, not hung
    with pytest.raises(Busy):
        ex.submit(V_FAST, F_FAST, opts).result(5)


def test_a_worker_process_answers_what_discretize_answers(moving_mesh, moving_reference):
    """Checked against a computation of its own: the result a worker process sends back is
    discretize's for the same mesh and options, its vertices moved, every face within the
    tolerance of its class's outline, with the gaps, max gap and counts it reports."""
    V, F = moving_mesh
    ex = make_executor(1)
    try:
        assert isinstance(ex, ProcessExecutor)
        opts = parse_options({"tolerance": MOVING_TOLERANCE, "max_classes": MOVING_MAX_CLASSES})
        r = ex.submit(V, F, opts.to_dict()).result(120)
    finally:
        ex.shutdown()
    check_answer(V, F, r.vertices, r.labels, [c.outline for c in r.classes],
                 tolerance=MOVING_TOLERANCE / 100 * diagonal(V), reference=moving_reference.vertices,
                 gaps=r.gaps, max_gap=r.stats["max_gap"], counts=[c.count for c in r.classes])


def test_each_worker_process_runs_its_warm_up_before_it_is_ready(tmp_path):
    """A worker runs ``warm()`` before its first task; a failing warm-up is logged, and the worker
    serves all the same; the server's workers have the output builders (the packer) loaded before
    the first answer."""
    mark = tmp_path / "warm"
    ex = ProcessExecutor(1, warm=functools.partial(Path.write_text, mark, "warm"))
    try:
        ex.start()
        assert ex.call(os.getpid) != os.getpid()
        assert mark.read_text() == "warm"
    finally:
        ex.shutdown()
    ex = ProcessExecutor(1, warm=functools.partial(Path.read_text, tmp_path / "missing"))
    try:
        ex.start()
        assert ex.submit(V_FAST, F_FAST, parse_options(FAST).to_dict()).result(60).labels.size
    finally:
        ex.shutdown()
    from equiclass.core import backend
    polygon_cached = False
    if backend.COMPILED:
        from equiclass.core import polykernels
        polygon_cached = bool(polykernels.on_disk())
    app = create_app({"EQUICLASS_WORKERS": 1})
    ex = app.extensions["equiclass"].executor
    try:
        ex.start()
        if polygon_cached:   # the polygon kernels loaded too (they only needed loading)
            assert ex.call(eval, "len(__import__('equiclass.core.polykernels', "
                                 "fromlist=['x'])._face_frames.signatures) > 0") is True
        loaded = "__import__('equiclass.fab.shelves', fromlist=['_WARM'])._WARM or not " \
                 "__import__('equiclass.fab.shelves', fromlist=['_WARM']).AVAILABLE"
        assert ex.call(eval, loaded) is True
        assert ex.call(eval, "'rhino3dm' in __import__('sys').modules") is True
    finally:
        app.extensions["equiclass"].shutdown()


def test_make_executor_names_its_backends():
    assert make_executor(2, "inline").name == "inline"
    with pytest.raises(ValueError, match="unknown scheduler"):
        make_executor(0, "carrier-pigeon")
    with pytest.raises(ValueError, match="workers must be >= 0"):
        make_executor(-1)
    try:
        import equiclass.app.dask_executor  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match=r'pip install "equiclass\[dask\]"'):
            make_executor(0, "tcp://127.0.0.1:1")


def test_a_cached_mesh_with_other_options_warm_starts_the_engine():
    if not engine_accepts_initial():
        pytest.skip("the engine has no initial= (warm start) keyword yet")
    a = create_app({"EQUICLASS_SCHEDULER": "inline"})
    c = a.test_client()
    solver = a.extensions["equiclass"].solver
    body = {"vertices": V_FAST.tolist(), "faces": F_FAST.tolist(), "options": FAST}
    assert c.post("/api/v1/discretize", json=body).status_code == 200
    assert solver.warm_starts == 0
    r = c.post("/api/v1/discretize", json={**body, "options": dict(FAST, tolerance=0.5)})
    assert r.status_code == 200 and r.headers["X-Equiclass-Cache"] == "miss"
    assert solver.warm_starts == 1
    a.extensions["equiclass"].shutdown()


def test_a_solve_that_waited_runs_only_for_what_is_left_of_its_deadline():
    from equiclass.app.executor import SolveHandle, _Task
    opts = parse_options(dict(FAST, time_limit=60)).to_dict()
    msg = ("solve", V_FAST, F_FAST, opts, None)
    assert _Task(SolveHandle(), msg, None, 60.0).start_message() is msg  # no deadline
    late = _Task(SolveHandle(), msg, None, 60.0, deadline=time.monotonic() + 5.0)
    assert 4.0 < late.start_message()[3]["time_limit"] <= 5.0 and late.time_limit <= 5.0
    gone = _Task(SolveHandle(), msg, None, 60.0, deadline=time.monotonic() - 1.0)
    assert gone.start_message()[3]["time_limit"] == 0.5
    assert opts["time_limit"] == 60  # the caller's options are not changed
