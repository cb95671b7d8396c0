"""Shared test fixtures and rules.

- ``live_server``: the app on waitress on a port the OS picked (port 0), stopped after the test;
- ``stop_process`` / ``processes``: subprocesses always stopped (terminate, then kill, every wait
  bounded);
- example meshes that the engine really moves (``moving_mesh``, ``moving_quads``), with the answer
  ``equiclass.discretize`` gives for them (``moving_reference``, ``moving_quads_reference``);
- markers: ``slow`` (the fast subset is ``-m "not slow"``, on every core with ``-n auto``) and
  ``live`` (real servers, subprocesses, real clusters), set here by module for the suites that are
  so as a whole;
- ``EQUICLASS_CI_STRICT=1`` (set by ``.ci/run``): the skips CI guarantees not to take (the tests that
  read ``../shared``, the Chromium report test, the CPython 3.9 plugin tests, a missing test
  dependency) fail instead; the 3.9 tests may skip only when ``EQUICLASS_CI_NO_PYTHON39`` says why no
  3.9 could be installed.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
# the servers the tests start do not compile the polygon kernels in the background (each would
# start a compile and kill it when stopped); test_cli_serve turns it on where it is the subject
os.environ.setdefault("EQUICLASS_COMPILE_AHEAD", "0")
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

# ---------------------------------------------------------------------------------------------
# markers

# whole modules that are slow (together about three quarters of the suite's time) or live
SLOW_MODULES = {"test_cluster_batch", "test_cluster_server", "test_install_wheel", "test_plugin_bake",
                "test_plugin_command", "test_plugin_transport", "test_ghx", "test_batch",
                "test_batch_report", "test_server_workers", "test_server_live", "test_server_fuzz",
                "test_server_security", "test_core_polygon_engine", "test_polygons_io",
                "test_ci_strict", "test_bench_mutants"}
LIVE_MODULES = {"test_cluster_batch", "test_cluster_server", "test_install_wheel", "test_server_live",
                "test_server_security", "test_plugin_transport", "test_plugin_command",
                "test_batch_report", "test_server_fuzz", "test_ci_strict", "test_bench_mutants"}

# single tests that took the longest in the rest (subprocesses, compiling, brute force)
SLOW_TESTS = {
    "test_startup::test_the_searches_compile_one_specialization_of_their_helpers",
    "test_startup::test_processes_warming_up_together_compile_once_and_later_ones_only_load",
    "test_startup::test_processes_warming_up_together_compile_the_packer_once",
    "test_core_engine::test_every_returned_result_keeps_the_normal_change_limit",
    "test_core_engine::test_same_answer_in_another_process",
    "test_core_engine::test_polygons_a_layout_that_cannot_be_planar_within_the_budget_is_diagnosed_with_numbers",
    "test_core_kernels::test_the_engine_without_compiled_kernels_is_certified_and_close",
    "test_fab_shelves::test_compiled_and_plain_python_give_the_same_layout",
    "test_cli::test_python_m_equiclass_subprocess",
    "test_cli::test_preview_png",
    "test_hops_grasshopper::test_a_grafted_list_of_meshes_keeps_one_branch_per_mesh",
    "test_server_hops::test_a_solve_over_budget_returns_the_best_so_far_with_a_warning",
    "test_server_rest::test_job_queue_is_bounded",
}


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes seconds to minutes; the fast subset is "
                                       "-m \"not slow\"")
    config.addinivalue_line("markers", "live: starts real servers, subprocesses or a cluster")


def pytest_collection_modifyitems(config, items):
    for item in items:
        mod = item.module.__name__.rsplit(".", 1)[-1] if item.module else ""
        name = getattr(item, "originalname", None) or item.name.split("[")[0]
        if mod in SLOW_MODULES or f"{mod}::{name}" in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
        if mod in LIVE_MODULES or "live_server" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.live)


# ---------------------------------------------------------------------------------------------
# what CI guarantees

STRICT = os.environ.get("EQUICLASS_CI_STRICT") == "1"
NO_PYTHON39 = os.environ.get("EQUICLASS_CI_NO_PYTHON39", "").strip()

GUARANTEED = [  # (what, pattern of the skip reason)
    ("the ../shared reference files", re.compile(r"\.\./shared|reference (files|meshes|Grasshopper)")),
    ("Chromium", re.compile(r"chromium", re.I)),
    ("CPython 3.9", re.compile(r"3\.9")),
    ("a test dependency", re.compile(r"could not import")),
]


def guaranteed_skip(reason: str):
    """What CI guarantees that this skip reason gives up, or None (a skip CI allows)."""
    for what, pattern in GUARANTEED:
        if pattern.search(reason):
            if what == "CPython 3.9" and NO_PYTHON39:
                return None
            return what
    return None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if not STRICT or not rep.skipped or getattr(rep, "wasxfail", None) is not None:
        return
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    what = guaranteed_skip(reason)
    if what is not None:
        rep.outcome = "failed"
        rep.longrepr = (f"EQUICLASS_CI_STRICT: CI guarantees that the tests needing {what} run, "
                        f"but this one skipped: {reason}")


# ---------------------------------------------------------------------------------------------
# processes


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Terminate ``proc``, kill it if it has not ended within ``timeout`` s; close its pipes."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
    for f in (proc.stdin, proc.stdout, proc.stderr):
        if f is not None:
            f.close()


@pytest.fixture(name="stop_process")
def stop_process_fixture():
    return stop_process


@pytest.fixture
def processes():
    """``processes(cmd, **popen_kw)`` starts a subprocess that is stopped after the test."""
    started = []

    def start(cmd, **kw):
        p = subprocess.Popen(cmd, **kw)
        started.append(p)
        return p
    yield start
    for p in reversed(started):
        stop_process(p)


def read_line_until(proc: subprocess.Popen, wanted, timeout: float = 30.0) -> str:
    """Read ``proc``'s text stdout until a line for which ``wanted(text so far)`` is true; raise
    with what came when the output ends or ``timeout`` s pass first (a reader thread: a pipe read
    has no deadline of its own)."""
    import queue
    import threading
    import time
    lines: "queue.Queue" = queue.Queue()

    def pump():
        for line in iter(proc.stdout.readline, ""):
            lines.put(line)
        lines.put(None)
    threading.Thread(target=pump, daemon=True).start()
    text = ""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        try:
            line = lines.get(timeout=max(left, 0.01)) if left > 0 else None
        except queue.Empty:
            line = None
        if line is None:
            raise AssertionError(f"no such output within {timeout} s (or the output ended):\n{text}")
        text += line
        if wanted(text):
            return text


# ---------------------------------------------------------------------------------------------
# a live server


@pytest.fixture
def live_server():
    """``live_server(app=None, **config)``: the app (by default ``create_app(config)``) served by
    waitress on 127.0.0.1, on the port the OS gave it; ``.url``, ``.app``; closed after the test."""
    from equiclass.app import create_app
    from hops_emulator import LiveServer
    servers = []

    def start(app=None, **config):
        s = LiveServer(app if app is not None else create_app(config))
        servers.append(s)
        return s
    yield start
    for s in servers:
        s.close()


# ---------------------------------------------------------------------------------------------
# example meshes that really move

#: a jittered curved grid of 128 different triangles; at 0.05 % the engine iterates (about 90
#: iterations to 5 classes, under a second) and every vertex inside moves
MOVING_TOLERANCE, MOVING_MAX_CLASSES = 0.05, 30
#: 36 planar-panel quads on a dome; at 0.1 % they need about 140 iterations to 5 classes
QUADS_TOLERANCE, QUADS_MAX_CLASSES = 0.1, 8


def moving_grid():
    from hops_emulator import grid_mesh
    return grid_mesh(8, seed=1)


def moving_quad_grid():
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(6, 6, "dome", angle=25, size=1000.0)
    return np.asarray(V, float), [list(map(int, f)) for f in F]


@pytest.fixture(scope="session")
def moving_mesh():
    return moving_grid()


@pytest.fixture(scope="session")
def moving_quads():
    return moving_quad_grid()


@pytest.fixture(scope="session")
def moving_reference(moving_mesh):
    """What ``equiclass.discretize`` returns for ``moving_mesh`` at MOVING_TOLERANCE / MAX_CLASSES."""
    import equiclass
    V, F = moving_mesh
    return equiclass.discretize(V, F, tolerance=MOVING_TOLERANCE, max_classes=MOVING_MAX_CLASSES)


@pytest.fixture(scope="session")
def moving_quads_reference(moving_quads):
    import equiclass
    V, F = moving_quads
    return equiclass.discretize(V, F, tolerance=QUADS_TOLERANCE, max_classes=QUADS_MAX_CLASSES,
                                polygons=True)
