"""Strip nesting: seconds and sheet yield of this version against an older one, on real panel sets,
with a true-shape nester (sparrow, through spyrrow) beside it on the same parts.

    python bench/bench_nesting.py                               # this version, every case
    python bench/bench_nesting.py --compare OTHER_PYTHON        # and an older one side by side
    python bench/bench_nesting.py --cases bubble,gen3k --spyrrow 30   # sparrow with 30 s a case

Cases: the results of ``equiclass.discretize`` at tolerance 0.05 % on BubbleShell, Manta, Xochimilco,
inspired_mesh and (when present) the 50k-face mountain.obj of ``../shared/reference/meshes`` beside
the repository, solved once and kept in the cache folder (``--cache``, default a folder in the
system's temporary directory), and generated sets of 3k parts (30 classes) and 50k parts (60
classes) with some mirrored.  Every case is nested on 3.21 x 6 sheets (the default jumbo glass
sheet in metres, the meshes' units) with kerf 3 mm and margin 20 mm, one-sided (mirrored parts are
other parts), ``method="best"``.

``--compare OTHER_PYTHON`` runs the same nesting with another interpreter (the equiclass installed
there, e.g. the venv of a checkout of an older commit) in a subprocess, alternately with this one,
case by case: the ratio is measured in one run.  Seconds are one call after a first call in the
same process (which loads the compiled packer from numba's disk cache), the best of ``--repeat``.

sparrow (``pip install spyrrow``: wheels for Linux, macOS and Windows; not a dependency of
equiclass) packs the same parts, free rotation, mirrored ones as mirror images, ``kerf`` apart, into
one strip as deep as the sheets' usable width for ``--spyrrow`` seconds (0: skip), on cases of at
most ``--spyrrow-max-parts`` parts.  Its strip is cut into sheets as long as the usable length, so
its "sheets" are the strip length over that length, rounded up (parts across a sheet end are not
counted against it: a lower bound on the sheets it needs).  Every cut of the strip nesting is a
straight line edge to edge (a strip of n parts takes n + 1 cuts across it and one along it); a
true-shape layout is cut part by part along each outline (3 edges a triangle).

Columns: parts, classes, this version's sheets, yield (part area over the area of the sheets used)
and seconds; the other version's sheets, yield, seconds and the time ratio; sparrow's sheets,
yield and seconds; straight cuts (strip nesting) against contour edges (sparrow).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "server"))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402

MESHES = ROOT.parent / "shared" / "reference" / "meshes"
REAL = {"bubble": "BubbleShell.ply", "manta": "Manta.ply", "xochimilco": "Xochimilco.ply",
        "inspired": "inspired_mesh.obj", "mountain": "mountain.obj"}
GENERATED = {"gen3k": (3000, 30, 0), "gen50k": (50000, 60, 1)}
SHEET, KERF, MARGIN = (3.21, 6.0), 0.003, 0.02

# the nesting as both versions run it: the result from JSON, one call to warm up, then the best of
# ``repeat`` timed calls; prints sheets, yield, seconds, strips, parts
NEST = r"""
import json, sys, time
from equiclass.core.result import result_from_json
from equiclass.fab import nest
r = result_from_json(json.load(open(sys.argv[1])))
kw = json.loads(sys.argv[2])
repeat = int(sys.argv[3])
lay = nest(r, **kw)
best = float("inf")
for _ in range(repeat):
    t = time.perf_counter()
    lay = nest(r, **kw)
    best = min(best, time.perf_counter() - t)
print(json.dumps({"sheets": lay.n_sheets, "yield": lay.yield_, "seconds": best, "strips": len(lay.strips),
                  "parts": len(lay.parts), "cuts": sum(s.count + 2 for s in lay.strips)}))
"""


def generated(n: int, k: int, seed: int):
    """``n`` parts of ``k`` random triangles (sides 0.7-1.7 m, not slivers), some mirrored."""
    from fab_support import congruent_result
    rng = np.random.default_rng(seed)
    sides = []
    while len(sides) < k:
        e = 1.2 * rng.uniform(0.6, 1.4, 3)
        a, b, c = sorted(e)
        if a + b > 1.15 * c:
            sides.append(tuple(float(x) for x in e))
    w = rng.uniform(0.2, 1.0, k)
    counts = np.maximum(1, np.round(n * w / w.sum())).astype(int)
    counts[0] += n - counts.sum()
    mirrored = [int(rng.integers(0, c + 1)) for c in counts]
    return congruent_result(sides, [int(c) for c in counts], mirrored, seed=seed)


def case_result(name: str, cache: Path):
    """(path of the result JSON, result) of a case, solving a real mesh once into the cache."""
    import equiclass
    from equiclass.core.result import result_from_json, result_to_json
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"{name}.json"
    if path.exists():
        return path, result_from_json(json.loads(path.read_text()))
    if name in GENERATED:
        r = generated(*GENERATED[name])
    else:
        from equiclass.io.meshfile import read_mesh
        V, F, _ = read_mesh(str(MESHES / REAL[name]))
        print(f"  solving {REAL[name]} ({len(F)} faces) once for the cache ...", file=sys.stderr, flush=True)
        r = equiclass.discretize(V, F, tolerance=0.05)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result_to_json(r)))
    tmp.replace(path)
    return path, r


def run_nest(python: str, path: Path, repeat: int, timeout: float):
    kw = {"sheet": list(SHEET), "kerf": KERF, "margin": MARGIN}
    try:
        out = subprocess.run([python, "-c", NEST, str(path), json.dumps(kw), str(repeat)], capture_output=True,
                             text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        raise RuntimeError(f"{python} failed on {path.name}:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def sparrow(r, seconds: float):
    """(sheets, yield, seconds) of sparrow's strip on the parts of ``r``, or None without spyrrow."""
    try:
        import spyrrow
    except ImportError:
        return None
    from equiclass.fab.labels import LabelTable
    table = LabelTable.of(r)
    items, area = [], 0.0
    for c in range(len(r.classes)):
        o = np.asarray(r.classes[c].outline, float).reshape(3, 2)
        if (o[1, 0] - o[0, 0]) * (o[2, 1] - o[0, 1]) - (o[2, 0] - o[0, 0]) * (o[1, 1] - o[0, 1]) < 0:
            o = o[::-1]
        for mirrored in (False, True):
            n = int(((table.classes == c) & (table.mirrored == mirrored)).sum())
            if not n:
                continue
            shape = o * [1.0, -1.0] if mirrored else o
            if mirrored:
                shape = shape[::-1]                      # counter-clockwise again
            items.append(spyrrow.Item(f"c{c}{'m' if mirrored else ''}", [tuple(p) for p in shape.tolist()],
                                      demand=n, allowed_orientations=None))
            area += n * 0.5 * abs(np.cross(np.r_[o[1] - o[0], 0], np.r_[o[2] - o[0], 0])[2])
    usable_w, usable_l = min(SHEET) - 2 * MARGIN, max(SHEET) - 2 * MARGIN
    inst = spyrrow.StripPackingInstance("equiclass", usable_w, items)
    cfg = spyrrow.StripPackingConfig(total_computation_time=int(seconds), num_workers=1, seed=0,
                                     min_items_separation=KERF or None)
    t = time.perf_counter()
    sol = inst.solve(cfg)
    dt = time.perf_counter() - t
    sheets = math.ceil(sol.width / usable_l)
    return sheets, area / (sheets * SHEET[0] * SHEET[1]), dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(list(REAL) + list(GENERATED)))
    ap.add_argument("--compare", metavar="OTHER_PYTHON", help="an older equiclass's interpreter")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "equiclass-bench-nesting"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--old-timeout", type=float, default=900.0, help="seconds before the other version is given up")
    ap.add_argument("--spyrrow", type=float, default=20.0, help="seconds for sparrow a case (0: skip)")
    ap.add_argument("--spyrrow-max-parts", type=int, default=5000)
    a = ap.parse_args(argv)
    cache = Path(a.cache)
    head = (f"{'case':>10} {'parts':>6} {'cls':>4} | {'sheets':>6} {'yield':>6} {'s':>7}"
            + (f" | {'old sh':>6} {'yield':>6} {'s':>7} {'ratio':>6}" if a.compare else "")
            + f" | {'sparrow':>7} {'yield':>6} {'s':>5} | {'straight cuts':>13} {'contour edges':>13}")
    print(head)
    print("-" * len(head))
    for name in a.cases.split(","):
        if name in REAL and not (MESHES / REAL[name]).exists():
            print(f"{name:>10} (no {REAL[name]} here)")
            continue
        path, r = case_result(name, cache)
        new = run_nest(sys.executable, path, a.repeat, a.old_timeout)
        old = run_nest(a.compare, path, 1, a.old_timeout) if a.compare else None
        sp = None
        if a.spyrrow > 0 and new["parts"] <= a.spyrrow_max_parts:
            sp = sparrow(r, a.spyrrow)
        row = f"{name:>10} {new['parts']:>6} {len(r.classes):>4} | {new['sheets']:>6} {100 * new['yield']:>5.1f}% {new['seconds']:>7.3f}"
        if a.compare:
            if old is None:
                row += f" | {'-':>6} {'-':>6} {'>' + format(a.old_timeout, 'g'):>7} {'-':>6}"
            else:
                row += (f" | {old['sheets']:>6} {100 * old['yield']:>5.1f}% {old['seconds']:>7.2f} "
                        f"{old['seconds'] / new['seconds']:>5.0f}x")
        row += (f" | {sp[0]:>7} {100 * sp[1]:>5.1f}% {sp[2]:>5.0f}" if sp else f" | {'-':>7} {'-':>6} {'-':>5}")
        row += f" | {new['cuts']:>13} {3 * new['parts']:>13}"
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
