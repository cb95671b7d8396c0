"""``equiclass serve --scheduler``: a real server process whose solves run on a real Dask cluster
(``dask scheduler`` + two ``dask worker`` subprocesses on 127.0.0.1): a Hops solve, and a job with
progress and cancel."""
import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

pytest.importorskip("distributed")

from answer_checks import check_rhino_answer, diagonal  # noqa: E402
from cluster_support import dask_cluster  # noqa: E402
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE, stop_process  # noqa: E402
from hops_emulator import HopsEmulator, grid_mesh, http_transport, rhino_mesh  # noqa: E402

pytestmark = pytest.mark.skipif(os.name != "posix", reason="starts and kills dask processes")

V_SLOW, F_SLOW = grid_mesh(14, seed=1)
SLOW = {"tolerance": 0.0005, "max_classes": 400, "time_limit": 60}
V_FAST, F_FAST = grid_mesh(3)


def _req(method, url, body=None, timeout=60):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _wait(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serve-dask")
    with dask_cluster(tmp, 2) as c:
        log = open(tmp / "serve.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "equiclass", "serve", "--port", "0",
                                 "--scheduler", c.address], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=dict(os.environ,
                                                                   PYTHONUNBUFFERED="1"))
        try:
            def banner():     # the port the OS gave the server, from its banner
                assert proc.poll() is None, (tmp / "serve.log").read_text()
                m = re.search(r"http://127\.0\.0\.1:(\d+)/discretize",
                              (tmp / "serve.log").read_text(errors="replace"))
                return m and f"http://127.0.0.1:{m.group(1)}"
            url = _wait(banner, 60, "the server's banner")

            def up():
                assert proc.poll() is None, (tmp / "serve.log").read_text()
                try:
                    return _req("GET", url + "/health", timeout=2)[1]
                except OSError:
                    return None
            health = _wait(up, 60, "the server")
            yield url, c, health
        finally:
            stop_process(proc, timeout=15)
            log.close()


def _solves_on_the_cluster(cluster) -> int:
    """Solve tasks the Dask scheduler saw finish (the executor names them equiclass-solve-...)."""
    from distributed import Client
    with Client(cluster.address, timeout=10) as c:
        return c.run_on_scheduler(lambda dask_scheduler: sum(
            tp.state_counts.get("memory", 0) for name, tp in dask_scheduler.task_prefixes.items()
            if name == "equiclass-solve"))


def test_health_names_the_cluster(served):
    url, c, health = served
    assert health["solvers"]["name"] == "dask"
    assert health["solvers"]["scheduler"] == c.address and health["solvers"]["workers"] == 2


def test_a_hops_solve_runs_on_the_cluster(served):
    url, c, _ = served
    before = _solves_on_the_cluster(c)
    h = HopsEmulator(http_transport(), url + "/discretize")
    h.connect()
    r = h.solve({"Mesh": rhino_mesh(V_FAST, F_FAST), "Tolerance": 1.0, "MaxClasses": 4})
    assert r.status == 200, r.errors
    assert len(r.values("Labels")) == len(F_FAST) and sum(r.values("Counts")) == len(F_FAST)
    assert _solves_on_the_cluster(c) == before + 1


def test_a_cluster_answer_is_the_engines_and_every_panel_holds(served, moving_mesh, moving_reference):
    """Checked against a computation of its own: the Mesh a Dask worker's solve sends back is
    discretize's vertices for the same options, moved, every panel its class's outline placed
    within the tolerance, and MaxGap the largest of those gaps."""
    url, c, _ = served
    V, F = moving_mesh
    h = HopsEmulator(http_transport(), url + "/discretize")
    h.connect()
    r = h.solve({"Mesh": rhino_mesh(V, F), "Tolerance": MOVING_TOLERANCE, "MaxClasses": MOVING_MAX_CLASSES})
    assert r.status == 200, r.errors
    check_rhino_answer(V, F, r.single("Mesh"), r.values("Labels"), r.values("Outlines"), r.single("Panels"),
                       tolerance=MOVING_TOLERANCE / 100 * diagonal(V), reference=moving_reference.vertices,
                       max_gap=r.single("MaxGap"), counts=r.values("Counts"))


def test_a_job_on_the_cluster_reports_progress_and_is_cancelled(served):
    url, c, _ = served
    st, job = _req("POST", url + "/api/v1/jobs", {"vertices": V_SLOW.tolist(),
                                                  "faces": F_SLOW.tolist(), "options": SLOW})
    assert st == 202, job

    def running():
        j = _req("GET", f"{url}/api/v1/jobs/{job['id']}?result=false")[1]
        return j if j["state"] == "running" and j["progress"] else None
    j = _wait(running, 60, "progress from the worker")
    assert set(j["progress"]) >= {"iteration", "classes"}
    st, body = _req("DELETE", f"{url}/api/v1/jobs/{job['id']}")
    assert st == 202, body
    t0 = time.monotonic()
    _wait(lambda: _req("GET", f"{url}/api/v1/jobs/{job['id']}")[1]["state"] == "cancelled", 30,
          "the job to be cancelled")
    assert time.monotonic() - t0 < 30
    # the engine on the worker stopped too (the cancel reached it), not only the request
    from distributed import Client
    with Client(c.address, timeout=10) as client:
        _wait(lambda: not any(client.run(lambda dask_worker: len(dask_worker.state.executing))
                              .values()), 10, "the worker's engine to stop")
    # a new solve is answered
    st, out = _req("POST", url + "/api/v1/discretize",
                   {"vertices": V_FAST.tolist(), "faces": F_FAST.tolist(),
                    "options": {"tolerance": 0.9, "max_classes": 4}}, timeout=60)
    assert st == 200 and len(out["labels"]) == len(F_FAST)


def test_a_solve_whose_worker_dies_is_answered_by_another(tmp_path):
    """The executor behind ``serve --scheduler``: the worker running a solve is killed; the
    scheduler runs it again on the other worker and the request gets its result."""
    import threading

    from equiclass.app.dask_executor import DaskExecutor
    from equiclass.core.options import parse_options
    with dask_cluster(tmp_path, 2) as c:
        ex = DaskExecutor(c.address)
        try:
            progress = []
            h = ex.submit(V_SLOW, F_SLOW, parse_options(dict(SLOW, time_limit=2)).to_dict(),
                          progress=progress.append, cancel=threading.Event())
            first = _wait(lambda: [w for ws in ex.running_on().values() for w in ws], 60,
                          "the solve to start")[0]
            _wait(lambda: progress, 30, "progress")
            c.kill_worker(first)
            again = _wait(lambda: [ws for ws in ex.running_on().values() if len(ws) > 1], 60,
                          "the solve to start again")[0]
            assert again[0] == first and again[1] != first
            r = h.result(120)
            assert len(r.labels) == len(F_SLOW)
            assert ex.stats()["lost"] == 0
        finally:
            ex.shutdown()


def test_the_server_process_warms_its_output_builders_while_it_serves(tmp_path):
    """With Dask the answers' outputs are built in the server process: the warm-up runs there
    once, in a thread of its own; one that fails is logged and the executor solves anyway."""
    import threading

    from equiclass.app.dask_executor import DaskExecutor
    from equiclass.core.options import parse_options
    ran = []

    def warm():
        ran.append(threading.current_thread().name)
        raise RuntimeError("a warm-up that fails")
    with dask_cluster(tmp_path, 1) as c:
        ex = DaskExecutor(c.address, warm=warm)
        try:
            assert ex.warmed.wait(30)
            assert ran == ["equiclass-dask-warm"]
            h = ex.submit(V_FAST, F_FAST, parse_options({"tolerance": 1.0, "max_classes": 4}).to_dict())
            assert len(h.result(120).labels) == len(F_FAST)
        finally:
            ex.shutdown()
