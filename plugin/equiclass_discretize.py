#! python 3
"""EquiclassDiscretize: a Rhino 8 command that turns selected triangle meshes into a few panel types.

Select meshes, give the tolerance and the number of classes; each mesh goes to the running
``equiclass serve`` (http://127.0.0.1:8750 by default; the Server option or ``EQUICLASS_URL``
changes it) and the result is baked under a parent layer named after the object, as the .3dm files
``equiclass discretize model.3dm`` writes:

    <name>::panels              the optimized mesh, with user strings equiclass.labels/classes/stats
    <name>::classes::C00 ...    one sub-layer per class, its own colour, that class's faces as a mesh
    <name>::outlines            each canonical triangle as a closed planar polyline in a grid beside the
                                model, named C07, with its quantity, mirrored count, edge lengths and
                                area, and a text dot "C07 x124"
    <name>::labels              a text dot per face with its panel label (C07-012)
    <name>::nesting             the sheet layouts: sheet borders, parts, their labels

Every object baked carries the user string ``equiclass.source`` = the Id of the mesh it came from;
running the command again on a mesh deletes exactly those objects (hidden or locked ones too) and
the class layers left empty, never another mesh's results.

Rhino 8 CPython 3.9, standard library and RhinoCommon only.  Everything that needs no RhinoCommon
(addresses, names, the bookkeeping of earlier results, which faces each class mesh drops) lives in
``equiclass_transport.py`` next to this file, where it is tested outside Rhino.
"""
import importlib.util
import json
import os
import sys
import time

import Rhino
import System
import System.Drawing  # Color.FromArgb: not reachable through "import System" alone
from Rhino.DocObjects import ObjectEnumeratorSettings
from Rhino.Geometry import Mesh, MeshType, Point3d
from Rhino.Input import GetResult
from Rhino.Input.Custom import GetInteger, GetNumber, GetObject, GetString, OptionDouble, OptionInteger, OptionToggle

try:
    _HERE = os.path.dirname(os.path.abspath(__file__))
except NameError:  # run from an editor buffer without a file
    _HERE = os.getcwd()
#: The package version; the transport module next to this file states the same.
VERSION = "0.1.0"


def load_transport(here=_HERE, modules=sys.modules):
    """The ``equiclass_transport`` module next to this file.  Rhino 8 keeps one CPython process for
    the session, so after an update ``sys.modules`` may still hold the module an older version
    imported (from the old package folder, or older code): one of another version or from another
    file is loaded again from this folder."""
    path = os.path.join(here, "equiclass_transport.py")
    cached = modules.get("equiclass_transport")
    if cached is not None and getattr(cached, "VERSION", None) == VERSION:
        try:
            same = os.path.samefile(getattr(cached, "__file__", "") or "", path)
        except OSError:
            same = False
        if same:
            return cached
    spec = importlib.util.spec_from_file_location("equiclass_transport", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if getattr(module, "VERSION", None) != VERSION:
        raise ImportError("{0} is version {1}, this command {2}: install the package again".format(
            path, getattr(module, "VERSION", None), VERSION))
    modules["equiclass_transport"] = module
    return module


transport = load_transport()

SETTINGS = "equiclass"  # document string section remembering the last answers


def _setting(doc, key, default, kind):
    text = doc.Strings.GetValue(SETTINGS, key)
    if not text:
        return default
    try:
        return kind(text)
    except ValueError:
        return default


def _remember(doc, key, value):
    doc.Strings.SetString(SETTINGS, key, str(value))


def _say(line):
    Rhino.RhinoApp.WriteLine(line)


# ----------------------------------------------------------------------------------------------
# the server's address

def ask_server(doc, url, prompt="equiclass server address"):
    """Ask for the server's address (Enter keeps ``url``); remembered in the document.  The new
    address, ``url`` on Enter, or None on Esc."""
    while True:
        gs = GetString()
        gs.SetCommandPrompt(prompt)
        gs.SetDefaultString(url)
        gs.AcceptNothing(True)
        res = gs.Get()
        # SetDefaultString: Enter returns GetResult.String with GotDefault() true (RhinoCommon,
        # GetBaseClass.SetDefaultString), not GetResult.Nothing.  Enter keeps the address where it
        # came from: only an address typed is remembered as the Server option.
        if res == GetResult.Nothing or (res == GetResult.String and gs.GotDefault()):
            return url
        if res != GetResult.String:
            return None
        text = gs.StringResult().strip()
        if not text:
            return url
        try:
            new = transport.server_root(text)
        except transport.BadAddress as e:
            _say("equiclass: {0}".format(e))
            continue
        _remember(doc, "server", new)
        return new


def connect(doc):
    """The address of a running equiclass server: the Server option remembered in the document,
    EQUICLASS_URL, or the default.  When nothing answers there, say so and ask (Enter tries again,
    another address tries that one); None when the user gives up (Esc)."""
    try:
        url, origin = transport.resolve_server_url(doc.Strings.GetValue(SETTINGS, "server"), os.environ)
    except transport.BadAddress as e:
        _say("equiclass: {0}".format(e))
        url, origin = ask_server(doc, transport.DEFAULT_URL), "your answer"
        if url is None:
            return None
    while True:
        try:
            transport.check_server(url)
            return url
        except transport.TransportError as e:
            _say(str(e))
            if origin:  # once: where the address came from, so that the user knows what to change
                _say("equiclass: the address {0} comes from {1}".format(url, origin))
                origin = None
        url = ask_server(doc, url, "Start the server, then press Enter to try again (or type another "
                                   "address)")
        if url is None:
            return None


# ----------------------------------------------------------------------------------------------
# the questions

def _prompt(getter, current, on_option=None):
    """Run a GetNumber / GetInteger prompt whose command-line options change in place: the
    number typed, ``current`` on Enter, None on Esc.  ``on_option(index)`` handles options that are
    not values (it returns False to cancel)."""
    while True:
        res = getter.Get()
        if res == GetResult.Number:
            return getter.Number()
        if res == GetResult.Nothing:
            return current
        if res == GetResult.Option:
            if on_option is not None and on_option(getter.OptionIndex()) is False:
                return None
            continue
        return None


def ask_options(doc, server, n_faces=0, earlier=False):
    """Tolerance (% of the diagonal) with the options Oriented / Polygons / Flips / AbsTolerance /
    Server,
    then the initial number of classes with MaxClasses / Labels / Nesting and, when a selected mesh
    has results of an earlier run (``earlier``), PreviousResults (Replace / Keep).  ``n_faces``: the
    largest selected mesh's faces (Labels defaults to off above transport.LABEL_DOTS_LIMIT).
    Returns (options dict, what to bake dict, server address), or None when cancelled."""
    tol = _setting(doc, "tolerance", 0.05, float)
    classes = _setting(doc, "classes", 1, int)
    max_classes = OptionInteger(_setting(doc, "max_classes", 200, int), 1, 100000)
    oriented = OptionToggle(_setting(doc, "oriented", "False", str) == "True", "No", "Yes")
    polygons = OptionToggle(_setting(doc, "polygons", "False", str) == "True", "No", "Yes")
    flips = OptionToggle(_setting(doc, "flips", "False", str) == "True", "No", "Yes")
    abs_tol = OptionDouble(_setting(doc, "tolerance_abs", 0.0, float), 0.0, 1e12)
    labels_key, labels_default = transport.labels_setting_key(n_faces)
    labels = OptionToggle(_setting(doc, labels_key, str(labels_default), str) == "True", "No", "Yes")
    if not labels_default and doc.Strings.GetValue(SETTINGS, labels_key) is None:
        _say("equiclass: Labels (a text dot on every panel) is off by default above {0} faces; the "
             "Labels option turns it on".format(transport.LABEL_DOTS_LIMIT))
    previous = OptionToggle(_setting(doc, "keep_previous", "False", str) == "True", "Replace", "Keep")
    nesting = OptionToggle(_setting(doc, "nesting", "True", str) == "True", "No", "Yes")
    state = {"server": server}

    gn = GetNumber()
    gn.SetCommandPrompt("Tolerance, max panel gap in % of the bounding-box diagonal (server {0})".format(
        server))
    gn.SetDefaultNumber(tol)
    gn.SetLowerLimit(0.0, True)
    gn.AcceptNothing(True)
    gn.AddOptionToggle("Oriented", oriented)
    gn.AddOptionToggle("Polygons", polygons)
    gn.AddOptionToggle("Flips", flips)
    gn.AddOptionDouble("AbsTolerance", abs_tol)
    server_option = gn.AddOption("Server")

    def on_option(index):
        if index != server_option:
            return True
        new = ask_server(doc, state["server"])
        if new is None:
            return True
        try:
            transport.check_server(new)
        except transport.TransportError as e:
            _say(str(e))
        state["server"] = new
        gn.SetCommandPrompt("Tolerance, max panel gap in % of the bounding-box diagonal (server "
                            "{0})".format(new))
        return True

    tol = _prompt(gn, tol, on_option)
    if tol is None:
        return None

    gi = GetInteger()
    gi.SetCommandPrompt("Initial number of panel classes")
    gi.SetDefaultInteger(classes)
    gi.SetLowerLimit(1, False)
    gi.AcceptNothing(True)
    gi.AddOptionInteger("MaxClasses", max_classes)
    gi.AddOptionToggle("Labels", labels)
    gi.AddOptionToggle("Nesting", nesting)
    if earlier:  # Replace: the previous run's objects go (copies of them stay); Keep: all stay
        gi.AddOptionToggle("PreviousResults", previous)
    classes = _prompt(gi, classes)
    if classes is None:
        return None

    options = {"tolerance": float(tol), "classes": int(classes),
               "max_classes": max(int(max_classes.CurrentValue), int(classes)),
               "oriented": bool(oriented.CurrentValue)}
    geometry, line = transport.geometry_options(bool(polygons.CurrentValue), bool(flips.CurrentValue))
    options.update(geometry)
    if line:
        _say(line)
    _remember(doc, "polygons", bool(polygons.CurrentValue))
    _remember(doc, "flips", bool(flips.CurrentValue))
    if abs_tol.CurrentValue > 0:
        options["tolerance_abs"] = float(abs_tol.CurrentValue)
    for key in ("tolerance", "classes", "max_classes", "oriented"):
        _remember(doc, key, options[key])
    _remember(doc, "tolerance_abs", abs_tol.CurrentValue)
    extra = {"labels": bool(labels.CurrentValue), "nesting": bool(nesting.CurrentValue)}
    _remember(doc, labels_key, extra["labels"])
    _remember(doc, "nesting", extra["nesting"])
    extra["keep"] = bool(previous.CurrentValue) if earlier else False
    if earlier:
        _remember(doc, "keep_previous", extra["keep"])
    return options, extra, state["server"]


def select_meshes():
    go = GetObject()
    go.SetCommandPrompt("Select triangle meshes to discretize (Breps, extrusions and SubDs are meshed "
                        "with their render mesh settings)")
    kinds = Rhino.DocObjects.ObjectType
    go.GeometryFilter = kinds.Mesh | kinds.Brep | kinds.Extrusion | kinds.SubD
    go.SubObjectSelect = False
    go.GroupSelect = True
    go.GetMultiple(1, 0)
    if go.CommandResult() != Rhino.Commands.Result.Success:
        return None
    return [go.Object(i).Object() for i in range(go.ObjectCount)]


def mesh_of(doc, obj):
    """``(mesh, how it was made)`` of a selected object: a copy of a mesh (how: None), or, for a
    Brep, extrusion or SubD, its render meshes (made with its render mesh settings: the document's,
    or the object's own custom ones) joined and welded into one mesh, and the line saying which
    settings.  Raises ValueError when Rhino makes no mesh of it."""
    geom = obj.Geometry
    if isinstance(geom, Mesh):
        return geom.DuplicateMesh(), None
    mp = obj.GetRenderMeshParameters()
    parts = list(obj.GetMeshes(MeshType.Render) or [])
    if not parts:  # not shaded yet: make the render meshes as Rhino would
        obj.CreateMeshes(MeshType.Render, mp, False)
        parts = list(obj.GetMeshes(MeshType.Render) or [])
    if not parts:
        raise ValueError("Rhino made no render mesh of this {0}".format(type(geom).__name__))
    mesh = Mesh()
    for part in parts:
        mesh.Append(part)
    mesh.Vertices.CombineIdentical(True, True)  # one vertex where two faces' meshes meet
    params = {}
    for key in ("RelativeTolerance", "RefineAngle", "Tolerance", "MaximumEdgeLength",
                "MinimumEdgeLength", "GridAspectRatio"):
        params[key] = getattr(mp, key, None)
    return mesh, transport.meshing_summary(doc.MeshingParameterStyle, params)


def _remembered_supports(doc):
    """The point objects of the last run's supports still in the document: [(Id str, (x, y, z))]."""
    try:
        ids = json.loads(doc.Strings.GetValue(SETTINGS, "supports") or "[]")
    except ValueError:
        return []
    out = []
    for text in ids if isinstance(ids, list) else []:
        try:
            obj = doc.Objects.FindId(System.Guid(str(text)))
        except Exception:  # not a Guid
            obj = None
        location = getattr(getattr(obj, "Geometry", None), "Location", None)
        if location is not None:
            out.append((str(obj.Id), (location.X, location.Y, location.Z)))
    return out


def select_fixed_points(doc):
    """Optional supports: point objects whose nearest vertices must not move, remembered in the
    document like the other answers: Enter takes the last run's points (those still there), the
    option NoSupports none.  A list of (x, y, z), or None when cancelled."""
    remembered = _remembered_supports(doc)
    while True:
        go = GetObject()
        go.SetCommandPrompt("Select points that must not move (supports), Enter for {0}".format(
            "the {0} point(s) of the last run".format(len(remembered)) if remembered else "none"))
        go.GeometryFilter = Rhino.DocObjects.ObjectType.Point
        go.EnablePreSelect(False, True)
        go.AcceptNothing(True)
        none_option = go.AddOption("NoSupports") if remembered else None
        res = go.GetMultiple(1, 0)
        if res == GetResult.Option:
            if go.OptionIndex() == none_option:
                _remember(doc, "supports", "[]")
                return []
            continue
        if res == GetResult.Nothing:
            return [p for _, p in remembered]
        if go.CommandResult() != Rhino.Commands.Result.Success:
            return None
        ids, points = [], []
        for i in range(go.ObjectCount):
            ref = go.Object(i)
            p = ref.Point().Location
            points.append((p.X, p.Y, p.Z))
            ids.append(str(ref.ObjectId))
        _remember(doc, "supports", json.dumps(ids))
        return points


# ----------------------------------------------------------------------------------------------
# layers and earlier results

def _all_objects():
    """Object filter that also finds hidden and locked objects and objects on hidden or locked
    layers (the defaults skip hidden ones)."""
    s = ObjectEnumeratorSettings()
    s.NormalObjects = True
    s.HiddenObjects = True
    s.LockedObjects = True
    s.DeletedObjects = False
    s.ReferenceObjects = False
    s.IncludeLights = False
    s.IncludeGrips = False
    return s


def _find(doc, key, value="*", geometry=False, attributes=True):
    return doc.Objects.FindByUserString(key, value, True, geometry, attributes, _all_objects()) or []


def _layer_path(doc, index, cache):
    if index not in cache:
        layer = doc.Layers.FindIndex(index)
        cache[index] = layer.FullPath if layer is not None else ""
    return cache[index]


def result_owners(doc):
    """``transport.owners_by_base`` of the document: which meshes' results each parent layer holds
    ("" for results of unknown origin: earlier versions, .3dm files written by equiclass)."""
    owner, paths = {}, {}
    for obj in _find(doc, transport.SOURCE_KEY):  # keyed by str(Id): plain Python set/dict keys
        owner[str(obj.Id)] = (obj.Attributes.LayerIndex, transport.owner_of(
            {transport.SOURCE_KEY: obj.Attributes.GetUserString(transport.SOURCE_KEY)}))
    for obj in _find(doc, "equiclass.*", geometry=True, attributes=True):
        if str(obj.Id) not in owner:
            owner[str(obj.Id)] = (obj.Attributes.LayerIndex, "")
    return transport.owners_by_base([(_layer_path(doc, i, paths), o) for i, o in owner.values()])


def _run_key(source_id):
    return "run:" + str(source_id).lower()


def previous_record(doc, source_id):
    """The record of the mesh's previous run (``transport.read_run_record``), or None."""
    return transport.read_run_record(doc.Strings.GetValue(SETTINGS, _run_key(source_id)))


def previous_objects(doc, source_id, keep=()):
    """The objects the previous run baked for the mesh ``source_id`` (wherever they are, hidden or
    locked too): those recorded, so that copies a designer made of them stay; every object tagged
    with the mesh's Id when no record is kept (results of an earlier version).  Never the objects in
    ``keep`` (str Ids of the meshes being processed)."""
    tagged = {str(o.Id).lower(): o for o in _find(doc, transport.SOURCE_KEY, str(source_id))
              if str(o.Id) not in keep}
    return [tagged[i] for i in transport.previous_run(list(tagged), previous_record(doc, source_id))]


def delete_objects(doc, objects):
    """Delete ``objects`` (hidden or locked too).  Returns (number deleted, number that could not be
    deleted, the parent layers they were under)."""
    deleted = failed = 0
    bases, paths = set(), {}
    for obj in objects:
        bases.add(_layer_path(doc, obj.Attributes.LayerIndex, paths).split("::", 1)[0])
        if doc.Objects.Delete(obj, True, True):  # quiet, and ignoring hidden / locked modes
            deleted += 1
        else:
            failed += 1
    return deleted, failed, bases


def purge_stale_layers(doc, old_bases, new_paths):
    """Delete the result layers an earlier run left empty (``transport.stale_layers``); returns how
    many went."""
    prefixes = tuple(transport.layer_key(b) + "::" for b in old_bases)
    if not prefixes:
        return 0
    counts, index = {}, {}
    for layer in doc.Layers:
        if layer.IsDeleted or not transport.layer_key(layer.FullPath).startswith(prefixes):
            continue
        s = _all_objects()
        s.LayerIndexFilter = layer.Index
        counts[layer.FullPath] = doc.Objects.ObjectCount(s)
        index[layer.FullPath] = layer.Index
    gone = 0
    for path in transport.stale_layers(counts, old_bases, new_paths):
        if doc.Layers.Delete(index[path], True):  # refused (False) for the current layer
            gone += 1
    return gone


def ensure_layer(doc, path, color=None):
    """Index of the layer at ``path`` (``a::b::c``), creating it and its parents as needed.  An
    existing layer keeps its visibility and lock; ``color`` is set on it."""
    idx = doc.Layers.FindByFullPath(path, -1)  # case-insensitive, as Rhino compares layer names
    if idx >= 0:
        if color is not None and doc.Layers[idx].Color != color:
            layer = doc.Layers[idx]
            layer.Color = color  # a document layer: the change applies at once
        return idx
    parent_id = System.Guid.Empty
    if "::" in path:
        parent_path, name = path.rsplit("::", 1)
        parent_id = doc.Layers[ensure_layer(doc, parent_path)].Id
    else:
        name = path
    layer = Rhino.DocObjects.Layer()
    layer.Name = name
    layer.ParentLayerId = parent_id
    if color is not None:
        layer.Color = color
    idx = doc.Layers.Add(layer)
    if idx < 0:
        raise RuntimeError("cannot create layer {0!r}".format(path))
    return idx


def _color(rgba):
    r, g, b, a = rgba
    return System.Drawing.Color.FromArgb(a, r, g, b)


def _serialization_options():
    # what Hops writes (RhinoVersion 7): archives every rhino3dm on the server reads
    opts = Rhino.FileIO.SerializationOptions()
    opts.RhinoVersion = 7
    return opts


def _from_json(text, kind):
    geom = Rhino.Runtime.CommonObject.FromJSON(text)
    if not isinstance(geom, kind):
        raise transport.ProtocolError("the server sent a {0} where a {1} was expected".format(
            type(geom).__name__, kind.__name__))
    return geom


def class_mesh(mesh, labels, cls):
    """A copy of ``mesh`` holding only the faces of class ``cls``: the faces to drop are computed in
    Python and deleted in one call (one .NET call per face would take tens of seconds on the UI
    thread for a large mesh with many classes)."""
    part = mesh.DuplicateMesh()
    drop = transport.faces_to_drop(labels, cls)
    if drop:
        part.Faces.DeleteFaces(System.Array[System.Int32](drop), True)  # True: drop unused vertices
    part.Normals.ComputeNormals()
    return part


# ----------------------------------------------------------------------------------------------
# baking

class Baker:
    """Adds the objects of one result to the document, each tagged with its source mesh, and keeps
    the list of what RhinoCommon refused (``Guid.Empty``)."""

    def __init__(self, doc, source_id):
        self.doc = doc
        self.source = str(source_id)
        self.added = 0
        self.ids = []
        self.failed = []

    def attributes(self, layer_index, name=None, user=None):
        att = self.doc.CreateDefaultAttributes()
        att.LayerIndex = layer_index
        if name:
            att.Name = name
        for key, value in (user or {}).items():
            att.SetUserString(key, value)
        att.SetUserString(transport.SOURCE_KEY, self.source)
        return att

    def _check(self, guid, what):
        if guid == System.Guid.Empty:
            self.failed.append(what)
        else:
            self.added += 1
            self.ids.append(guid)

    def undo(self):
        """Delete what this Baker added (a bake that failed midway)."""
        for guid in self.ids:
            obj = self.doc.Objects.FindId(guid)
            if obj is not None:  # on a layer the designer locked too: ignoring modes
                self.doc.Objects.Delete(obj, True, True)
        self.ids, self.added = [], 0

    def mesh(self, mesh, att, what):
        self._check(self.doc.Objects.AddMesh(mesh, att), what)

    def curve(self, curve, att, what):
        self._check(self.doc.Objects.AddCurve(curve, att), what)

    def dot(self, dot, att, what):
        self._check(self.doc.Objects.AddTextDot(dot, att), what)


def bake(doc, base, source, result, options, keep=(), replace=True):
    """Add ``result`` for ``source`` (the selected object) on the layers under ``base``, then (with
    ``replace``) delete the previous run's objects of it: baked first, so that a failure midway
    leaves the earlier results as they were (and removes what this run had added).  Returns the
    Baker (what was added, what failed)."""
    mesh = _from_json(result.mesh, Mesh)
    if mesh.Faces.Count != result.n_faces:
        raise transport.ProtocolError("the optimized mesh has {0} faces but {1} labels came back".format(
            mesh.Faces.Count, result.n_faces))
    curves = [_from_json(s, Rhino.Geometry.Curve) for s in result.outlines]
    old = previous_objects(doc, source.Id, keep) if replace else []  # found before adding
    baker = Baker(doc, source.Id)
    try:
        used = _add_result(doc, baker, base, source, result, options, mesh, curves)
    except Exception:
        baker.undo()
        raise
    deleted, undeletable, old_bases = delete_objects(doc, old)
    if deleted:
        _say("equiclass: {0}: replaced the {1} objects of the previous run".format(base, deleted))
    if undeletable:
        _say("equiclass: {0}: {1} objects of the previous run could not be deleted".format(
            base, undeletable))
    purge_stale_layers(doc, old_bases | {base}, used)
    doc.Strings.SetString(SETTINGS, _run_key(source.Id), transport.run_record(base, baker.ids))
    return baker


def _add_result(doc, baker, base, source, result, options, mesh, curves):
    """Add the objects of ``result``; returns the layer paths they use."""
    paths = transport.layer_paths(base, result.n_classes)
    colours = transport.class_colors(result.n_classes)

    panels = mesh.DuplicateMesh()
    for key, value in transport.mesh_user_strings(result, options).items():
        panels.SetUserString(key, value)
    att = baker.attributes(ensure_layer(doc, paths["panels"]), base)
    for key in source.Attributes.GetUserStrings().AllKeys:  # as the .3dm writer copies them
        if str(key) != transport.SOURCE_KEY:
            att.SetUserString(key, source.Attributes.GetUserString(key))
    baker.mesh(panels, att, "the panels mesh")

    ensure_layer(doc, paths["classes"])
    used = [paths["parent"], paths["panels"], paths["classes"], paths["outlines"]]
    for i, faces in enumerate(transport.faces_by_class(result.labels, result.n_classes)):
        layer = ensure_layer(doc, paths["class"][i], _color(colours[i]))
        used.append(paths["class"][i])
        if not faces:
            continue
        part = class_mesh(mesh, result.labels, i)
        user = transport.class_mesh_user_strings(i, result, faces)
        for key, value in user.items():
            part.SetUserString(key, value)
        baker.mesh(part, baker.attributes(layer, transport.class_name(i), user),
                   "the mesh of " + transport.class_name(i))

    layer = ensure_layer(doc, paths["outlines"])
    for i, curve in enumerate(curves):
        name = transport.class_name(i)
        user = transport.outline_user_strings(i, result)
        for key, value in user.items():  # on the attributes too: Rhino's Attribute User Text panel
            curve.SetUserString(key, value)
        baker.curve(curve, baker.attributes(layer, name, user), "the outline of " + name)
        x, y, z = transport.label_point(result, i)
        dot = Rhino.Geometry.TextDot(transport.outline_label(i, result.counts[i]), Point3d(x, y, z))
        baker.dot(dot, baker.attributes(layer, name + " label", {"class": name}), "the label of " + name)

    for name in transport.EXTRA_LAYERS:  # labels, nesting: the .3dm writer's, as the server made them
        data = result.layers.get(name)
        if not data or not data["objects"]:
            continue
        color = _color(data["color"]) if data["color"] else None
        layer = ensure_layer(doc, paths[name], color)
        used.append(paths[name])
        for obj in data["objects"]:
            att = baker.attributes(layer, obj["name"], obj["user"])
            what = "{0} {1!r}".format(name, obj["name"])
            if obj["kind"] == "dot":
                geom = Rhino.Geometry.TextDot(obj["text"], Point3d(*obj["point"]))
            else:
                poly = Rhino.Geometry.Polyline()
                for x, y, z in obj["points"]:
                    poly.Add(x, y, z)
                geom = Rhino.Geometry.PolylineCurve(poly)
            for key, value in obj["geometry_user"].items():
                geom.SetUserString(key, value)
            if obj["kind"] == "dot":
                baker.dot(geom, att, what)
            else:
                baker.curve(geom, att, what)
    return used


def wait_for(pending, base):
    """Keep Rhino responsive while the server solves; Esc stops waiting.  The SolveResult, or None
    when the user pressed Esc."""
    escaped = []

    def on_escape(sender, e):
        escaped.append(True)

    Rhino.RhinoApp.EscapeKeyPressed += on_escape
    try:
        while not pending.wait(0.1):
            Rhino.RhinoApp.SetCommandPrompt(
                "equiclass: solving {0}, {1:.0f} s (Esc to stop waiting)".format(base, pending.elapsed))
            Rhino.RhinoApp.Wait()
            if escaped:
                return None
    finally:
        Rhino.RhinoApp.EscapeKeyPressed -= on_escape
    return pending.result()


def RunCommand():
    doc = Rhino.RhinoDoc.ActiveDoc
    url = connect(doc)
    if url is None:
        return Rhino.Commands.Result.Cancel

    objects = select_meshes()
    if not objects:
        return Rhino.Commands.Result.Cancel
    meshes, kept = [], []
    for obj in objects:
        try:
            mesh, how = mesh_of(doc, obj)
        except Exception as e:  # a Brep Rhino cannot mesh: say so, go on with the others
            _say("equiclass: {0}: cannot mesh it: {1}".format(obj.Attributes.Name or obj.Id, e))
            continue
        meshes.append((mesh, how))
        kept.append(obj)
    objects = kept
    if not objects:
        return Rhino.Commands.Result.Failure
    selected = set(str(obj.Id) for obj in objects)
    earlier = any(_find(doc, transport.SOURCE_KEY, str(obj.Id)) for obj in objects)
    answers = ask_options(doc, url, max(m.Faces.Count for m, _ in meshes), earlier)
    if answers is None:
        return Rhino.Commands.Result.Cancel
    options, extra, url = answers
    fixed = select_fixed_points(doc)
    if fixed is None:
        return Rhino.Commands.Result.Cancel

    units = doc.ModelUnitSystem.ToString()
    layers = tuple(n for n in transport.EXTRA_LAYERS if extra[n])
    replace = not extra["keep"]
    preferred = {}
    for obj in objects:
        record = previous_record(doc, obj.Id)
        if record is not None:
            preferred[str(obj.Id)] = record[0]
    bases = transport.choose_bases([(str(obj.Id), obj.Attributes.Name) for obj in objects],
                                   result_owners(doc), reuse_own=replace, preferred=preferred)
    failures = 0
    for obj, base, (mesh, how) in zip(objects, bases, meshes):
        if how:
            _say("equiclass: {0}: meshed with its {1}".format(base, how))
        if mesh.Faces.QuadCount > 0 and not options.get("polygons"):
            mesh.Faces.ConvertQuadsToTriangles()
            _say("equiclass: {0}: split the quads into triangles".format(base))
        ngons = mesh.Ngons.Count if getattr(mesh, "Ngons", None) is not None else 0
        if ngons and options.get("polygons"):
            # a mesh's n-gons are made of its triangles and quads, and only those reach the server
            _say("equiclass: {0}: its {1} n-gon(s) are sent as the triangles and quads they are made "
                 "of, each its own panel; for n-gon panels give their outlines as closed polylines "
                 "to equiclass_discretize_polylines.ghx".format(base, ngons))
        options.pop("fixed", None)
        if fixed:
            distances = [mesh.ClosestPoint(Point3d(*p)).DistanceTo(Point3d(*p)) for p in fixed]
            mine = transport.points_on_mesh(fixed, distances, mesh.GetBoundingBox(True).Diagonal.Length,
                                            doc.ModelAbsoluteTolerance)
            if mine:
                options["fixed"] = mine
                _say("equiclass: {0}: {1} support point(s) fixed".format(base, len(mine)))
        _say("equiclass: {0}: sending {1} faces to {2} ...".format(base, mesh.Faces.Count, url))
        Rhino.RhinoApp.Wait()
        t0 = time.time()
        try:
            result = wait_for(transport.solve_in_background(mesh.ToJSON(_serialization_options()),
                                                            options, url, units=units, layers=layers),
                              base)
            if result is None:
                _say("equiclass: stopped waiting; the server finishes the run and keeps it: running "
                     "the command again with the same mesh and values answers at once")
                return Rhino.Commands.Result.Cancel
            baker = bake(doc, base, obj, result, options, keep=selected, replace=replace)
        except transport.ServerNotRunning as e:
            _say(str(e))
            return Rhino.Commands.Result.Failure
        except transport.TransportError as e:
            _say("equiclass: {0}: {1}".format(base, e))
            failures += 1
            continue
        except Exception as e:  # a RhinoCommon failure while baking: report it, go on with the rest
            _say("equiclass: {0}: could not add the result: {1}: {2}".format(base, type(e).__name__, e))
            failures += 1
            continue
        doc.Views.Redraw()
        if baker.failed:  # no success line for a result Rhino took only part of
            for line in transport.failure_lines(base, baker.failed):
                _say(line)
            failures += 1
            continue
        for line in transport.summary_lines(base, result, units, time.time() - t0):
            _say(line)
        for w in result.layers.get("warnings", []):
            _say("  warning: " + w)
        missing = [n for n in layers if n not in result.layers]
        if missing:
            _say("  note: the server sent no {0} layer (an older equiclass server?)".format(
                " or ".join(missing)))
    return Rhino.Commands.Result.Failure if failures else Rhino.Commands.Result.Success


if __name__ == "__main__":
    RunCommand()
