"""Benchmark of the discretization engine: prints a table (not a timed test).

    python bench/bench_engine.py                          # every case
    python bench/bench_engine.py dome tensile             # some cases
    python bench/bench_engine.py --compare OTHER_PYTHON   # an older engine beside this one
    python bench/bench_engine.py --scaling                # per-iteration time at 3k..500k faces

``--compare`` runs every case a second time with another interpreter, e.g. the venv of a
``git worktree`` of an older commit with that commit installed, so every speed-up is a ratio
measured side by side in one run.  Each case runs in its own process, so peak memory (max RSS)
is per case.  Reference meshes are read from ../shared/reference/meshes when that folder exists
(they are not part of the project); cases whose file is missing are skipped.

Columns: faces, tolerance (% of diagonal), classes (this engine, and the other one), classes of
clustering alone at the same tolerance (no vertex moved), certified max gap (% diag), max
deviation (% diag) and the deviation budget used (max deviation / deviation target), max change
of a face normal (degrees), outer iterations (this engine, and the other one) and iterations per
class, seconds (both engines and
their ratio), peak memory (MB), converged, the pass that produced the kept state (climb, restart,
loose, baseline, merge, ...), and the warm starts of a tolerance step (the same mesh re-solved from
this result at 0.8x, "-", and 1.2x, "+", the tolerance): seconds, ratio to a cold solve there, and
classes warm/cold.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "reference" / "meshes"

CASES = {
    # name: (source, tolerance %, extra options)
    "tensile": ("gen:tensile", 0.01, {}),
    "dome": ("gen:dome", 0.05, {}),
    "geodesic8": ("gen:geodesic8", 0.001, {}),
    "xochimilco": ("Xochimilco.ply", 0.05, {}),
    "bubbleshell": ("BubbleShell.ply", 0.05, {}),
    "taut": ("Taut.ply", 0.05, {}),
    "spot": ("spot_low_resolution.obj", 0.1, {}),
    "manta": ("Manta.ply", 0.05, {}),
    "inspired": ("inspired_mesh.obj", 0.05, {}),
    "bunny": ("bunny.off", 0.1, {}),
    "fertility": ("fertility.off", 0.1, {}),
    "mountain": ("mountain.obj", 0.1, {}),
    "grid100k": ("gen:grid:224", 0.002, {}),
    "grid500k": ("gen:grid:500", 0.002, {"time_limit": 3600}),
}
#: the tolerance steps of the warm-start columns (a slider step in Grasshopper): the same mesh
#: re-solved from the case's result at 0.8x and 1.2x its tolerance, beside a cold solve there
STEPS = (("-", 0.8), ("+", 1.2))
#: cases left out unless named (minutes each)
SLOW = ("grid500k",)


def load(source: str):
    from equiclass.core import examples as E
    if source == "gen:tensile":
        return E.tensile_grid(40)
    if source == "gen:dome":
        return E.paraboloid_dome(30)
    if source == "gen:geodesic8":
        return E.geodesic_sphere(8)
    if source.startswith("gen:grid"):
        n = int(source.split(":")[2])
        return E.wavy_sheet(n, size=10.0, amp=1.5)
    from equiclass.io.meshfile import read_mesh
    path = SHARED / source
    if not path.exists():
        return None
    V, F, _ = read_mesh(path)
    return V, F


def run_case(name: str, warm: bool, baseline: bool) -> dict:
    import equiclass
    from equiclass.core.mesh import validate_mesh
    source, tol, extra = CASES[name]
    mesh = load(source)
    if mesh is None:
        return {"case": name, "skipped": f"{source} not found"}
    V, F = mesh
    opts = dict(tolerance=tol, time_limit=600.0)
    opts.update(extra)
    import equiclass.core.pipeline  # noqa: F401  (the engine loaded before the clock starts)
    t = time.perf_counter()
    r = equiclass.discretize(V, F, **opts)
    secs = time.perf_counter() - t
    s = r.stats
    out = {"case": name, "faces": s["faces"], "tolerance": tol, "classes": s["classes"],
           "custom": s["custom_panels"], "max_gap": s["max_gap_percent"],
           "max_dev": s["max_deviation_percent"], "normal": s["max_normal_change_deg"],
           "iterations": s["iterations"], "seconds": secs, "converged": s["converged"],
           "dev_used": s["max_deviation"] / s.get("deviation_target", 2.0 * s["tolerance"]),
           "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
           "kept": s.get("kept", {}).get("pass", "-"), "warnings": r.warnings}
    if warm:
        try:
            for tag, f in STEPS:
                step = dict(opts, tolerance=f * tol)
                t = time.perf_counter()
                w = equiclass.discretize(V, F, initial=r, **step)
                out[f"warm{tag}_s"] = time.perf_counter() - t
                out[f"warm{tag}_classes"] = w.stats["classes"]
                out[f"warm{tag}_conv"] = w.stats["converged"]
                t = time.perf_counter()
                c = equiclass.discretize(V, F, **step)
                out[f"cold{tag}_s"] = time.perf_counter() - t
                out[f"cold{tag}_classes"] = c.stats["classes"]
        except TypeError:   # an engine without warm starts
            pass
    if baseline:
        try:
            from equiclass.core.iterate import clustering_only
        except ImportError:
            from equiclass.core.pipeline import clustering_only
        vm = validate_mesh(V, F)
        base = clustering_only(vm.vertices, vm.faces, s["tolerance"], max_classes=2000,
                               deadline=time.perf_counter() + 60)
        out["clustering_only"] = len(base[0]) if base is not None else None
    return out


def run_scaling(n: int) -> dict:
    """Per-iteration time of the outer loop (from the progress callback's clock), with merging
    off and a tolerance no run reaches, so every iteration is a full one."""
    import equiclass
    V, F = load(f"gen:grid:{n}")
    stamps = []
    t = time.perf_counter()
    r = equiclass.discretize(V, F, tolerance=1e-6, classes=20, max_classes=20, max_iterations=12,
                             merge=False, time_limit=3600,
                             progress=lambda p: stamps.append((p["iteration"], p["seconds"])))
    total = time.perf_counter() - t
    it = [s for i, s in stamps if i >= 1]
    per = float(np.median(np.diff(it))) if len(it) > 2 else float("nan")
    return {"case": f"scaling {len(F)}", "faces": len(F), "iterations": r.stats["iterations"],
            "seconds": total, "per_iteration": per,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def child(args):
    if args.child_scaling:
        out = run_scaling(int(args.child_scaling))
    else:
        out = run_case(args.child, warm=not args.no_warm, baseline=not args.no_baseline)
    print("RESULT " + json.dumps(out))


def spawn(python: str, extra: list) -> dict:
    cmd = [python, str(Path(__file__).resolve())] + extra
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return {"case": " ".join(extra), "error": (p.stderr or p.stdout)[-500:]}


def fmt(x, spec, none="-"):
    return none if x is None else format(x, spec)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="*", help=f"cases (default all but {', '.join(SLOW)}): "
                                             f"{', '.join(CASES)}")
    ap.add_argument("--compare", metavar="PYTHON",
                    help="also run every case with this interpreter (an older engine's venv)")
    ap.add_argument("--scaling", action="store_true", help="per-iteration time, 3k to 500k faces")
    ap.add_argument("--no-warm", action="store_true", help="skip the warm-start columns")
    ap.add_argument("--no-baseline", action="store_true", help="skip clustering alone")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--child-scaling", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child or args.child_scaling:
        return child(args)
    print(f"# load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} cores")
    if args.scaling:
        print(f"{'faces':>7} {'iters':>5} {'s/iter':>8} {'per face us':>12} {'total s':>8} {'peak MB':>8}")
        for n in (39, 78, 159, 224, 500):  # 2 n^2 faces: 3042 .. 500000
            r = spawn(sys.executable, ["--child-scaling", str(n)])
            if "error" in r:
                print(r)
                continue
            print(f"{r['faces']:>7} {r['iterations']:>5} {r['per_iteration']:>8.3f} "
                  f"{1e6 * r['per_iteration'] / r['faces']:>12.2f} {r['seconds']:>8.1f} "
                  f"{r['peak_mb']:>8.0f}", flush=True)
        return
    names = args.cases or [c for c in CASES if c not in SLOW]
    head = (f"{'case':<12} {'faces':>6} {'tol%':>6} {'classes':>7} {'before':>6} {'clust.only':>10} "
            f"{'max gap%':>8} {'max dev%':>8} {'budget':>6} {'normal':>6} {'iters':>5} {'before':>6} "
            f"{'it/cls':>6} "
            f"{'sec':>7} {'before':>7} {'speedup':>7} {'MB':>5} {'conv':>4} {'kept':<11}"
            + "".join(f" {'warm' + t + ' s':>7} {'w/cold':>6} {'cls w/c':>7}" for t, _ in STEPS))
    print(head)
    print("-" * len(head))
    flags = (["--no-warm"] if args.no_warm else []) + (["--no-baseline"] if args.no_baseline else [])
    for name in names:
        r = spawn(sys.executable, ["--child", name] + flags)
        if "skipped" in r or "error" in r:
            print(f"{name:<12} {r.get('skipped') or r.get('error')}", flush=True)
            continue
        o = {}
        if args.compare:
            o = spawn(args.compare, ["--child", name, "--no-warm", "--no-baseline"])
            if "error" in o:
                print(f"  (before: {o['error'][-200:]})")
                o = {}
        co = r.get("clustering_only", "?")
        co = ">2000" if co is None else str(co)
        ratio = o["seconds"] / r["seconds"] if o.get("seconds") else None
        steps = ""
        for t, _ in STEPS:
            warm, cold = r.get(f"warm{t}_s"), r.get(f"cold{t}_s")
            wr = warm / cold if warm is not None and cold else None
            wc = (f"{r[f'warm{t}_classes']}/{r[f'cold{t}_classes']}" if warm is not None else "-")
            steps += f" {fmt(warm, '7.2f'):>7} {fmt(wr, '6.2f'):>6} {wc:>7}"
        print(f"{name:<12} {r['faces']:>6} {r['tolerance']:>6.3f} {r['classes']:>7} "
              f"{fmt(o.get('classes'), 'd'):>6} {co:>10} {r['max_gap']:>8.4f} "
              f"{r['max_dev']:>8.4f} {r['dev_used']:>6.2f} {r['normal']:>6.2f} "
              f"{r['iterations']:>5} {fmt(o.get('iterations'), 'd'):>6} "
              f"{r['iterations'] / max(1, r['classes']):>6.1f} "
              f"{r['seconds']:>7.2f} {fmt(o.get('seconds'), '7.2f'):>7} {fmt(ratio, '6.1f'):>6}x "
              f"{r['peak_mb']:>5.0f} {'yes' if r['converged'] else 'NO':>4} "
              f"{r.get('kept', '-'):<11}{steps}", flush=True)
        if not r["converged"]:
            for w in r["warnings"][-2:]:
                print(f"    {w[:160]}")


if __name__ == "__main__":
    main()
