"""``equiclass serve``'s start: the polygon kernels compiled ahead, in a process of their own, when
numba's disk cache lacks them."""
import os
import subprocess
import sys

import pytest

from equiclass.cli import serve_cmd
from equiclass.core import backend


@pytest.fixture
def popen(monkeypatch):
    started = []

    class Fake:
        def __init__(self, cmd, **kw):
            started.append((cmd, kw))
    monkeypatch.setattr(subprocess, "Popen", Fake)
    monkeypatch.setenv("EQUICLASS_COMPILE_AHEAD", "1")
    return started


@pytest.mark.skipif(not backend.COMPILED, reason="no compiled kernels (numba missing)")
def test_a_cache_without_the_polygon_kernels_starts_their_compile(popen, monkeypatch):
    from equiclass.core import polykernels
    monkeypatch.setattr(polykernels, "on_disk", lambda: False)
    assert serve_cmd.compile_polygon_kernels() is not None
    (cmd, kw), = popen
    assert cmd[:2] == [sys.executable, "-c"] and "polykernels.warm_up()" in cmd[2]
    assert kw["stdin"] is subprocess.DEVNULL


@pytest.mark.skipif(not backend.COMPILED, reason="no compiled kernels (numba missing)")
def test_nothing_starts_when_the_cache_has_them_or_it_is_turned_off(popen, monkeypatch):
    from equiclass.core import polykernels
    monkeypatch.setattr(polykernels, "on_disk", lambda: True)
    assert serve_cmd.compile_polygon_kernels() is None
    monkeypatch.setattr(polykernels, "on_disk", lambda: False)
    monkeypatch.setenv("EQUICLASS_COMPILE_AHEAD", "0")
    assert serve_cmd.compile_polygon_kernels() is None
    assert popen == []


def test_the_compile_command_runs():
    """The child's program itself, with numba's JIT off (the kernels run as Python: the same
    calls, in a second rather than half a minute)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    p = subprocess.run([sys.executable, "-c", serve_cmd._COMPILE_POLYGONS], env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
