"""A compile is never silent: the Python API says once, in one logging line, that it compiles on
first use; the CLI says what it compiles (the nesting's packer too) and how long it took, and
nothing with --quiet; a process that finds everything in the disk cache says nothing.  Each case
runs in a fresh process with an empty numba cache, so that something really compiles."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from equiclass.core import kernels

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not available")]

# the nesting's packer run directly, as fab.nest runs it: a compile of a few seconds
_PACK = (
    "import numpy as np\n"
    "from equiclass.fab import shelves\n"
    "W = np.array([1, 2, 3] * 6, np.int64)\n"
    "t = shelves.Tables(W, np.arange(0, 18, 3), np.full(6, 3), np.ones(3, np.int64),\n"
    "                   np.array([0.5]), np.array([3]))\n"
    "for cap in (10, 12):\n"
    "    assert shelves.shelf_pack(t, [0], cap, cap) is not None\n"
    "print('packed')\n")


def _run(args, cache, **kw):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env.pop("EQUICLASS_NO_COMPILE", None)
    p = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                       timeout=900, **kw)
    assert p.returncode == 0, p.stderr
    return p


def test_the_python_api_says_once_that_it_compiles_and_later_processes_say_nothing(tmp_path):
    first = _run(["-c", _PACK], tmp_path)
    assert "packed" in first.stdout
    lines = [ln for ln in first.stderr.splitlines() if ln.strip()]
    # several functions compile (the packer and its helpers): one line says so
    assert len(lines) == 1, first.stderr
    assert "compiling equiclass's kernels on first use" in lines[0]
    assert "disk cache" in lines[0]
    again = _run(["-c", _PACK], tmp_path)
    assert "packed" in again.stdout and again.stderr.strip() == ""


def test_the_api_notice_goes_where_the_program_points_it(tmp_path):
    code = ("import logging, sys\n"
            "from equiclass.core import kernels\n"
            "heard = []\n"
            "kernels.compile_notice = heard.append\n" + _PACK +
            "print('heard', len(heard), heard[0] if heard else '')\n")
    p = _run(["-c", code], tmp_path)
    assert "heard 1 compiling equiclass's kernels" in p.stdout
    assert p.stderr.strip() == ""


@pytest.fixture()
def result_file(tmp_path):
    import numpy as np

    import equiclass
    from equiclass.core.result import result_to_json
    xs = np.linspace(0.0, 3.0, 5)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X, Y, 0.2 * np.sin(X) * np.cos(Y)], -1).reshape(-1, 3)
    idx = np.arange(25).reshape(5, 5)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    r = equiclass.discretize(V, F, tolerance=1.0, max_classes=4)
    p = tmp_path / "r.json"
    p.write_text(json.dumps(result_to_json(r)))
    return p


def test_the_cli_says_what_it_compiles_and_nothing_when_quiet(tmp_path, result_file):
    cache = tmp_path / "cache"
    loud = _run(["-m", "equiclass", "nest", str(result_file), "-o", str(tmp_path / "a"),
                 "--sheet", "3x3", "--units", "m"], cache)
    err = loud.stderr
    assert "compiling the nesting's packer" in err and "packer compiled in" in err, err
    assert "on first use" not in err             # the CLI's own note, not the API's line
    assert (tmp_path / "a" / "nesting.json").is_file()
    quiet_cache = tmp_path / "cache2"
    quiet = _run(["-m", "equiclass", "nest", str(result_file), "-o", str(tmp_path / "b"),
                  "--sheet", "3x3", "--units", "m", "-q"], quiet_cache)
    assert quiet.stderr.strip() == "" and (tmp_path / "b" / "nesting.json").is_file()
    # the packer is in the cache now: the next run says nothing about compiling
    later = _run(["-m", "equiclass", "nest", str(result_file), "-o", str(tmp_path / "c"),
                  "--sheet", "3x3", "--units", "m"], cache)
    assert "compil" not in later.stderr
