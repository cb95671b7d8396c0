"""Running the ``discretize`` component: Hops trees in, Hops trees out.

Used by ``POST /solve`` (Hops), ``POST /grasshopper`` (compute_rhino3d EvaluateDefinition) and, for
the geometry part, ``POST /equiclass/discretize`` (compute_rhino3d ComputeFetch).

Several meshes in one request (a list on the Mesh input, or several branches) are solved one after
the other, each with the matching option (Grasshopper's longest-list rule), and their outputs go
to one branch per mesh.
"""
from __future__ import annotations

import copy
import hashlib
import json as _json
import math
import re
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import rhino3dm

from .. import __version__
from ..core import backend
from ..core.examples import paraboloid_dome
from ..core.mesh import MeshError, ValidatedPolygons, bbox_diagonal
from ..core.options import OptionsError
from ..core.pipeline import discretize
from ..core.result import _plain, class_to_json, describe_passes
from ..fab import shelves
from ..io import archive
from ..io import rhino as rh
from ..io.model3dm import add_result_to_model
from ..io.outlines import layout_outlines
from ..io.polylines import polylines_to_polygons
from ..io.sheets import default_sheet, mm_per_unit, nest_for_model, placed_sheet_runs, sheet_gap
from . import hops
from .hops import HopsError, Item, SolveRequest
from .service import Outcome, Solver

#: Options-schema name -> Hops input name, for error messages in Grasshopper's words.
HOPS_NAMES = {"tolerance": "Tolerance", "tolerance_abs": "AbsTolerance", "classes": "Classes",
              "max_classes": "MaxClasses", "oriented": "Oriented", "fixed": "Fixed",
              "max_deviation": "MaxDeviation"}

UNIT_ABBREVIATIONS = {
    "none": "", "microns": "um", "millimeters": "mm", "centimeters": "cm", "meters": "m",
    "kilometers": "km", "microinches": "uin", "mils": "mil", "inches": "in", "feet": "ft",
    "yards": "yd", "miles": "mi", "decimeters": "dm", "nanometers": "nm", "angstroms": "A",
}

MAX_REPORT_CLASSES = 40

#: the Sheets output nests every result (the strip nesting takes about a second for 50k panels); a
#: smaller number here gives larger results a warning and an empty Sheets output
HOPS_MAX_NESTED_PANELS = float("inf")
#: seconds of the Hops budget kept back per panel for the nesting of the Sheets output (measured:
#: 25-85 us a panel on a loaded 2-core machine)
NEST_SECONDS_PER_PANEL = 1e-4


def hops_words(message: str) -> str:
    """Replace options-schema names in a message by the Hops input names."""
    for opt, name in HOPS_NAMES.items():
        message = re.sub(rf"\b{opt}\b", name, message)
    return message


class BadInput(HopsError):
    """A bad input value: 400 for wrong types, 422 for values the engine refuses."""


def status_of(exc: Exception) -> int:
    if isinstance(exc, HopsError):
        return exc.status
    if isinstance(exc, MeshError):
        return 413 if exc.problem == "too_large" else 422
    if isinstance(exc, OptionsError):
        return 422
    return 500


# --------------------------------------------------------------------------------------------
# inputs


def _decode_mesh_item(item: Item, solver: Solver, index: int):
    """A Mesh input item -> rhino3dm.Mesh, refusing other geometry with a sentence."""
    what = f"Mesh input, item {index}" if index else "Mesh input"
    tname = hops.rhino_type_name(item.type)
    if tname is not None and tname not in ("Mesh", "GH_Mesh", "Object", "GeometryBase"):
        raise BadInput(f"{what}: expected a Mesh, got a {tname} ({item.type}); "
                       "convert it to a mesh first (Mesh Brep, or Triangulate for quads)",
                       code="wrong_type")
    enc = hops.decode_geometry_dict(item.data, what)
    try:
        obj = rh.decode(enc)
    except ValueError as e:
        raise BadInput(f"{what}: the mesh could not be decoded ({e})", code="undecodable") from None
    if not isinstance(obj, rhino3dm.Mesh):
        raise BadInput(f"{what}: expected a Mesh, got a {type(obj).__name__}; convert it to a "
                       "mesh first", code="wrong_type")
    return obj


def _decode_polylines(items: list, solver: Solver, req: SolveRequest):
    """The Polylines input (every branch) -> one ValidatedPolygons, corners within the document's
    absolute tolerance welded (``io.polylines``); other geometry refused with a sentence."""
    if not items:
        raise BadInput("Polylines input: no curves given; connect the panels as closed polylines "
                       "(e.g. the output of a panelization, or Face Boundaries of a mesh)",
                       code="missing_input")
    solver.check_face_count(len(items))
    # named as Grasshopper shows them: branch and index in the branch, "{0;1}[0]"
    labels = [f"{hops.format_path(it.path)}[{it.index}]" for it in items]
    curves = []
    for j, it in enumerate(items):
        what = f"Polylines input {labels[j]}"
        tname = hops.rhino_type_name(it.type)
        if tname is not None and not tname.endswith("Curve") \
                and tname not in ("Object", "GeometryBase"):
            raise BadInput(f"{what}: expected a closed polyline, got a {tname} ({it.type})",
                           code="wrong_type")
        enc = hops.decode_geometry_dict(it.data, what)
        try:
            obj = rh.decode(enc)
        except ValueError as e:
            raise BadInput(f"{what}: the curve could not be decoded ({e})",
                           code="undecodable") from None
        if not isinstance(obj, rhino3dm.Curve):
            raise BadInput(f"{what}: expected a closed polyline, got a {type(obj).__name__}",
                           code="wrong_type")
        curves.append(obj)
    tol = req.absolute_tolerance if req.absolute_tolerance and req.absolute_tolerance > 0 else None
    try:
        return polylines_to_polygons(curves, tol=tol, max_faces=solver.max_faces, labels=labels)
    except MeshError as e:
        # the validator names faces by their number in the welded mesh: say which polylines
        shown = [labels[i] for i in (e.indices or [])[:5]
                 if isinstance(i, (int, np.integer)) and 0 <= i < len(labels)]
        if e.kind != "face" or not shown or all(x in str(e) for x in shown):
            raise
        more = f" and {len(e.indices) - 5} more" if len(e.indices) > 5 else ""
        raise MeshError(e.problem, f"{e} (Polylines input {', '.join(shown)}{more})",
                        e.indices, e.kind) from None


def _mesh_arrays(mesh, solver: Solver, polygons: bool = False):
    """rhino3dm.Mesh -> ValidatedMesh through the one validator, with the server's limits
    (``polygons``: ValidatedPolygons, quads kept).  Already validated polygons (the Polylines
    input) pass through."""
    if isinstance(mesh, ValidatedPolygons):
        return mesh
    solver.check_face_count(len(mesh.Faces))  # before reading: quads only add triangles
    if polygons:
        return rh.mesh_to_polygons(mesh, max_faces=solver.max_faces)
    try:
        vm = rh.mesh_to_validated(mesh, quads=solver.quads)
    except MeshError as e:
        if e.problem == "non_triangle":
            raise MeshError(e.problem, f"{e} (in Grasshopper: Triangulate the mesh before the "
                                       "Hops component, or start the server with --quads split)",
                            e.indices, e.kind) from None
        raise
    solver.check_face_count(len(vm.faces))
    return vm


@dataclass
class _Seen:
    """A Mesh input item decoded and validated by an earlier request (the same bytes)."""
    vm: Any


def _item_key(item: Item, polygons: bool, solver: Solver) -> Optional[tuple]:
    """What a Mesh item's validated mesh depends on: the sha256 of its data (a string), how it
    is read (polygons, the quad policy, the face limit); None for data that is not a string or a
    type that is not a string (any JSON may arrive there)."""
    if not isinstance(item.data, str) or not (item.type is None or isinstance(item.type, str)):
        return None              # other shapes are decoded (and refused) as they come
    digest = hashlib.sha256(item.data.encode("utf-8", "surrogatepass")).hexdigest()
    return (digest, item.type, polygons, solver.quads, solver.max_faces)


def _scalars(items: list, param: hops.InputParam) -> list:
    what = f"{param.name} input"
    out = []
    for it in items:
        if param.param_type == "Number":
            out.append(hops.decode_number(it.data, what))
        elif param.param_type == "Integer":
            out.append(hops.decode_integer(it.data, what))
        elif param.param_type == "Boolean":
            out.append(hops.decode_boolean(it.data, what))
        elif param.param_type == "Point":
            out.append(hops.decode_point(it.data, what))
        else:  # pragma: no cover - the component declares only the types above
            raise BadInput(f"{what}: unsupported type {param.param_type}")
    return out


def _pick(values: list, j: int, default: Any) -> Any:
    """Grasshopper's longest list: item j, or the last one, or the default when empty."""
    if not values:
        return default
    return values[min(j, len(values) - 1)]


def options_for(values: dict, j: int, component: hops.Component, time_limit: float) -> dict:
    """The options mapping for mesh j from decoded input lists (Hops names -> schema names)."""
    def val(name):
        p = component.input(name)
        return _pick(values[name], j, p.default)

    opts = {"tolerance": val("Tolerance"), "classes": val("Classes"),
            "max_classes": val("MaxClasses"), "oriented": val("Oriented"),
            "time_limit": time_limit}
    a = val("AbsTolerance")
    opts["tolerance_abs"] = None if a in (None, 0, 0.0) else a
    d = _pick(values["MaxDeviation"], j, None)
    opts["max_deviation"] = None if d in (None, 0, 0.0) else d
    opts["fixed"] = list(values["Fixed"])
    if "Polygons" in values:
        opts["polygons"] = bool(_pick(values["Polygons"], j, False))
    if "Flips" in values and _pick(values["Flips"], j, False):
        opts["flips"] = True
    if "Polylines" in component.input_names:   # closed polylines are polygon panels
        opts["polygons"] = True
    return opts


# --------------------------------------------------------------------------------------------
# outputs


@dataclass
class MeshAnswer:
    """The outputs for one mesh, as output items per output name."""
    items: dict
    warnings: list = field(default_factory=list)


def _outline_polylines(r) -> list:
    """The class outlines laid flat beside the result's vertices (the Outlines output), as (k, 3)
    arrays."""
    V = np.asarray(r.vertices, float)
    bbox = (V.min(0), V.max(0)) if len(V) else None
    return [np.asarray(o, float) for o in layout_outlines(r.classes, bbox=bbox)]


def build_geometry(r) -> dict:
    """The geometry outputs of a Result and its labels (module level: it runs in a solver
    process): {"items": {"Mesh", "Panels", "Outlines", "Labels": their Hops items as (JSON text,
    count)}, "outline_points":
    [[x, y, z]], "seconds"} (:func:`_as_items`; :func:`_geometry_data` reads the encoded strings).

    The archives are written from the arrays (:mod:`equiclass.io.archive`), not through rhino3dm
    objects: the Panels mesh of 50k faces has 150k vertices, each a Python call to build and then
    compressed at zlib's slowest level by ``Encode``."""
    if r.is_polygonal:
        return _polygon_geometry(r)
    V = np.asarray(r.vertices, float)
    F = np.asarray(r.faces, np.int64).reshape(-1, 3)
    m = len(F)
    P = np.asarray(r.panels, float).reshape(-1, 3)
    Fp = np.arange(3 * m, dtype=np.int64).reshape(m, 3)
    labels = np.asarray(r.labels, np.int64).reshape(-1)
    palette = np.asarray(rh.class_colors(len(r.classes)), np.uint8).reshape(-1, 4)[:, :3]
    t0 = time.perf_counter()
    mesh = archive.mesh_json(V, F, archive.vertex_normals(V, F))
    t1 = time.perf_counter()
    panels = archive.mesh_json(P, Fp, archive.vertex_normals(P, Fp), palette[np.repeat(labels, 3)])
    t2 = time.perf_counter()
    flat = _outline_polylines(r)
    outlines = archive.polylines_json(flat)
    t3 = time.perf_counter()
    return _as_items({"Mesh": mesh, "Panels": panels, "Outlines": outlines, "labels": labels,
                      "outline_points": [o.tolist() for o in flat],
                      "seconds": {"Mesh": t1 - t0, "Panels": t2 - t1, "Outlines": t3 - t2}})


#: the geometry outputs and their ParamTypes
_GEOMETRY = (("Mesh", "Mesh"), ("Panels", "Mesh"), ("Outlines", "Curve"))


def _as_items(geo: dict) -> dict:
    """The geometry's Hops items as JSON text (what is sent back from the solver process, in
    place of the encoded strings: the items are what the answer needs, and the strings are read
    back from them for ComputeFetch, :func:`_geometry_data`)."""
    seconds = geo.setdefault("seconds", {})
    items = {}
    for name, kind in _GEOMETRY:
        t = time.perf_counter()
        data = geo.pop(name)
        items[name] = hops.raw_items([hops.encode_item(kind, c)
                                      for c in (data if isinstance(data, list) else [data])])
        seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t
    t = time.perf_counter()   # the labels too: the server's own thread then has nothing to encode
    items["Labels"] = hops.int_items(np.asarray(geo.pop("labels")).reshape(-1).tolist())
    seconds["Labels"] = time.perf_counter() - t
    geo["items"] = {k: (v.text, v.count) for k, v in items.items()}
    return geo


def _geometry_data(geo: dict, name: str):
    """The encoded string (Mesh, Panels) or strings (Outlines) of a geometry output."""
    data = [it["data"] for it in _json.loads(geo["items"][name][0])]
    return data if name == "Outlines" else data[0]


def _polygon_geometry(r) -> dict:
    """build_geometry for polygon results: the mesh keeps its quads (n-gons as triangle fans with
    the polygons recorded), Panels are the placed planar polygons, Outlines closed n-point
    polylines."""
    mesh = rh.polygons_to_mesh(r.vertices, r.polygons())
    panels = rh.colored_polygons(r.panel_polygons(), np.asarray(r.labels, np.int64),
                                 rh.class_colors(len(r.classes)))
    flat = _outline_polylines(r)
    return _as_items({"Mesh": rh.encode_json(mesh), "Panels": rh.encode_json(panels),
                      "Outlines": archive.polylines_json(flat), "labels": r.labels,
                      "outline_points": [o.tolist() for o in flat]})


def build_sheets(r, units: str, max_panels: int = HOPS_MAX_NESTED_PANELS) -> dict:
    """The Sheets output of a Result in ``units``, nesting at most ``max_panels`` panels (module
    level: it runs in a solver process): {"items": the Sheets output's items as (JSON text, count),
    one closed PolylineCurve each, per sheet its border then its parts (made here with array
    operations, :func:`io.sheets.placed_sheet_runs`, while the server builds the other outputs;
    only the text is sent back), "summary": nesting summary or None, "warnings": [str],
    "seconds"}."""
    warnings = []
    if mm_per_unit(units) is None:
        warnings.append(f"the document units {units!r} are not known here: the Sheets output "
                        f"uses a {default_sheet('mm')[0]:g} x {default_sheet('mm')[1]:g} sheet")
    t0 = time.perf_counter()
    layout, more = nest_for_model(r, None, units, max_panels=max_panels)
    warnings += more
    if layout is None or not layout.n_sheets:
        return {"items": ("[]", 0), "summary": None, "warnings": warnings,
                "seconds": time.perf_counter() - t0}
    V = np.asarray(r.vertices, float)
    right = [float(V[:, 0].max())] + [float(o[:, 0].max()) for o in _outline_polylines(r)]
    runs = placed_sheet_runs(layout, max(right) + sheet_gap(layout), float(V[:, 1].min()))
    items = hops.archive_items("Curve", archive.polyline_runs_b64(runs), *archive.json_parts())
    return {"items": (items.text, items.count), "summary": layout.summary(),
            "warnings": warnings, "seconds": time.perf_counter() - t0}


def sheet_encodings(sheets: dict) -> list:
    """The Sheets output's curves as ``Encode()`` dicts (ComputeFetch's ``sheets``), read back
    from its Hops items."""
    return [_json.loads(it["data"]) for it in _json.loads(sheets["items"][0])]


def warm_outputs() -> None:
    """Build the outputs of a tiny result once (a solver process's warm-up, before it is ready):
    the output builders' imports (rhino3dm, the nesting), the compiled packer and their first
    calls are paid at server start, not in the first answer (0.2 s of a 50k-face one); the
    polygon kernels are loaded when the disk cache has them (their first compile, 20-40 s, is
    left to the first polygon solve, which says so)."""
    shelves.warm_up()
    r = discretize(*paraboloid_dome(3), tolerance=5.0, max_classes=4, time_limit=5.0)
    build_geometry(_sent(r))
    build_sheets(_sent(r, panels=False), "Millimeters")
    if backend.COMPILED:   # the polygon kernels too, when they only need loading (never compiled here)
        from ..core import polykernels
        if polykernels.on_disk():
            polykernels.warm_up()


#: what the outputs never read of a Result (left out of what is sent to a solver process)
_NOT_SENT = ("gaps", "deviation", "original_vertices", "holds")


def _sent(r, panels: bool = True):
    """A shallow copy of Result ``r`` without what the outputs never read (and without its
    panels unless ``panels``): what is pickled to a solver process for building outputs, a third
    of the result at 50k faces."""
    s = copy.copy(r)
    for name in _NOT_SENT + (() if panels else ("panels",)):
        if hasattr(s, name):
            setattr(s, name, None)
    return s


def _where_solves_run(out: Outcome, fn, *args):
    """fn(*args) on the solver's executor (a worker process), or here without one."""
    ex = getattr(out, "executor", None)
    return ex.call(fn, *args) if ex is not None else fn(*args)


def _geometry_outputs(out: Outcome) -> Future:
    """A Future of the encoded geometry of a result (:func:`build_geometry`), built once per cached
    result, in another solver process than the Sheets' nesting."""
    return _extra_later(out, "hops_geometry", build_geometry, _sent(out.result))


def _extra_later(out: Outcome, name: str, fn, *args) -> Future:
    """A Future of ``fn(*args)`` on the solver's executor, kept with the cached result under
    ``name``: started now in a thread of its own unless it has been started before, so that the
    caller can build other outputs meanwhile.  A failure is not kept (the next request tries
    again)."""
    entry = out.entry
    with entry.lock:
        fut = entry.extras.get(name)
        if fut is not None:
            return fut
        fut = entry.extras[name] = Future()

    def run():
        try:
            fut.set_result(_where_solves_run(out, fn, *args))
        except BaseException as e:   # handed to whoever waits for it
            with entry.lock:
                entry.extras.pop(name, None)
            fut.set_exception(e)
    threading.Thread(target=run, name=f"equiclass-{name}", daemon=True).start()
    return fut


def _sheet_outputs(out: Outcome, req: Optional[SolveRequest]) -> Future:
    """A Future of the Sheets output of a result in the document's units (:func:`build_sheets`),
    built once per result and units (cached with the result: a re-solve that hits the cache gets
    them at once), in the background while the other outputs are built."""
    units = req.model_units if req is not None and req.model_units else "Millimeters"
    return _extra_later(out, f"hops_sheets:{str(units).strip().lower()}", build_sheets,
                        _sent(out.result, panels=out.result.is_polygonal), units,
                        HOPS_MAX_NESTED_PANELS)


def _sheets_line(summary: Optional[dict], req: Optional[SolveRequest]) -> Optional[str]:
    if not summary:
        return None
    w, h = summary["sheet"]
    size = f"{w:.6g} x {h:.6g} {_units(req)}".rstrip()
    return (f"sheets (Sheets output): {summary['sheets']} of {size}, {summary['parts']} parts, "
            f"yield {100.0 * summary['yield']:.1f}% (in strips {100.0 * summary['strip_yield']:.1f}%)")


def _units(req: Optional[SolveRequest]) -> str:
    if req is None or not req.model_units:
        return ""
    u = req.model_units.strip()
    return UNIT_ABBREVIATIONS.get(u.lower(), u)


def _fmt_len(x: Optional[float], req: Optional[SolveRequest]) -> str:
    """A length in model units with as many decimals as the document tolerance asks for."""
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    x = float(x)
    u = _units(req)
    abs_tol = req.absolute_tolerance if req is not None else None
    if abs_tol:
        dec = max(0, min(10, int(math.ceil(-math.log10(abs_tol))) + 1))
        s = f"{x:.{dec}f}"
    else:
        s = f"{x:.4g}"
    return f"{s} {u}".rstrip()


def report_text(out: Outcome, req: Optional[SolveRequest], warnings: list,
                time_budget_hit: bool, sheets: Optional[dict] = None) -> str:
    """The Report output: plain ASCII lines, in the document's units (``sheets``: the nesting
    summary of the Sheets output, when there is one)."""
    r = out.result
    st = r.stats or {}
    diag = st.get("bbox_diagonal")
    if diag is None:
        diag = bbox_diagonal(np.asarray(r.vertices))
    tol = st.get("tolerance")
    pct = (lambda x: f"{100.0 * float(x) / diag:.3g}%" if (x is not None and diag) else "n/a")
    k = len(r.classes)
    lines = [f"equiclass {__version__}: {len(r.faces)} faces -> {k} panel classes "
             f"({'converged' if r.converged else 'tolerance not reached'})"]
    if req is not None and req.model_units:
        doc = f"document units: {req.model_units}"
        if req.absolute_tolerance:
            doc += f", absolute tolerance {_fmt_len(req.absolute_tolerance, req)}"
        lines.append(doc)
    lines.append(f"tolerance: {_fmt_len(tol, req)} ({pct(tol)} of the diagonal "
                 f"{_fmt_len(diag, req)})")
    lines.append(f"max gap: {_fmt_len(st.get('max_gap'), req)} ({pct(st.get('max_gap'))}), "
                 f"mean gap: {_fmt_len(st.get('mean_gap'), req)}")
    if req is not None and req.absolute_tolerance and st.get("max_gap") is not None:
        if float(st["max_gap"]) <= req.absolute_tolerance:
            lines.append("every gap is within the document's absolute tolerance")
    lines.append(f"max deviation from the original: {_fmt_len(st.get('max_deviation'), req)} "
                 f"({pct(st.get('max_deviation'))}), mean {_fmt_len(st.get('mean_deviation'), req)}")
    if st.get("max_planarity") is not None:   # polygon panels
        sides = ", ".join(f"{v} with {k} sides" for k, v in (st.get("faces_by_sides") or {}).items())
        lines.append(f"planar panels ({sides}): max planarity defect "
                     f"{_fmt_len(st.get('max_planarity'), req)} ({pct(st.get('max_planarity'))})")
    if st.get("flips") is not None:   # option flips: the Mesh output has the new faces
        before = st.get("classes_without_flips")
        lines.append(f"edge flips: {int(st['flips'])} edges flipped"
                     + (f" ({before} classes without flips)" if before is not None else
                        " (none paid: the triangulation is the input's)" if not st["flips"]
                        else ""))
    line = f"iterations: {st.get('iterations', 'n/a')}"
    if st.get("seconds") is not None:
        line += f", solve time: {float(st['seconds']):.1f} s"
    lines.append(line)
    if st.get("passes"):
        lines.append(describe_passes(st))
    if out.cached:
        lines.append("answered from the server's cache (identical mesh and options)")
    if time_budget_hit:
        lines.append("stopped at the Hops time budget: this is the best result so far")
    lines.append("classes (id: panels, mirrored, edge lengths):")
    for c in r.classes[:MAX_REPORT_CLASSES]:
        e = " / ".join(_fmt_len(x, req) for x in c.edge_lengths.tolist())
        tag = " custom" if getattr(c, "custom", False) else ""
        lines.append(f"  {c.id}: {c.count} panels, {c.mirrored} mirrored, {e}{tag}")
    if k > MAX_REPORT_CLASSES:
        lines.append(f"  ... and {k - MAX_REPORT_CLASSES} more classes")
    line = _sheets_line(sheets, req)
    if line:
        lines.append(line)
    for w in warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


#: the outputs whose items depend on the result alone (built once per cached result)
RESULT_OUTPUTS = ("Mesh", "Labels", "Outlines", "Counts", "Panels", "MaxGap")


def _result_items(out: Outcome, seconds: dict) -> dict:
    """The items of :data:`RESULT_OUTPUTS` (:class:`hops.Raw`: their JSON text, made once), built
    once per cached result; ``seconds`` gets what each output cost when it is built now (nothing
    when it came from the cache)."""
    done = out.entry.extras.get("hops_items")
    if done is not None:
        return done[0]
    new_geometry = "hops_geometry" not in out.entry.extras
    pending = _geometry_outputs(out)
    # what needs no geometry, while the geometry is built
    r = out.result
    spent: dict = {}
    t = time.perf_counter()
    counts = hops.int_items(int(c.count) for c in r.classes)
    max_gap = r.stats.get("max_gap")
    gap = hops.raw_items([hops.encode_item("Number", max_gap)]
                         if max_gap is not None and math.isfinite(float(max_gap)) else [])
    spent["Counts"] = spent["MaxGap"] = 0.5 * (time.perf_counter() - t)
    geo = pending.result()            # not inside the entry's lock: the build holds it

    def build():
        items = {"Counts": counts, "MaxGap": gap}
        items.update({name: hops.Raw(*text) for name, text in geo["items"].items()})
        if new_geometry:
            spent.update(geo.get("seconds", {}))
        return items, spent
    fresh = []
    items, spent = out.entry.extra("hops_items", lambda: fresh.append(1) or build())
    if fresh:
        seconds.update(spent)
    return items


def answer_for(out: Outcome, req: Optional[SolveRequest], budget: Optional[float],
               seconds: Optional[dict] = None) -> MeshAnswer:
    """Output items for one solved mesh.  ``seconds`` (a dict) gets the seconds each output took
    to build and encode in this call (outputs answered from the result's cache cost nothing)."""
    seconds = {} if seconds is None else seconds
    r = out.result
    warnings = list(out.warnings)
    hit = budget is not None and out.stopped_by_time
    if hit:
        # said below in Hops' terms
        warnings = [w for w in warnings if not str(w).startswith("time limit of")]
        warnings.append(
            f"stopped at the Hops time budget ({out.time_limit:.0f} s of "
            f"{budget:.0f} s; Hops gives up at 100 s): this is the best result so far, max gap "
            f"{_fmt_len(r.stats.get('max_gap'), req)} > tolerance "
            f"{_fmt_len(r.stats.get('tolerance'), req)}. For longer runs use the jobs API "
            "(POST /api/v1/jobs) or restart the server with a larger --hops-budget and raise "
            "Hops' HTTP timeout")
    tol = r.stats.get("tolerance")
    if req is not None and req.absolute_tolerance and tol is not None \
            and float(tol) < req.absolute_tolerance:
        warnings.append(f"the tolerance ({_fmt_len(tol, req)}) is below the document's absolute "
                        f"tolerance ({_fmt_len(req.absolute_tolerance, req)}); Rhino cannot tell "
                        "such gaps apart")
    pending = _sheet_outputs(out, req)   # nested meanwhile, in another solver process
    items = dict(_result_items(out, seconds))
    built = pending.result()
    fresh = []
    sheets = out.entry.extra(f"hops_sheet_items:{_units_key(req)}",
                             lambda: fresh.append(1) or _sheet_answer(built))
    if fresh:
        seconds["Sheets"] = built.get("seconds", 0.0)
    warnings += [w for w in sheets["warnings"] if w not in warnings]
    items["Sheets"] = sheets["items"]
    t = time.perf_counter()
    items["Report"] = hops.raw_items([hops.encode_item(
        "Text", report_text(out, req, warnings, hit, sheets["summary"]))])
    seconds["Report"] = time.perf_counter() - t
    return MeshAnswer(items=items, warnings=warnings)


def _units_key(req: Optional[SolveRequest]) -> str:
    units = req.model_units if req is not None and req.model_units else "Millimeters"
    return str(units).strip().lower()


def _sheet_answer(sheets: dict) -> dict:
    return {"items": hops.Raw(*sheets["items"]), "summary": sheets["summary"],
            "warnings": sheets["warnings"]}


# --------------------------------------------------------------------------------------------
# the whole solve


@dataclass
class SolveAnswer:
    status: int
    body: dict
    cached: bool = False
    #: seconds spent decoding inputs, solving and encoding outputs (the Server-Timing header)
    timings: dict = field(default_factory=lambda: {"decode": 0.0, "solve": 0.0, "encode": 0.0})


def _out_paths(mesh_items: list) -> list:
    """One output branch per mesh, at the mesh's own input path when each branch holds one mesh
    (a single mesh at ``{0;1}`` is answered at ``{0;1}``: Hops uses the answer's paths as given
    when an input has several branches, RD:586-628, so a grafted list keeps one branch per
    iteration); the input branch plus the item index when a branch holds several (compute_rhino3d
    sends lists in one request)."""
    paths = [tuple(it.path) for it in mesh_items]
    if len(mesh_items) == 1:
        return [paths[0] or (0,)]
    if len(set(paths)) == len(paths):
        return [p if p else (i,) for i, p in enumerate(paths)]
    return [tuple(it.path) + (it.index,) for it in mesh_items]


def run_discretize(req: SolveRequest, solver: Solver, budget: float,
                   t_start: Optional[float] = None) -> SolveAnswer:
    """Solve every mesh of a Hops request and build the response envelope."""
    component = hops.get_component(req.pointer)
    t_start = time.perf_counter() if t_start is None else t_start
    warnings = [f"ignored the unknown input {n!r} (inputs: {', '.join(component.input_names)})"
                for n in req.unknown_inputs]
    from_polylines = "Polylines" in component.input_names
    mesh_items = req.trees["Polylines"][:1] if from_polylines else req.trees["Mesh"]
    if not mesh_items and not from_polylines:
        raise BadInput("Mesh input: no mesh given; connect a triangle mesh to the Mesh input",
                       code="missing_input")
    timings = {"decode": 0.0, "solve": 0.0, "encode": 0.0}
    t = time.perf_counter()
    values = {p.name: _scalars(req.trees[p.name], p) for p in component.inputs
              if p.name not in ("Mesh", "Polylines")}
    # decode all meshes first, so that a bad one fails before any time is spent solving
    decoded = []
    if from_polylines:   # every curve of every branch: the faces of one polygon mesh
        decoded.append(_decode_polylines(req.trees["Polylines"], solver, req))
        mesh_items = [hops.Item((0,), 0, None, None)]
    keys = []
    for j, it in enumerate(mesh_items if not from_polylines else []):
        key = _item_key(it, bool(_pick(values.get("Polygons", []), j, False)), solver)
        vm = solver.decoded(key) if key is not None else None
        keys.append(None if vm is not None else key)
        decoded.append(_Seen(vm) if vm is not None else _decode_mesh_item(it, solver, j))
    timings["decode"] += time.perf_counter() - t
    paths = _out_paths(mesh_items)
    many = len(mesh_items) > 1
    trees = {name: {} for name in component.output_names}
    errors, all_warnings, status, cached = [], list(warnings), 200, True
    for j, mesh in enumerate(decoded):
        label = f"mesh {j} ({hops.format_path(paths[j])}): " if many else ""
        try:
            t = time.perf_counter()
            poly = from_polylines or bool(_pick(values.get("Polygons", []), j, False))
            if isinstance(mesh, _Seen):
                vm = mesh.vm
            else:
                vm = _mesh_arrays(mesh, solver, polygons=poly)
                if j < len(keys) and keys[j] is not None:
                    solver.keep_decoded(keys[j], vm)
            timings["decode"] += time.perf_counter() - t
            elapsed = time.perf_counter() - t_start
            reserve = 1.0 + 2e-5 * (len(vm.vertices) + 3 * len(vm.faces))
            if len(vm.faces) <= HOPS_MAX_NESTED_PANELS:   # time for the Sheets output's nesting
                reserve += NEST_SECONDS_PER_PANEL * len(vm.faces)
            left = len(decoded) - j
            tl = max(0.5, (budget - elapsed - reserve) / left)
            raw = options_for(values, j, component, tl)
            try:
                opts = solver.options(raw)
            except OptionsError as e:
                raise OptionsError([hops_words(p) for p in e.problems]) from None
            t = time.perf_counter()
            out = solver.solve(vm, opts, nominal_time_limit=budget / len(decoded), deadline=True,
                               reuse=req.cache_solve)
            timings["solve"] += time.perf_counter() - t
            t = time.perf_counter()
            spent: dict = {}
            ans = answer_for(out, req, budget, spent)
            timings["encode"] += time.perf_counter() - t
            for name, sec in spent.items():   # each output's share (Server-Timing out.<name>)
                timings[f"out.{name}"] = timings.get(f"out.{name}", 0.0) + sec
        except (MeshError, OptionsError, HopsError) as e:
            if not many:
                raise
            errors.append(label + hops_words(str(e)))
            status = max(status, status_of(e))
            cached = False
            for name in component.output_names:
                trees[name][paths[j]] = []
            continue
        cached = cached and out.cached
        all_warnings += [label + w for w in ans.warnings]
        for name in component.output_names:
            trees[name][paths[j]] = ans.items[name]
    values_out = [hops.output_tree(name, trees[name]) for name in component.output_names]
    body = hops.envelope(component, values_out, errors=errors, warnings=all_warnings, request=req)
    return SolveAnswer(status=status, body=body, cached=cached, timings=timings)


#: the layers of the .3dm writer a ``ComputeFetch`` caller may ask for (``?layers=labels,nesting``)
FETCH_LAYERS = ("labels", "nesting")


def parse_fetch_layers(text: Optional[str]) -> tuple:
    """``"labels,nesting"`` -> ("labels", "nesting"); None or "" -> (); HopsError for another name."""
    names = [t.strip().lower() for t in str(text or "").split(",") if t.strip()]
    unknown = sorted(set(names) - set(FETCH_LAYERS))
    if unknown:
        raise HopsError(f"unknown layers {', '.join(unknown)} (known: {', '.join(FETCH_LAYERS)})")
    return tuple(n for n in FETCH_LAYERS if n in names)


def fetch_layers(out: Outcome, units: Optional[str], layers: tuple) -> dict:
    """The ``labels`` / ``nesting`` layers exactly as the .3dm writer makes them for this result
    (:func:`equiclass.io.model3dm.add_result_to_model`, outline grid and sheets at the same places),
    as plain data for a client that bakes them itself (the Rhino command):
    ``{"labels": {"color": [r, g, b, a], "objects": [obj, ...]}, "nesting": {...}, "warnings": [str]}``
    where obj is ``{"kind": "dot", "text", "point": [x, y, z], ...}`` or ``{"kind": "polyline",
    "points": [[x, y, z], ...], ...}`` with ``"name"``, ``"user"`` (attribute user strings) and
    ``"geometry_user"`` (user strings on the geometry).  ``units``: the document's unit system name
    (``RhinoDoc.ModelUnitSystem``), which sizes the default sheet."""


    def build():
        warnings = []
        f = rhino3dm.File3dm()
        known = {n.lower(): n for n in dir(rhino3dm.UnitSystem) if not n.startswith("_")}
        if units:
            if str(units).strip().lower() in known:
                f.Settings.ModelUnitSystem = getattr(rhino3dm.UnitSystem, known[str(units).strip().lower()])
            else:
                warnings.append(f"the document units {units!r} are not known here: the sheets are sized "
                                "in millimetres")
        added = add_result_to_model(f, out.result, "result", labels="labels" in layers,
                                    nesting=None if "nesting" in layers else False)
        warnings += added["warnings"]
        by_layer = {}
        for i in range(len(f.Layers)):
            lay = f.Layers[i]
            by_layer[i] = (lay.Name, list(lay.Color))
        answer = {name: {"color": None, "objects": []} for name in layers}
        for o in f.Objects:
            name, color = by_layer.get(o.Attributes.LayerIndex, ("", None))
            if name not in answer:
                continue
            g, a = o.Geometry, o.Attributes
            if isinstance(g, rhino3dm.TextDot):
                obj = {"kind": "dot", "text": g.Text, "point": [g.Point.X, g.Point.Y, g.Point.Z]}
            elif isinstance(g, rhino3dm.PolylineCurve):
                pts = [g.Point(k) for k in range(g.PointCount)]
                obj = {"kind": "polyline", "points": [[p.X, p.Y, p.Z] for p in pts]}
            else:  # the writer puts only dots and polylines on these layers
                continue
            obj["name"] = a.Name or ""
            obj["user"] = {k: v for k, v in a.GetUserStrings()}
            obj["geometry_user"] = {k: v for k, v in g.GetUserStrings()}
            answer[name]["color"] = color
            answer[name]["objects"].append(obj)
        answer["warnings"] = warnings
        return answer
    key = f"fetch_layers:{str(units or '').strip().lower()}:{','.join(layers)}"
    return out.entry.extra(key, build)


def fetch_answer(out: Outcome, model_units: Optional[str] = None, layers: tuple = ()) -> dict:
    """The ``ComputeFetch("equiclass/discretize", [mesh, options])`` response: rhino3dm-decodable
    geometry as ``Encode()`` dicts, and plain lists.  ``sheets`` are the Hops Sheets output (sheet
    borders and nested outlines, in ``model_units``; built once per cached result), with
    ``sheets_summary`` the nesting summary (None when nothing was nested)."""

    r = out.result
    geo = _geometry_outputs(out).result()
    req = SolveRequest(pointer="discretize", trees={}, model_units=model_units)
    sheets = _sheet_outputs(out, req).result()

    def build():   # what depends on the result and the units alone: once per cached result
        return _plain({
            "sheets": sheet_encodings(sheets),
            "sheets_summary": sheets["summary"],
            "mesh": _json.loads(_geometry_data(geo, "Mesh")),
            "labels": np.asarray(r.labels, np.int64),
            "outlines": [_json.loads(c) for c in _geometry_data(geo, "Outlines")],
            "outline_points": geo["outline_points"],
            "counts": [int(c.count) for c in r.classes],
            "panels": _json.loads(_geometry_data(geo, "Panels")),
            "max_gap": r.stats.get("max_gap"),
            "classes": [class_to_json(c, polygons=r.is_polygonal)
                        for c in r.classes],
            "stats": r.stats,
            **({"flipped": r.flipped} if getattr(r, "flipped", None) is not None else {}),
        })
    answer = dict(out.entry.extra(f"fetch_answer:{_units_key(req)}", build))
    warnings = list(out.warnings) + [w for w in sheets["warnings"] if w not in out.warnings]
    answer.update(_plain({
        "warnings": warnings,
        "report": report_text(out, req, warnings, False, sheets["summary"]),
        "cached": out.cached,
        **({"layers": fetch_layers(out, model_units, layers)} if layers else {}),
    }))
    return answer
