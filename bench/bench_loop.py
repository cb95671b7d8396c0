"""The designer's loop through Hops, phase by phase, beside the engine alone in the same process.

    python bench/bench_loop.py [--mesh NAME ...] [--compare OTHER_PYTHON] [--budget 60]

For each mesh, one ``POST /solve`` as Hops sends it (``modelunits`` Meters) for:

  cold    - a new mesh at tolerance T (0.05 % of the diagonal)
  step    - a Tolerance slider step to 0.9 T (the server warm-starts from the cold answer)
  again   - the same request again (answered from the result cache)

and, in the same process, the engine alone (``equiclass.discretize``): a cold solve at T and the
warm step to 0.9 T from it.  Columns:

  engine s  - the engine alone (cold, or the warm step; for "again" the warm step)
  hops s    - the round trip Hops waits for, over HTTP
  target s  - issue 18: cold <= 1.3 x engine + 0.5 s, step <= 1.3 x engine + 0.3 s
  decode / solve / encode - the server's Server-Timing (HTTP body and mesh decoding; the solve;
              building the outputs and serializing the answer)
  Mesh ... Report - each output's build and encoding (Server-Timing out.<name>; 0 when it came
              from the cache; absent for servers that do not report it)
  MB        - the answer's size
  sheets    - curves of the Sheets output (sheet borders and parts)
  gap ok    - the answer's MaxGap is within the tolerance

Meshes: BubbleShell, Manta, inspired_mesh, mountain (50k faces) from ``../shared/reference/meshes``
beside the repository, and two generated stand-ins: a wavy barrel roof (676 faces) and a 5-point
tensile star (1200 faces).  ``--compare PYTHON`` runs the same bench under another interpreter
(e.g. the venv of an older checkout) right after, and prints both tables and the ratios new/old.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REFERENCE = os.path.join(os.path.dirname(HERE), "..", "shared", "reference", "meshes")
OUTPUTS = ("Mesh", "Labels", "Outlines", "Counts", "Panels", "MaxGap", "Sheets", "Report")
ALL = ("roof", "star", "BubbleShell.ply", "Manta.ply", "inspired_mesh.obj", "mountain.obj")


def roof(nx: int = 26, ny: int = 13, span: float = 12.0, rise: float = 1.8):
    """A wavy barrel-vault roof of nx x ny cells, 2 nx ny triangles (676), in metres:
    ``bench_hops.roof`` (in mm there) at 1/1000 of its size."""
    sys.path.insert(0, HERE)
    from bench_hops import roof as roof_mm
    return roof_mm(nx, ny, span, rise)


def star(points: int = 5, rings: int = 10, segments: int = 60, r_mast: float = 0.6,
         r_tip: float = 9.0, r_valley: float = 5.5, mast: float = 4.0):
    """A tensile membrane on a 5-point star: a ring around a mast head, rings out to a star-shaped
    edge whose points are anchored low; 2 x rings x segments triangles (1200), in metres."""
    t = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    edge = r_valley + (r_tip - r_valley) * (0.5 + 0.5 * np.cos(points * t))
    s = np.linspace(0.0, 1.0, rings + 1)[:, None]
    R = r_mast + (edge[None, :] - r_mast) * s
    # the membrane sags from the mast head towards the anchors (a tent's anticlastic surface)
    Z = mast * (1.0 - s) ** 1.6 + 0.15 * s * (1 - s) * np.cos(points * t)[None, :]
    V = np.stack([R * np.cos(t), R * np.sin(t), Z], -1).reshape(-1, 3)
    idx = np.arange((rings + 1) * segments).reshape(rings + 1, segments)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                        np.stack([a, c, d], -1).reshape(-1, 3)]).astype(np.int64)
    return V, F


def load(name: str):
    if name == "roof":
        return roof()
    if name == "star":
        return star()
    from equiclass.io.meshfile import read_mesh
    V, F, _ = read_mesh(os.path.join(REFERENCE, name))
    return V, F


def diagonal(V) -> float:
    V = np.asarray(V, float)
    return float(np.linalg.norm(V.max(0) - V.min(0)))


def run(names, budget: float, tolerance: float, max_classes: int) -> list:
    """The rows of this interpreter's equiclass (runs in the child process)."""
    sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))
    import equiclass
    from bench_hops import server_timing, timing_transport
    from equiclass.app import create_app
    from hops_emulator import HopsEmulator, LiveServer, rhino_mesh
    app = create_app({"EQUICLASS_HOPS_TIME_BUDGET": budget, "MAX_CONTENT_LENGTH": 512 << 20,
                      "EQUICLASS_MAX_FACES": 1_000_000})
    srv = LiveServer(app)
    rows = []
    try:
        captured = {}
        send = timing_transport(captured, budget + 300)
        h = HopsEmulator(send, srv.url + "/discretize")
        h.connect()
        # load the compiled kernels in the server's solver and here before timing anything
        Vw, Fw = roof(6, 3)
        equiclass.discretize(Vw, Fw, tolerance=1.0, max_classes=4)
        body = h.build_request({"Mesh": rhino_mesh(Vw, Fw), "Tolerance": 1.0, "MaxClasses": 4},
                               modelunits="Meters")
        send("POST", h.solve_url(), json.dumps(body).encode(), {"Content-Type": "application/json"})
        for name in names:
            V, F = load(name)
            t = time.perf_counter()
            r0 = equiclass.discretize(V, F, tolerance=tolerance, max_classes=max_classes)
            eng_cold = time.perf_counter() - t
            t = time.perf_counter()
            equiclass.discretize(V, F, tolerance=0.9 * tolerance, max_classes=max_classes, initial=r0)
            eng_warm = time.perf_counter() - t
            mesh = rhino_mesh(V, F)
            diag = diagonal(V)
            for phase, tol, eng in (("cold", tolerance, eng_cold), ("step", 0.9 * tolerance, eng_warm),
                                    ("again", 0.9 * tolerance, eng_warm)):
                body = h.build_request({"Mesh": mesh, "Tolerance": tol, "MaxClasses": max_classes},
                                       modelunits="Meters")
                data = json.dumps(body, separators=(",", ":")).encode()
                t = time.perf_counter()
                status, _, raw = send("POST", h.solve_url(), data,
                                      {"Content-Type": "application/json; charset=utf-8"})
                rt = time.perf_counter() - t
                tm = server_timing(captured.get("timing", ""))
                ans = json.loads(raw)
                items = {v["ParamName"]: [it for b in v["InnerTree"].values() for it in b]
                         for v in ans.get("values", [])}
                gap = items.get("MaxGap") or []
                gap = float(gap[0]["data"]) if gap else float("nan")
                row = {"mesh": name, "faces": len(F), "phase": phase, "status": status,
                       "engine": eng, "hops": rt, "mb": len(raw) / 1e6,
                       "sheets": len(items.get("Sheets", [])),
                       "gap_ok": bool(gap <= tol / 100.0 * diag * (1 + 1e-9)),
                       "classes": len(items.get("Counts", []))}
                for k in ("decode", "solve", "encode"):
                    row[k] = tm.get(k, float("nan"))
                for o in OUTPUTS:
                    row[o] = tm.get(f"out.{o}", 0.0 if any(k.startswith("out.") for k in tm)
                                    else float("nan"))
                rows.append(row)
            print(f"  {name}: done", file=sys.stderr, flush=True)
    finally:
        srv.close()
    return rows


def target(row) -> float:
    return 1.3 * row["engine"] + (0.5 if row["phase"] == "cold" else 0.3)


def print_table(rows, title: str) -> None:
    print(title)
    head = (f"{'mesh':<18}{'faces':>6} {'phase':<6}{'classes':>7}{'engine s':>9}{'hops s':>8}"
            f"{'target s':>9}{'ok':>4}{'decode':>7}{'solve':>7}{'encode':>7}"
            + "".join(f"{o[:7]:>8}" for o in OUTPUTS) + f"{'MB':>6}{'sheets':>7}{'gap ok':>7}")
    print(head)
    for r in rows:
        ok = "yes" if r["hops"] <= target(r) else "NO"
        line = (f"{r['mesh'][:18]:<18}{r['faces']:>6} {r['phase']:<6}{r['classes']:>7}"
                f"{r['engine']:>9.2f}{r['hops']:>8.2f}{target(r):>9.2f}{ok:>4}"
                f"{r['decode']:>7.2f}{r['solve']:>7.2f}{r['encode']:>7.2f}"
                + "".join(f"{r[o]:>8.3f}" if not math.isnan(r[o]) else f"{'-':>8}" for o in OUTPUTS)
                + f"{r['mb']:>6.1f}{r['sheets']:>7d}{'yes' if r['gap_ok'] else 'NO':>7}")
        if r["status"] != 200:
            line += f"  status {r['status']}"
        print(line)


def child(python: str, args) -> list:
    cmd = [python, os.path.abspath(__file__), "--child", "--budget", str(args.budget),
           "--tolerance", str(args.tolerance), "--max-classes", str(args.max_classes),
           "--mesh", *args.mesh]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, env=env, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", nargs="+", default=[n for n in ALL if n in ("roof", "star") or
                                                 os.path.isfile(os.path.join(REFERENCE, n))],
                   help=f"meshes to run (default: {', '.join(ALL)}, those present)")
    p.add_argument("--budget", type=float, default=60.0, help="the server's Hops time budget, s")
    p.add_argument("--tolerance", type=float, default=0.05, help="T, %% of the diagonal")
    p.add_argument("--max-classes", type=int, default=200)
    p.add_argument("--compare", metavar="PYTHON", help="also run under this interpreter")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(run(a.mesh, a.budget, a.tolerance, a.max_classes)))
        return 0
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} cores")
    new = child(sys.executable, a)
    old = child(a.compare, a) if a.compare else None
    print_table(new, f"this equiclass ({sys.executable})")
    if old:
        print()
        print_table(old, f"compared with ({a.compare})")
        print()
        print(f"{'mesh':<18} {'phase':<6}{'hops new':>9}{'hops old':>9}{'new/old':>8}"
              f"{'encode new':>11}{'encode old':>11}")
        for r, o in zip(new, old):
            print(f"{r['mesh'][:18]:<18} {r['phase']:<6}{r['hops']:>9.2f}{o['hops']:>9.2f}"
                  f"{r['hops'] / o['hops']:>8.2f}{r['encode']:>11.2f}{o['encode']:>11.2f}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
