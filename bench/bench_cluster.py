"""Batch conversion on one worker process, on ``local:N`` (a Dask LocalCluster) and on a Dask
scheduler with N ``dask worker`` processes: wall time, speed-up, per-file overhead.

    python bench/bench_cluster.py [--files 12] [--cells 36] [--workers 2] [--tolerance 0.04]
                                  [--format 3dm] [--keep DIR]

Generates ``--files`` wavy, jittered grids of 2 x cells^2 triangles (2592 faces for 36 cells),
half of them as .3dm files and half as .obj, and converts the same folder three times (fresh
output folder each time, nothing skipped):

  sequential  - ``equiclass batch --workers 1`` (one local worker process)
  local:N     - ``--scheduler local:N``: a LocalCluster started by the batch itself
  scheduler   - ``--scheduler tcp://127.0.0.1:PORT``: ``dask scheduler`` and N ``dask worker
                --nthreads 1`` processes started beforehand (their start-up is not counted)

Columns:
  wall s      - the batch from start to the summary written (LocalCluster start-up included)
  speed-up    - sequential wall / this wall
  work s      - sum of the files' own seconds (read, engine, outputs, picture, on the worker)
  overhead/file - (wall x slots - work) / files: the time a worker slot does not spend on a
                file's own work (start-up, sending inputs and outputs, scheduling, the client's
                writes, the idle tail) per file
  MB in/out   - bytes read from the inputs / written as outputs, per file

On a 2-core machine with nothing else running, N = 2 should approach 2x.  The load average is
printed: other processes on the machine slow every row.
"""
from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def wavy(cells: int, shift: float, seed: int):
    """A wavy roof of 2 x cells^2 triangles with jittered vertices (so the panels differ)."""
    n = cells
    x, y = np.meshgrid(np.linspace(0, 10, n + 1), np.linspace(0, 10, n + 1), indexing="ij")
    z = 2.0 * np.sin(x / 10 * 3.0 + shift) * np.cos(y / 10 * 2.5 - shift)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    V[:, :2] += np.random.default_rng(seed).normal(0, 0.02 * 10 / n, (len(V), 2))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return V, F


def make_inputs(folder: Path, files: int, cells: int) -> None:
    import rhino3dm

    from equiclass.io import rhino as R
    from equiclass.io.meshfile import write_mesh
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(files):
        V, F = wavy(cells, 0.25 * i, seed=i)
        if i % 2 == 0:
            f = rhino3dm.File3dm()
            a = rhino3dm.ObjectAttributes()
            a.Name = f"roof{i:02d}"
            f.Objects.AddMesh(R.arrays_to_mesh(V, F), a)
            assert f.Write(str(folder / f"roof{i:02d}.3dm"), 8)
        else:
            write_mesh(folder / f"roof{i:02d}.obj", V, F)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_cluster(n: int, logs: Path):
    """``dask scheduler`` + n ``dask worker`` processes on 127.0.0.1; returns (address, procs)."""
    from distributed import Client
    exe = Path(sys.executable).parent / "dask"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    logs.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen(cmd + ["scheduler", "--host", "127.0.0.1", "--port", str(port),
                                     "--no-dashboard", "--no-show"], env=env,
                              stdout=open(logs / "scheduler.log", "wb"),
                              stderr=subprocess.STDOUT)]
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if time.monotonic() > deadline or procs[0].poll() is not None:
                stop(procs)
                raise RuntimeError("the dask scheduler did not start")
            time.sleep(0.1)
    for i in range(n):
        procs.append(subprocess.Popen(
            cmd + ["worker", address, "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard",
                   "--name", f"w{i}"], env=env, stdout=open(logs / f"worker{i}.log", "wb"),
            stderr=subprocess.STDOUT))
    with Client(address, timeout=60) as c:
        c.wait_for_workers(n, timeout=120)
    return address, procs


def stop(procs) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)


def run(label: str, inputs: Path, out: Path, opts: dict, slots: int, fmt: str, **kw) -> dict:
    from equiclass.batch import run_batch
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    rows = run_batch([str(inputs)], out, opts, progress=False, fmt=fmt, **kw)
    wall = time.perf_counter() - t0
    bad = [r for r in rows if r["status"] == "failed"]
    if bad:
        raise SystemExit(f"{label}: failed files: {[(r['file'], r['reason']) for r in bad]}")
    work = sum(float(r.get("seconds") or 0) for r in rows)
    n = len(rows)
    size_in = sum(p.stat().st_size for p in inputs.iterdir() if p.is_file())
    size_out = sum(p.stat().st_size for r in rows for o in r.get("outputs", [])
                   for p in [out / o] if p.exists())
    return {"label": label, "wall": wall, "work": work, "n": n, "slots": slots,
            "classes": sum(int(r.get("classes") or 0) for r in rows),
            "overhead": (wall * slots - work) / n, "in": size_in / n / 1e6,
            "out": size_out / n / 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=12)
    ap.add_argument("--cells", type=int, default=36, help="grid cells per side (2 x cells^2 faces)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tolerance", type=float, default=0.04)
    ap.add_argument("--max-classes", type=int, default=60)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--format", default="3dm", choices=["3dm", "obj"],
                    help="output format of the .obj inputs (.3dm inputs always give .3dm)")
    ap.add_argument("--keep", default=None, help="folder for the inputs and outputs (kept)")
    args = ap.parse_args(argv)
    try:
        import distributed  # noqa: F401
    except ImportError:
        print('needs Dask: pip install "equiclass[dask]"', file=sys.stderr)
        return 2
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-cluster-"))
    inputs = base / "in"
    shutil.rmtree(inputs, ignore_errors=True)
    make_inputs(inputs, args.files, args.cells)
    opts = {"tolerance": args.tolerance, "max_classes": args.max_classes,
            "time_limit": args.time_limit}
    n = args.workers
    faces = 2 * args.cells ** 2
    print(f"{args.files} files of {faces} faces ({(args.files + 1) // 2} .3dm, {args.files // 2} "
          f".obj), outputs .{args.format}; tolerance {args.tolerance}%, {n} workers; "
          f"load before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    results = [run("sequential (1 process)", inputs, base / "out-seq", opts, 1, args.format,
                   workers=1)]
    print(f"  {results[-1]['label']}: {results[-1]['wall']:.1f} s", flush=True)
    results.append(run(f"local:{n}", inputs, base / "out-local", opts, n, args.format,
                       scheduler=f"local:{n}"))
    print(f"  {results[-1]['label']}: {results[-1]['wall']:.1f} s", flush=True)
    address, procs = start_cluster(n, base / "dask-logs")
    try:
        results.append(run(f"scheduler + {n} workers", inputs, base / "out-sched", opts, n,
                           args.format, scheduler=address))
    finally:
        stop(procs)
    print(f"  {results[-1]['label']}: {results[-1]['wall']:.1f} s", flush=True)
    seq = results[0]["wall"]
    head = f"{'run':<24} {'wall s':>7} {'speed-up':>8} {'work s':>7} {'overhead/file s':>15} " \
           f"{'MB in/file':>10} {'MB out/file':>11} {'classes':>7}"
    print()
    print(head)
    print("-" * len(head))
    for r in results:
        print(f"{r['label']:<24} {r['wall']:7.1f} {seq / r['wall']:7.2f}x {r['work']:7.1f} "
              f"{r['overhead']:15.2f} {r['in']:10.2f} {r['out']:11.2f} {r['classes']:7d}")
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
