"""Start-up: ``import equiclass`` and ``equiclass --help`` load none of the heavy libraries, the
package's public names load the engine on first use, and the engine compiles one specialization
of each kernel.  (How long start-up takes is measured in ``bench/bench_startup.py``, not here.)"""
import json
import os
import subprocess
import sys

import pytest

import equiclass

HEAVY = ("numpy", "scipy", "numba", "llvmlite", "igl", "rhino3dm", "flask", "werkzeug", "ezdxf",
         "matplotlib", "waitress", "rectpack", "qdldl", "distributed", "dask")


def _loaded_after(code: str) -> list:
    probe = (code + "\nimport sys, json\n"
             f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))\n")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_import_equiclass_loads_no_heavy_library():
    assert _loaded_after("import equiclass") == []


def test_help_loads_no_heavy_library():
    code = ("import contextlib, io\nfrom equiclass.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n"
            "    for c in ('discretize', 'demo', 'batch', 'serve', 'nest'):\n"
            "        try:\n            main([c, '--help'])\n        except SystemExit:\n"
            "            pass\n")
    assert _loaded_after(code) == []


def test_public_names_are_those_of_their_modules():
    from equiclass.core import mesh, options, pipeline, result
    assert equiclass.discretize is pipeline.discretize
    assert equiclass.Cancelled is pipeline.Cancelled
    assert equiclass.MeshError is mesh.MeshError and equiclass.validate_mesh is mesh.validate_mesh
    assert equiclass.OptionsError is options.OptionsError
    assert equiclass.OPTION_SPECS is options.OPTION_SPECS
    assert equiclass.result_to_json is result.result_to_json
    from equiclass import Result, parse_options  # noqa: F401  (from-imports resolve too)
    for name in equiclass.__all__:
        assert name in dir(equiclass) and getattr(equiclass, name) is not None


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'discretise'"):
        equiclass.discretise  # noqa: B018
    assert not hasattr(equiclass, "_not_there")


def test_the_searches_compile_one_specialization_of_their_helpers(tmp_path):
    """A literal argument (such as -1 for "no class") makes numba compile a helper once more for
    that literal: the searches share one compiled ``_nearest_one`` and one ``_d_one``.  Compiled
    into an empty cache, since kernels loaded from the disk cache do not compile their helpers."""
    code = (
        "import json, numpy as np\n"
        "from equiclass.core import kernels as K\n"
        "rng = np.random.default_rng(0)\n"
        "a = rng.normal(size=(5, 3)) + 1j * rng.normal(size=(5, 3))\n"
        "a -= a.mean(1, keepdims=True)\n"
        "b = a[:2].copy()\n"
        "s, order = K.class_keys(b)\n"
        "lab = K.nearest_k(a, b, s, order, np.full(5, -1, np.int64), False)[0]\n"
        "K.second_nearest_k(a, b, s, order, lab, False)\n"
        "K.smallest_gap_k(a, b, s, order, lab, True)\n"
        "print(json.dumps({n: len(d.signatures) for n, d in vars(K).items()\n"
        "                  if hasattr(d, 'signatures') and d.signatures}))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                       env=env)
    assert p.returncode == 0, p.stderr
    counts = json.loads(p.stdout.strip().splitlines()[-1])
    if not counts:
        pytest.skip("numba is not installed")
    assert {"nearest_k", "second_nearest_k", "_nearest_one", "_d_one", "_gap_one"} <= set(counts)
    assert {n: c for n, c in counts.items() if c != 1} == {}


def test_warm_up_covers_every_kernel_and_the_plan_deals_each_once():
    from equiclass.core import kernels as K
    if not K.AVAILABLE:
        pytest.skip("numba is not installed")
    entry = {n for n, d in vars(K).items() if n.endswith("_k") and hasattr(d, "signatures")}
    assert entry == set(K.KERNELS) == set(K._samples())
    for jobs in range(1, 9):
        plan = K._plan(jobs)
        assert 1 <= len(plan) <= jobs
        dealt = [n for names in plan for n in names]
        assert sorted(dealt) == sorted(K.KERNELS)


_COMPILE = (
    "import json, sys\n"
    "from equiclass.core import kernels as K\n"
    "notes = []\n"
    "before = K.on_disk()\n"
    "compiled = K.ensure_compiled(notes.append, jobs=2)\n"
    "print(json.dumps([before, compiled, notes, K.on_disk()]))\n")

_LOAD = (
    "import json\n"
    "from equiclass.core import kernels as K\n"
    "K.warm_up(lambda m: print('notified', m))\n"
    "print(json.dumps({n: [sum(getattr(K, n)._cache_hits.values()),\n"
    "                      sum(getattr(K, n)._cache_misses.values())] for n in K.KERNELS}))\n")


def _run_together(code: str, env: dict, timeout: float, n: int = 2) -> list:
    """``code`` in ``n`` processes started at once; the JSON of each one's last output line."""
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(n)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=timeout)
        assert p.returncode == 0, err
        outs.append(json.loads(out.strip().splitlines()[-1]))
    return outs


def test_processes_warming_up_together_compile_once_and_later_ones_only_load(tmp_path):
    """The first run on a machine: two processes (a server's solvers, a batch's pool) that find
    an empty cache compile the kernels once, one of them saying so; a later process loads every
    kernel from the disk cache and says nothing."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    outs = _run_together(_COMPILE, env, timeout=900)
    if outs[0][0] is None:
        pytest.skip("numba is not installed (or its cache cannot be read)")
    assert sorted(o[1] for o in outs) == [False, True]
    for before, compiled, notes, after in outs:
        assert after is True
        assert len(notes) == (2 if compiled else 0)
    notes = next(o[2] for o in outs if o[1])
    assert "compiling" in notes[0] and "compiled in" in notes[1]
    p = subprocess.run([sys.executable, "-c", _LOAD], env=env, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    assert "notified" not in p.stdout
    counts = json.loads(p.stdout.strip().splitlines()[-1])
    from equiclass.core import kernels as K
    assert set(counts) == set(K.KERNELS)
    assert all(h >= 1 and m == 0 for h, m in counts.values()), counts


_PACKER = (
    "import json\n"
    "from equiclass.core import kernels as K\n"
    "from equiclass.fab import shelves\n"
    "notes = []\n"
    "shelves.warm_up(notes.append)\n"
    "print(json.dumps([notes, K.cached(shelves.shelf_pack_core)]))\n")


def test_processes_warming_up_together_compile_the_packer_once(tmp_path):
    """A server's solver processes warm the nesting's packer up together: on a machine's first
    run one compiles it and says so, the other waits and loads it (each had compiled it, and
    each printed the first-compile notice)."""
    outs = _run_together(_PACKER, dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path)), timeout=600)
    if outs[0][1] is None:
        pytest.skip("numba is not installed (or its cache cannot be read)")
    assert all(cached is True for _, cached in outs)
    assert sorted(len(notes) for notes, _ in outs) == [0, 2], outs
