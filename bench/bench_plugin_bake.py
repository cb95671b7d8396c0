"""Benchmark of the Python side of the Rhino command's bake: prints a table (not a timed test).

    python bench/bench_plugin_bake.py                 # 5k, 20k, 50k faces x 20, 200 classes
    python bench/bench_plugin_bake.py --python PATH   # under another interpreter (e.g. a CPython 3.9)

The class meshes are built by deleting, from a copy of the optimized mesh, the faces of the other
classes.  The command computes those faces in Python (``faces_to_drop``) and hands them to
RhinoCommon in one ``DeleteFaces`` call per class; the previous version made one .NET call per face
(``List.Add``), classes x faces calls on Rhino's UI thread.  RhinoCommon cannot run here, so the table
shows the Python work and the number of .NET calls each way, not Rhino's own time.

Columns: faces, classes, seconds for ``faces_to_drop`` over all classes, faces dropped in total,
.NET calls for the drops (one per class now; one per dropped face before).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PLUGIN = HERE.parent / "plugin"

CASE = r'''
import json, random, sys, time
sys.path.insert(0, sys.argv[1])
import equiclass_transport as t
out = []
for n, k in json.loads(sys.argv[2]):
    rnd = random.Random(n * 1000 + k)
    labels = [rnd.randrange(k) for _ in range(n)]
    t0 = time.perf_counter()
    dropped = sum(len(t.faces_to_drop(labels, i)) for i in range(k))
    out.append([n, k, time.perf_counter() - t0, dropped])
print(json.dumps({"python": "%d.%d.%d" % sys.version_info[:3], "rows": out}))
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--python", default=sys.executable, help="interpreter to run the plugin code under")
    args = ap.parse_args(argv)
    cases = [[n, k] for n in (5000, 20000, 50000) for k in (20, 200)]
    p = subprocess.run([args.python, "-c", CASE, str(PLUGIN), json.dumps(cases)], capture_output=True,
                       text=True, check=True)
    res = json.loads(p.stdout)
    print(f"Python {res['python']}, load average {os.getloadavg()}")
    print(f"{'faces':>7} {'classes':>7} {'faces_to_drop s':>15} {'dropped':>10} {'.NET calls now':>14} "
          f"{'.NET calls before':>17}")
    for n, k, seconds, dropped in res["rows"]:
        print(f"{n:>7} {k:>7} {seconds:>15.3f} {dropped:>10} {k:>14} {dropped:>17}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
