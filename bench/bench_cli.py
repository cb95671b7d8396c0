"""``equiclass discretize`` and ``equiclass batch`` as a designer runs them: whole processes, each
output on its own, beside the engine's own solve time.

    python bench/bench_cli.py [--mesh FILE] [--runs 2] [--compare OTHER_PYTHON] [--batch 12]

Rows (each a fresh ``python -m equiclass`` process, the best of --runs):

  --json          discretize MESH --tolerance 0.05 --json r.json
  -o .obj         ... -o out.obj
  -o .3dm         ... -o out.3dm (layers per class, outlines, labels, nested sheets)
  --cutlist       ... --json r.json --cutlist cut/ (cut list, labels, DXF and SVG sheets)
  batch of N      equiclass batch IN/ -o OUT/ --workers 1 on N .3dm files (wavy roofs of 676
                  faces, each its own shape), per file ("solve s": the summary's seconds)

Columns: seconds (the best run), the ratio of the best runs to the best --json run, the median
of the ratios to the --json run of the same round ("paired": steadier on a noisy machine; issue
18: .3dm and --cutlist <= 1.3x), the engine's own solve seconds as the run reports it ("seconds" of the result JSON or the batch
summary), the file's size.  ``--compare PYTHON`` runs every row under another interpreter too
(e.g. the venv of an older checkout), alternating new and old, and prints the ratios new/old.
The mesh defaults to BubbleShell from ``../shared/reference/meshes`` beside the repository
(a generated roof when that folder is absent).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REFERENCE = os.path.join(os.path.dirname(HERE), "..", "shared", "reference", "meshes")


def roof(nx=26, ny=13, span=12.0, rise=1.8, wave=0.15):
    xs = np.linspace(0.0, span, nx + 1)
    ys = np.linspace(0.0, span / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = rise * np.sin(np.pi * Y / ys[-1]) * (1.0 + wave * np.cos(2 * np.pi * X / span))
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def write_obj(path, V, F):
    with open(path, "w") as f:
        f.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F.tolist())


def make_batch(folder, n, python):
    """n .3dm files of wavy roofs (each its own wave), written by ``python``'s rhino3dm."""
    os.makedirs(folder, exist_ok=True)
    for i in range(n):
        V, F = roof(wave=0.10 + 0.01 * i)
        obj = os.path.join(folder, f"roof{i:02d}.obj")
        write_obj(obj, V, F)
    code = ("import sys, glob, os, rhino3dm\n"
            "from equiclass.io.meshfile import read_mesh\n"
            "from equiclass.io.rhino import arrays_to_mesh\n"
            "for p in sorted(glob.glob(os.path.join(sys.argv[1], '*.obj'))):\n"
            "    V, F, _ = read_mesh(p)\n"
            "    f = rhino3dm.File3dm(); f.Settings.ModelUnitSystem = rhino3dm.UnitSystem.Meters\n"
            "    a = rhino3dm.ObjectAttributes(); a.Name = os.path.basename(p)[:-4]\n"
            "    f.Objects.AddMesh(arrays_to_mesh(V, F), a)\n"
            "    f.Write(p[:-4] + '.3dm', 8); os.remove(p)\n")
    subprocess.run([python, "-c", code, folder], check=True)


def timed(cmd, env) -> float:
    t = time.perf_counter()
    p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    dt = time.perf_counter() - t
    if p.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return dt


def size(path) -> int:
    if os.path.isdir(path):
        return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)
    return os.path.getsize(path) if os.path.exists(path) else 0


def rows_for(python, mesh, work, batch_dir, n_batch, tolerance):
    """{row name: (command, output path, solve-seconds reader)}"""
    base = [python, "-m", "equiclass", "discretize", mesh, "--tolerance", str(tolerance), "-q"]
    j = os.path.join(work, "r.json")
    rows = {
        "--json": (base + ["--json", j], j),
        "-o .obj": (base + ["-o", os.path.join(work, "out.obj")], os.path.join(work, "out.obj")),
        "-o .3dm": (base + ["-o", os.path.join(work, "out.3dm")], os.path.join(work, "out.3dm")),
        "--cutlist": (base + ["--json", j, "--cutlist", os.path.join(work, "cut")],
                      os.path.join(work, "cut")),
    }
    if n_batch:
        out = os.path.join(work, "batch_out")
        rows[f"batch of {n_batch}"] = ([python, "-m", "equiclass", "batch", batch_dir, "-o", out,
                                        "--workers", "1", "--force", "--quiet",
                                        "--tolerance", str(tolerance)], out)
    return rows


def solve_seconds(name, out) -> float:
    try:
        if name.startswith("batch"):
            with open(os.path.join(out, "summary.json")) as f:
                s = json.load(f)
            files = s.get("files", s) if isinstance(s, dict) else s
            return float(sum(float(x.get("seconds") or 0.0) for x in files))
        with open(out if out.endswith(".json") else os.path.join(os.path.dirname(out), "r.json")) as f:
            return float(json.load(f)["stats"]["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = os.path.join(REFERENCE, "BubbleShell.ply")
    p.add_argument("--mesh", default=default if os.path.isfile(default) else None)
    p.add_argument("--tolerance", type=float, default=0.05)
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--batch", type=int, default=12, help="files in the batch row (0: none)")
    p.add_argument("--compare", metavar="PYTHON", help="also time another interpreter's equiclass")
    a = p.parse_args(argv)
    pythons = [sys.executable] + ([a.compare] if a.compare else [])
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    work_root = tempfile.mkdtemp(prefix="bench_cli_")
    try:
        mesh = a.mesh
        if mesh is None:
            mesh = os.path.join(work_root, "roof.obj")
            write_obj(mesh, *roof())
        batch_dir = os.path.join(work_root, "batch_in")
        if a.batch:
            make_batch(batch_dir, a.batch, sys.executable)
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
              f"{os.path.basename(mesh)}, best of {a.runs}")
        # warm the kernels' disk cache of each interpreter once, untimed
        for py in pythons:
            w = os.path.join(work_root, "warm")
            os.makedirs(w, exist_ok=True)
            small = os.path.join(w, "small.obj")
            write_obj(small, *roof(6, 3))
            timed([py, "-m", "equiclass", "discretize", small, "--tolerance", "1", "-q",
                   "--json", os.path.join(w, "s.json")], env)
        results = {py: {} for py in pythons}
        times = {py: {} for py in pythons}      # every run's seconds, in order: paired ratios
        for _ in range(a.runs):
            for name in rows_for(sys.executable, mesh, work_root, batch_dir, a.batch, a.tolerance):
                for k, py in enumerate(pythons):     # new and old alternate
                    work = os.path.join(work_root, f"w{k}")
                    os.makedirs(work, exist_ok=True)
                    cmd, out = rows_for(py, mesh, work, batch_dir, a.batch, a.tolerance)[name]
                    if os.path.isdir(out):
                        shutil.rmtree(out)
                    if os.path.exists(os.path.join(work, "r.json")):
                        os.remove(os.path.join(work, "r.json"))   # rows without --json: no solve s
                    dt = timed(cmd, env)
                    times[py].setdefault(name, []).append(dt)
                    prev = results[py].get(name)
                    if prev is None or dt < prev[0]:
                        results[py][name] = (dt, solve_seconds(name, out), size(out))
        for py in pythons:
            r = results[py]
            ref = r["--json"][0]
            print(f"\n{py}")
            print(f"{'run':<14}{'seconds':>9}{'x --json':>9}{'paired':>8}{'solve s':>9}{'MB':>8}")
            for name, (dt, solve, sz) in r.items():
                per = f"  ({dt / a.batch:.2f} s a file, solve {solve / a.batch:.2f} s a file)" \
                    if name.startswith("batch") else ""
                # the median of this row's ratio to the --json run of the same round (the rows
                # of a round run one after the other: the machine's drift cancels)
                paired = statistics.median(t / j for t, j in zip(times[py][name], times[py]["--json"]))
                print(f"{name:<14}{dt:>9.2f}{dt / ref:>9.2f}{paired:>8.2f}{solve:>9.2f}"
                      f"{sz / 1e6:>8.2f}{per}")
        if a.compare:
            new, old = results[pythons[0]], results[pythons[1]]
            print(f"\n{'run':<14}{'new s':>8}{'old s':>8}{'new/old':>8}{'new MB':>8}{'old MB':>8}")
            for name in new:
                print(f"{name:<14}{new[name][0]:>8.2f}{old[name][0]:>8.2f}"
                      f"{new[name][0] / old[name][0]:>8.2f}{new[name][2] / 1e6:>8.2f}"
                      f"{old[name][2] / 1e6:>8.2f}")
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
