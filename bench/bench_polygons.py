"""Planar polygon panels: quad grids on a paraboloid dome, a saddle and a wavy roof (1600 quads
each), a hexagon-dominant mesh and a mixed triangle/quad mesh, all generated.

    python bench/bench_polygons.py                    # the table, tolerance 0.01 % of the diagonal
    python bench/bench_polygons.py --tolerance 0.02 --cases dome,hex
    python bench/bench_polygons.py --triangles        # also the same meshes split into triangles
                                                      # through the triangle engine (speed check)

Columns: faces by number of sides, tolerance (% of the diagonal), classes, classes of clustering
alone (no vertex moved; "-" when the input faces are further from planar than the tolerance, so
clustering alone cannot answer), max panel gap, max planarity defect, max deviation (all % of the
diagonal), max normal change (degrees), seconds, converged.  Targets: every case certified or says
it did not converge; deviation <= 3x tolerance; normal change <= 10 degrees; classes <= 0.5x
clustering alone on the smooth quad grids.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server"))

import numpy as np  # noqa: E402

from equiclass.core import polygon_examples as E  # noqa: E402
from equiclass import discretize  # noqa: E402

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
}


def _split(F):
    tris = []
    for f in F:
        tris += [[f[0], f[k], f[k + 1]] for k in range(1, len(f) - 1)]
    return np.asarray(tris, np.int64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tolerance", type=float, default=0.01, help="percent of the diagonal")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--time-limit", type=float, default=300.0)
    ap.add_argument("--triangles", action="store_true",
                    help="also run the triangle engine on the same meshes split into triangles")
    args = ap.parse_args(argv)
    head = ["case", "faces by n", "tol %", "classes", "clust. alone", "max gap %", "max planar %",
            "max dev %", "max dn deg", "seconds", "converged"]
    if args.triangles:
        head += ["tri faces", "tri classes", "tri s"]
    rows = []
    for name in args.cases.split(","):
        title, make = CASES[name]
        V, F = make()
        r = discretize(V, F, polygons=True, tolerance=args.tolerance, time_limit=args.time_limit)
        s = r.stats
        by_n = " ".join(f"{k}:{v}" for k, v in s["faces_by_sides"].items())
        base = s.get("baseline_classes")
        row = [name, by_n, f"{args.tolerance:g}", str(s["classes"]),
               "-" if base is None else str(base), f"{s['max_gap_percent']:.4f}",
               f"{s['max_planarity_percent']:.4f}", f"{s['max_deviation_percent']:.4f}",
               f"{s['max_normal_change_deg']:.2f}", f"{s['seconds']:.1f}",
               "yes" if s["converged"] else "NO"]
        if args.triangles:
            T = _split(F)
            t0 = time.perf_counter()
            rt = discretize(V, T, tolerance=args.tolerance, time_limit=args.time_limit)
            row += [str(len(T)), str(rt.stats["classes"]), f"{time.perf_counter() - t0:.1f}"]
        rows.append(row)
        print(f"{name}: {title}: {s['classes']} classes, converged {s['converged']}, "
              f"{s['seconds']:.1f} s; {'; '.join(r.warnings)}", file=sys.stderr, flush=True)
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
