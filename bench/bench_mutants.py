"""Plant wrong answers in equiclass and count the test files that notice.

    python bench/bench_mutants.py                       # every mutant, its test files
    python bench/bench_mutants.py engine_moves_nothing  # one mutant
    python bench/bench_mutants.py --baseline            # first check the files pass unmutated
    python bench/bench_mutants.py --list

Each mutant is installed in every Python process of a subprocess ``pytest`` run (the test process,
the server's spawned solver processes, Dask workers) by a ``sitecustomize`` module this script
writes into a temporary folder on PYTHONPATH, which calls :func:`install` with the mutant named by
``EQUICLASS_MUTANT``.  Each test file runs on its own (``-x``: it stops at its first failure); a
file that fails has *killed* the mutant.  A mutant survives when none of its files fails.

Before its files run, each mutant is checked to be planted: on a small example, what its consumers
read (the result's field, the Mesh item of a Hops answer, the REST JSON's vertices, the nesting
layout, the DXF sheet, the cut list) differs from the unmutated answer.  A mutant whose function has moved from under it is reported NOT PLANTED,
not as survived.

The mutants are the wrong answers the layers around the engine must not pass on:

- ``engine_moves_nothing``: the engine returns the input vertices with its labels, classes, gaps and
  "converged";
- ``hops_mesh_is_input``: the Hops/ComputeFetch Mesh output is the input mesh;
- ``rest_vertices_are_input``: the REST and jobs result JSON has the input vertices;
- ``polygon_panels_are_faces``: every polygon panel is its own face (not its class's shape);
- ``gaps_halved``: the certificate reports half the real gaps (per face and max/mean);
- ``labels_shifted``: each face is labelled with the next class (counts kept consistent);
- ``nested_parts_stacked``: the nesting puts every part of a sheet on top of its first part (the
  sheets, parts and yield it reports unchanged);
- ``dxf_parts_grown``: the DXF sheets draw every part 1 % larger about its centre (the layout, the
  SVG and the cut list unchanged);
- ``cutlist_edges_grown``: the cut list gives every edge 1 % longer (outlines and areas unchanged);
- ``mark_at_corner_b``: the DXF and SVG sheets put each part's "A" mark by its corner B (the part
  would be installed turned);
- ``labels_on_wrong_parts``: the nesting's label dots (the ``.3dm`` nesting layer, the Rhino
  bake) each sit on the next part of their sheet, whose label is another.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SERVER = ["tests/test_server_hops.py", "tests/test_server_live.py", "tests/test_server_rest.py"]
POLY = ["tests/test_polygons_io.py", "tests/test_core_polygon_engine.py"]
#: the .3dm writer and batch conversion in worker processes; the Rhino plugin's transport and
#: command against a real server; the server's worker processes and a Dask cluster
FILES = ["tests/test_io_3dm.py", "tests/test_batch.py"]
PLUGIN = ["tests/test_plugin_transport.py", "tests/test_plugin_command.py"]
SOLVERS = ["tests/test_server_workers.py", "tests/test_cluster_server.py"]
MUTANTS = {
    "engine_moves_nothing": SERVER + ["tests/test_polygons_io.py", "tests/test_core_pipeline.py",
                                      "tests/test_core_polygon_engine.py", "tests/test_flips_io.py"]
    + FILES + PLUGIN + SOLVERS,
    "hops_mesh_is_input": ["tests/test_server_hops.py", "tests/test_server_live.py",
                           "tests/test_polygons_io.py", "tests/test_flips_io.py",
                           "tests/test_cluster_server.py"] + PLUGIN,
    "rest_vertices_are_input": ["tests/test_server_rest.py", "tests/test_polygons_io.py"],
    "polygon_panels_are_faces": POLY,
    "gaps_halved": SERVER + ["tests/test_core_pipeline.py", "tests/test_core_polygon_engine.py",
                             "tests/test_polygons_io.py", "tests/test_flips_io.py"]
    + FILES + PLUGIN + SOLVERS,
    "labels_shifted": SERVER + ["tests/test_polygons_io.py", "tests/test_core_pipeline.py"]
    + FILES + PLUGIN + SOLVERS,
    "nested_parts_stacked": ["tests/test_fab_nesting.py", "tests/test_fab_output.py",
                             "tests/test_io_3dm_nesting.py", "tests/test_server_hops.py",
                             "tests/test_polygons_io.py"],
    "dxf_parts_grown": ["tests/test_fab_dxf_text.py", "tests/test_fab_output.py",
                        "tests/test_polygons_io.py"],
    "cutlist_edges_grown": ["tests/test_fab_labels_cutlist.py", "tests/test_fab_output.py",
                            "tests/test_polygons_io.py"],
    "mark_at_corner_b": ["tests/test_fab_dxf_text.py", "tests/test_fab_output.py",
                         "tests/test_polygons_io.py"],
    "labels_on_wrong_parts": ["tests/test_io_3dm_nesting.py", "tests/test_plugin_command.py"],
}

SITECUSTOMIZE = """\
import os
if os.environ.get("EQUICLASS_MUTANT"):
    import bench_mutants
    bench_mutants.install(os.environ["EQUICLASS_MUTANT"])
"""


# ---------------------------------------------------------------------------------------------
# the mutants (module-level functions: a solver process unpickles them by name)

_REAL = {}


def _input_vertices(r):
    return np.array(r.original_vertices if r.original_vertices is not None else r.vertices, float)


def _mutate_result(r, name):
    if name == "engine_moves_nothing":
        return dataclasses.replace(r, vertices=_input_vertices(r))
    if name == "polygon_panels_are_faces" and r.sides is not None:
        P = np.array(r.panels, float)
        X = np.asarray(r.vertices, float)
        for i, (f, s) in enumerate(zip(np.asarray(r.faces), r.sides)):
            P[i, :s] = X[f[:s]]
        return dataclasses.replace(r, panels=P)
    if name == "gaps_halved":
        stats = dict(r.stats)
        for k in ("max_gap", "mean_gap"):
            if stats.get(k) is not None:
                stats[k] = 0.5 * stats[k]
        return dataclasses.replace(r, gaps=0.5 * np.asarray(r.gaps, float), stats=stats)
    if name == "labels_shifted" and len(r.classes) >= 2:
        k = len(r.classes)
        labels = (np.asarray(r.labels) + 1) % k
        counts = np.bincount(labels, minlength=k)
        classes = [dataclasses.replace(c, count=int(n)) for c, n in zip(r.classes, counts)]
        return dataclasses.replace(r, labels=labels, classes=classes)
    return r


def mutant_discretize(*args, **kwargs):
    return _mutate_result(_REAL["discretize"](*args, **kwargs), os.environ["EQUICLASS_MUTANT"])


def mutant_sent(r, *args, **kwargs):
    """What the server sends to a solver process to build the outputs from, with the input
    vertices as the result's vertices: the Mesh output is then the input mesh (the sent copy has
    no original vertices of its own, so this is where the input is still known)."""
    s = _REAL["_sent"](r, *args, **kwargs)
    s.vertices = _input_vertices(r)
    return s


def _stacked(layout):
    """Every part of each sheet moved onto the sheet's first part (in place: the outlines of a
    triangle layout are views of its ``outlines`` array)."""
    for sh in layout.sheets:
        idx = list(sh.parts)
        if len(idx) < 2:
            continue
        c0 = np.nanmean(np.asarray(layout.parts[idx[0]].outline, float), axis=0)
        for i in idx[1:]:
            o = layout.parts[i].outline
            o -= np.nanmean(np.asarray(o, float), axis=0) - c0
    return layout


def mutant_nest_strips(*args, **kwargs):
    return _stacked(_REAL["nest_strips"](*args, **kwargs))


def mutant_nest_polygons(*args, **kwargs):
    return _stacked(_REAL["nest_polygons"](*args, **kwargs))


def mutant_sheet_dxf_text(layout, index):
    grown = copy.deepcopy(layout)
    for i in grown.sheets[index].parts:
        o = grown.parts[i].outline
        c = np.nanmean(np.asarray(o, float), axis=0)
        o[...] = c + 1.01 * (np.asarray(o, float) - c)
    return _REAL["sheet_dxf_text"](grown, index)


def mutant_cut_list(*args, **kwargs):
    rows = _REAL["cut_list"](*args, **kwargs)
    return [dict(r, edge_lengths=[1.01 * e for e in r["edge_lengths"]]) for r in rows]


def mutant_text_spots(parts):
    """The label spots with each "A" mark placed from corner B toward the label's centre."""
    out = []
    for p, (h, cx, cy, mh, mx, my) in zip(parts, _REAL["text_spots"](parts)):
        o = np.asarray(p.outline, float)
        depth = float(np.linalg.norm([mx, my] - o[0]) / max(np.linalg.norm([cx, cy] - o[0]), 1e-300))
        b = o[1] + depth * (np.array([cx, cy]) - o[1])
        out.append((h, cx, cy, mh, float(b[0]), float(b[1])))
    return out


def mutant_nesting_labels(*args, **kwargs):
    """The label dots of each sheet's parts moved one part on (each text at the next part's spot;
    the sheet names stay)."""
    out = list(_REAL["nesting_labels"](*args, **kwargs))
    layout = args[0] if args else kwargs["layout"]
    names = {s.name for s in layout.sheets}
    i = 0
    while i < len(out):
        j = i + 1
        while j < len(out) and out[j][0] not in names:
            j += 1
        run = out[i + 1:j]            # this sheet's part labels, after its name
        if len(run) > 1:
            out[i + 1:j] = [(t, p) for (t, _), (_, p) in zip(run, run[1:] + run[:1])]
        i = j
    return out


def mutant_result_to_json(r):
    d = dict(_REAL["result_to_json"](r))
    d["vertices"] = _input_vertices(r).tolist()
    return d


def _load_all() -> None:
    """Import every module of the package (those whose optional dependencies are missing aside)."""
    import importlib
    import pkgutil

    import equiclass
    for info in pkgutil.walk_packages(equiclass.__path__, "equiclass."):
        if info.name.endswith("__main__"):
            continue
        try:
            importlib.import_module(info.name)
        except Exception:
            pass


def _replace_everywhere(module_name: str, attr: str, fake, within: str = "equiclass") -> None:
    """Replace ``module.attr`` by ``fake`` there and in every equiclass module (under ``within``)
    that imported it by name, wherever the code has moved it to."""
    import importlib
    real = getattr(importlib.import_module(module_name), attr)
    _REAL[attr] = real
    _load_all()
    for name, m in list(sys.modules.items()):
        if (name == within or name.startswith(within + ".")) and m.__dict__.get(attr) is real:
            setattr(m, attr, fake)


def _restore_real() -> None:
    """Undo :func:`install` in this process (the planted check's unmutated answer)."""
    for name, m in list(sys.modules.items()):
        if name == "equiclass" or name.startswith("equiclass."):
            for attr, real in _REAL.items():
                fake = m.__dict__.get(attr)
                if fake is not None and getattr(fake, "__module__", "") == __name__:
                    setattr(m, attr, real)


def install(name: str) -> None:
    """Plant mutant ``name`` in this process."""
    if name not in MUTANTS:
        raise SystemExit(f"unknown mutant {name!r}")
    if name in ("engine_moves_nothing", "polygon_panels_are_faces", "gaps_halved",
                "labels_shifted"):      # the one entry point, both face models
        _replace_everywhere("equiclass.core.pipeline", "discretize", mutant_discretize)
    elif name == "hops_mesh_is_input":
        _replace_everywhere("equiclass.app.runner", "_sent", mutant_sent)
    elif name == "nested_parts_stacked":        # both face models' nesting
        _replace_everywhere("equiclass.fab.nesting", "nest_strips", mutant_nest_strips)
        _replace_everywhere("equiclass.fab.polygons", "nest_polygons", mutant_nest_polygons)
    elif name == "dxf_parts_grown":
        _replace_everywhere("equiclass.fab.dxf", "sheet_dxf_text", mutant_sheet_dxf_text)
    elif name == "cutlist_edges_grown":
        _replace_everywhere("equiclass.fab.cutlist", "cut_list", mutant_cut_list)
    elif name == "mark_at_corner_b":
        _replace_everywhere("equiclass.fab.labels", "text_spots", mutant_text_spots)
    elif name == "labels_on_wrong_parts":
        _replace_everywhere("equiclass.fab.nesting", "nesting_labels", mutant_nesting_labels)
    elif name == "rest_vertices_are_input":     # the server's JSON only (not the CLI's)
        _replace_everywhere("equiclass.core.result", "result_to_json", mutant_result_to_json,
                            within="equiclass.app")


def planted() -> str:
    """In a process with ``EQUICLASS_MUTANT`` installed: "" when the mutant changes what its
    consumers read on a small example (a mutant whose function has moved away from under it would
    survive every test without having been planted), else why not."""
    import equiclass.core.pipeline as pipeline
    from equiclass.core import examples, polygon_examples
    name = os.environ["EQUICLASS_MUTANT"]
    polygons = name == "polygon_panels_are_faces"
    V, F = polygon_examples.quad_grid(6, 6, "saddle") if polygons else examples.paraboloid_dome(6)
    opts = dict(tolerance=0.5, polygons=polygons)
    real = _REAL["discretize"](V, F, **opts) if "discretize" in _REAL else pipeline.discretize(V, F, **opts)
    if name in ("engine_moves_nothing", "polygon_panels_are_faces", "gaps_halved", "labels_shifted"):
        fake = pipeline.discretize(V, F, **opts)
        field = {"engine_moves_nothing": "vertices", "polygon_panels_are_faces": "panels",
                 "gaps_halved": "gaps", "labels_shifted": "labels"}[name]
        got, want = np.asarray(getattr(fake, field)), np.asarray(getattr(real, field))
    elif name == "nested_parts_stacked":    # the layout a writer reads
        from equiclass.fab import nest
        lay = nest(real, sheet=(400.0, 400.0), units="mm")
        sh = max(lay.sheets, key=lambda s: len(s.parts))
        c = [np.nanmean(np.asarray(lay.parts[i].outline, float), axis=0) for i in sh.parts]
        return "" if len(c) > 1 and np.allclose(c, c[0]) else f"{name}: the parts are not stacked"
    elif name == "labels_on_wrong_parts":   # the dots the .3dm nesting layer gets
        from equiclass.fab import nest, nesting_labels
        lay = nest(real, sheet=(400.0, 400.0), units="mm")
        got = [(t, np.asarray(p).tolist()) for t, p in nesting_labels(lay)]
        want = [(t, np.asarray(p).tolist()) for t, p in _REAL["nesting_labels"](lay)]
    elif name in ("dxf_parts_grown", "cutlist_edges_grown", "mark_at_corner_b"):   # the files a fabricator gets
        from equiclass.fab.output import fabrication_files
        key = "cutlist.csv" if name == "cutlist_edges_grown" else "sheets/sheet_001.dxf"
        got = fabrication_files(real, sheet=(400.0, 400.0))[0][key]
        _restore_real()
        want = fabrication_files(real, sheet=(400.0, 400.0))[0][key]
    elif name == "hops_mesh_is_input":      # through a Hops solve, as the tests ask it
        sys.path.insert(0, str(ROOT / "tests"))
        from answer_checks import mesh_arrays
        from equiclass.app import create_app
        from hops_emulator import HopsEmulator, flask_transport, rhino_mesh
        app = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 300.0})
        try:
            h = HopsEmulator(flask_transport(app.test_client()), "http://127.0.0.1:8750/discretize")
            h.connect()
            answer = h.solve({"Mesh": rhino_mesh(V, F), "Tolerance": opts["tolerance"]})
            got, want = mesh_arrays(answer.single("Mesh"))[0], np.asarray(real.vertices)
        finally:
            app.extensions["equiclass"].shutdown()
        if np.allclose(V, want):
            return "the example's vertices do not move"
        return "" if np.allclose(got, V) else f"{name}: the Hops Mesh output is not the input"
    else:
        from equiclass.app import service
        got, want = service.result_to_json(real)["vertices"], _REAL["result_to_json"](real)["vertices"]
    same = np.array_equal(got, want) if isinstance(got, np.ndarray) else got == want
    return f"{name} changes nothing its consumers read" if same else ""


def check_planted(mutant: str, site: Path) -> str:
    env = dict(os.environ, EQUICLASS_MUTANT=mutant, PYTHONPATH=os.pathsep.join(
        [str(site), str(ROOT / "bench"), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    p = subprocess.run([sys.executable, "-c", "import bench_mutants as b; print(b.planted())"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        return (p.stderr.strip().splitlines() or ["the check failed"])[-1]
    return p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""


# ---------------------------------------------------------------------------------------------
# the run


def run_file(path: str, mutant, site: Path, extra: list) -> tuple:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(site), str(ROOT / "bench"), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env.pop("EQUICLASS_MUTANT", None)
    if mutant:
        env["EQUICLASS_MUTANT"] = mutant
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                        path] + extra, cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=3600)
    first = next((line for line in p.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))),
                 "")
    return p.returncode, time.monotonic() - t0, first


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mutants", nargs="*", help="mutants to plant (default: all)")
    ap.add_argument("--baseline", action="store_true", help="first run each file unmutated")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--pytest", default="", help="extra pytest arguments, e.g. '-m \"not slow\"'")
    a = ap.parse_args(argv)
    if a.list:
        for m, files in MUTANTS.items():
            print(m, " ".join(files))
        return 0
    chosen = a.mutants or list(MUTANTS)
    extra = a.pytest.split() if a.pytest else []
    with tempfile.TemporaryDirectory(prefix="equiclass-mutants-") as tmp:
        site = Path(tmp)
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
        if a.baseline:
            files = sorted({f for m in chosen for f in MUTANTS[m]})
            for f in files:
                rc, took, first = run_file(f, None, site, extra)
                print(f"baseline {f}: {'passes' if rc == 0 else 'FAILS ' + first} ({took:.0f} s)",
                      flush=True)
                if rc != 0:
                    return 1
        rows = []
        for m in chosen:
            why = check_planted(m, site)
            if why:
                print(f"  {m:26s} NOT PLANTED: {why}", flush=True)
                rows.append((m, 0, len(MUTANTS[m])))
                continue
            killed = 0
            for f in MUTANTS[m]:
                rc, took, first = run_file(f, m, site, extra)
                hit = rc not in (0, 5)
                killed += hit
                print(f"  {m:26s} {f:36s} {'killed' if hit else 'SURVIVED'} ({took:.0f} s) "
                      f"{first[:90]}", flush=True)
            rows.append((m, killed, len(MUTANTS[m])))
    print()
    print(f"{'mutant':26s}  files that killed it")
    for m, k, n in rows:
        print(f"{m:26s}  {k}/{n}")
    dead = sum(k > 0 for _, k, _ in rows)
    print(f"\nmutants killed: {dead}/{len(rows)}")
    return 0 if dead == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
