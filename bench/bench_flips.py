"""Benchmark of edge flips (``flips``): every case with flips off and on, in one run (not a
timed test).

    python bench/bench_flips.py                 # the cases of bench_engine.py but the slow ones
    python bench/bench_flips.py xochimilco spot  # some cases
    python bench/bench_flips.py --picture docs/flips.svg   # the picture of docs/flips.md

The cases, their tolerances and the reference meshes are those of ``bench_engine.py`` (read from
../shared/reference/meshes when that folder exists; cases whose file is missing are skipped).
Each case runs in its own process, flips off first, then on.

Columns: faces, tolerance (% of diagonal), classes off / on, edges flipped (kept) and tried,
certified max gap (% diag, on), max deviation from the original surface (% diag, off / on),
max normal change against the input faces (degrees, off / on), seconds off / on and their
ratio, the ratio of the process's CPU seconds (less disturbed by other work on a shared
machine), converged (off / on), and whether every result is certified (the gaps recomputed here
from the returned vertices and faces match the result's).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_engine import CASES, SLOW, load  # noqa: E402


def run_case(name: str) -> dict:
    import equiclass
    from equiclass.core.congruence import outline_coords
    from equiclass.core.pipeline import certify
    source, tol, extra = CASES[name]
    mesh = load(source)
    if mesh is None:
        return {"case": name, "skipped": f"{source} not found"}
    V, F = mesh
    from equiclass.core import examples
    equiclass.discretize(*examples.paraboloid_dome(4), tolerance=1.0)   # kernels loaded: not timed
    out = {"case": name, "tolerance": tol}
    for tag, on in (("off", False), ("on", True)):
        opts = dict(tolerance=tol, time_limit=600.0, flips=on)
        opts.update(extra)
        t, c = time.perf_counter(), time.process_time()
        r = equiclass.discretize(V, F, **opts)
        secs, cpu = time.perf_counter() - t, time.process_time() - c
        s = r.stats
        rep = [c for c in r.classes if not c.custom]
        b = outline_coords(np.asarray([c.outline for c in rep], float))
        custom = np.array([r.classes[int(lab)].custom for lab in r.labels], bool)
        gaps = certify(np.asarray(r.vertices), np.asarray(r.faces), b, custom, s["oriented"])[2]
        out.update({"faces": s["faces"], f"classes_{tag}": s["classes"],
                    f"max_gap_{tag}": s["max_gap_percent"],
                    f"max_dev_{tag}": s["max_deviation_percent"],
                    f"normal_{tag}": s["max_normal_change_deg"], f"seconds_{tag}": secs, f"cpu_{tag}": cpu,
                    f"converged_{tag}": s["converged"],
                    f"certified_{tag}": bool(abs(float(gaps.max()) - s["max_gap"])
                                             <= 1e-9 * s["bbox_diagonal"]),
                    f"flips_{tag}": s.get("flips", 0), f"tried_{tag}": s.get("flips_tried", 0)})
    return out


def picture(path: Path) -> None:
    """docs/flips.md's picture: a lattice of one triangle shape drawn with some edges the other
    way (the designer's triangulation), before and after ``flips``, seen from above, faces
    coloured by class, the edges the flips added in red."""
    import equiclass
    sys.path.insert(0, str(HERE.parent / "tests"))
    from test_core_flips import designer_lattice
    V, F, _ = designer_lattice()
    runs = [("flips off", equiclass.discretize(V, F, tolerance=0.5)),
            ("flips on", equiclass.discretize(V, F, tolerance=0.5, flips=True))]
    colors = ["#8ecae6", "#ffb703", "#90be6d", "#f28482"]
    s, pad, w = 38.0, 14.0, V[:, 0].max() - V[:, 0].min()
    h = V[:, 1].max() - V[:, 1].min()
    W, H = 2 * (w * s + 2 * pad), h * s + 2 * pad + 26

    def xy(p, k):
        return (pad + k * (w * s + 2 * pad) + (p[0] - V[:, 0].min()) * s,
                26 + pad + (V[:, 1].max() - p[1]) * s)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.0f}" height="{H:.0f}" '
           f'font-family="sans-serif" font-size="13">']
    for k, (title, r) in enumerate(runs):
        X = np.asarray(r.vertices)
        for f, lab in zip(np.asarray(r.faces), r.labels):
            pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in (xy(X[i], k) for i in f))
            out.append(f'<polygon points="{pts}" fill="{colors[int(lab) % len(colors)]}" '
                       f'stroke="#333" stroke-width="0.6"/>')
        added = np.asarray(r.flipped if r.flipped is not None else [], int).reshape(-1, 2, 2)
        for _, (c, d) in added:
            (x1, y1), (x2, y2) = xy(X[c], k), xy(X[d], k)
            out.append(f'<line x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" '
                       f'stroke="#d00000" stroke-width="2.2"/>')
        flips = r.stats.get("flips")
        k_ = r.stats['classes']
        text = f"{title}: {k_} class{'es' if k_ != 1 else ''}" + (f", {flips} edges flipped (red)"
                                                           if flips else "")
        out.append(f'<text x="{pad + k * (w * s + 2 * pad):.0f}" y="18">{text}</text>')
    out.append("</svg>")
    path.write_text("\n".join(out) + "\n")
    print(f"wrote {path}")


def spawn(name: str) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", name],
                       capture_output=True, text=True, env=env)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return {"case": name, "error": (p.stderr or p.stdout)[-500:]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="*", help=f"cases (default all but {', '.join(SLOW)}): "
                                             f"{', '.join(CASES)}")
    ap.add_argument("--picture", metavar="SVG", help="draw the picture of docs/flips.md")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.picture:
        return picture(Path(args.picture))
    if args.child:
        print("RESULT " + json.dumps(run_case(args.child)))
        return
    print(f"# load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} cores")
    head = (f"{'case':<12} {'faces':>6} {'tol%':>6} {'cls off':>7} {'cls on':>6} {'flips':>5} "
            f"{'tried':>5} {'gap% on':>8} {'dev% off':>8} {'dev% on':>8} {'nrm off':>7} "
            f"{'nrm on':>6} {'s off':>7} {'s on':>7} {'ratio':>5} {'cpu':>5} {'conv':>7} {'certified':>9}")
    print(head)
    print("-" * len(head))
    for name in args.cases or [c for c in CASES if c not in SLOW]:
        r = spawn(name)
        if "skipped" in r or "error" in r:
            print(f"{name:<12} {r.get('skipped') or r.get('error')}", flush=True)
            continue
        conv = "/".join("yes" if r[f"converged_{t}"] else "NO" for t in ("off", "on"))
        cert = "yes" if r["certified_off"] and r["certified_on"] else "NO"
        print(f"{name:<12} {r['faces']:>6} {r['tolerance']:>6.3f} {r['classes_off']:>7} "
              f"{r['classes_on']:>6} {r['flips_on']:>5} {r['tried_on'] or r['flips_on']:>5} "
              f"{r['max_gap_on']:>8.4f} {r['max_dev_off']:>8.4f} {r['max_dev_on']:>8.4f} "
              f"{r['normal_off']:>7.2f} {r['normal_on']:>6.2f} {r['seconds_off']:>7.2f} "
              f"{r['seconds_on']:>7.2f} {r['seconds_on'] / r['seconds_off']:>5.2f} "
              f"{r['cpu_on'] / r['cpu_off']:>5.2f} {conv:>7} "
              f"{cert:>9}", flush=True)


if __name__ == "__main__":
    main()
