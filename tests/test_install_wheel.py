"""Installable as documented: a wheel built from the sources holds the Grasshopper definitions and
the example mesh, and once installed into a fresh virtual environment the installed package finds
them (what ``equiclass serve`` prints, what ``equiclass demo`` copies).

Skipped when no wheel can be built here (no network for the build requirements and no local
setuptools + wheel).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXPECTED = ("equiclass/data/equiclass_discretize.ghx", "equiclass/data/equiclass_discretize_list.ghx",
            "equiclass/data/equiclass_discretize_polylines.ghx", "equiclass/data/membrane.obj")


def _build_wheel(tmp: Path) -> Path:
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "server", src / "server",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc"))
    out = tmp / "dist"
    errors = []
    for extra in ([], ["--no-build-isolation"]):  # isolated needs the index; else local tools
        r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", *extra,
                            "-w", str(out), str(src)], capture_output=True, text=True, timeout=240)
        wheels = sorted(out.glob("equiclass-*.whl"))
        if r.returncode == 0 and wheels:
            return wheels[0]
        errors.append(r.stderr.strip().splitlines()[-1:] if r.stderr else r.returncode)
    pytest.skip(f"cannot build a wheel here: {errors}")


def test_a_built_wheel_installs_with_the_definitions_and_the_example(tmp_path):
    whl = _build_wheel(tmp_path)
    names = set(zipfile.ZipFile(whl).namelist())
    for f in EXPECTED:
        assert f in names, f"{f} missing from {whl.name}"
    assert any(n.endswith("entry_points.txt") for n in names)
    # the wheel's definitions are the ones in gh_definitions/ (what the docs describe)
    with zipfile.ZipFile(whl) as z:
        assert z.read(EXPECTED[0]) == (ROOT / "gh_definitions" / "equiclass_discretize.ghx").read_bytes()

    venv = tmp_path / "fresh"
    r = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True,
                       timeout=240)
    if r.returncode != 0:
        pytest.skip(f"cannot create a virtual environment here: {r.stderr.strip()[-200:]}")
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / ("python.exe" if os.name == "nt" else "python")
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(whl)],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    # the dependencies (numpy, rhino3dm, ...) come from this environment, after the fresh one
    fresh_site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                capture_output=True, text=True, check=True).stdout.strip()
    Path(fresh_site, "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    probe = ("import equiclass, os; from equiclass.cli.serve_cmd import definition_path; "
             "from equiclass.cli.demo_cmd import example_path; from equiclass.fab.dxf import TEMPLATE; "
             "print(equiclass.__file__); print(definition_path()); print(example_path()); print(TEMPLATE)")
    r = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, timeout=120,
                       cwd=str(tmp_path), env={k: v for k, v in os.environ.items()
                                               if k not in ("PYTHONPATH", "PYTHONHOME")})
    assert r.returncode == 0, r.stderr
    pkg, ghx, example, template = r.stdout.split()
    assert Path(pkg).resolve().is_relative_to(venv.resolve()), pkg
    for f in (ghx, example, template):
        assert Path(f).resolve().is_relative_to(venv.resolve()) and Path(f).is_file(), f
    assert (bindir / ("equiclass.exe" if os.name == "nt" else "equiclass")).exists()
