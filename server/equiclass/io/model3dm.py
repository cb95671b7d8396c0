"""Rhino .3dm files in and out.

Input: every mesh object of the file (or those on a layer / with a name) is discretized; with the
``polygons`` option also closed polylines (the faces of a polygon mesh: the curves of a group make
one mesh, the ungrouped ones of a layer another, corners within the model's absolute tolerance
welded; see :func:`polyline_sets`).  The
output file is the input model with each processed mesh replaced by its results; everything else
(non-mesh objects, other meshes, layers, materials, views, units, tolerances, notes) is carried
over as rhino3dm reads and writes it.

For a processed mesh named ``membrane`` the output has, under a top-level layer ``membrane``:

``membrane::panels``
    the optimized mesh (same faces as the validated input; quads split into triangles), named
    ``membrane``, with user strings on the mesh geometry: ``equiclass.labels`` (JSON list, the
    class id of each face in face order), ``equiclass.classes`` (JSON list of the classes, as in
    the result JSON), ``equiclass.stats`` (JSON of the stats) and ``equiclass.warnings``.
``membrane::classes::C00`` ... ``Cnn``
    one layer per class, each with its own colour, holding a mesh of that class's faces (user
    strings ``equiclass.class``, ``equiclass.count``, ``equiclass.mirrored``, ``equiclass.faces``).
``membrane::outlines``
    each canonical triangle as a closed planar PolylineCurve, laid flat in the XY plane in a grid
    beside the model, named ``C07``, with user strings ``class``, ``quantity``, ``mirrored``,
    ``edge_lengths`` (JSON list) and ``area`` (on the object attributes, shown in Rhino's
    Attribute User Text panel, and on the curve geometry), plus a text dot ``C07 x124``.
``membrane::labels``
    one text dot per face at the centre of its panel, with its panel label ``C07-012`` (class 7,
    instance 12; see :func:`equiclass.fab.panel_labels`), named after it, with user strings
    ``face``, ``class``, ``instance``, ``mirrored`` and ``corner_a`` (the face-local vertex, 0..2,
    where the part's corner "A" goes).
``membrane::nesting``
    the sheet layouts (:func:`equiclass.fab.nest`) laid flat in the XY plane right of the outlines,
    sheets side by side: each sheet border as a closed PolylineCurve named ``sheet_001`` ...
    (user strings ``sheet``, ``width``, ``height``, ``parts``, ``yield``, ``units`` on the object
    attributes and the curve), each part as a closed PolylineCurve through its corners A, B, C
    named after its label (user strings ``label``, ``face``, ``class``, ``mirrored``, ``sheet`` on
    the object attributes), and text dots with the part labels and sheet names (named
    ``C07-012 label``, ``sheet_001 label``).  By default the sheet is 3210 x 6000 mm in the model's units, with no kerf, margin
    or spacing; ``nesting={"sheet": ..., "kerf": ..., "margin": ..., "spacing": ...}`` changes that
    and ``nesting=False`` leaves the layer out.  When a panel is larger than the sheet, or the
    result has more than 20000 panels (``"max_panels"`` in ``nesting``; None for no limit), the
    layer is left out with a warning (in ``equiclass.warnings`` and the result's warnings).

All writes are atomic (temporary file in the output folder, then rename) and never go over the
input file.
"""
from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np
import rhino3dm

from ..core.mesh import MeshError
from ..core.options import Options, parse_options
from ..core.result import Result, _plain, class_to_json
from ..fab import labels_of, nesting_labels
from ..fab.layout import PartList
from ..files import atomic_write, same_file
from . import records
from . import rhino as R
from .archive import mesh_dict, vertex_normals
from .outlines import label_point, layout_outlines
from .polylines import polylines_to_polygons
from .sheets import nest_for_model, nest_options, placed_sheet_runs, sheet_gap

__all__ = ["process_3dm", "write_result_3dm", "add_result_to_model", "read_3dm",
           "mesh_objects", "polyline_sets", "Model3dmError", "ProcessedMesh"]

_NIL = "00000000-0000-0000-0000-000000000000"
PANELS_COLOR = (190, 190, 190, 255)
PARENT_COLOR = (0, 0, 0, 255)
OUTLINES_COLOR = (40, 40, 40, 255)
LABELS_COLOR = (0, 90, 160, 255)
NESTING_COLOR = (160, 60, 0, 255)

# Rhino's unit names for messages and summaries
UnitsLike = Union[str, "rhino3dm.UnitSystem", None]


class Model3dmError(ValueError):
    """A .3dm file cannot be read, holds nothing to process, or cannot be written."""


ProcessedMesh = tuple  # (object name, Result)


# ---------------------------------------------------------------------------------------------
# reading

def read_3dm(path: Any) -> "rhino3dm.File3dm":
    """``File3dm.Read`` with a clear error instead of None."""
    p = Path(path)
    if not p.is_file():
        raise Model3dmError(f"{p.name}: no such file")
    with open(p, "rb") as fh:
        magic = fh.read(24)
    if not magic.startswith(b"3D Geometry File Format"):
        raise Model3dmError(f"{p.name}: not a Rhino .3dm file")
    try:
        f = rhino3dm.File3dm.Read(str(p))
    except Exception as e:  # rhino3dm raises assorted errors on damaged archives
        raise Model3dmError(f"{p.name}: cannot read the .3dm file ({e})") from None
    if f is None:
        raise Model3dmError(f"{p.name}: cannot read the .3dm file (damaged or unsupported)")
    return f


def _layer_paths(f: "rhino3dm.File3dm") -> dict:
    return {i: (lay.FullPath or lay.Name) for i, lay in enumerate(f.Layers)}


def _on_layer(path: str, layer: Optional[str]) -> bool:
    """Whether a layer of full path ``path`` is ``layer`` (its full path or its own name, any
    case) or below it; always when ``layer`` is None."""
    if layer is None:
        return True
    want = layer.strip().lower()
    full = path.lower()
    return full == want or full.rsplit("::", 1)[-1] == want or full.startswith(want + "::")


def mesh_objects(f: "rhino3dm.File3dm", *, layer: Optional[str] = None,
                 name: Optional[str] = None) -> list:
    """Mesh objects of a model as (object, name-or-'' , layer path), optionally filtered.

    ``layer`` matches a layer's full path (``Parent::Child``) or its short name, case-insensitive,
    and includes its sub-layers; ``name`` matches the object name exactly (case-insensitive).
    Block (instance definition) geometry and the per-class meshes of an earlier equiclass run
    (layers ``<name>::classes::Cnn``) are never selected.
    """
    paths = _layer_paths(f)
    out = []
    for o in f.Objects:
        g, a = o.Geometry, o.Attributes
        if not isinstance(g, rhino3dm.Mesh) or a.IsInstanceDefinitionObject:
            continue
        if g.GetUserString("equiclass.class"):  # a per-class copy written by an earlier run
            continue
        lp = paths.get(a.LayerIndex, "")
        if not _on_layer(lp, layer):
            continue
        if name is not None and (a.Name or "").strip().lower() != name.strip().lower():
            continue
        out.append((o, a.Name or "", lp))
    return out


# ---------------------------------------------------------------------------------------------
# writing results into a model

#: layers an equiclass run writes under each result: curves there are results, never inputs
_RESULT_LAYERS = ("panels", "classes", "outlines", "labels", "nesting")


def _result_layer_indices(f: "rhino3dm.File3dm") -> set:
    """Layers under a parent written by an earlier equiclass run (it has ``panels`` and
    ``outlines`` sub-layers), with their sub-layers."""
    layers = list(f.Layers)
    kids: dict = {}
    for lay in layers:
        kids.setdefault(str(lay.ParentLayerId), set()).add(lay.Name)
    parents = {pid for pid, names in kids.items() if {"panels", "outlines"} <= names}
    out = set()
    for i, lay in enumerate(layers):
        lay_j = lay
        while lay_j is not None:
            if str(lay_j.ParentLayerId) in parents and lay_j.Name in _RESULT_LAYERS:
                out.add(i)
                break
            pid = str(lay_j.ParentLayerId)
            lay_j = next((x for x in layers if str(x.Id) == pid), None)
    return out


def polyline_sets(f: "rhino3dm.File3dm", *, layer: Optional[str] = None,
                  name: Optional[str] = None) -> list:
    """Closed polylines of a model that make polygon meshes (``polygons=True``): the curves of one
    group are one mesh, the ungrouped ones one mesh per layer.  Returns a list of
    (objects, name, layer path) in file order; name is the group's name (or the layer's short
    name).  ``layer``/``name`` filter as in :func:`mesh_objects` (``name`` matches group names).
    Open curves, curves that are not polylines, block geometry and the curves of an earlier
    equiclass run (its ``outlines``/``nesting`` layers, curves with a ``sides`` user string) are
    never selected."""
    paths = _layer_paths(f)
    skip_layers = _result_layer_indices(f)
    group_names = {i: (g.Name or f"group{i + 1:02d}") for i, g in enumerate(f.Groups)}
    sets: dict = {}
    for o in f.Objects:
        g, a = o.Geometry, o.Attributes
        if not isinstance(g, rhino3dm.Curve) or a.IsInstanceDefinitionObject:
            continue
        if a.LayerIndex in skip_layers or g.GetUserString("sides") or a.GetUserString("sides"):
            continue
        if not (g.IsClosed and g.IsPolyline()):
            continue
        lp = paths.get(a.LayerIndex, "")
        if not _on_layer(lp, layer):
            continue
        groups = list(a.GetGroupList() or ())
        if groups:
            key = ("group", int(groups[0]))
            label = group_names.get(int(groups[0]), f"group{int(groups[0]) + 1:02d}")
        else:
            key = ("layer", a.LayerIndex)
            label = lp.rsplit("::", 1)[-1] or "polylines"
        if name is not None and (key[0] != "group" or label.strip().lower() != name.strip().lower()):
            continue
        sets.setdefault(key, ([], label, lp))[0].append(o)
    return list(sets.values())


def _clean_name(s: str) -> str:
    s = re.sub(r"[\x00-\x1f]", "", s or "").replace("::", "_").strip()
    s = s.strip("([{}])")  # Rhino refuses layer names starting with these
    return s.strip()


def _find_layer(f, name: str, parent_id: str) -> Optional[int]:
    for i, lay in enumerate(f.Layers):
        if lay.Name == name and str(lay.ParentLayerId) == str(parent_id):
            return i
    return None


def _ensure_layer(f, name: str, parent_id: str = _NIL, color=PARENT_COLOR) -> tuple:
    """Index and id of the layer ``name`` under ``parent_id``, created when missing."""
    i = _find_layer(f, name, parent_id)
    if i is None:
        lay = rhino3dm.Layer()
        lay.Name = name
        lay.Color = tuple(color)
        if str(parent_id) != _NIL:
            lay.ParentLayerId = parent_id
        i = f.Layers.Add(lay)
        if i < 0:
            raise Model3dmError(f"cannot add layer {name!r}")
    return i, str(f.Layers[i].Id)


def _attrs(layer_index: int, name: str, color=None, user: Optional[Mapping[str, str]] = None,
           copy_from=None) -> "rhino3dm.ObjectAttributes":
    a = rhino3dm.ObjectAttributes()
    a.LayerIndex = layer_index
    a.Name = name
    if copy_from is not None:
        for k, v in copy_from.GetUserStrings():
            a.SetUserString(k, v)
    if color is None:
        a.ColorSource = rhino3dm.ObjectColorSource.ColorFromLayer
    else:
        a.ObjectColor = tuple(color)
        a.ColorSource = rhino3dm.ObjectColorSource.ColorFromObject
    for k, v in (user or {}).items():
        a.SetUserString(k, v)
    return a


def _mesh(V: np.ndarray, F: np.ndarray) -> "rhino3dm.Mesh":
    """A rhino3dm.Mesh of double-precision vertices, faces and vertex normals, decoded from the
    archive written from the arrays (one call, not one per vertex and face)."""
    return rhino3dm.CommonObject.Decode(mesh_dict(V, F, vertex_normals(V, F)))


def _fmt(x: float) -> float:
    return float(f"{float(x):.12g}")


def class_name(i: int) -> str:
    return f"C{int(i):02d}"


def _taken(f, name: str) -> bool:
    """A top-level layer ``name`` that already holds equiclass results (a file processed before)."""
    i = _find_layer(f, name, _NIL)
    if i is None:
        return False
    pid = str(f.Layers[i].Id)
    return any(_find_layer(f, sub, pid) is not None for sub in ("panels", "classes", "outlines"))


def _unique_parent_name(f, wanted: str, used: set) -> str:
    """The object's name as a layer name, made unique within this run; an existing layer of that
    name is reused as the parent unless it already holds results of an earlier run."""
    base = _clean_name(wanted) or "mesh"
    name, k = base, 2
    while name.lower() in used or _taken(f, name):
        name = f"{base}_{k}"
        k += 1
    used.add(name.lower())
    return name


NestingLike = Union[None, bool, Mapping[str, Any]]


def add_result_to_model(f: "rhino3dm.File3dm", result: Result, name: str, *,
                        source_attributes=None, spacing: Optional[float] = None,
                        beside_x: Optional[float] = None, nesting: NestingLike = None,
                        labels: bool = True, bulk: Optional[records.Bulk] = None) -> dict:
    """Add the layers and objects of one result to model ``f`` (see the module docstring).

    ``source_attributes``: the processed object's attributes; their user strings are copied onto
    the panels mesh.  ``beside_x``: start the outline grid right of this x (default: right of the
    result's own vertices); the sheet layouts go right of the outlines.  ``nesting``: None for the
    default sheet (3210 x 6000 mm in the model's units), a mapping of :func:`equiclass.fab.nest`
    options (``sheet``, ``kerf``, ``margin``, ``spacing``, ``one_sided``, ``method``; lengths in
    model units; and ``max_panels``), or False for no ``nesting`` layer.  ``labels``: add the ``labels`` layer.
    ``bulk``: an :class:`equiclass.io.records.Bulk` that takes the labels' and the nesting parts'
    objects instead of ``f`` (the writers of this module splice them into the archive; see
    :mod:`equiclass.io.records`).

    Returns a dict of what was added: {"parent": layer name, "panels": id, "classes": [ids],
    "outlines": [ids], "outlines_xmax": float or None, "labels": [ids], "nesting": [ids],
    "layout": the Layout or None, "xmax": right-most x of everything laid beside the model or None,
    "warnings": [str]}.  Bad nesting options raise ``equiclass.fab.NestingError`` (a ValueError)
    before anything is added; a panel that does not fit on the sheet only gives a warning.
    """
    units = f.Settings.ModelUnitSystem
    layout, nest_warnings = None, []
    if nesting is not False:
        opts = None if nesting is None or nesting is True else nesting
        nest_options(opts, units)          # bad options fail before the model is touched
    V = np.asarray(result.vertices, float)
    Fc = np.asarray(result.faces, np.int64)
    is_poly = result.is_polygonal     # planar polygon panels
    face_class = np.asarray(result.labels, np.int64).reshape(-1)
    if len(face_class) != len(Fc):
        raise Model3dmError(f"{name}: the result has {len(face_class)} labels for {len(Fc)} faces")
    k = len(result.classes)
    if len(face_class) and (face_class.min() < 0 or face_class.max() >= k):
        raise Model3dmError(f"{name}: face labels must be class ids 0..{k - 1}")
    if nesting is not False:
        layout, nest_warnings = nest_for_model(result, opts, units)
    colors = R.class_colors(k)
    js = {"labels": face_class.tolist(),
          "classes": [class_to_json(c, polygons=is_poly) for c in result.classes],
          "stats": _plain(result.stats), "warnings": list(result.warnings)}
    parent_i, parent_id = _ensure_layer(f, name, _NIL, PARENT_COLOR)
    panels_i, _ = _ensure_layer(f, "panels", parent_id, PANELS_COLOR)
    classes_i, classes_id = _ensure_layer(f, "classes", parent_id, PARENT_COLOR)
    outlines_i, _ = _ensure_layer(f, "outlines", parent_id, OUTLINES_COLOR)
    added = {"parent": name, "panels": None, "classes": [], "outlines": [], "outlines_xmax": None,
             "labels": [], "nesting": [], "layout": layout, "xmax": None,
             "warnings": list(nest_warnings)}

    # the optimized mesh, with the result on its geometry
    mesh = R.polygons_to_mesh(V, result.polygons()) if is_poly else _mesh(V, Fc)
    mesh.SetUserString("equiclass.labels", json.dumps(js["labels"]))
    mesh.SetUserString("equiclass.classes", json.dumps(js["classes"]))
    mesh.SetUserString("equiclass.stats", json.dumps(js["stats"]))
    mesh.SetUserString("equiclass.warnings", json.dumps(list(js["warnings"]) + nest_warnings))
    added["panels"] = str(f.Objects.AddMesh(mesh, _attrs(panels_i, name, copy_from=source_attributes)))

    # one layer per class, holding that class's faces
    for c, col in zip(result.classes, colors):
        cn = class_name(c.id)
        li, _ = _ensure_layer(f, cn, classes_id, col)
        sel = np.nonzero(face_class == c.id)[0]
        if len(sel) == 0:
            continue
        if is_poly:
            polys = [Fc[i, :result.sides[i]] for i in sel]
            used, inv = np.unique(np.concatenate(polys), return_inverse=True)
            cuts = np.cumsum([0] + [len(p) for p in polys])
            sub = R.polygons_to_mesh(V[used], [inv[cuts[i]:cuts[i + 1]] for i in range(len(polys))])
        else:
            used, inv = np.unique(Fc[sel], return_inverse=True)
            sub = _mesh(V[used], inv.reshape(-1, 3))
        user = {"equiclass.class": str(int(c.id)), "equiclass.count": str(int(len(sel))),
                "equiclass.mirrored": str(int(np.sum(np.asarray(result.mirrored)[sel])))
                if np.size(result.mirrored) == len(face_class) else str(int(c.mirrored)),
                "equiclass.faces": json.dumps(sel.tolist())}
        for kk, v in user.items():
            sub.SetUserString(kk, v)
        added["classes"].append(str(f.Objects.AddMesh(sub, _attrs(li, cn, user=user))))

    # outlines beside the model
    if k:
        bb = np.array([V.min(0), V.max(0)]) if len(V) else None
        if bb is not None and beside_x is not None:
            bb[1, 0] = max(bb[1, 0], float(beside_x))
        polys = layout_outlines(result.classes, bbox=bb, spacing=spacing)
        added["outlines_xmax"] = float(max(p[:, 0].max() for p in polys))
        for c, poly in zip(result.classes, polys):
            cn = class_name(c.id)
            cj = class_to_json(c)
            user = {"class": cn, "quantity": str(int(c.count)), "mirrored": str(int(c.mirrored)),
                    "edge_lengths": json.dumps([_fmt(x) for x in cj["edge_lengths"]]),
                    "area": repr(_fmt(c.area))}
            if is_poly:
                user["sides"] = str(int(len(cj["outline"])))
            if c.custom:
                user["custom"] = "true"
            curve = R.polyline_curve(poly, closed=True)
            for kk, v in user.items():
                curve.SetUserString(kk, v)
            added["outlines"].append(str(f.Objects.AddCurve(curve, _attrs(outlines_i, cn, user=user))))
            p = label_point(poly)
            dot = rhino3dm.TextDot(f"{cn} x{int(c.count)}", rhino3dm.Point3d(*map(float, p)))
            f.Objects.Add(dot, _attrs(outlines_i, f"{cn} label", user={"class": cn}))

    # a text dot with its panel label on every face
    if labels and len(Fc):
        labels_i, labels_id = _ensure_layer(f, "labels", parent_id, LABELS_COLOR)
        labs = labels_of(result)
        # every string made before the objects: the loop below is the rhino3dm calls alone
        texts = [lab.text for lab in labs]
        columns = (("label", texts), ("face", [str(int(lab.face)) for lab in labs]),
                   ("class", [class_name(lab.class_id) for lab in labs]),
                   ("instance", [str(int(lab.instance)) for lab in labs]),
                   ("mirrored", ["1" if lab.mirrored else "0" for lab in labs]),
                   ("corner_a", [str(int(lab.corner_a)) for lab in labs]))
        where = np.array([lab.position for lab in labs], float).reshape(-1, 3).tolist()
        added["labels"] = _add_dots(f, (labels_i, labels_id), texts, texts, where, columns,
                                    bulk=bulk)
    # the sheet layouts, right of the model, of beside_x and of the outlines
    right = [x for x in (added["outlines_xmax"], beside_x,
                         float(V[:, 0].max()) if len(V) else None) if x is not None]
    added["xmax"] = max(right) if right else None
    if layout is not None and layout.n_sheets:
        _add_nesting(f, layout, parent_id, added, x0=(added["xmax"] or 0.0) + sheet_gap(layout),
                     y0=float(V[:, 1].min()) if len(V) else 0.0, bulk=bulk)
    return added


def _user_setter(attrs) -> Callable[[str, str], None]:
    """``attrs.SetUserString`` for attributes reused from object to object (each added object
    copies them): a value the attributes hold already is not set again."""
    held: dict = {}

    def set_user(key: str, value: str) -> None:
        if held.get(key) != value:
            attrs.SetUserString(key, value)
            held[key] = value
    return set_user


def _add_dots(f, layer: tuple, texts: Sequence[str], names: Sequence[str], points: Sequence,
              columns: Sequence = (), bulk: Optional[records.Bulk] = None) -> list:
    """Text dots on a layer ((index, id)), ``columns`` the user strings as (key, [value per
    dot]); their ids.  Into ``bulk`` when given.  (``AddTextDot``: a third less than making each
    TextDot and adding it.)"""
    if bulk is not None:
        return bulk.dots(layer[1], layer[0], texts, names, points, columns)
    a = _attrs(layer[0], "")
    add, point, set_user = f.Objects.AddTextDot, rhino3dm.Point3d, _user_setter(a)
    keys = [k for k, _ in columns]
    values = [v for _, v in columns]
    ids = []
    for j, (text, name, (x, y, z)) in enumerate(zip(texts, names, points)):
        a.Name = name
        for k, v in zip(keys, values):
            set_user(k, v[j])
        ids.append(add(text, point(x, y, z), a))
    return [str(i) for i in ids]


def _point_lists(run: np.ndarray) -> list:
    """A rhino3dm.Point3dList of each polyline of an (n, k, 3) run (``AddPolyline`` of a point list
    makes the PolylineCurve with the fewest calls: a third less than a curve of Point3d)."""
    out = []
    for p in np.asarray(run, float).tolist():
        lst = rhino3dm.Point3dList(len(p))
        add = lst.Add
        for x, y, z in p:
            add(x, y, z)
        out.append(lst)
    return out


def _add_nesting(f, layout, parent_id: str, added: dict, x0: float, y0: float,
                 bulk: Optional[records.Bulk] = None) -> None:
    """Sheet borders (user strings on the attributes and the curve), parts (on the attributes:
    label, face, class, mirrored, sheet) and the text dots of part labels and sheet names; the
    parts and dots into ``bulk`` when given."""
    nesting_i, nesting_id = _ensure_layer(f, "nesting", parent_id, NESTING_COLOR)
    gap = sheet_gap(layout)
    runs = placed_sheet_runs(layout, x0, y0, gap)
    ids = added["nesting"]
    add_curve, add_polyline = f.Objects.AddCurve, f.Objects.AddPolyline
    parts = layout.parts
    if isinstance(parts, PartList):           # the columns from the layout's arrays
        col = parts.columns()
        face, cls, mir = col["face"].tolist(), col["class_id"].tolist(), col["mirrored"].tolist()
        text = parts.labels()
    else:
        face = [int(p.face) for p in parts]
        cls = [int(p.class_id) for p in parts]
        mir = [bool(p.mirrored) for p in parts]
        text = [p.label for p in parts]
    face = [str(int(v)) for v in face]
    cls = [class_name(c) for c in cls]
    mir = ["1" if m else "0" for m in mir]
    a = _attrs(nesting_i, "")
    set_user = _user_setter(a)
    r = 0                                     # the runs: per sheet its border, then its parts
    for s in layout.sheets:
        user = {"sheet": s.name, "width": repr(_fmt(s.width)), "height": repr(_fmt(s.height)),
                "parts": str(len(s.parts)), "yield": repr(_fmt(s.yield_)), "units": layout.units}
        curve = R.polyline_curve(runs[r][0], closed=True)
        r += 1
        for kk, v in user.items():
            curve.SetUserString(kk, v)
        ids.append(str(add_curve(curve, _attrs(nesting_i, s.name, user=user))))
        sheet_runs, n = [], 0                 # the runs of this sheet's parts
        while n < len(s.parts):
            sheet_runs.append(runs[r])
            n += len(runs[r])
            r += 1
        if bulk is not None:
            sel = list(s.parts)
            ids.extend(bulk.polylines(
                nesting_id, nesting_i, [p for run in sheet_runs for p in run],
                [text[i] for i in sel],
                (("label", [text[i] for i in sel]), ("face", [face[i] for i in sel]),
                 ("class", [cls[i] for i in sel]), ("mirrored", [mir[i] for i in sel]),
                 ("sheet", [s.name] * len(sel)))))
            continue
        lists = [pts for run in sheet_runs for pts in _point_lists(run)]
        out = []
        for i, pts in zip(s.parts, lists):
            a.Name = text[i]
            set_user("label", text[i])
            set_user("face", face[i])
            set_user("class", cls[i])
            set_user("mirrored", mir[i])
            set_user("sheet", s.name)
            out.append(add_polyline(pts, a))
        ids.extend(str(i) for i in out)
    # a dot's text is its label: named "<text> label", no user string needed
    dots = nesting_labels(layout, gap=gap)
    shift = np.array([float(x0), float(y0), 0.0])
    where = (np.array([p for _, p in dots], float).reshape(-1, 3) + shift).tolist()
    texts = [t for t, _ in dots]
    ids.extend(_add_dots(f, (nesting_i, nesting_id), texts, [t + " label" for t in texts], where,
                         bulk=bulk))
    xs = [float(r[:, :, 0].max()) for r in runs if len(r)]
    added["xmax"] = max([added["xmax"]] + xs if added["xmax"] is not None else xs)


def _archive_version(f, requested: Optional[int]) -> int:
    if requested is not None:
        v = int(requested)
        if v not in (5, 6, 7, 8):
            raise Model3dmError(f"the .3dm version must be 5, 6, 7 or 8, got {requested!r}")
        return v
    av = int(getattr(f, "ArchiveVersion", 0) or 0) // 10
    return av if av in (5, 6, 7, 8) else 8


def _write_model(f, path: Any, version: int, inputs: Sequence = (),
                 bulk: Optional[records.Bulk] = None) -> Path:
    """The model written to ``path`` atomically.  The archive is made in memory (``Encode``) and
    written at once: ``File3dm.Write`` writes a file chunk by chunk, seeking back for each chunk's
    length (420k system calls for BubbleShell's 8700 objects: half of its time); the objects are
    the same, and no temporary file's path is recorded in the model.  The objects of ``bulk`` go
    into the archive as records (:func:`equiclass.io.records.splice`), or, should the archive
    not be laid out as expected, are added to ``f`` and the model encoded again."""

    def write(tmp: str) -> None:
        if bulk is not None:
            records.add_to_model(f, bulk.for_rhino3dm())
        data = records.encode(f, version)
        if data and bulk is not None and len(bulk):
            try:
                data = records.splice(data, bulk, version)
            except ValueError:
                records.add_to_model(f, records.Bulk([g for g in bulk.groups if g.plain]))
                data = records.encode(f, version)
        if not data:
            raise Model3dmError(f"{Path(path).name}: rhino3dm could not write the file")
        with open(tmp, "wb") as fh:
            fh.write(data)
    try:
        return atomic_write(path, write, inputs=inputs)
    except (OSError, ValueError) as e:
        if isinstance(e, Model3dmError):
            raise
        raise Model3dmError(str(e)) from None


# ---------------------------------------------------------------------------------------------
# public entry points

def _discretize():
    from ..core import pipeline  # imported late: the io layer must import without the engine
    return pipeline.discretize


def process_3dm(input_path: Any, output_path: Any, options: Any = None, *,
                layer: Optional[str] = None, name: Optional[str] = None,
                progress: Optional[Callable[[dict], None]] = None, quads: str = "split",
                cancel: Any = None, time_budget: Optional[float] = None,
                version: Optional[int] = None, keep_original: bool = False,
                nesting: NestingLike = None, labels: bool = True) -> list:
    """Discretize the mesh objects of ``input_path`` and write the model to ``output_path``.

    options     : mapping (or Options) of discretize options, checked with ``parse_options``
    layer, name : process only meshes on this layer (full path or short name, sub-layers
                  included) / with this object name; other meshes are copied through unchanged
    progress    : called with the engine's progress dicts plus "object", "index", "total"
    quads       : "split" (along the shorter diagonal, with a warning) or "refuse"
    cancel      : a threading.Event passed to the engine
    time_budget : seconds for the whole file; each mesh gets at most what is left (and at most
                  ``options.time_limit``)
    version     : .3dm version to write (5..8); default: the input's (8 for older archives)
    keep_original: also keep each processed source mesh where it was (default: it is replaced)
    nesting     : the ``nesting`` layers' sheet options (see :func:`add_result_to_model`): None
                  for the default sheet in the file's units, False for no nesting layers
    labels      : add the ``labels`` layers (a text dot per face)

    Returns a list of (name, Result) in file order; name is the object's name, made unique and
    usable as a layer name ("mesh01", "mesh02", ... for unnamed objects); it is the name of the
    parent layer and of the panels mesh.  Raises Model3dmError (unreadable
    file, no mesh matched, output = input), OptionsError, or MeshError naming the object whose
    mesh cannot be processed; nothing is written then.
    """
    inp, outp = Path(input_path), Path(output_path)
    opts: Options = parse_options(options)
    if nesting is not False and nesting is not None and nesting is not True:
        nest_options(nesting)              # bad sheet options fail before any work
    if quads not in ("split", "refuse"):
        raise ValueError(f"quads must be 'split' or 'refuse', got {quads!r}")
    if outp.suffix.lower() != ".3dm":
        raise Model3dmError(f"the output {outp.name} must be a .3dm file")
    if same_file(inp, outp):
        raise Model3dmError(f"refusing to write over the input file {inp.name}; choose another "
                            "output path")
    if not outp.parent.is_dir():
        raise Model3dmError(f"the output folder {outp.parent} does not exist")
    f = read_3dm(inp)
    chosen = mesh_objects(f, layer=layer, name=name)
    # polygon panels: closed polylines (a group, or the ungrouped ones of a layer) make a mesh
    # too (rhino3dm has no n-gon API: a Rhino mesh's n-gons arrive as its triangles)
    plsets = polyline_sets(f, layer=layer, name=name) if opts.polygons else []
    if not chosen and not plsets:
        every = mesh_objects(f)
        if not every:
            raise Model3dmError(f"{inp.name}: the file has no mesh objects (surfaces, breps and "
                                "SubDs must be meshed in Rhino first" +
                                ("; no closed polylines either" if opts.polygons else
                                 "; closed polylines are read with the polygons option") + ")")
        layers = sorted({lp for _, _, lp in every})
        names = sorted({n for _, n, _ in every if n})
        what = []
        if layer is not None:
            what.append(f"layer {layer!r}")
        if name is not None:
            what.append(f"name {name!r}")
        raise Model3dmError(f"{inp.name}: no mesh object with {' and '.join(what)}; meshes are on "
                            f"layers {layers}" + (f" with names {names}" if names else ""))
    used_names: set = set()
    t0 = time.monotonic()
    jobs = []
    total = len(chosen)
    for idx, (obj, oname, lp) in enumerate(chosen):
        g = obj.Geometry
        label = _unique_parent_name(f, oname or f"mesh{idx + 1:02d}", used_names)
        try:
            vm = R.mesh_to_polygons(g) if opts.polygons else R.mesh_to_validated(g, quads=quads)
        except MeshError as e:
            raise MeshError(e.problem, f"{inp.name}, object {label!r} on layer {lp!r}: {e}",
                            e.indices, e.kind) from None
        jobs.append((obj, oname, label, vm))
    for objs, gname, lp in plsets:
        label = _unique_parent_name(f, gname, used_names)
        try:
            vm = polylines_to_polygons([o.Geometry for o in objs], tol=_weld_tolerance(f),
                                       what=f"polylines {label!r}")
        except MeshError as e:
            raise MeshError(e.problem, f"{inp.name}, polylines {label!r} on layer {lp!r}: {e}",
                            e.indices, e.kind) from None
        jobs.append((objs, gname, label, vm))
    total = len(jobs)
    results = []
    discretize = _discretize()
    for idx, (obj, oname, label, vm) in enumerate(jobs):
        kw = opts.to_dict()
        if time_budget is not None:
            left = float(time_budget) - (time.monotonic() - t0)
            kw["time_limit"] = max(0.5, min(float(kw["time_limit"]), left / (total - idx)))
        if progress is not None:
            def prog(d, _i=idx, _n=label):
                progress(dict(d, object=_n, index=_i, total=total))
            kw["progress"] = prog
        if cancel is not None:
            kw["cancel"] = cancel
        try:
            res = discretize(vm.vertices, vm.faces, **kw)
        except MeshError as e:
            raise MeshError(e.problem, f"{inp.name}, object {label!r}: {e}", e.indices,
                            e.kind) from None
        extra = [w for w in vm.warnings if w not in res.warnings]
        res.warnings = extra + list(res.warnings)
        results.append((label, res))
    # replace the processed meshes by their results; the outline grids go side by side, right
    # of every processed mesh, so that they never cover a mesh or each other
    cursor = max(float(np.max(r.vertices[:, 0])) for _, r in results if len(r.vertices))
    av = _archive_version(f, version)
    bulk = records.Bulk() if records.available(av) else None
    for (obj, oname, label, vm), (_, res) in zip(jobs, results):
        objs = obj if isinstance(obj, list) else [obj]
        attrs = objs[0].Attributes
        if not keep_original:
            for o in objs:
                f.Objects.Delete(o.Attributes.Id)
        added = add_result_to_model(f, res, label, source_attributes=attrs, beside_x=cursor,
                                    nesting=nesting, labels=labels, bulk=bulk)
        if added["xmax"] is not None:
            cursor = max(cursor, added["xmax"])
        res.warnings = list(res.warnings) + [w for w in added["warnings"] if w not in res.warnings]
    _write_model(f, outp, av, inputs=[inp], bulk=bulk)
    return results


def _weld_tolerance(f) -> Optional[float]:
    """The model's absolute tolerance (corners closer than it are one vertex), when set."""
    try:
        t = float(f.Settings.ModelAbsoluteTolerance)
    except (AttributeError, TypeError, ValueError):
        return None
    return t if math.isfinite(t) and t > 0 else None


_UNIT_NAMES = {"none": "None", "mm": "Millimeters", "millimeters": "Millimeters",
               "cm": "Centimeters", "centimeters": "Centimeters", "m": "Meters", "meters": "Meters",
               "km": "Kilometers", "in": "Inches", "inches": "Inches", "ft": "Feet", "feet": "Feet",
               "yd": "Yards", "yards": "Yards", "microns": "Microns", "um": "Microns"}


def _units(units: UnitsLike):
    if units is None:
        return None
    if isinstance(units, rhino3dm.UnitSystem):
        return units
    key = str(units).strip().lower()
    if key not in _UNIT_NAMES:
        raise Model3dmError(f"unknown units {units!r}; use one of {sorted(set(_UNIT_NAMES))}")
    return getattr(rhino3dm.UnitSystem, _UNIT_NAMES[key])


def write_result_3dm(path: Any, result: Result, name: str = "mesh", *, units: UnitsLike = None,
                     tolerance: Optional[float] = None, inputs: Sequence = (),
                     version: int = 8, spacing: Optional[float] = None,
                     nesting: NestingLike = None, labels: bool = True) -> Path:
    """Write one result (e.g. from an .obj) to a new .3dm file with the layers of
    :func:`process_3dm`.  ``units`` ("mm", "m", "in", ... or a rhino3dm.UnitSystem) and
    ``tolerance`` (model absolute tolerance) are set when given; ``inputs`` are never overwritten.
    ``nesting`` and ``labels`` as for :func:`add_result_to_model` (the default sheet is 3210 x
    6000 mm in ``units``; millimetres when no units are given).  A warning that the panels could not
    be nested is added to ``result.warnings``.
    """
    p = Path(path)
    if p.suffix.lower() != ".3dm":
        raise Model3dmError(f"the output {p.name} must be a .3dm file")
    f = rhino3dm.File3dm()
    u = _units(units)
    if u is not None:
        f.Settings.ModelUnitSystem = u
    if tolerance is not None:
        t = float(tolerance)
        if not math.isfinite(t) or t <= 0:
            raise Model3dmError(f"tolerance must be > 0, got {tolerance!r}")
        f.Settings.ModelAbsoluteTolerance = t
    av = _archive_version(f, version)
    bulk = records.Bulk() if records.available(av) else None
    added = add_result_to_model(f, result, _clean_name(name) or "mesh", spacing=spacing,
                                nesting=nesting, labels=labels, bulk=bulk)
    path = _write_model(f, p, av, inputs=inputs, bulk=bulk)
    result.warnings = list(result.warnings) + [w for w in added["warnings"] if w not in result.warnings]
    return path
