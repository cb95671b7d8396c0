"""Planar polygon panels: quad grids on a paraboloid dome, a saddle and a wavy roof (1600 quads
each), a hexagon-dominant mesh and a mixed triangle/quad mesh, all generated.

    python bench/bench_polygons.py                    # the table, tolerance 0.01 % of the diagonal
    python bench/bench_polygons.py --tolerance 0.02 --cases dome,hex
    python bench/bench_polygons.py --triangles        # also the same meshes split into triangles
                                                      # through the triangle engine (speed check)
    python bench/bench_polygons.py --compare OTHER_PYTHON   # an older engine beside this one
    python bench/bench_polygons.py --warm             # warm tolerance steps, 0.8x and 1.2x

Each case runs in its own process; ``--compare`` runs its polygon solve again with another
interpreter (the equiclass installed there, e.g. the venv of a worktree of an older commit), so
every speed-up is a ratio measured side by side in one run.

Columns: faces by number of sides, tolerance (% of the diagonal), classes, classes of clustering
alone (no vertex moved; "-" when the input faces are further from planar than the tolerance, so
clustering alone cannot answer), max panel gap, max planarity defect, max deviation (all % of the
diagonal), max normal change (degrees), iterations, seconds, converged; with the flags: the other
engine's classes, iterations, seconds and the time ratio; the split mesh's faces, classes,
seconds and the polygon/triangle time ratio; the warm steps' seconds, ratio to a cold solve and
classes warm/cold (``--repeat`` pairs of a cold solve and the warm step after it, default 3: the
median seconds and the median of the pairs' ratios).  Targets: every case certified or says
it did not converge; deviation <= 3x tolerance; normal change <= 10 degrees; classes <= 0.5x
clustering alone on the smooth quad grids.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

if "--installed" not in sys.argv:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server"))

import numpy as np  # noqa: E402

from equiclass.core import polygon_examples as E  # noqa: E402

CASES = {
    # the quad grids are turned 25 degrees in plan: on an elliptic or hyperbolic paraboloid an
    # axis-aligned grid is a translational net (exactly planar quads); a turned one is not
    "dome": ("paraboloid dome, 40x40 quads (grid turned 25 deg)",
             lambda: E.quad_grid(40, 40, "dome", angle=25)),
    "saddle": ("saddle, 40x40 quads (grid turned 25 deg)",
               lambda: E.quad_grid(40, 40, "saddle", angle=25)),
    "wavy": ("wavy roof, 40x40 quads (grid turned 25 deg)",
             lambda: E.quad_grid(40, 40, "wavy", angle=25)),
    # the same roof with an axis-aligned grid: its quads are further from planar than 0.01 %,
    # and no planar quad mesh is near (the grid does not follow conjugate directions)
    "wavy-axis": ("wavy roof, 40x40 quads (axis-aligned grid)",
                  lambda: E.quad_grid(40, 40, "wavy")),
    "hex": ("hexagons on a saddle, 20 rings", lambda: E.hex_mesh(20, "saddle")),
    "mixed": ("mixed tri/quad on the wavy roof, 36x36", lambda: E.mixed_grid(36, 36, "wavy", angle=20)),
    # 110 quads 0.05-0.089 % of the diagonal from planar: run with --tolerance 0.05 --cases
    # freeform (converged within the deviation budget, or the diagnosis in seconds)
    "freeform": ("freeform dome with a bump, 30x30 quads (not on curvature lines)",
                 lambda: E.quad_grid(30, 30, "freeform")),
}
#: left out unless named
EXTRA = ("freeform",)


def _split(F):
    tris = []
    for f in F:
        tris += [[f[0], f[k], f[k + 1]] for k in range(1, len(f) - 1)]
    return np.asarray(tris, np.int64)


def run_case(name: str, tol: float, time_limit: float, triangles: bool, warm: bool,
             repeat: int = 3) -> dict:
    """One case in this process: the polygon solve, the same mesh split into triangles, and the
    warm tolerance steps (0.8x, 1.2x) beside a cold solve there (``repeat`` pairs of a cold solve
    and the warm step after it; the medians of their seconds and of the pairs' ratios)."""
    import equiclass.core.pipeline  # noqa: F401  (the engine loaded before the clock starts)
    from equiclass import discretize
    from equiclass.core import backend, kernels
    # both face models' compiled kernels loaded from the disk cache before the clock starts (else
    # the first solve of the process, the polygon one, pays the loading of both: 0.2-0.3 s)
    kernels.warm_up()
    if backend.COMPILED:
        from equiclass.core import polykernels
        polykernels.warm_up()
    V, F = CASES[name][1]()
    t0 = time.perf_counter()
    r = discretize(V, F, polygons=True, tolerance=tol, time_limit=time_limit)
    s = r.stats
    out = {"case": name, "faces_by_sides": s["faces_by_sides"], "classes": s["classes"],
           "baseline": s.get("baseline_classes"), "max_gap": s["max_gap_percent"],
           "planar": s["max_planarity_percent"], "dev": s["max_deviation_percent"],
           "normal": s["max_normal_change_deg"], "iterations": s["iterations"],
           "seconds": time.perf_counter() - t0, "converged": s["converged"],
           "warnings": r.warnings}
    if triangles:
        T = _split(F)
        t0 = time.perf_counter()
        rt = discretize(V, T, tolerance=tol, time_limit=time_limit)
        out.update(tri_faces=len(T), tri_classes=rt.stats["classes"],
                   tri_seconds=time.perf_counter() - t0)
    if warm:
        # as a designer meets them: a cold solve is of a mesh not seen before (nothing kept from
        # the solves before it), a warm step follows a solve of the same mesh (its kept set-up)
        from equiclass.core import mesh, solve
        for tag, f in (("-", 0.8), ("+", 1.2)):
            cold_s, warm_s = [], []
            for _ in range(max(1, repeat)):
                for m in (mesh, solve):
                    getattr(m, "forget", lambda: None)()
                t0 = time.perf_counter()
                c = discretize(V, F, polygons=True, tolerance=f * tol, time_limit=time_limit)
                cold_s.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                w = discretize(V, F, polygons=True, tolerance=f * tol, time_limit=time_limit,
                               initial=r)
                warm_s.append(time.perf_counter() - t0)
            out[f"cold{tag}_s"] = float(np.median(cold_s))
            out[f"warm{tag}_s"] = float(np.median(warm_s))
            out[f"warm{tag}_ratio"] = float(np.median(np.divide(warm_s, cold_s)))
            out[f"cold{tag}_classes"] = c.stats["classes"]
            out[f"warm{tag}_classes"] = w.stats["classes"]
    return out


def spawn(python: str, args: list, own_path: bool) -> dict:
    """Run one case in a fresh process of ``python``; ``own_path`` puts this checkout's package
    first (else the interpreter's installed equiclass is used, e.g. an older commit's venv)."""
    cmd = [python, str(Path(__file__).resolve())] + args + ([] if own_path else ["--installed"])
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        return {"error": p.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tolerance", type=float, default=0.01, help="percent of the diagonal")
    ap.add_argument("--cases", default=",".join(c for c in CASES if c not in EXTRA))
    ap.add_argument("--time-limit", type=float, default=300.0)
    ap.add_argument("--triangles", action="store_true",
                    help="also run the triangle engine on the same meshes split into triangles")
    ap.add_argument("--warm", action="store_true",
                    help="also the warm tolerance steps (0.8x, 1.2x) beside cold solves there")
    ap.add_argument("--repeat", type=int, default=3,
                    help="pairs of a cold solve and a warm step per step (medians; default 3)")
    ap.add_argument("--compare", metavar="PYTHON",
                    help="run every polygon solve again with another interpreter (its installed "
                         "equiclass, e.g. an older commit's venv) and print the time ratio")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--installed", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(run_case(args.child, args.tolerance, args.time_limit, args.triangles,
                                  args.warm, args.repeat)))
        return 0
    head = ["case", "faces by n", "tol %", "classes", "clust. alone", "max gap %", "max planar %",
            "max dev %", "max dn deg", "iters", "seconds", "converged"]
    if args.compare:
        head += ["other classes", "other iters", "other s", "ratio"]
    if args.triangles:
        head += ["tri faces", "tri classes", "tri s", "poly/tri"]
    if args.warm:
        head += ["warm- s", "/cold-", "cls w/c-", "warm+ s", "/cold+", "cls w/c+"]
    rows = []
    common = ["--tolerance", str(args.tolerance), "--time-limit", str(args.time_limit)]
    for name in args.cases.split(","):
        o = spawn(sys.executable, ["--child", name] + common + (["--triangles"] if args.triangles
                  else []) + (["--warm", "--repeat", str(args.repeat)] if args.warm else []),
                  own_path=True)
        if "error" in o:
            print(f"{name}: {o['error']}", file=sys.stderr)
            continue
        by_n = " ".join(f"{k}:{v}" for k, v in o["faces_by_sides"].items())
        row = [name, by_n, f"{args.tolerance:g}", str(o["classes"]),
               "-" if o["baseline"] is None else str(o["baseline"]), f"{o['max_gap']:.4f}",
               f"{o['planar']:.4f}", f"{o['dev']:.4f}", f"{o['normal']:.2f}", str(o["iterations"]),
               f"{o['seconds']:.1f}", "yes" if o["converged"] else "NO"]
        if args.compare:
            c = spawn(args.compare, ["--child", name] + common, own_path=False)
            row += ["?"] * 4 if "error" in c else [
                str(c["classes"]), str(c["iterations"]), f"{c['seconds']:.1f}",
                f"{o['seconds'] / max(c['seconds'], 1e-9):.2f}"]
        if args.triangles:
            row += [str(o["tri_faces"]), str(o["tri_classes"]), f"{o['tri_seconds']:.1f}",
                    f"{o['seconds'] / max(o['tri_seconds'], 1e-9):.2f}"]
        if args.warm:
            for tag in "-+":
                row += [f"{o[f'warm{tag}_s']:.2f}", f"{o[f'warm{tag}_ratio']:.2f}",
                        f"{o[f'warm{tag}_classes']}/{o[f'cold{tag}_classes']}"]
        rows.append(row)
        print(f"{name}: {CASES[name][0]}: {o['classes']} classes, converged {o['converged']}, "
              f"{o['seconds']:.1f} s; {'; '.join(o['warnings'])}", file=sys.stderr, flush=True)
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    fmt = "  ".join("{:>%d}" % x for x in w)
    print(fmt.format(*head))
    print(fmt.format(*("-" * x for x in w)))
    for r in rows:
        print(fmt.format(*r))
    print(f"load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
