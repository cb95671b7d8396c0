"""The Hops protocol: component descriptions and the DataTree codec.

No Flask and no rhino3dm here: this module only knows the wire form of Hops and of
``compute_rhino3d`` (see ``docs/server.md``).  Geometry items are handed to the caller as the
parsed ``Encode()`` dict; the caller decodes them with rhino3dm.

Wire facts this module is built on:

* a component description is an ``IoResponseSchema``: ``Inputs`` and ``Outputs`` are always
  arrays; ``AtLeast == AtMost == 1`` is item access, ``AtLeast == 0`` makes an input optional
  (and, with ``AtMost`` > 1, a list);
* every input arrives as a tree ``{"ParamName", "InnerTree": {path: [item, ...]}}`` whose path
  keys may be ``"0"`` (old Hops, compute_rhino3d), ``"{0}"`` or ``"{0;3}"`` (Hops >= 0.16.1); an
  unconnected input is an empty tree;
* an item is ``{"type": <.NET type>, "data": <string>}``; compute_rhino3d sends no ``type`` and
  raw JSON values as ``data``;
* outputs go back as one tree per output, every time; integers as ``"3"`` (Hops uses
  ``int.Parse``), doubles as digits and an exponent with no decimal point (Hops uses
  ``double.Parse`` in the PC's culture: :func:`number_text`), text raw (Hops does not undo JSON
  escapes);
* errors and warnings travel in the envelope (``errors``/``warnings``), errors with a non-200 status
  so that Hops does not cache them.
"""
from __future__ import annotations

import codecs
import json
import math
import re
import uuid
from dataclasses import dataclass, field
from typing import Any, Iterable, Optional, Sequence

import numpy as np

from ..core.options import SPEC_BY_NAME

INT32_MAX = 2147483647

#: .NET type names written into output items, per ParamType.
TYPE_NAMES = {
    "Integer": "System.Int32",
    "Number": "System.Double",
    "Boolean": "System.Boolean",
    "Text": "System.String",
    "Point": "Rhino.Geometry.Point3d",
    "Mesh": "Rhino.Geometry.Mesh",
    "Curve": "Rhino.Geometry.PolylineCurve",
}

#: Geometry ParamTypes: items carry a rhino3dm ``Encode()`` dict serialized into a string.
GEOMETRY_TYPES = {"Mesh", "Curve", "Brep", "Surface", "SubD", "Geometry"}

ICON_SVG = (
    '<svg xmlns="http://www.w3.org/2000/svg" width="24" height="24" viewBox="0 0 24 24">'
    '<path d="M2 20 L8 6 L14 20 Z" fill="#3b7dd8" stroke="#1b3d6b" stroke-width="1"/>'
    '<path d="M8 6 L20 6 L14 20 Z" fill="#e8a33d" stroke="#6b4a1b" stroke-width="1"/>'
    '<path d="M14 20 L20 6 L22 20 Z" fill="#3b7dd8" stroke="#1b3d6b" stroke-width="1"/>'
    '</svg>')


class HopsError(ValueError):
    """A request that cannot be served.  ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400, code: str = "bad_request"):
        self.status = status
        self.code = code
        super().__init__(message)


class UnknownComponent(HopsError, KeyError):
    def __init__(self, name: str):
        known = ", ".join(sorted(COMPONENTS))
        super().__init__(f"no component named {name!r} on this server (known: {known})",
                         status=404, code="unknown_component")
        self.name = name

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


# --------------------------------------------------------------------------------------------
# component descriptions


@dataclass(frozen=True)
class InputParam:
    name: str
    nickname: str
    param_type: str
    description: str
    option: Optional[str] = None  # the options-schema name this input feeds
    required: bool = True
    many: bool = False            # list access
    tree: bool = False            # tree access: every branch in one request
    default: Any = None
    minimum: Any = None
    maximum: Any = None

    def to_json(self) -> dict:
        d = {"Name": self.name, "Nickname": self.nickname, "Description": self.description,
             "ParamType": self.param_type,
             "AtLeast": 1 if self.required else 0,
             "AtMost": INT32_MAX if (self.many or self.tree) else 1,
             "TreeAccess": self.tree}
        if self.default is not None:
            d["Default"] = self.default
        if self.minimum is not None:
            d["Minimum"] = self.minimum
        if self.maximum is not None:
            d["Maximum"] = self.maximum
        return d


@dataclass(frozen=True)
class OutputParam:
    name: str
    nickname: str
    param_type: str
    description: str

    def to_json(self) -> dict:
        # Hops reads Name/Nickname/ParamType; Description is for people reading the JSON
        return {"Name": self.name, "Nickname": self.nickname, "ParamType": self.param_type,
                "Description": self.description}


@dataclass(frozen=True)
class Component:
    name: str
    description: str
    inputs: tuple
    outputs: tuple
    icon: str = ICON_SVG

    def input(self, name: str) -> InputParam:
        for p in self.inputs:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def input_names(self) -> list:
        return [p.name for p in self.inputs]

    @property
    def output_names(self) -> list:
        return [p.name for p in self.outputs]

    def to_json(self) -> dict:
        return {"Uri": "/" + self.name, "Name": self.name, "Description": self.description,
                "CacheKey": None,
                "InputNames": self.input_names, "OutputNames": self.output_names,
                "Icon": self.icon,
                "Inputs": [p.to_json() for p in self.inputs],
                "Outputs": [p.to_json() for p in self.outputs],
                "Warnings": [], "Errors": []}


def _from_spec(option: str, name: str, nickname: str, param_type: str, description: str,
               *, default: Any = "spec", minimum: Any = "spec", maximum: Any = "spec",
               required: bool = True) -> InputParam:
    s = SPEC_BY_NAME[option]
    conv = int if param_type == "Integer" else (bool if param_type == "Boolean" else float)
    d = s.default if default == "spec" else default
    lo = s.minimum if minimum == "spec" else minimum
    hi = s.maximum if maximum == "spec" else maximum
    if param_type == "Integer" and hi is not None:
        hi = min(hi, INT32_MAX)
    return InputParam(name=name, nickname=nickname, param_type=param_type,
                      description=description, option=option, required=required,
                      default=None if d is None else conv(d),
                      minimum=None if lo is None else conv(lo),
                      maximum=None if hi is None else conv(hi))


def _discretize_component() -> Component:
    tol = SPEC_BY_NAME["tolerance"]
    inputs = (
        InputParam("Mesh", "M", "Mesh",
                   "Triangle mesh to discretize (quads: triangulate first)"),
        _from_spec("tolerance", "Tolerance", "T", "Number",
                   "Max panel gap, in % of the bounding-box diagonal (default "
                   f"{tol.default:g}); ignored when AbsTolerance > 0"),
        _from_spec("tolerance_abs", "AbsTolerance", "A", "Number",
                   "Max panel gap in model units; 0 = unused (use Tolerance)",
                   default=0.0, minimum=0.0),
        _from_spec("classes", "Classes", "K", "Integer", "Initial number of panel classes"),
        _from_spec("max_classes", "MaxClasses", "Kmax", "Integer",
                   "Never use more panel classes than this"),
        _from_spec("oriented", "Oriented", "Or", "Boolean",
                   "One-sided panels: a triangle is never matched to its mirror image",
                   minimum=None, maximum=None),
        InputParam("Fixed", "F", "Point",
                   "Optional: points (snapped to the nearest vertex) that must not move",
                   option="fixed", required=False, many=True),
        _from_spec("max_deviation", "MaxDeviation", "D", "Number",
                   "Optional: max distance from the original surface, in % of the diagonal "
                   "(always reported; enforced when given; 0 = unused)",
                   default=None, minimum=0.0, required=False),
        _from_spec("polygons", "Polygons", "Pg", "Boolean",
                   "Optional: keep quads as planar quad panels (instead of splitting them into "
                   "triangles); Outlines are then closed n-point polylines",
                   minimum=None, maximum=None, required=False),
        _from_spec("flips", "Flips", "Fl", "Boolean",
                   "Optional: may flip interior edges where the surface is nearly flat, kept "
                   "only when that gives fewer classes (the Mesh output then has the new faces)",
                   minimum=None, maximum=None, required=False),
    )
    outputs = (
        OutputParam("Mesh", "M", "Mesh", "Optimized mesh (moved vertices; with Flips, its faces flipped)"),
        OutputParam("Labels", "L", "Integer",
                    "Class id of each face of the output mesh (index into Outlines and Counts)"),
        OutputParam("Outlines", "O", "Curve",
                    "Canonical triangle of each class, laid flat for nesting: closed 4-point "
                    "polylines, Outlines[i] belongs to class i"),
        OutputParam("Counts", "C", "Integer", "Number of panels of each class"),
        OutputParam("Panels", "P", "Mesh",
                    "The canonical triangles placed on every face, one mesh coloured by class"),
        OutputParam("MaxGap", "G", "Number", "Largest panel gap, in model units"),
        OutputParam("Report", "R", "Text", "Summary: classes, gaps, deviation, time, warnings"),
        OutputParam("Sheets", "S", "Curve",
                    "Sheet layouts for cutting, laid flat beside the Outlines: per sheet its border "
                    "(3210 x 6000 mm in model units), then its parts (closed polylines through "
                    "corners A, B, C); empty, with a warning, when a panel does not fit"),
    )
    return Component(
        name="discretize",
        description=("Move the vertices of a triangle mesh so that every triangle is congruent to "
                     "one of a few panel types (Singh & Schaefer 2010). " + OUTPUT_HINTS),
        inputs=inputs, outputs=outputs)


#: what the outputs hold, in the component's description: Hops reads no output descriptions
#: (IoParamSchema has none), so this is the only place Grasshopper shows them
OUTPUT_HINTS = (
    "Outputs: Mesh = the optimized mesh (same faces, moved vertices); Labels[f] = the class of "
    "face f; Outlines[i] = class i's panel laid flat beside the model (a closed polyline); "
    "Counts[i] = the number of panels of class i; Panels = the class panels placed on every "
    "face, one mesh coloured by class; MaxGap = the largest gap between a face and its panel, in "
    "model units; Report = classes, gaps, deviation and warnings as text; Sheets = the panels "
    "nested on 3210 x 6000 mm sheets for cutting: each sheet's border, then its parts.")


def _discretize_polylines_component() -> Component:
    """The same component with the faces given as closed polylines (any number of sides): rhino3dm
    has no n-gon API, so a Rhino mesh's n-gons cannot reach the server whole; panelization tools
    output closed polylines anyway.  Every curve of the input, in every branch, is one face; corners
    closer than the document's absolute tolerance are welded into one polygon mesh."""
    base = _discretize_component()
    polylines = InputParam(
        "Polylines", "Pl", "Curve",
        "The panels as closed polylines (3 to 8 corners each), all branches together: corners "
        "within the document tolerance are welded into one polygon mesh; keeps quads and n-gons "
        "as planar panels", tree=True)
    inputs = (polylines,) + tuple(p for p in base.inputs if p.name not in ("Mesh", "Polygons", "Flips"))
    return Component(
        name="discretize_polylines",
        description=("Move the corners of polygon panels given as closed polylines (welded into "
                     "one mesh) so that every panel is planar and congruent to one of a few panel "
                     "types; face f of the outputs is the f-th polyline, branch by branch. "
                     + OUTPUT_HINTS),
        inputs=inputs, outputs=base.outputs)


COMPONENTS: dict = {"discretize": _discretize_component(),
                    "discretize_polylines": _discretize_polylines_component()}


def get_component(name: str) -> Component:
    c = COMPONENTS.get(name.strip("/"))
    if c is None:
        raise UnknownComponent(name)
    return c


def component_description(name: str = "discretize") -> dict:
    """The JSON body of ``GET /<name>``: the Hops ``IoResponseSchema`` of one component."""
    return get_component(name).to_json()


def component_list() -> list:
    """The JSON body of ``GET /``: what Hops' function manager lists."""
    return [c.to_json() for c in COMPONENTS.values()]


# --------------------------------------------------------------------------------------------
# tree paths

_PATH_RE = re.compile(r"^\{?\s*(\d+(?:\s*;\s*\d+)*)?\s*\}?$")


def parse_path(key: Any) -> tuple:
    """``"0"``, ``"{0}"``, ``"{0;3}"``, ``"0;3"`` -> tuple of ints; ``"{}"`` -> ``()``."""
    m = _PATH_RE.match(str(key).strip())
    if not m:
        raise HopsError(f"bad tree path {key!r}: expected something like '{{0}}' or '{{0;3}}'")
    inner = m.group(1)
    if not inner:
        return ()
    return tuple(int(p) for p in inner.split(";"))


def format_path(path: Sequence[int]) -> str:
    return "{" + ";".join(str(int(i)) for i in path) + "}"


# --------------------------------------------------------------------------------------------
# request decoding


#: JSON strings (with their escapes), removed before the nesting depth is measured; the loop is
#: unrolled (runs of plain characters, then one escape) so that a megabyte-long mesh string is one
#: match, not one alternation per character (0.3 s for a 50k-face mesh)
_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"?', re.S)


def json_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` / ``{`` in a JSON text (brackets inside strings ignored),
    measured without decoding, so that no recursion can fail on a hostile body."""
    b = np.frombuffer(_JSON_STRING.sub(b"", raw), np.uint8)
    step = (b == 0x5B).astype(np.int32) + (b == 0x7B) - (b == 0x5D) - (b == 0x7D)
    return int(np.cumsum(step).max()) if len(step) else 0


def load_json_body(raw: bytes, max_depth: Optional[int] = None) -> Any:
    """Parse a request body as JSON whatever its Content-Type (compute_rhino3d sends none);
    a body nested deeper than ``max_depth`` is refused before it is decoded."""
    if not raw:
        raise HopsError("the request body is empty; expected JSON")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise HopsError("the request body is not UTF-8 text; expected JSON") from None
    if max_depth is not None:
        depth = json_depth(raw)
        if depth > max_depth:
            raise HopsError(f"the request body is nested {depth} levels deep; this server accepts "
                            f"at most {max_depth}", code="too_deep")
    try:
        return json.loads(text)
    except RecursionError:
        raise HopsError("the request body is nested too deeply", code="too_deep") from None
    except ValueError as e:
        raise HopsError(f"the request body is not valid JSON: {e}") from None


@dataclass
class Item:
    """One raw input item: where it sat in the tree and what it carried."""
    path: tuple
    index: int
    type: Optional[str]
    data: Any


@dataclass
class SolveRequest:
    """A decoded ``POST /solve`` (or ``/grasshopper``) body."""
    pointer: str
    trees: dict                      # input name -> list of Item (path order, then item order)
    model_units: Optional[str] = None
    absolute_tolerance: Optional[float] = None
    angle_tolerance: Optional[float] = None
    unknown_inputs: list = field(default_factory=list)
    #: ``cachesolve`` (Hops' "Cache On Server"): False solves again rather than answer from the cache
    cache_solve: bool = True


def _strip_prefix(name: str) -> str:
    for p in ("RH_IN:", "RH_OUT:"):
        if name.startswith(p):
            return name[len(p):]
    return name


def parse_solve_request(body: Any, component: Optional[Component] = None,
                        pointer: Optional[str] = None) -> SolveRequest:
    """Split a solve body into per-input item lists.

    Accepts any tree path key, empty trees, missing trees, extra trees (reported in
    ``unknown_inputs``), items with or without ``type``.  Raises HopsError for shapes that are not
    a Hops/compute schema at all.
    """
    if not isinstance(body, dict):
        raise HopsError(f"the solve body must be a JSON object, got {type(body).__name__}")
    if pointer is None:
        pointer = body.get("pointer")
        if not isinstance(pointer, str) or not pointer.strip("/"):
            raise HopsError("the solve body has no 'pointer' naming the component to run "
                            f"(known: {', '.join(sorted(COMPONENTS))})", status=404,
                            code="unknown_component")
    if component is None:
        component = get_component(pointer)
    values = body.get("values", [])
    if values is None:
        values = []
    if not isinstance(values, list):
        raise HopsError("'values' must be a list of data trees")
    names = set(component.input_names)
    trees: dict = {n: [] for n in component.input_names}
    unknown = []
    for ti, tree in enumerate(values):
        if not isinstance(tree, dict) or not isinstance(tree.get("ParamName"), str):
            raise HopsError(f"values[{ti}] is not a data tree (an object with 'ParamName' and "
                            "'InnerTree')")
        name = _strip_prefix(tree["ParamName"])
        inner = tree.get("InnerTree") or {}
        if not isinstance(inner, dict):
            raise HopsError(f"the InnerTree of input {name!r} must be an object of path -> items")
        if name not in names:
            unknown.append(name)
            continue
        branches = []
        for key, items in inner.items():
            path = parse_path(key)
            if items is None:
                items = []
            if not isinstance(items, list):
                raise HopsError(f"input {name!r}, branch {key!r}: expected a list of items")
            branches.append((path, items))
        branches.sort(key=lambda b: b[0])
        out = trees[name]
        for path, items in branches:
            for i, it in enumerate(items):
                if isinstance(it, dict) and "data" in it:
                    out.append(Item(path, i, it.get("type"), it["data"]))
                else:
                    raise HopsError(f"input {name!r}, branch {format_path(path)}, item {i}: "
                                    "expected an object with 'data'")
    return SolveRequest(pointer=component.name, trees=trees,
                        model_units=body.get("modelunits") if isinstance(body.get("modelunits"), str)
                        else None,
                        absolute_tolerance=_opt_float(body.get("absolutetolerance")),
                        angle_tolerance=_opt_float(body.get("angletolerance")),
                        unknown_inputs=unknown,
                        cache_solve=body.get("cachesolve") is not False)


def _opt_float(x: Any) -> Optional[float]:
    if isinstance(x, bool) or x is None:
        return None
    try:
        f = float(x)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if math.isfinite(f) and f > 0 else None


#: JSON held in a string inside the body (an item's data) may nest at most this deep
INNER_MAX_DEPTH = 32


def loads_inner(text: str) -> Any:
    """json.loads for JSON inside a JSON string (Hops item data), with a nesting limit:
    ValueError when it is not JSON or nests deeper than :data:`INNER_MAX_DEPTH`."""
    if json_depth(text.encode("utf-8", "surrogatepass")) > INNER_MAX_DEPTH:
        raise ValueError(f"nested deeper than {INNER_MAX_DEPTH} levels")
    return json.loads(text)


def _unquote(data: Any) -> Any:
    """A Hops string payload holding a JSON scalar ("5", "0.5", "true", "\\"text\\"") -> value."""
    if isinstance(data, str):
        s = data.strip()
        try:
            return loads_inner(s)
        except ValueError:
            return s.strip('"')
    return data


def decode_number(data: Any, what: str) -> float:
    v = _unquote(data)
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise HopsError(f"{what}: expected a number, got {_short(data)}")
    try:
        x = float(v)
    except (ValueError, OverflowError):
        raise HopsError(f"{what}: expected a finite number, got {_short(data)}") from None
    if not math.isfinite(x):
        raise HopsError(f"{what}: expected a finite number, got {_short(data)}")
    return x


def decode_integer(data: Any, what: str) -> int:
    x = decode_number(data, what)
    if x != int(x):
        raise HopsError(f"{what}: expected a whole number, got {_short(data)}")
    return int(x)


def decode_boolean(data: Any, what: str) -> bool:
    v = _unquote(data)
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)) and v in (0, 1):
        return bool(v)
    if isinstance(v, str) and v.strip().lower() in ("true", "false"):
        return v.strip().lower() == "true"
    raise HopsError(f"{what}: expected true or false, got {_short(data)}")


def decode_point(data: Any, what: str) -> Any:
    """A Point3d (``{"X":..,"Y":..,"Z":..}``), an [x, y, z] list, or a vertex index (int)."""
    v = _unquote(data)
    if isinstance(v, dict):
        low = {str(k).lower(): val for k, val in v.items()}
        try:
            p = tuple(float(low[c]) for c in "xyz")
        except (KeyError, TypeError, ValueError, OverflowError):
            raise HopsError(f"{what}: expected a point {{X, Y, Z}}, got {_short(data)}") from None
    elif isinstance(v, (list, tuple)) and len(v) == 3 and not any(isinstance(c, bool) for c in v):
        try:
            p = tuple(float(c) for c in v)
        except (TypeError, ValueError, OverflowError):
            raise HopsError(f"{what}: expected a point [x, y, z], got {_short(data)}") from None
    elif isinstance(v, int) and not isinstance(v, bool) and v >= 0:
        return int(v)
    else:
        raise HopsError(f"{what}: expected a point, got {_short(data)}")
    if not all(math.isfinite(c) for c in p):
        raise HopsError(f"{what}: point coordinates must be finite, got {_short(data)}")
    return p


def decode_geometry_dict(data: Any, what: str) -> dict:
    """The ``Encode()`` dict of a geometry item (``data`` is a JSON string, or already a dict)."""
    v = data
    if isinstance(v, str):
        try:
            v = loads_inner(v)
        except ValueError:
            raise HopsError(f"{what}: the geometry data is not JSON (expected the output of "
                            "rhino3dm Encode() / RhinoCommon ToJSON)") from None
        if isinstance(v, str):  # doubly serialized
            try:
                v = loads_inner(v)
            except ValueError:
                pass
    if not isinstance(v, dict) or not any(str(k).lower() == "data" for k in v):
        raise HopsError(f"{what}: expected encoded geometry "
                        "({\"version\", \"archive3dm\", \"opennurbs\", \"data\"}), "
                        f"got {_short(data)}")
    return v


def _short(x: Any, n: int = 80) -> str:
    s = repr(x)
    return s if len(s) <= n else s[:n] + "..."


def rhino_type_name(item_type: Optional[str]) -> Optional[str]:
    """``"Rhino.Geometry.NurbsCurve"`` -> ``"NurbsCurve"``; None stays None."""
    if not item_type:
        return None
    return str(item_type).rsplit(".", 1)[-1]


# --------------------------------------------------------------------------------------------
# response encoding


def encode_item(param_type: str, value: Any, type_name: Optional[str] = None) -> dict:
    """One output item.  Geometry values are ``Encode()`` dicts or already serialized strings."""
    t = type_name or TYPE_NAMES.get(param_type, "System.String")
    if param_type == "Integer":
        return {"type": t, "data": str(int(value))}
    if param_type == "Number":
        return {"type": t, "data": number_text(value)}
    if param_type == "Boolean":
        return {"type": t, "data": "true" if value else "false"}
    if param_type == "Text":
        text = hops_text(str(value))
        if text.strip().startswith("{") and "\\" in text:
            # GooFromResthopperObject runs Regex.Unescape on such text (its Trim() first, so a
            # leading space does not help): a doubled backslash comes back as one
            text = text.replace("\\", "\\\\")
        return {"type": t, "data": text}
    if param_type == "Point":
        x, y, z = (float(c) for c in value)
        return {"type": t, "data": json.dumps({"X": x, "Y": y, "Z": z})}
    if param_type in GEOMETRY_TYPES:
        data = value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
        return {"type": t, "data": data}
    raise ValueError(f"no encoding for ParamType {param_type!r}")


class Raw:
    """Output items as JSON text made once (a result's large outputs: 50k curves, a mesh of 150k
    vertices), written into an answer as they are by :func:`dumps`; ``count`` is the number of
    items.  Build with :func:`raw_items` or :func:`archive_items`."""
    __slots__ = ("text", "count")

    def __init__(self, text: str, count: int):
        self.text = text
        self.count = int(count)

    def __len__(self) -> int:
        return self.count

    def items(self) -> list:
        """The item dicts (what ``json.loads`` of the answer gives)."""
        return json.loads(self.text)

    def __repr__(self) -> str:
        return f"Raw({self.count} items, {len(self.text)} characters)"


def raw_items(items: Sequence[dict]) -> Raw:
    """:class:`Raw` of item dicts (:func:`encode_item`)."""
    return Raw(json.dumps(list(items), separators=(",", ":"), allow_nan=False), len(items))


def int_items(values: Iterable[int]) -> Raw:
    """:class:`Raw` of ``Integer`` items (what :func:`encode_item` writes, without a dict each)."""
    t = TYPE_NAMES["Integer"]
    vals = [int(v) for v in values]
    body = ",".join(f'{{"type":"{t}","data":"{v}"}}' for v in vals)
    return Raw("[" + body + "]", len(vals))


def archive_items(param_type: str, rows: Sequence, lead: str, end: str,
                  type_name: Optional[str] = None) -> Raw:
    """:class:`Raw` of geometry items whose data are ``lead + base64 + end`` (the JSON text of an
    ``Encode()`` dict; ``equiclass.io.archive.json_parts``), the base64 given as runs of ASCII
    rows: each run an (n, W) uint8 array (one row per item, the runs in item order).  The text is
    what ``json.dumps`` writes for the :func:`encode_item` dicts, made with array operations."""
    t = type_name or TYPE_NAMES.get(param_type, "System.String")
    mark = "\x00"
    text = json.dumps({"type": t, "data": lead + mark + end}, separators=(",", ":"))
    halves = text.split(json.dumps(mark)[1:-1])
    if len(halves) != 2:
        raise ValueError("lead and end must not hold a NUL character")
    pre_b = np.frombuffer(halves[0].encode("ascii"), np.uint8)
    post_b = np.frombuffer((halves[1] + ",").encode("ascii"), np.uint8)
    rows = [np.asarray(B, np.uint8) for B in rows]
    if any(B.ndim != 2 for B in rows):
        raise ValueError("base64 rows must have shape (n, W)")
    widths = [len(pre_b) + B.shape[1] + len(post_b) for B in rows]
    count = sum(len(B) for B in rows)
    if not count:
        return Raw("[]", 0)
    # one buffer: "[" then every item and its comma, the last comma made "]"
    buf = np.empty(1 + sum(len(B) * w for B, w in zip(rows, widths)), np.uint8)
    buf[0] = ord("[")
    at = 1
    for B, w in zip(rows, widths):
        if not len(B):
            continue
        M = buf[at:at + len(B) * w].reshape(len(B), w)
        M[:, :len(pre_b)] = pre_b
        M[:, len(pre_b):len(pre_b) + B.shape[1]] = B
        M[:, len(pre_b) + B.shape[1]:] = post_b
        at += len(B) * w
    buf[-1] = ord("]")
    return Raw(codecs.ascii_decode(memoryview(buf))[0], count)


def dumps(body: Any, default=None) -> str:
    """``json.dumps(body)`` (compact, no NaN) with every :class:`Raw` written as its text."""
    raws: list = []
    token = None

    def hook(o):
        nonlocal token
        if isinstance(o, Raw):
            if token is None:
                token = "raw-" + uuid.uuid4().hex
            raws.append(o.text)
            return f"{token}:{len(raws) - 1}"
        if default is not None:
            return default(o)
        raise TypeError(f"Object of type {type(o).__name__} is not JSON serializable")
    text = json.dumps(body, allow_nan=False, separators=(",", ":"), default=hook)
    if not raws:
        return text
    parts = text.split(f'"{token}:')
    out = [parts[0]]
    for p in parts[1:]:
        i, _, rest = p.partition('"')
        out.append(raws[int(i)])
        out.append(rest)
    return "".join(out)


def number_text(value: Any) -> str:
    """A double as digits and an exponent, with no decimal point: ``9.68728696613681`` ->
    ``"968728696613681E-14"``, ``0.05`` -> ``"5E-2"``, ``3.0`` -> ``"3"``.  Hops reads a Number
    output with ``double.Parse(data)`` in the PC's culture (RD:657), i.e. NumberStyles.Float |
    AllowThousands: in de-DE "9.68" would read as 968 ('.' is the group separator there), in
    fr-FR it throws.  Digits, 'E' and '-' read the same in every culture whose negative sign is
    '-' or a one-character minus (sv-SE's U+2212 accepts '-' too); the shortest digits that give
    the double back exactly (``repr``), so every JSON and Python client reads the same value."""
    f = float(value)
    if not math.isfinite(f):
        raise ValueError(f"cannot send the non-finite number {f!r} to Grasshopper")
    if f == 0.0:
        return "-0" if math.copysign(1.0, f) < 0 else "0"
    mantissa, _, exp = repr(f).lower().partition("e")
    sign = "-" if mantissa.startswith("-") else ""
    whole, _, frac = mantissa.lstrip("-").partition(".")
    digits = (whole + frac).lstrip("0")
    e = int(exp or 0) - len(frac)
    stripped = digits.rstrip("0")
    e += len(digits) - len(stripped)
    return f"{sign}{stripped}" + (f"E{e}" if e else "")


def hops_text(s: str) -> str:
    """Text that arrives in Grasshopper as written: ASCII, no surrounding quotes (Hops trims
    them); a Text output item also has its backslashes doubled where Hops would regex-unescape
    it (:func:`encode_item`)."""
    s = (s.replace("\u2264", "<=").replace("\u2265", ">=").replace("\u00b0", " deg")
         .replace("\u2013", "-").replace("\u2014", "-").replace("\u00d7", "x"))
    s = s.encode("ascii", "replace").decode("ascii")
    return s.strip('"')


def output_tree(name: str, branches: dict) -> dict:
    """``{"ParamName": name, "InnerTree": {"{0}": [...], ...}}``; ``branches`` maps path -> items
    (a list, or :class:`Raw` items kept as they are)."""
    return {"ParamName": name,
            "InnerTree": {format_path(p) if not isinstance(p, str) else p:
                          items if isinstance(items, Raw) else list(items)
                          for p, items in branches.items()}}


def envelope(component: Optional[Component], values: Iterable[dict] = (),
             errors: Sequence[str] = (), warnings: Sequence[str] = (),
             request: Optional[SolveRequest] = None) -> dict:
    """The solve response body (a compute ``Schema``)."""
    body = {"pointer": component.name if component else None,
            "values": list(values),
            "warnings": [hops_text(w) for w in warnings],
            "errors": [hops_text(e) for e in errors]}
    if request is not None:
        if request.model_units:
            body["modelunits"] = request.model_units
        if request.absolute_tolerance:
            body["absolutetolerance"] = request.absolute_tolerance
    return body


def error_envelope(message: str, component: Optional[Component] = None) -> dict:
    return envelope(component, errors=[message])
