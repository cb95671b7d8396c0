"""Build the Grasshopper definitions in this folder from the server's own component description.

    python gh_definitions/generate.py            # (re)write the .ghx files next to this script
    python gh_definitions/generate.py --check    # exit 1 if a committed file differs from a fresh build

Identical copies go into the package (``server/equiclass/data/``), where ``equiclass serve`` finds the
definition when equiclass is installed from a wheel.

Hops re-attaches wires by input/output *Name*, so every name, type and slider range in the files comes
from ``equiclass.app.hops.component_description(endpoint)`` -- the same dict ``GET /discretize`` (or
``GET /discretize_polylines``) returns.  Nothing about a component is written here by hand, so the
files cannot drift from the server.

The XML follows GH_IO's archive layout (Grasshopper's own ``.ghx`` writer): ``<items count=N>`` and
``<chunks count=N>`` hold exactly N children, items are sorted by name then index, empty chunks are
written ``<chunk name="X" />``, and wires are stored on the receiving side as ``Source`` items holding the
upstream parameter's ``InstanceGuid``.  Instance GUIDs are uuid5 of fixed keys, so a rebuild is
byte-for-byte identical.
"""
from __future__ import annotations

import argparse
import math
import sys
import textwrap
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional
from xml.sax.saxutils import escape

HERE = Path(__file__).resolve().parent
#: the package's data folder: installed copies of the definitions (``equiclass serve`` prints their path)
PACKAGE_DATA = HERE.parent / "server" / "equiclass" / "data"
ENDPOINT = "discretize"

# --- type ids of Grasshopper objects (GUIDs of the classes, the same in every file) -------------------
HOPS_COMPONENT = "c69bb52c-88ba-4640-b69f-188d111029e8"
HOPS_LIBRARY = "82cb7266-a8bc-4d3e-99f6-b91504c7117f"
NUMBER_SLIDER = "57da07bd-ecab-415d-9d86-af36d7073abc"
BOOLEAN_TOGGLE = "2e78987b-9dfb-42a2-8b76-3923ac8bd91a"
PANEL = "59e0b89a-e487-49f8-bab8-b5bab16be14c"
GROUP = "c552a431-af5b-46a9-a8a4-0fcbc27ef596"

#: Hops ``ParamType`` (matched case-insensitively against the GH param TypeName) -> GH param class id,
#: GH param class name and its stock description.
PARAM_TYPES = {
    "mesh": ("1e936df3-0eea-4246-8549-514cb8862b7a", "Mesh", "Contains a collection of polygon meshes"),
    "number": ("3e8ca6be-fda8-4aaf-b5c0-3c54c8bb7312", "Number",
               "Contains a collection of floating point numbers"),
    "integer": ("2e3ab970-8545-46bb-836c-1c11e5610bce", "Integer",
                "Contains a collection of integer numbers"),
    "boolean": ("cb95db89-6165-43b6-9c41-5702bc5bf137", "Boolean", "Contains a collection of boolean values"),
    "point": ("fbac3e32-f100-4292-8692-77240a42fd1a", "Point",
              "Contains a collection of three-dimensional points"),
    "curve": ("d5967b9f-e8ee-436b-a8ad-29fdcecf32d5", "Curve", "Contains a collection of generic curves"),
    "text": ("3ede854e-c753-40eb-84cb-b48008f14fd4", "Text", "Contains a collection of text fragments"),
    "brep": ("919e146f-30ae-4aae-be34-4d72f555e7da", "Brep", "Contains a collection of Breps"),
    "surface": ("deaf8653-5528-4286-807c-3de8b8dad781", "Surface",
                "Contains a collection of generic surfaces"),
}

#: Input types whose server Default is written as the Hops input's PersistentData.
PERSISTENT_TYPES = ("number", "integer", "boolean")

#: Hops' access rules (HopsComponent.AccessFromInput): item, list or tree; GH's ``Access`` values.
ITEM, LIST, TREE = 0, 1, 2

#: Inputs the definition drives with a slider or a toggle (the others keep the server's defaults).
SLIDER_INPUTS = ("Tolerance", "Classes", "MaxClasses")
TOGGLE_INPUTS = ("Oriented",)
#: Any other Boolean input with a Default gets a toggle too (set to the Default), after these.
#: Outputs also shown in a panel by the list definition, to compare the meshes' numbers.
LIST_PANELS = ("Counts", "MaxGap")
#: A slider spanning a huge declared range (e.g. 1..100000 classes) cannot be dragged to a useful value;
#: it spans at most this many multiples of its default, clipped to the declared range.
SLIDER_SPAN = {"integer": 4.0, "number": 20.0}
SLIDER_MIN_INTEGER_SPAN = 50

COLOURS = {
    "note": "255;255;250;205",
    "input": "150;170;135;255",
    "options": "150;255;205;130",
    "server": "150;130;200;255",
    "results": "150;144;238;144",
}


def param_type(name: str) -> tuple[str, str, str]:
    """(class GUID, class name, description) of a Hops ParamType; ValueError for an unknown type."""
    try:
        return PARAM_TYPES[name.lower()]
    except KeyError:
        raise ValueError(f"no Grasshopper parameter known for Hops ParamType {name!r} "
                         f"(known: {', '.join(sorted(PARAM_TYPES))})") from None


def access_of(inp: dict) -> int:
    """Hops' own rule: TreeAccess -> tree; AtLeast == AtMost == 1 -> item; -1/-1 -> tree; else list."""
    if inp.get("TreeAccess"):
        return TREE
    lo, hi = inp.get("AtLeast", 1), inp.get("AtMost", 2**31 - 1)
    if lo == 1 and hi == 1:
        return ITEM
    if lo == -1 and hi == -1:
        return TREE
    return LIST


# --- a minimal GH_IO archive model --------------------------------------------------------------------
def _num(x: float) -> str:
    """GH_IO writes whole numbers without a decimal point ("343") and others in short form ("0.05")."""
    x = float(x)
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


@dataclass
class Item:
    name: str
    type_name: str
    type_code: int
    value: Any  # str for scalars, dict of sub-elements for compound types
    index: Optional[int] = None

    def key(self) -> tuple:
        return (self.name, -1 if self.index is None else self.index)


@dataclass
class Chunk:
    name: str
    index: Optional[int] = None
    items: list = field(default_factory=list)
    chunks: list = field(default_factory=list)

    # item helpers, named by GH_IO type
    def string(self, name: str, value: str, index: Optional[int] = None) -> "Chunk":
        self.items.append(Item(name, "gh_string", 10, value, index))
        return self

    def guid(self, name: str, value: str, index: Optional[int] = None) -> "Chunk":
        self.items.append(Item(name, "gh_guid", 9, str(value), index))
        return self

    def boolean(self, name: str, value: bool) -> "Chunk":
        self.items.append(Item(name, "gh_bool", 1, "true" if value else "false"))
        return self

    def int32(self, name: str, value: int, index: Optional[int] = None) -> "Chunk":
        self.items.append(Item(name, "gh_int32", 3, str(int(value)), index))
        return self

    def double(self, name: str, value: float) -> "Chunk":
        self.items.append(Item(name, "gh_double", 6, _num(value)))
        return self

    def single(self, name: str, value: float) -> "Chunk":
        self.items.append(Item(name, "gh_single", 5, _num(value)))
        return self

    def date(self, name: str, ticks: int) -> "Chunk":
        self.items.append(Item(name, "gh_date", 8, str(int(ticks))))
        return self

    def version(self, name: str, major: int, minor: int, revision: int) -> "Chunk":
        self.items.append(Item(name, "gh_version", 80,
                               {"Major": str(major), "Minor": str(minor), "Revision": str(revision)}))
        return self

    def colour(self, name: str, argb: str) -> "Chunk":
        self.items.append(Item(name, "gh_drawing_color", 36, {"ARGB": argb}))
        return self

    def rectf(self, name: str, x: float, y: float, w: float, h: float) -> "Chunk":
        self.items.append(Item(name, "gh_drawing_rectanglef", 35,
                               {"X": _num(x), "Y": _num(y), "W": _num(w), "H": _num(h)}))
        return self

    def pointf(self, name: str, x: float, y: float) -> "Chunk":
        self.items.append(Item(name, "gh_drawing_pointf", 31, {"X": _num(x), "Y": _num(y)}))
        return self

    def point(self, name: str, x: int, y: int) -> "Chunk":
        self.items.append(Item(name, "gh_drawing_point", 30, {"X": str(int(x)), "Y": str(int(y))}))
        return self

    def chunk(self, name: str, index: Optional[int] = None) -> "Chunk":
        c = Chunk(name, index)
        self.chunks.append(c)
        return c

    def persistent_value(self, ptype: str, value: Any) -> "Chunk":
        """``PersistentData``: one branch ``{0}`` holding one value, as a parameter with an
        internalised value (or a Hops input with a server Default) writes it."""
        pd = self.chunk("PersistentData").int32("Count", 1)
        branch = pd.chunk("Branch", 0).int32("Count", 1).string("Path", "{0}")
        item = branch.chunk("Item", 0)
        kind = ptype.lower()
        if kind == "number":
            item.double("number", float(value))
        elif kind == "integer":
            item.int32("number", int(value))
        elif kind == "boolean":
            item.boolean("boolean", bool(value))
        else:
            raise ValueError(f"no persistent value written for a {ptype} input")
        return pd


def _attr_index(index: Optional[int]) -> str:
    return "" if index is None else f' index="{index}"'


def _write_chunk(c: Chunk, depth: int, out: list) -> None:
    pad = "  " * depth
    if not c.items and not c.chunks:
        out.append(f'{pad}<chunk name="{c.name}"{_attr_index(c.index)} />')
        return
    out.append(f'{pad}<chunk name="{c.name}"{_attr_index(c.index)}>')
    _write_body(c, depth + 1, out)
    out.append(f"{pad}</chunk>")


def _write_body(c: Chunk, depth: int, out: list) -> None:
    pad = "  " * depth
    keys = [i.key() for i in c.items]
    if len(set(keys)) != len(keys):
        raise ValueError(f"chunk {c.name!r} has duplicate items {sorted(keys)}")
    if c.items:
        out.append(f'{pad}<items count="{len(c.items)}">')
        for it in sorted(c.items, key=Item.key):
            head = (f'{pad}  <item name="{it.name}"{_attr_index(it.index)} type_name="{it.type_name}" '
                    f'type_code="{it.type_code}">')
            if isinstance(it.value, dict):
                out.append(head)
                for k, v in it.value.items():
                    out.append(f"{pad}    <{k}>{escape(v)}</{k}>")
                out.append(f"{pad}  </item>")
            else:
                out.append(f"{head}{escape(it.value)}</item>")
        out.append(f"{pad}</items>")
    if c.chunks:
        out.append(f'{pad}<chunks count="{len(c.chunks)}">')
        for sub in c.chunks:
            _write_chunk(sub, depth + 1, out)
        out.append(f"{pad}</chunks>")


def write_archive(root: Chunk) -> str:
    out = ['<?xml version="1.0" encoding="utf-8" standalone="yes"?>', '<Archive name="Root">',
           "  <!--Grasshopper archive-->",
           "  <!--Written by equiclass gh_definitions/generate.py from the server's component description;"
           " do not edit, regenerate-->"]
    _write_body(root, 1, out)
    out.append("</Archive>")
    return "\n".join(out) + "\n"


# --- Grasshopper objects --------------------------------------------------------------------------------
class Definition:
    """The objects of one definition; ``add_*`` return the InstanceGuid wires and groups refer to."""

    def __init__(self, filename: str):
        self.filename = filename
        self.objects: list = []
        self._ns = uuid.uuid5(uuid.NAMESPACE_OID, "equiclass.gh_definitions")

    def guid(self, key: str) -> str:
        return str(uuid.uuid5(self._ns, f"{self.filename}/{key}"))

    def _object(self, type_guid: str, type_name: str, lib: Optional[str] = None) -> Chunk:
        obj = Chunk("Object", len(self.objects))
        obj.guid("GUID", type_guid).string("Name", type_name)
        if lib:
            obj.guid("Lib", lib)
        self.objects.append(obj)
        return obj.chunk("Container")

    @staticmethod
    def _attributes(c: Chunk, x: float, y: float, w: float, h: float, pivot: str = "centre") -> None:
        """Bounds and Pivot as Grasshopper writes them: the Pivot of a parameter or component is the
        centre of its Bounds, that of a slider or panel the top-left corner (``pivot="corner"``); a
        Boolean Toggle writes no Pivot (``pivot=None``)."""
        a = c.chunk("Attributes").rectf("Bounds", x, y, w, h)
        if pivot == "centre":
            a.pointf("Pivot", x + w / 2, y + h / 2)
        elif pivot == "corner":
            a.pointf("Pivot", x, y)
        elif pivot is not None:
            raise ValueError(f"pivot must be 'centre', 'corner' or None, got {pivot!r}")

    @staticmethod
    def _sources(c: Chunk, sources: list) -> None:
        for i, s in enumerate(sources):
            c.guid("Source", s, i)
        c.int32("SourceCount", len(sources))

    def add_param(self, key: str, ptype: str, nickname: str, x: float, y: float,
                  sources: list = (), optional: bool = False) -> str:
        """A floating parameter (e.g. a Mesh param), wired from ``sources``.  ``optional``: left
        empty on purpose (an optional input's parameter), so Grasshopper shows no "failed to collect
        data" warning on it."""
        type_guid, type_name, description = param_type(ptype)
        iid = self.guid(key)
        c = self._object(type_guid, type_name)
        c.string("Description", description).guid("InstanceGuid", iid).string("Name", type_name)
        c.string("NickName", nickname).boolean("Optional", optional)
        self._sources(c, list(sources))
        self._attributes(c, x, y, 50, 24)
        return iid

    def add_slider(self, key: str, nickname: str, x: float, y: float, *, lo: float, hi: float,
                   value: float, integer: bool, digits: int) -> str:
        iid = self.guid(key)
        c = self._object(NUMBER_SLIDER, "Number Slider")
        c.string("Description", "Numeric slider for single values").guid("InstanceGuid", iid)
        c.string("Name", "Number Slider").string("NickName", nickname).boolean("Optional", False)
        self._sources(c, [])
        self._attributes(c, x, y, 220, 20, pivot="corner")
        s = c.chunk("Slider")
        s.int32("Digits", 0 if integer else digits).int32("GripDisplay", 1)
        s.int32("Interval", 1 if integer else 0)  # GH_SliderAccuracy: 0 float, 1 integer
        s.double("Max", hi).double("Min", lo).int32("SnapCount", 0).double("Value", value)
        return iid

    def add_toggle(self, key: str, nickname: str, x: float, y: float, value: bool) -> str:
        iid = self.guid(key)
        c = self._object(BOOLEAN_TOGGLE, "Boolean Toggle")
        c.string("Description", "Boolean (true/false) toggle").guid("InstanceGuid", iid)
        c.string("Name", "Boolean Toggle").string("NickName", nickname).boolean("Optional", False)
        self._sources(c, [])
        c.boolean("ToggleValue", value)
        self._attributes(c, x, y, 120, 22, pivot=None)
        return iid

    def add_panel(self, key: str, nickname: str, x: float, y: float, w: float, h: float, *,
                  text: str = "", sources: list = (), colour: str = "255;255;255;255") -> str:
        """A Panel: a note when it has no source, a text display when wired."""
        iid = self.guid(key)
        c = self._object(PANEL, "Panel")
        c.string("Description", "A panel for custom notes and text values").guid("InstanceGuid", iid)
        c.string("Name", "Panel").string("NickName", nickname).boolean("Optional", False)
        c.double("ScrollRatio", 0)
        self._sources(c, list(sources))
        c.string("UserText", text)
        a = c.chunk("Attributes").rectf("Bounds", x, y, w, h)
        a.int32("MarginLeft", 0).int32("MarginRight", 0).int32("MarginTop", 0).pointf("Pivot", x, y)
        p = c.chunk("PanelProperties").colour("Colour", "255;" + colour.split(";", 1)[1])
        p.boolean("DrawIndices", bool(sources)).boolean("DrawPaths", bool(sources))
        p.boolean("Multiline", True).boolean("SpecialCodes", False).boolean("Stream", False)
        p.boolean("Wrap", True)
        p.chunk("Font").string("Family", "Courier New" if sources else "Segoe UI").single("Size", 8)
        return iid

    def add_group(self, key: str, label: str, members: list, colour: str) -> str:
        iid = self.guid(key)
        c = self._object(GROUP, "Group")
        c.int32("Border", 1).colour("Colour", colour)
        c.string("Description", "A group of Grasshopper objects")
        for i, m in enumerate(members):
            c.guid("ID", m, i)
        c.int32("ID_Count", len(members)).guid("InstanceGuid", iid)
        c.string("Name", "Group").string("NickName", label)
        c.chunk("Attributes")
        return iid

    def add_hops(self, key: str, description: dict, url: str, nickname: str, x: float, y: float,
                 sources: dict) -> dict:
        """The Hops component; ``sources`` maps input Name -> upstream InstanceGuid.
        Returns Name -> InstanceGuid of every output parameter."""
        inputs, outputs = description["Inputs"], description["Outputs"]
        iid = self.guid(key)
        c = self._object(HOPS_COMPONENT, "Hops", lib=HOPS_LIBRARY)
        c.boolean("CacheResultsInMemory", True).boolean("CacheSolveResults", True)
        c.string("Description", description.get("Description", "")).guid("InstanceGuid", iid)
        c.string("Name", "Hops").string("NickName", nickname)
        c.string("RemoteDefinitionLocation", url).version("RemoteSolveVersion", 0, 1, 0)
        c.boolean("ShowInput_Enabled", False).boolean("ShowInput_Path", False)
        c.boolean("SynchronousSolve", True)
        row = 20
        h = max(len(inputs), len(outputs)) * row + 4
        w = 170
        self._attributes(c, x, y, w, h)
        pd = c.chunk("ParameterData")
        pd.int32("InputCount", len(inputs))
        for i, inp in enumerate(inputs):
            pd.guid("InputId", param_type(inp["ParamType"])[0], i)
        pd.int32("OutputCount", len(outputs))
        for i, out in enumerate(outputs):
            pd.guid("OutputId", param_type(out["ParamType"])[0], i)
        for i, inp in enumerate(inputs):
            p = pd.chunk("InputParam", i)
            access = access_of(inp)
            if access != ITEM:
                p.int32("Access", access)
            p.string("Description", inp.get("Description", ""))
            p.guid("InstanceGuid", self.guid(f"{key}/in/{i}"))
            p.string("Name", inp["Name"]).string("NickName", inp.get("Nickname") or inp["Name"])
            p.boolean("Optional", inp.get("AtLeast", 1) == 0)
            self._sources(p, [sources[inp["Name"]]] if inp["Name"] in sources else [])
            self._attributes(p, x + 2, y + 2 + i * row, 60, row)
            if inp.get("Default") is not None and inp["ParamType"].lower() in PERSISTENT_TYPES:
                # what Hops itself stores: the server's Default as the input's persistent value, so
                # the canvas shows the values before the server has answered
                p.persistent_value(inp["ParamType"], inp["Default"])
        out_ids = {}
        out_h = (h - 4) / max(len(outputs), 1)
        for i, out in enumerate(outputs):
            oid = self.guid(f"{key}/out/{i}")
            p = pd.chunk("OutputParam", i)
            p.int32("Access", TREE)  # Hops creates every output with tree access
            p.string("Description", out.get("Description", out["Name"])).guid("InstanceGuid", oid)
            p.string("Name", out["Name"]).string("NickName", out.get("Nickname") or out["Name"])
            p.boolean("Optional", False)
            self._sources(p, [])
            self._attributes(p, x + w - 48, y + 2 + i * out_h, 46, out_h)
            out_ids[out["Name"]] = oid
        return out_ids

    def archive(self, name: str, description: str) -> str:
        root = Chunk("Root")
        root.version("ArchiveVersion", 0, 2, 2)
        d = root.chunk("Definition")
        d.version("plugin_version", 1, 0, 7)
        hdr = d.chunk("DocumentHeader")
        hdr.guid("DocumentID", self.guid("document")).string("Preview", "Shaded")
        hdr.int32("PreviewMeshType", 1)
        hdr.colour("PreviewNormal", "100;150;0;0").colour("PreviewSelected", "100;0;150;0")
        props = d.chunk("DefinitionProperties")
        # a fixed date (2026-01-01) keeps rebuilds identical
        props.date("Date", 639028224000000000).string("Description", description).string("Name", name)
        props.chunk("Revisions").int32("RevisionCount", 0)
        props.chunk("Projection").point("Target", 20, 20).single("Zoom", 1)
        props.chunk("Views").int32("ViewCount", 0)
        d.chunk("RcpLayout").int32("GroupCount", 0)
        libs = d.chunk("GHALibraries").int32("Count", 1)
        lib = libs.chunk("Library", 0)
        lib.string("AssemblyFullName", "Hops, Version=0.16.14.0, Culture=neutral, PublicKeyToken=null")
        lib.string("AssemblyVersion", "0.16.14.0").string("Author", "Robert McNeel & Associates")
        lib.guid("Id", HOPS_LIBRARY).string("Name", "Hops").string("Version", "0.16.14")
        objs = d.chunk("DefinitionObjects").int32("ObjectCount", len(self.objects))
        objs.chunks.extend(self.objects)
        return write_archive(root)


# --- slider ranges from the description -----------------------------------------------------------------
def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= x."""
    if x <= 0:
        return 1.0
    e = math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * 10 ** e >= x * (1 - 1e-12):
            return float(m * 10 ** e)
    return float(10 ** (e + 1))


def slider_range(inp: dict) -> dict:
    """Min, max, value and digits of the slider feeding input ``inp``.

    The value is the server's Default; the range lies inside the declared [Minimum, Maximum] (so Hops'
    own min/max check never fires) and spans a draggable multiple of the default.  A Minimum of 0 on a
    Number whose default is positive becomes one slider step: the server's 0 means "unset" or is refused.
    """
    ptype = inp["ParamType"].lower()
    if ptype not in ("number", "integer"):
        raise ValueError(f"input {inp['Name']!r} is {inp['ParamType']}, not a number: no slider")
    if "Default" not in inp or inp["Default"] is None:
        raise ValueError(f"input {inp['Name']!r} declares no Default; a slider needs one")
    value = float(inp["Default"])
    decl_lo = inp.get("Minimum")
    decl_hi = inp.get("Maximum")
    integer = ptype == "integer"
    if integer:
        digits = 0
        lo = float(decl_lo) if decl_lo is not None else min(1.0, value)
        hi = float(max(math.ceil(value * SLIDER_SPAN["integer"]), lo + 1, SLIDER_MIN_INTEGER_SPAN))
    else:
        digits = max(3, -math.floor(math.log10(abs(value))) + 1) if value else 3
        step = 10.0 ** -digits
        lo = float(decl_lo) if decl_lo is not None else 0.0
        if lo <= 0 < value:
            lo = step
        hi = _nice_ceiling(max(value, step) * SLIDER_SPAN["number"])
    if decl_hi is not None:
        hi = min(hi, float(decl_hi))
    if not lo <= value <= hi:
        raise ValueError(f"default {value} of {inp['Name']!r} is outside its slider range [{lo}, {hi}]")
    return {"lo": lo, "hi": hi, "value": value, "integer": integer, "digits": digits}


# --- the definitions ---------------------------------------------------------------------------------
#: the steps every definition's note shares: starting the server, and what Hops does when it cannot
#: reach it
_SERVER_STEP = (
    "1. Start the server: in a terminal, run\n"
    "       equiclass serve\n"
    "   (install it once with: pip install equiclass).\n"
    "   Keep that window open while you work.\n"
)
_HOPS_HINTS = (
    "The Hops component then calls the server; the results are\n"
    "on the right. If Hops says 'Unable to connect to server',\n"
    "step 1 is not running. When the file is opened before\n"
    "equiclass serve runs, Hops remembers the URL as unresponsive\n"
    "and stays empty until right-click > Path... > OK (a known\n"
    "Hops behaviour, compute.rhino3d issue 339).\n"
    "Right-click Hops > Path shows the URL."
)
STEPS_NOTE = (
    "equiclass: turn a triangle mesh into a few panel types\n"
    "\n" + _SERVER_STEP + "\n"
    "2. Set the mesh: right-click the Mesh parameter on the left,\n"
    "   choose 'Set one Mesh' and pick a triangle mesh in Rhino\n"
    "   (or wire your own mesh into it).\n"
    "\n" + _HOPS_HINTS
)

MESH_NOTE = "Set your triangle mesh here:\nright-click > Set one Mesh"
#: the polylines definition (``/discretize_polylines``): planar quads and n-gons as closed polylines
STEPS_NOTE_POLYLINES = (
    "equiclass: turn planar panels (quads, hexagons, any\n"
    "polygon of 3 to 8 corners) into a few panel types\n"
    "\n" + _SERVER_STEP + "\n"
    "2. Set the panels: right-click the Curve parameter on the\n"
    "   left, choose 'Set Multiple Curves' and pick the panels'\n"
    "   closed polylines in Rhino (or wire your panelization's\n"
    "   output into it; every branch is read, panel i is curve i).\n"
    "\n" + _HOPS_HINTS
)
POLYLINES_NOTE = ("Set your panels here: closed\npolylines, 3 to 8 corners each:\n"
                  "right-click > Set Multiple Curves")
POINT_NOTE = "Optional: supports that must not\nmove: right-click > Set Multiple\nPoints"
#: Optional geometry inputs get an empty parameter of their type, ready to set, and a note: these
#: words for the inputs named here, the server's Description for any other (a new input appears by
#: re-running this script).
OPTIONAL_NOTES = {"Fixed": POINT_NOTE}
OPTIONAL_GEOMETRY = ("point", "curve", "mesh", "brep", "surface")
NOTE_WIDTH_CHARS = 36  # what fits on a line of a 200 px note in Segoe UI 8
#: a note's line height and top + bottom margins in pixels (Segoe UI 8 in a Grasshopper panel)
NOTE_LINE_PX, NOTE_MARGIN_PX = 14, 16
#: pixels between the members of two groups: each group draws its border and label a few pixels
#: outside its members, so less than this and two groups touch
GROUP_GAP_PX = 40


def note_chars(width: float) -> int:
    """How many characters fit on a line of a note ``width`` pixels wide (36 at 200 px)."""
    return max(1, int(width * NOTE_WIDTH_CHARS / 200.0))


def note_lines(text: str, width: float) -> int:
    """The lines a note of ``width`` pixels shows ``text`` on: each line of the text wrapped at
    word boundaries, as the panel wraps it (``Wrap`` is on)."""
    n = note_chars(width)
    return sum(max(1, len(textwrap.wrap(line, n))) for line in text.split("\n"))


def note_height(text: str, width: float) -> int:
    """The height of a note that shows all of ``text`` at ``width`` pixels, wrapped lines counted."""
    return NOTE_LINE_PX * note_lines(text, width) + NOTE_MARGIN_PX


def optional_note(inp: dict) -> str:
    """The note beside the empty parameter of an optional geometry input."""
    if inp["Name"] in OPTIONAL_NOTES:
        return OPTIONAL_NOTES[inp["Name"]]
    _, type_name, _ = param_type(inp["ParamType"])
    text = inp.get("Description") or inp["Name"]
    if not text.lower().startswith("optional"):
        text = "Optional: " + text
    lines = textwrap.wrap(text, NOTE_WIDTH_CHARS) or [text]
    return "\n".join(lines + [f"right-click > Set Multiple {type_name}s"])
MESH_LIST_NOTE = ("Set your meshes here:\nright-click > Set Multiple Meshes.\n"
                  "Each mesh is solved on its own\n(up to 4 at once); results come back\n"
                  "as one branch per mesh: {0}, {1}, ...")

RESULTS_NOTE_POLYLINES = (
    "Outlines[i] and Counts[i] belong to class i, the id used in Labels.\n"
    "Each outline is the class's polygon laid flat (a closed polyline).\n"
    "Mesh: the panels welded, as Rhino mesh faces; Panels: placed, by class.\n"
    "MaxGap: the largest gap between a panel and the surface (model units).\n"
    "Sheets: every panel nested on 3210 x 6000 mm sheets, ready to cut."
)

RESULTS_NOTE = (
    "Outlines[i] and Counts[i] belong to class i, the id used in Labels.\n"
    "Each outline is the class's triangle laid flat (a closed polyline).\n"
    "Panels: the placed triangles, coloured by class.\n"
    "MaxGap: the largest gap between a panel and the surface (model units).\n"
    "Sheets: every panel nested on 3210 x 6000 mm sheets, ready to cut."
)


def component_url(port: int, endpoint: str = ENDPOINT) -> str:
    # 127.0.0.1, not localhost: the server listens on IPv4 loopback only, and on Windows "localhost"
    # may be tried as ::1 first (Hops opens a connection per solve)
    return f"http://127.0.0.1:{port}/{endpoint}"


def build(description: dict, filename: str, *, port: int, many: bool = False,
          endpoint: str = ENDPOINT) -> str:
    """The .ghx text of one definition of the component at ``endpoint``.  Its geometry is its one
    required Mesh input (``many``: the parameter holds a list of meshes) or Curve input (closed
    polylines, the panels of ``/discretize_polylines``)."""
    inputs = {i["Name"]: i for i in description["Inputs"]}
    outputs = description["Outputs"]
    for name in SLIDER_INPUTS + TOGGLE_INPUTS:
        if name not in inputs:
            raise ValueError(f"the server's component has no input {name!r} "
                             f"(it has {', '.join(inputs)}); update SLIDER_INPUTS / TOGGLE_INPUTS")
    main = [i for i in description["Inputs"]
            if i["ParamType"].lower() in ("mesh", "curve") and i.get("AtLeast", 1) >= 1]
    if len(main) != 1:
        raise ValueError(f"expected exactly one required Mesh or Curve input, found {len(main)}")
    main_name, main_kind = main[0]["Name"], main[0]["ParamType"].lower()
    panels = main_kind == "curve"
    steps_text = STEPS_NOTE_POLYLINES if panels else STEPS_NOTE

    d = Definition(filename)
    note_h = note_height(steps_text, 360)
    note = d.add_panel("note/steps", "How to use", 20, 20, 360, note_h, text=steps_text,
                       colour=COLOURS["note"])

    # 1. the mesh (or the panels' polylines), left empty for the user
    y0 = 20 + note_h + GROUP_GAP_PX
    if panels:
        mesh_note_h = note_height(POLYLINES_NOTE, 200)
        mesh_note = d.add_panel("note/polylines", main_name, 20, y0, 200, mesh_note_h,
                                text=POLYLINES_NOTE, colour=COLOURS["note"])
        mesh = d.add_param("input/polylines", "curve", "Input panels", 240, y0 + 8)
    else:
        text = MESH_LIST_NOTE if many else MESH_NOTE
        mesh_note_h = note_height(text, 200)
        mesh_note = d.add_panel("note/mesh", "Mesh", 20, y0, 200, mesh_note_h, text=text,
                                colour=COLOURS["note"])
        mesh = d.add_param("input/mesh", "mesh", "Input meshes" if many else "Input mesh", 240,
                           y0 + 8)
    sources = {main_name: mesh}
    # optional geometry inputs (e.g. supports that must not move): an empty parameter, ready to set
    point_ids = []
    py0 = y0 + max(mesh_note_h, 32) + 10
    for inp in description["Inputs"]:
        kind = inp["ParamType"].lower()
        if inp["Name"] == main_name or kind not in OPTIONAL_GEOMETRY or inp.get("AtLeast", 1) != 0:
            continue
        text = optional_note(inp)
        h = max(34, note_height(text, 200))
        point_ids.append(d.add_panel(f"note/{inp['Name']}", inp["Name"], 20, py0, 200, h,
                                     text=text, colour=COLOURS["note"]))
        pid = d.add_param(f"input/{inp['Name']}", kind, inp["Name"], 240, py0 + 5, optional=True)
        point_ids.append(pid)
        sources[inp["Name"]] = pid
        py0 += h + 10

    # 2. options: sliders and toggle, ranges from the server, a group's gap below the inputs
    y = py0 - 10 + GROUP_GAP_PX
    option_ids = []
    for name in SLIDER_INPUTS:
        r = slider_range(inputs[name])
        sid = d.add_slider(f"input/{name}", name, 40, y, lo=r["lo"], hi=r["hi"], value=r["value"],
                           integer=r["integer"], digits=r["digits"])
        sources[name] = sid
        option_ids.append(sid)
        y += 30
    toggles = TOGGLE_INPUTS + tuple(
        i["Name"] for i in description["Inputs"] if i["ParamType"].lower() == "boolean"
        and i.get("Default") is not None and i["Name"] not in TOGGLE_INPUTS)
    for name in toggles:
        inp = inputs[name]
        if inp["ParamType"].lower() != "boolean":
            raise ValueError(f"input {name!r} is {inp['ParamType']}, not Boolean: no toggle")
        tid = d.add_toggle(f"input/{name}", name, 40, y, bool(inp.get("Default", False)))
        sources[name] = tid
        option_ids.append(tid)
        y += 30
    options_text = ("Tolerance: max panel gap, % of the\nbounding-box diagonal. The other\n"
                    "inputs keep the server's defaults.")
    options_note = d.add_panel("note/options", "Options", 40, y + 4, 220,
                               note_height(options_text, 220), colour=COLOURS["note"],
                               text=options_text)
    option_ids.append(options_note)

    # the Hops component
    hx, hy = 420, y0
    out_ids = d.add_hops("hops", description, component_url(port, endpoint), "equiclass", hx, hy,
                         sources)

    # 3. results: one parameter per output, the Report in a panel
    result_ids = []
    ox, oy = hx + 260, y0 - 10
    report_ids = []
    for i, out in enumerate(outputs):
        ptype = out["ParamType"].lower()
        if ptype == "text":
            report_ids.append((out["Name"], out_ids[out["Name"]]))
            continue
        result_ids.append(d.add_param(f"output/{out['Name']}", ptype, out["Name"], ox, oy,
                                      sources=[out_ids[out["Name"]]]))
        oy += 34
    px = ox + 90
    py = y0 - 10
    for name, oid in report_ids:
        result_ids.append(d.add_panel(f"output/{name}", name, px, py, 360, 260, sources=[oid]))
        py += 280
    if many:  # the numbers of every mesh side by side: one branch per mesh
        for name in LIST_PANELS:
            if name in out_ids:
                result_ids.append(d.add_panel(f"output/{name}/panel", f"{name} per mesh", px, py,
                                              170, 160, sources=[out_ids[name]]))
                px += 190
        py += 180
    results_text = RESULTS_NOTE_POLYLINES if panels else RESULTS_NOTE
    result_ids.append(d.add_panel("note/results", "About the results", ox, max(oy, py) + 10, 450,
                                  note_height(results_text, 450), text=results_text,
                                  colour=COLOURS["note"]))

    d.add_group("group/steps", "Read me first", [note], COLOURS["note"])
    d.add_group("group/mesh", "1. Your panels" if panels else "1. Your mesh" + ("es" if many else ""),
                [mesh_note, mesh] + point_ids, COLOURS["input"])
    d.add_group("group/options", "2. Options", option_ids, COLOURS["options"])
    d.add_group("group/server", f"equiclass server ({component_url(port, endpoint)})",
                [d.guid("hops")], COLOURS["server"])
    d.add_group("group/results", "3. Results", result_ids, COLOURS["results"])

    what = ("planar panels given as closed polylines" if panels
            else "a list of meshes, one solve each" if many else "one mesh")
    return d.archive(filename, f"equiclass: discretize {what} into congruent panel classes through the "
                               f"local server (Hops -> {component_url(port, endpoint)})")


#: file name -> (the component's endpoint, whether its Mesh parameter holds a list of meshes)
DEFINITIONS = {
    "equiclass_discretize.ghx": (ENDPOINT, False),
    "equiclass_discretize_list.ghx": (ENDPOINT, True),
    "equiclass_discretize_polylines.ghx": ("discretize_polylines", False),
}


def render_all(descriptions: dict, port: int) -> dict:
    """File name -> .ghx text, for every definition in this folder; ``descriptions`` maps each
    endpoint to the component description the server answers there."""
    return {name: build(descriptions[endpoint], name, port=port, many=many, endpoint=endpoint)
            for name, (endpoint, many) in DEFINITIONS.items()}


def server_description() -> tuple[dict, int]:
    """The server's component descriptions by endpoint, and its default port."""
    from equiclass.app import DEFAULT_PORT
    from equiclass.app.hops import component_description
    return {e: component_description(name=e) for e in sorted({e for e, _ in DEFINITIONS.values()})}, \
        DEFAULT_PORT


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="do not write; exit 1 if a file is out of date")
    ap.add_argument("--out", type=Path, default=None, help="folder to write to (default: this folder, "
                    "and copies into the package's data folder)")
    ap.add_argument("--data", type=Path, default=None,
                    help="folder for the package copies (default: server/equiclass/data, when --out is "
                         "not given)")
    args = ap.parse_args(argv)
    folders = [args.out or HERE]
    if args.data is not None or args.out is None:
        folders.append(args.data or PACKAGE_DATA)
    descriptions, port = server_description()
    stale = []
    for name, text in render_all(descriptions, port).items():
        new = text.encode("utf-8-sig")  # GH_IO writes UTF-8 with a byte-order mark
        for folder in folders:
            path = folder / name
            old = path.read_bytes() if path.exists() else None
            if old == new:
                continue
            stale.append(str(path.relative_to(HERE.parent)) if path.is_relative_to(HERE.parent) else str(path))
            if not args.check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(new)
                print(f"wrote {path}")
    if args.check and stale:
        print("out of date (run python gh_definitions/generate.py): " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
