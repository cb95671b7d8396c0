"""The Grasshopper definitions in gh_definitions/ against the server that answers them.

Hops re-attaches wires by input/output Name when it loads a file and rebuilds the component from
``GET /discretize``; a definition whose names, order or types differ from the server's silently loses its
wires.  So every .ghx is read back as XML and checked against the server's own ``GET /discretize`` (Flask
test client): the URL, names and order, the param type GUIDs, the sliders' ranges, every wire's source,
and the GH_IO archive rules (count attributes, item order, indices).  Finally a fresh build from the
served description must equal the committed bytes (no drift).

The GUID table below is independent of the generator: the type ids were read from Grasshopper files
written by Grasshopper (the Hops component's ``InputId``/``OutputId`` items and the objects' ``GUID``).
"""
from __future__ import annotations

import copy
import importlib.util
import re
import sys
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path
from urllib.parse import urlparse

import pytest

from equiclass.app import DEFAULT_PORT, create_app

ROOT = Path(__file__).resolve().parents[1]
GH_DIR = ROOT / "gh_definitions"
GHX_FILES = sorted(GH_DIR.glob("*.ghx"))

HOPS = "c69bb52c-88ba-4640-b69f-188d111029e8"
HOPS_LIB = "82cb7266-a8bc-4d3e-99f6-b91504c7117f"
SLIDER = "57da07bd-ecab-415d-9d86-af36d7073abc"
TOGGLE = "2e78987b-9dfb-42a2-8b76-3923ac8bd91a"
PANEL = "59e0b89a-e487-49f8-bab8-b5bab16be14c"
GROUP = "c552a431-af5b-46a9-a8a4-0fcbc27ef596"
PARAM_GUID = {
    "mesh": "1e936df3-0eea-4246-8549-514cb8862b7a",
    "number": "3e8ca6be-fda8-4aaf-b5c0-3c54c8bb7312",
    "integer": "2e3ab970-8545-46bb-836c-1c11e5610bce",
    "point": "fbac3e32-f100-4292-8692-77240a42fd1a",
    "curve": "d5967b9f-e8ee-436b-a8ad-29fdcecf32d5",
    "text": "3ede854e-c753-40eb-84cb-b48008f14fd4",
    "boolean": "cb95db89-6165-43b6-9c41-5702bc5bf137",
}
TYPE_CODES = {"gh_bool": 1, "gh_int32": 3, "gh_single": 5, "gh_double": 6, "gh_date": 8, "gh_guid": 9,
              "gh_string": 10, "gh_drawing_point": 30, "gh_drawing_pointf": 31,
              "gh_drawing_rectanglef": 35, "gh_drawing_color": 36, "gh_version": 80}
COMPOUND = {"gh_drawing_point": ["X", "Y"], "gh_drawing_pointf": ["X", "Y"],
            "gh_drawing_rectanglef": ["X", "Y", "W", "H"], "gh_drawing_color": ["ARGB"],
            "gh_version": ["Major", "Minor", "Revision"]}


# ------------------------------------------------------------------------------------------------
# reading a GH_IO archive

def items_of(chunk: ET.Element) -> list:
    block = chunk.find("items")
    return [] if block is None else block.findall("item")


def chunks_of(chunk: ET.Element, name: str = None) -> list:
    block = chunk.find("chunks")
    subs = [] if block is None else block.findall("chunk")
    return [c for c in subs if name is None or c.get("name") == name]


def item(chunk: ET.Element, name: str, index: int = None):
    for it in items_of(chunk):
        if it.get("name") == name and (index is None or it.get("index") == str(index)):
            return it.text or ""
    return None


def indexed(chunk: ET.Element, name: str) -> list:
    found = [(int(it.get("index")), it.text) for it in items_of(chunk) if it.get("name") == name]
    return [t for _, t in sorted(found)]


def sub(chunk: ET.Element, name: str) -> ET.Element:
    found = chunks_of(chunk, name)
    assert len(found) == 1, f"expected one chunk {name!r} in {chunk.get('name')!r}, found {len(found)}"
    return found[0]


def structure_problems(root: ET.Element) -> list:
    """GH_IO archive rules, as observed in every file Grasshopper wrote: one sentence per breach."""
    problems = []
    if root.tag != "Archive" or root.get("name") != "Root":
        problems.append("the root element is not <Archive name='Root'>")
    for el in root.iter():
        if el.tag in ("items", "chunks"):
            kids = list(el)
            want = "item" if el.tag == "items" else "chunk"
            if any(k.tag != want for k in kids):
                problems.append(f"<{el.tag}> holds something other than <{want}>")
            if el.get("count") != str(len(kids)):
                problems.append(f"<{el.tag} count={el.get('count')!r}> has {len(kids)} children")
            if not kids:
                problems.append(f"an empty <{el.tag}> block (GH_IO omits it)")
        if el.tag in ("chunk", "Archive"):
            blocks = [k.tag for k in el]
            if blocks not in ([], ["items"], ["chunks"], ["items", "chunks"]):
                problems.append(f"chunk {el.get('name')!r} has children {blocks}")
            its = items_of(el)
            keys = [(i.get("name"), int(i.get("index", "-1"))) for i in its]
            if keys != sorted(keys):
                problems.append(f"items of chunk {el.get('name')!r} are not in name/index order")
            if len(set(keys)) != len(keys):
                problems.append(f"chunk {el.get('name')!r} has duplicate items")
            by_name = {}
            for c in chunks_of(el):
                if c.get("index") is not None:
                    by_name.setdefault(c.get("name"), []).append(int(c.get("index")))
            for name, idx in by_name.items():
                if idx != list(range(len(idx))):
                    problems.append(f"chunks {name!r} in {el.get('name')!r} are indexed {idx}")
        if el.tag == "item":
            tn, tc = el.get("type_name"), el.get("type_code")
            if el.get("name") is None or TYPE_CODES.get(tn) is None or str(TYPE_CODES[tn]) != tc:
                problems.append(f"item {el.get('name')!r}: type {tn!r}/{tc!r} unknown or mismatched")
                continue
            text = el.text or ""
            if tn in COMPOUND:
                if [k.tag for k in el] != COMPOUND[tn]:
                    problems.append(f"item {el.get('name')!r} ({tn}) has parts {[k.tag for k in el]}")
            elif len(el):
                problems.append(f"scalar item {el.get('name')!r} has sub-elements")
            elif tn == "gh_guid":
                try:
                    if str(uuid.UUID(text)) != text:
                        problems.append(f"guid {text!r} is not in lower-case 8-4-4-4-12 form")
                except ValueError:
                    problems.append(f"item {el.get('name')!r} is not a GUID: {text!r}")
            elif tn == "gh_bool" and text not in ("true", "false"):
                problems.append(f"bool item {el.get('name')!r} = {text!r}")
            elif tn in ("gh_int32", "gh_date") and not re.fullmatch(r"-?\d+", text):
                problems.append(f"integer item {el.get('name')!r} = {text!r}")
            elif tn in ("gh_double", "gh_single"):
                try:
                    float(text)
                except ValueError:
                    problems.append(f"number item {el.get('name')!r} = {text!r}")
    definition = chunks_of(root, "Definition")
    if len(definition) != 1:
        return problems + ["the archive has no (single) Definition chunk"]
    d = definition[0]
    names = [c.get("name") for c in chunks_of(d)]
    for need in ("DocumentHeader", "DefinitionProperties", "GHALibraries", "DefinitionObjects"):
        if need not in names:
            problems.append(f"the Definition has no {need} chunk")
    if problems:
        return problems
    libs = sub(d, "GHALibraries")
    lib_ids = {item(l, "Id") for l in chunks_of(libs, "Library")}
    if item(libs, "Count") != str(len(lib_ids)):
        problems.append("GHALibraries Count differs from its Library chunks")
    objs = sub(d, "DefinitionObjects")
    objects = chunks_of(objs, "Object")
    if item(objs, "ObjectCount") != str(len(objects)):
        problems.append(f"ObjectCount {item(objs, 'ObjectCount')} but {len(objects)} Object chunks")
    guids = []
    for o in objects:
        if item(o, "GUID") is None or item(o, "Name") is None:
            problems.append(f"object {o.get('index')} lacks its type GUID or Name")
        if item(o, "Lib") is not None and item(o, "Lib") not in lib_ids:
            problems.append(f"object {item(o, 'Name')!r} names a library not in GHALibraries")
        containers = chunks_of(o, "Container")
        if len(containers) != 1:
            problems.append(f"object {o.get('index')} has {len(containers)} Container chunks")
            continue
        for el in containers[0].iter("chunk"):
            g = item(el, "InstanceGuid")
            if g is not None:
                guids.append(g)
        g = item(containers[0], "InstanceGuid")
        if g is None:
            problems.append(f"object {item(o, 'Name')!r} has no InstanceGuid")
    if len(set(guids)) != len(guids):
        problems.append("InstanceGuids are not unique")
    return problems


class Graph:
    """The objects, parameters and wires of a definition."""

    def __init__(self, root: ET.Element):
        self.root = root
        objs = sub(sub(root, "Definition"), "DefinitionObjects")
        self.objects = []   # (type guid, Container)
        self.by_id = {}     # InstanceGuid -> (kind, type guid, chunk, owner Container)
        for o in chunks_of(objs, "Object"):
            c = sub(o, "Container")
            t = item(o, "GUID")
            self.objects.append((t, c))
            self.by_id[item(c, "InstanceGuid")] = ("object", t, c, c)
            if t == HOPS:
                pd = sub(c, "ParameterData")
                for p in chunks_of(pd, "InputParam"):
                    self.by_id[item(p, "InstanceGuid")] = ("hops-input", t, p, c)
                for p in chunks_of(pd, "OutputParam"):
                    self.by_id[item(p, "InstanceGuid")] = ("hops-output", t, p, c)

    def of_type(self, type_guid: str) -> list:
        return [c for t, c in self.objects if t == type_guid]

    def wire_targets(self) -> list:
        """Every chunk that holds Source items (the receiving end of wires)."""
        return [ch for _, _, ch, _ in self.by_id.values() if item(ch, "SourceCount") is not None]

    def downstream(self, iid: str) -> list:
        return [ch for ch in self.wire_targets() if iid in indexed(ch, "Source")]


def wire_problems(g: Graph) -> list:
    problems = []
    for ch in g.wire_targets():
        srcs = indexed(ch, "Source")
        if item(ch, "SourceCount") != str(len(srcs)):
            problems.append(f"{item(ch, 'Name')!r}: SourceCount {item(ch, 'SourceCount')} "
                            f"but {len(srcs)} Source items")
        for s in srcs:
            if s not in g.by_id:
                problems.append(f"{item(ch, 'Name')!r} is wired from {s}, which does not exist")
            elif g.by_id[s][0] == "hops-input":
                problems.append(f"{item(ch, 'Name')!r} is wired from an input of a component")
            elif s == item(ch, "InstanceGuid"):
                problems.append(f"{item(ch, 'Name')!r} is wired to itself")
            elif g.by_id[s][1] == GROUP:
                problems.append(f"{item(ch, 'Name')!r} is wired from a group")
    for c in g.of_type(GROUP):
        ids = indexed(c, "ID")
        if item(c, "ID_Count") != str(len(ids)):
            problems.append(f"group {item(c, 'NickName')!r}: ID_Count differs from its IDs")
        for i in ids:
            if i not in g.by_id or g.by_id[i][0] != "object":
                problems.append(f"group {item(c, 'NickName')!r} holds {i}, not an object of the file")
    for c in g.of_type(HOPS):
        pd = sub(c, "ParameterData")
        for kind in ("Input", "Output"):
            params = chunks_of(pd, f"{kind}Param")
            if item(pd, f"{kind}Count") != str(len(params)) or len(indexed(pd, f"{kind}Id")) != len(params):
                problems.append(f"Hops {kind}Count/{kind}Id differ from its {kind}Param chunks")
    return problems


def read(path: Path) -> ET.Element:
    return ET.fromstring(path.read_bytes())


# ------------------------------------------------------------------------------------------------
# the server's view

@pytest.fixture(scope="module")
def client():
    return create_app().test_client()


def load_generator():
    spec = importlib.util.spec_from_file_location("gh_generate", GH_DIR / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gh_generate"] = mod
    spec.loader.exec_module(mod)
    return mod


def endpoint_of(path: Path) -> str:
    """The component a definition calls, as the generator's table says."""
    return load_generator().DEFINITIONS[path.name][0]


@pytest.fixture(scope="module")
def descriptions(client):
    """What the server answers at every endpoint a definition calls (GET, as Hops does)."""
    out = {}
    for endpoint, _ in load_generator().DEFINITIONS.values():
        r = client.get("/" + endpoint)
        assert r.status_code == 200
        assert "json" in r.headers["Content-Type"]  # Hops sniffs the media type
        out[endpoint] = r.get_json()
    return out


@pytest.fixture(scope="module")
def served(descriptions):
    return descriptions["discretize"]


def test_there_are_definitions():
    names = {p.name for p in GHX_FILES}
    assert {"equiclass_discretize.ghx", "equiclass_discretize_list.ghx",
            "equiclass_discretize_polylines.ghx"} <= names


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_archive_structure(path):
    root = read(path)
    assert structure_problems(root) == []
    assert wire_problems(Graph(root)) == []
    assert path.read_bytes().startswith(b"\xef\xbb\xbf<?xml")  # UTF-8 with BOM, as GH_IO writes


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_hops_component_matches_the_server(path, client, descriptions):
    served = descriptions[endpoint_of(path)]
    g = Graph(read(path))
    hops = g.of_type(HOPS)
    assert len(hops) == 1
    h = hops[0]
    url = item(h, "RemoteDefinitionLocation")
    # 127.0.0.1, where the server listens (IPv4 loopback only); "localhost" may resolve to ::1 first
    assert url == f"http://127.0.0.1:{DEFAULT_PORT}/{endpoint_of(path)}"
    u = urlparse(url)
    assert u.scheme == "http" and u.port == DEFAULT_PORT  # Hops solves over http at the root
    # the URL's path is what Hops GETs: it must be this very description
    assert client.get(u.path).get_json() == served
    pd = sub(h, "ParameterData")
    ins, outs = chunks_of(pd, "InputParam"), chunks_of(pd, "OutputParam")
    assert [item(p, "Name") for p in ins] == [i["Name"] for i in served["Inputs"]]
    assert [item(p, "Name") for p in outs] == [o["Name"] for o in served["Outputs"]]
    assert indexed(pd, "InputId") == [PARAM_GUID[i["ParamType"].lower()] for i in served["Inputs"]]
    assert indexed(pd, "OutputId") == [PARAM_GUID[o["ParamType"].lower()] for o in served["Outputs"]]
    for p, spec in zip(ins, served["Inputs"]):
        assert item(p, "Optional") == ("true" if spec["AtLeast"] == 0 else "false"), spec["Name"]
        if spec["AtLeast"] >= 1 and "Default" not in spec:  # required and no default: must be wired
            assert item(p, "SourceCount") != "0", f"required input {spec['Name']} is not wired"
    for p in outs:
        assert item(p, "Access") == "2"  # Hops outputs are trees


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_inputs_are_driven_as_the_server_declares(path, descriptions):
    served = descriptions[endpoint_of(path)]
    g = Graph(read(path))
    pd = sub(g.of_type(HOPS)[0], "ParameterData")
    spec = {i["Name"]: i for i in served["Inputs"]}
    source = {}
    for p in chunks_of(pd, "InputParam"):
        srcs = indexed(p, "Source")
        if srcs:
            kind, t, ch, _ = g.by_id[srcs[0]]
            source[item(p, "Name")] = (t, ch)
    # the geometry: an empty Mesh (or, for planar panels, Curve) parameter the user sets, with a
    # note in the same group saying how
    (main,) = [i for i in served["Inputs"] if i["ParamType"] in ("Mesh", "Curve") and i["AtLeast"] >= 1]
    kind = main["ParamType"]
    t, mesh = source[main["Name"]]
    assert t == PARAM_GUID[kind.lower()]
    assert chunks_of(mesh, "PersistentData") == [] and item(mesh, "SourceCount") == "0"
    groups = [indexed(c, "ID") for c in g.of_type(GROUP)]
    mesh_group = [ids for ids in groups if item(mesh, "InstanceGuid") in ids]
    assert mesh_group, f"the {kind} parameter is in no group"
    notes = [g.by_id[i][2] for i in mesh_group[0] if g.by_id[i][1] == PANEL]
    assert any("Set" in item(n, "UserText") and kind in item(n, "UserText") for n in notes)
    # sliders: the server's default, inside the server's declared range
    for name in ("Tolerance", "Classes", "MaxClasses"):
        t, s = source[name]
        assert t == SLIDER, name
        sl = sub(s, "Slider")
        lo, hi, value = (float(item(sl, k)) for k in ("Min", "Max", "Value"))
        d = spec[name]
        assert value == d["Default"], name
        assert lo <= value <= hi and lo < hi, name
        if "Minimum" in d:
            assert lo >= d["Minimum"], name
        if "Maximum" in d:
            assert hi <= d["Maximum"], name
        if d["ParamType"] == "Integer":
            assert item(sl, "Interval") == "1" and item(sl, "Digits") == "0", name
        else:
            assert item(sl, "Interval") == "0", name
            assert 10.0 ** -int(item(sl, "Digits")) <= value, name  # the default is reachable
        assert item(s, "NickName") == name
    assert float(item(sub(source["Tolerance"][1], "Slider"), "Min")) > 0  # 0 would be refused
    t, tog = source["Oriented"]
    assert t == TOGGLE
    assert item(tog, "ToggleValue") == ("true" if spec["Oriented"]["Default"] else "false")


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_every_output_is_shown_and_the_steps_are_written(path, descriptions):
    served = descriptions[endpoint_of(path)]
    g = Graph(read(path))
    pd = sub(g.of_type(HOPS)[0], "ParameterData")
    grouped = {i for c in g.of_type(GROUP) for i in indexed(c, "ID")}
    for p, spec in zip(chunks_of(pd, "OutputParam"), served["Outputs"]):
        down = g.downstream(item(p, "InstanceGuid"))
        want = PANEL if spec["ParamType"] == "Text" else PARAM_GUID[spec["ParamType"].lower()]
        shown = []
        for ch in down:
            kind, t, _, owner = g.by_id[item(ch, "InstanceGuid")]
            assert kind == "object" and item(owner, "InstanceGuid") in grouped
            assert t in (want, PANEL), f"output {spec['Name']} feeds a {t}"
            if t == want and item(ch, "NickName") == spec["Name"]:
                shown.append(ch)
        # one parameter of the output's own type, labelled with its name (a Panel for text)
        assert len(shown) == 1, f"output {spec['Name']} is not shown in a parameter named after it"
    labels = [item(c, "NickName") for c in g.of_type(GROUP)]
    assert all(labels) and len(set(labels)) == len(labels)
    notes = [item(c, "UserText") for c in g.of_type(PANEL) if item(c, "SourceCount") == "0"]
    steps = [n for n in notes if "equiclass serve" in n]
    assert steps and "1." in steps[0] and "2." in steps[0]
    assert ("polylines" if endpoint_of(path) == "discretize_polylines" else "mesh") in steps[0].lower()
    for t, c in g.objects:  # every object on the canvas sits in a labelled group
        if t != GROUP:
            assert item(c, "InstanceGuid") in grouped, item(c, "NickName")
    # optional point inputs (supports) get an empty Point parameter, wired, ready to set
    pd_in = chunks_of(sub(g.of_type(HOPS)[0], "ParameterData"), "InputParam")
    for p, spec in zip(pd_in, served["Inputs"]):
        if spec["ParamType"] == "Point" and spec["AtLeast"] == 0:
            (src,) = indexed(p, "Source")
            _, t, ch, _ = g.by_id[src]
            assert t == PARAM_GUID["point"] and chunks_of(ch, "PersistentData") == []


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_objects_do_not_overlap_on_the_canvas(path):
    boxes = []
    for t, c in Graph(read(path)).objects:
        attrs = chunks_of(c, "Attributes")
        b = [it for it in items_of(attrs[0]) if it.get("name") == "Bounds"] if attrs else []
        if b:
            boxes.append((item(c, "NickName"), *(float(b[0].find(k).text) for k in "XYWH")))
    assert len(boxes) >= 10
    for i, (n1, x1, y1, w1, h1) in enumerate(boxes):
        assert w1 > 0 and h1 > 0
        for n2, x2, y2, w2, h2 in boxes[i + 1:]:
            assert not (x1 < x2 + w2 and x2 < x1 + w1 and y1 < y2 + h2 and y2 < y1 + h1), (n1, n2)


def _members_box(g: "Graph", group: ET.Element):
    boxes = [bounds_and_pivot(g.by_id[i][2])[0] for i in indexed(group, "ID")]
    boxes = [b for b in boxes if b]
    return (min(b[0] for b in boxes), min(b[1] for b in boxes),
            max(b[0] + b[2] for b in boxes), max(b[1] + b[3] for b in boxes))


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_groups_leave_room_between_them(path):
    """A group draws its border and label a little outside its members: members of two groups at
    least 30 px apart, so that no two group frames touch (they were 16 px apart)."""
    g = Graph(read(path))
    groups = [(item(c, "NickName"), _members_box(g, c)) for c in g.of_type(GROUP)]
    assert len(groups) >= 4
    for i, (n1, (ax0, ay0, ax1, ay1)) in enumerate(groups):
        for n2, (bx0, by0, bx1, by1) in groups[i + 1:]:
            apart = max(bx0 - ax1, ax0 - bx1, by0 - ay1, ay0 - by1)
            assert apart >= 30, (n1, n2, apart)


def _wrapped_lines(text: str, chars: int) -> int:
    """Lines of ``text`` in a panel that wraps at word boundaries after ``chars`` characters."""
    n = 0
    for line in text.split("\n"):
        words, width, k = line.split(), 0, 1
        for w in words:
            if width and width + 1 + len(w) > chars:
                k, width = k + 1, len(w)
            else:
                width += (1 if width else 0) + len(w)
        n += k
    return n


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_notes_are_tall_enough_for_their_wrapped_lines(path):
    """Every note (an unwired panel) shows all its text: its lines wrapped at its width (36
    characters of Segoe UI 8 per 200 px), 14 px a line, fit in its height.  The Fixed note of 38
    characters wrapped past its 34 px panel."""
    g = Graph(read(path))
    notes = [c for c in g.of_type(PANEL) if item(c, "SourceCount") == "0"]
    assert len(notes) >= 4
    for c in notes:
        _, _, w, h = bounds_and_pivot(c)[0]
        lines = _wrapped_lines(item(c, "UserText"), int(w * 36 / 200))
        assert 14 * lines + 8 <= h, (item(c, "NickName"), lines, h)


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_the_parameters_of_optional_inputs_are_optional(path, descriptions):
    """The empty Point parameter feeding the optional Fixed input is written Optional=true: an empty
    parameter that is not optional shows Grasshopper's orange "failed to collect data"."""
    served = descriptions[endpoint_of(path)]
    g = Graph(read(path))
    pd_in = chunks_of(sub(g.of_type(HOPS)[0], "ParameterData"), "InputParam")
    seen = 0
    for p, spec in zip(pd_in, served["Inputs"]):
        srcs = indexed(p, "Source")
        if not srcs or g.by_id[srcs[0]][1] not in PARAM_GUID.values():
            continue
        param = g.by_id[srcs[0]][2]
        if item(param, "SourceCount") != "0":
            continue  # a parameter wired from upstream
        want = "true" if spec["AtLeast"] == 0 else "false"
        assert item(param, "Optional") == want, spec["Name"]
        seen += spec["AtLeast"] == 0
    if any(s["ParamType"] == "Point" and s["AtLeast"] == 0 for s in served["Inputs"]):
        assert seen >= 1


def _hops_item(param_type: str, value) -> dict:
    """An input item as Hops writes it (ResthopperObject: .NET type name, Newtonsoft data)."""
    if param_type == "Integer":
        return {"type": "System.Int32", "data": str(int(value))}
    if param_type == "Number":
        return {"type": "System.Double", "data": repr(float(value))}
    if param_type == "Boolean":
        return {"type": "System.Boolean", "data": "true" if value else "false"}
    raise AssertionError(param_type)


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_a_solve_with_the_definitions_own_values(path, client, descriptions):
    """What Hops sends for this file once a mesh is set: the slider and toggle values, empty trees for
    unwired inputs.  The server must accept it and answer every output of the file, by name."""
    served = descriptions[endpoint_of(path)]
    import json

    import rhino3dm
    mesh = rhino3dm.Mesh()
    n = 3
    for j in range(n + 1):
        for i in range(n + 1):
            mesh.Vertices.AddPoint3d(i * 100.0, j * 100.0, 10.0 * ((i - 1.5) ** 2 + (j - 1.5) ** 2))
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            mesh.Faces.AddFace(a, a + 1, a + n + 2)
            mesh.Faces.AddFace(a, a + n + 2, a + n + 1)
    g = Graph(read(path))
    hops = g.of_type(HOPS)[0]
    pd = sub(hops, "ParameterData")
    spec = {i["Name"]: i for i in served["Inputs"]}
    values = []
    for p in chunks_of(pd, "InputParam"):
        name, srcs = item(p, "Name"), indexed(p, "Source")
        items = []
        if srcs:
            _, t, src, _ = g.by_id[srcs[0]]
            if t == SLIDER:
                items = [_hops_item(spec[name]["ParamType"], float(item(sub(src, "Slider"), "Value")))]
            elif t == TOGGLE:
                items = [_hops_item("Boolean", item(src, "ToggleValue") == "true")]
            elif t == PARAM_GUID["mesh"]:
                items = [{"type": "Rhino.Geometry.Mesh", "data": json.dumps(mesh.Encode())}]
            elif t == PARAM_GUID["curve"] and spec[name]["AtLeast"] >= 1:   # planar panels
                for j in range(n):
                    for i in range(n):
                        c = rhino3dm.PolylineCurve([rhino3dm.Point3d(x * 100.0, y * 100.0, 0.0)
                                                    for x, y in ((i, j), (i + 1, j), (i + 1, j + 1),
                                                                 (i, j + 1), (i, j))])
                        items.append({"type": "Rhino.Geometry.PolylineCurve",
                                      "data": json.dumps(c.Encode())})
        values.append({"ParamName": name, "InnerTree": {"{0}": items} if items else {}})
    body = {"absolutetolerance": 0.01, "angletolerance": 1.0, "modelunits": "Millimeters",
            "dataversion": 7, "algo": None,
            "pointer": urlparse(item(hops, "RemoteDefinitionLocation")).path.lstrip("/"),
            "cachesolve": True, "values": values, "warnings": [], "errors": []}
    r = client.post("/solve", data=json.dumps(body),
                    headers={"Content-Type": "application/json; charset=utf-8"})
    answer = r.get_json()
    assert r.status_code == 200, answer.get("errors")
    names = [item(p, "Name") for p in chunks_of(pd, "OutputParam")]
    assert [v["ParamName"] for v in answer["values"]] == names  # Hops matches trees by name
    for v in answer["values"]:
        assert any(v["InnerTree"].values()), f"output {v['ParamName']} came back empty"


def test_no_drift_from_the_served_description(descriptions):
    gen = load_generator()
    built = gen.render_all(descriptions, DEFAULT_PORT)
    assert set(built) == {p.name for p in GHX_FILES}, "a .ghx in gh_definitions/ is not generated"
    for name, text in built.items():
        assert (GH_DIR / name).read_bytes() == text.encode("utf-8-sig"), \
            f"{name} is out of date: run python gh_definitions/generate.py"


def test_the_package_ships_identical_copies():
    """``equiclass serve`` prints the installed copy (server/equiclass/data) when there is no checkout."""
    import equiclass
    from equiclass.cli.serve_cmd import definition_path
    data = Path(equiclass.__file__).resolve().parent / "data"
    assert data == ROOT / "server" / "equiclass" / "data"
    copies = sorted(data.glob("*.ghx"))
    assert [p.name for p in copies] == [p.name for p in GHX_FILES]
    for p in GHX_FILES:
        assert (data / p.name).read_bytes() == p.read_bytes(), \
            f"server/equiclass/data/{p.name} differs: run python gh_definitions/generate.py"
    assert Path(definition_path()) == data / "equiclass_discretize.ghx"


def test_the_generator_writes_both_places_and_check_sees_a_stale_copy(tmp_path, capsys):
    gen = load_generator()
    out, data = tmp_path / "gh", tmp_path / "data"
    out.mkdir()
    assert gen.main(["--out", str(out), "--data", str(data)]) == 0
    for p in GHX_FILES:
        assert (out / p.name).read_bytes() == (data / p.name).read_bytes() == p.read_bytes()
    assert gen.main(["--check", "--out", str(out), "--data", str(data)]) == 0
    (data / GHX_FILES[0].name).write_bytes(b"stale")
    assert gen.main(["--check", "--out", str(out), "--data", str(data)]) == 1
    assert GHX_FILES[0].name in capsys.readouterr().err
    assert gen.main(["--check"]) == 0               # the committed files and copies are up to date


def test_the_checks_catch_a_definition_that_drifted(descriptions, served):
    """A server that renamed an input, and an archive with a broken wire or count, are both caught."""
    gen = load_generator()
    renamed = copy.deepcopy(served)
    renamed["Inputs"][1]["Name"] = "Tol"
    renamed["Inputs"][1]["ParamType"] = "Number"
    with pytest.raises(ValueError, match="Tolerance"):   # the generator refuses to drive an input
        gen.render_all(dict(descriptions, discretize=renamed), DEFAULT_PORT)   # it lost
    extra = copy.deepcopy(served)
    extra["Outputs"].append({"Name": "Offcuts", "Nickname": "X", "ParamType": "Curve"})
    text = gen.render_all(dict(descriptions, discretize=extra), DEFAULT_PORT)["equiclass_discretize.ghx"]
    root = ET.fromstring(text.encode())
    assert structure_problems(root) == [] and wire_problems(Graph(root)) == []
    outs = chunks_of(sub(Graph(root).of_type(HOPS)[0], "ParameterData"), "OutputParam")
    assert [item(p, "Name") for p in outs][-1] == "Offcuts"  # a new output appears, wired and shown
    # break a wire, a count and the item order of the committed file
    root = read(GH_DIR / "equiclass_discretize.ghx")
    for el in root.iter("item"):
        if el.get("name") == "Source":
            el.text = str(uuid.uuid4())
            break
    assert any("does not exist" in p for p in wire_problems(Graph(root)))
    root = read(GH_DIR / "equiclass_discretize.ghx")
    next(root.iter("items")).set("count", "7")
    assert any("count" in p for p in structure_problems(root))
    root = read(GH_DIR / "equiclass_discretize.ghx")
    block = next(b for b in root.iter("items") if len(b) > 3)
    first = block[0]
    block.remove(first)
    block.append(first)
    assert any("order" in p for p in structure_problems(root))


# ------------------------------------------------------------------------------------------------
# details Grasshopper and Hops write, and the real files they are read from

@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_pivots_as_grasshopper_writes_them(path):
    """A slider's Pivot is the top-left corner of its Bounds (Grasshopper lays the slider out from it);
    a Boolean Toggle writes Bounds only."""
    g = Graph(read(path))
    for c in g.of_type(SLIDER):
        b, p = bounds_and_pivot(c)
        assert p == (b[0], b[1]), item(c, "NickName")
    for c in g.of_type(TOGGLE):
        b, p = bounds_and_pivot(c)
        assert b is not None and p is None, item(c, "NickName")


def bounds_and_pivot(c: ET.Element):
    attrs = chunks_of(c, "Attributes")
    found = {}
    for it in items_of(attrs[0]) if attrs else []:
        if it.get("name") in ("Bounds", "Pivot"):
            found[it.get("name")] = tuple(float(k.text) for k in it)
    return found.get("Bounds"), found.get("Pivot")


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_hops_inputs_hold_the_server_defaults(path, descriptions):
    """As Hops stores them: the server's Default as each input's PersistentData (one branch {0}, one
    item), so that the canvas shows values before the server answers; none where there is no
    Default."""
    served = descriptions[endpoint_of(path)]
    pd = sub(Graph(read(path)).of_type(HOPS)[0], "ParameterData")
    for p, spec in zip(chunks_of(pd, "InputParam"), served["Inputs"]):
        data = chunks_of(p, "PersistentData")
        if spec.get("Default") is None:
            assert data == [], spec["Name"]
            continue
        (data,) = data
        assert item(data, "Count") == "1"
        (branch,) = chunks_of(data, "Branch")
        assert branch.get("index") == "0" and item(branch, "Path") == "{0}" and item(branch, "Count") == "1"
        (value,) = items_of(sub(branch, "Item"))
        want = {"Number": ("number", "gh_double"), "Integer": ("number", "gh_int32"),
                "Boolean": ("boolean", "gh_bool")}[spec["ParamType"]]
        assert (value.get("name"), value.get("type_name")) == want, spec["Name"]
        if spec["ParamType"] == "Boolean":
            assert value.text == ("true" if spec["Default"] else "false")
        else:
            assert float(value.text) == spec["Default"], spec["Name"]


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_the_note_says_what_to_do_when_hops_stays_empty(path):
    notes = [item(c, "UserText") for c in Graph(read(path)).of_type(PANEL) if "step 1 is not running" in
             (item(c, "UserText") or "")]
    (note,) = notes
    text = " ".join(note.split())
    after = text[text.index("step 1 is not running"):]
    assert "Hops remembers the URL as unresponsive" in after
    assert "right-click > Path... > OK" in after and "compute.rhino3d issue 339" in after


def test_a_new_input_on_the_server_is_just_a_rerun(descriptions, served):
    """The next input the server grows (say an optional list of closed polylines, a number with a
    default) lands in the definition by re-running the generator: wired, shown, valid, no overlap;
    a Boolean with a default (as Polygons was) gets a toggle."""
    gen = load_generator()
    grown = copy.deepcopy(served)
    grown["Inputs"].append({"Name": "Regions", "Nickname": "Rg", "ParamType": "Curve",
                            "Description": "Optional: closed polylines, one per planar panel region "
                                           "that must stay flat", "AtLeast": 0, "AtMost": 2147483647,
                            "TreeAccess": False})
    grown["Inputs"].append({"Name": "Weight", "Nickname": "W", "ParamType": "Number", "AtLeast": 1,
                            "AtMost": 1, "TreeAccess": False, "Default": 0.25, "Description": "x"})
    for name, text in gen.render_all(dict(descriptions, discretize=grown), DEFAULT_PORT).items():
        if gen.DEFINITIONS[name][0] != "discretize":
            continue
        root = ET.fromstring(text.encode())
        assert structure_problems(root) == [] and wire_problems(Graph(root)) == []
        g = Graph(root)
        ins = chunks_of(sub(g.of_type(HOPS)[0], "ParameterData"), "InputParam")
        assert [item(p, "Name") for p in ins] == [i["Name"] for i in grown["Inputs"]]
        poly = next(p for p in ins if item(p, "Name") == "Regions")
        (src,) = indexed(poly, "Source")
        _, t, ch, _ = g.by_id[src]
        assert t == PARAM_GUID["curve"] and chunks_of(ch, "PersistentData") == []
        notes = [item(c, "UserText") for c in g.of_type(PANEL)]
        assert any("closed polylines" in n and "Set Multiple Curves" in n for n in notes)
        toggles = {item(c, "NickName") for c in g.of_type(TOGGLE)}
        assert {i["Name"] for i in grown["Inputs"] if i["ParamType"] == "Boolean" and "Default" in i} <= toggles
        weight = next(p for p in ins if item(p, "Name") == "Weight")
        assert float(item(sub(sub(sub(weight, "PersistentData"), "Branch"), "Item"), "number")) == 0.25
        boxes = [(item(c, "NickName"), bounds_and_pivot(c)[0]) for _, c in g.objects]
        boxes = [(n, b) for n, b in boxes if b]
        for i, (n1, (x1, y1, w1, h1)) in enumerate(boxes):
            for n2, (x2, y2, w2, h2) in boxes[i + 1:]:
                assert not (x1 < x2 + w2 and x2 < x1 + w1 and y1 < y2 + h2 and y2 < y1 + h1), (name, n1, n2)


# The real files: Grasshopper-written (simple_circle_one.ghx) and conversions of Grasshopper-written
# .gh files (Hops 0.4 and Hops 0.16.2).  Read from the shared reference folder, never copied here.
REFERENCE = ROOT.parent / "shared" / "reference" / "gh_examples"
REFERENCE_FILES = ("simple_circle_one.ghx", "Hops_Example.converted.ghx", "lsystem_demo.converted.ghx")


def object_layout(root: ET.Element) -> dict:
    """{(object type GUID, chunk path): {"items": {(name, type_name)}, "chunks": {child names},
    "pivots": {relation of Pivot to Bounds}}} of every object in a file.  A Hops input or output
    parameter's path carries its parameter type (``InputParam:<InputId>``), since what it holds (its
    PersistentData) depends on it."""
    out = {}

    def walk(chunk, kind, path):
        entry = out.setdefault((kind, path), {"items": set(), "chunks": set(), "pivots": set()})
        entry["items"] |= {(i.get("name"), i.get("type_name")) for i in items_of(chunk)}
        ids = {"InputParam": indexed(chunk, "InputId"), "OutputParam": indexed(chunk, "OutputId")}
        for c in chunks_of(chunk):
            name = c.get("name")
            if name in ids and c.get("index") is not None and int(c.get("index")) < len(ids[name]):
                name = f"{name}:{ids[name][int(c.get('index'))]}"
            entry["chunks"].add(name)
            walk(c, kind, f"{path}/{name}")
        if chunks_of(chunk, "Attributes"):
            entry["pivots"].add(pivot_relation(chunk))

    objs = sub(sub(root, "Definition"), "DefinitionObjects")
    for o in chunks_of(objs, "Object"):
        walk(sub(o, "Container"), item(o, "GUID"), "Container")
    # Grasshopper's parameters share one writer (GH_Param) whatever their type: what a parameter of
    # one type writes (a Source when wired, an Access when not item access), one of another type
    # writes too.  Only what they hold (PersistentData) depends on the type.
    for (kind, path), e in list(out.items()):
        g = generic(kind, path)
        if g != (kind, path):
            m = out.setdefault(g, {"items": set(), "chunks": set(), "pivots": set()})
            for k in m:
                m[k] |= e[k]
    return out


def generic(kind: str, path: str) -> tuple:
    """The key of a parameter's own items whatever the parameter: a floating one, a Hops input or
    output, a component's param_input (all written by GH_Param); its PersistentData stays typed."""
    if "PersistentData" in path:
        return kind, path
    parts = path.split("/")
    for i in range(len(parts) - 1, 0, -1):
        if re.fullmatch(r"(InputParam|OutputParam)(:[0-9a-f-]{36})?|param_input|param_output", parts[i]):
            return "parameter", "/".join(["Container"] + parts[i + 1:])
    return ("parameter" if kind in PARAM_GUID.values() else kind), path


def pivot_relation(chunk: ET.Element) -> str:
    b, p = bounds_and_pivot(chunk)
    if b is None:
        return "no bounds"
    if p is None:
        return "no pivot"
    x, y, w, h = b
    if abs(p[0] - x) <= 1.5 and abs(p[1] - y) <= 1.5:
        return "top-left"
    if abs(p[0] - (x + w / 2)) <= 2 and abs(p[1] - (y + h / 2)) <= 2:
        return "centre"
    return "elsewhere"


@pytest.fixture(scope="module")
def reference_layout():
    missing = [n for n in REFERENCE_FILES if not (REFERENCE / n).is_file()]
    if missing:
        pytest.skip(f"the reference Grasshopper files are not here ({', '.join(missing)})")
    merged = {}
    for n in REFERENCE_FILES:
        for key, e in object_layout(ET.parse(REFERENCE / n).getroot()).items():
            m = merged.setdefault(key, {"items": set(), "chunks": set(), "pivots": set()})
            for k in m:
                m[k] |= e[k]
    return merged


@pytest.mark.parametrize("path", GHX_FILES, ids=lambda p: p.name)
def test_each_object_kind_writes_what_real_files_hold(path, reference_layout):
    """For every object kind (and chunk within it) that the real files also have, this file writes
    only item names, types and chunks Grasshopper writes there, and places the Pivot as they do."""
    ours = object_layout(read(path))
    ref_kinds = {k for k, _ in reference_layout}
    checked, problems = set(), []
    for (kind, p), e in sorted(ours.items()):
        if kind not in ref_kinds or kind == "parameter" or ":*" in p:
            continue  # e.g. the Boolean Toggle: no real file here holds one
        exact, common = reference_layout.get((kind, p)), reference_layout.get(generic(kind, p))
        if exact is None and common is None:  # a chunk the real files never have at this place
            parent = p.rsplit("/", 1)[0]
            if (kind, parent) in reference_layout and ":" not in p.rsplit("/", 1)[-1]:
                problems.append(f"{kind} {p}: no real file has this chunk")
            continue
        checked.add(kind)
        ref = exact or common
        if exact is not None and common is not None:
            ref = {k: exact[k] | common[k] for k in ("items", "chunks")}
            ref["pivots"] = exact["pivots"]
        extra = e["items"] - ref["items"]
        if extra:
            problems.append(f"{kind} {p}: items real files do not write there: {sorted(extra)}")
        extra_chunks = {c for c in e["chunks"] - ref["chunks"] if ":" not in c}
        if extra_chunks:
            problems.append(f"{kind} {p}: chunks real files do not write there: {sorted(extra_chunks)}")
        if ref["pivots"] and "elsewhere" not in ref["pivots"] and not e["pivots"] <= ref["pivots"]:
            problems.append(f"{kind} {p}: Pivot {sorted(e['pivots'])}, real files {sorted(ref['pivots'])}")
    assert problems == []
    # the kinds the real files let us check: the component, slider, panel, group and parameters
    assert {HOPS, SLIDER, PANEL, GROUP, PARAM_GUID["mesh"], PARAM_GUID["point"],
            PARAM_GUID["number"]} <= checked


def test_the_reference_check_catches_what_real_files_do_not_write(reference_layout):
    root = read(GH_DIR / "equiclass_discretize.ghx")
    slider = next(c for t, c in Graph(root).objects if t == SLIDER)
    pivot = next(i for i in items_of(sub(slider, "Attributes")) if i.get("name") == "Pivot")
    pivot.find("X").text = str(float(pivot.find("X").text) + 110)  # the old centre-ish Pivot
    ours = object_layout(root)
    assert ours[(SLIDER, "Container")]["pivots"] - reference_layout[(SLIDER, "Container")]["pivots"]
    hops = Graph(root).of_type(HOPS)[0]
    hops.find("items").append(ET.fromstring('<item name="Colour" type_name="gh_string" type_code="10">x</item>'))
    ours = object_layout(root)
    assert ("Colour", "gh_string") in ours[(HOPS, "Container")]["items"] - \
        reference_layout[(HOPS, "Container")]["items"]
