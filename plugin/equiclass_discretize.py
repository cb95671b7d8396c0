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
import os
import sys
import time

import Rhino
import System
import System.Drawing  # Color.FromArgb: not reachable through "import System" alone
from Rhino.DocObjects import ObjectEnumeratorSettings
from Rhino.Geometry import Mesh, Point3d
from Rhino.Input import GetResult
from Rhino.Input.Custom import (GetInteger, GetNumber, GetObject, GetString, OptionDouble, OptionInteger,
                                OptionToggle)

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


def ask_options(doc, server):
    """Tolerance (% of the diagonal) with the options Oriented / Polygons / AbsTolerance / Server,
    then the initial number of classes with MaxClasses / Labels / Nesting.  Returns (options dict, what to
    bake dict, server address), or None when cancelled."""
    tol = _setting(doc, "tolerance", 0.05, float)
    classes = _setting(doc, "classes", 1, int)
    max_classes = OptionInteger(_setting(doc, "max_classes", 200, int), 1, 100000)
    oriented = OptionToggle(_setting(doc, "oriented", "False", str) == "True", "No", "Yes")
    polygons = OptionToggle(_setting(doc, "polygons", "False", str) == "True", "No", "Yes")
    abs_tol = OptionDouble(_setting(doc, "tolerance_abs", 0.0, float), 0.0, 1e12)
    labels = OptionToggle(_setting(doc, "labels", "True", str) == "True", "No", "Yes")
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
    classes = _prompt(gi, classes)
    if classes is None:
        return None

    options = {"tolerance": float(tol), "classes": int(classes),
               "max_classes": max(int(max_classes.CurrentValue), int(classes)),
               "oriented": bool(oriented.CurrentValue)}
    if polygons.CurrentValue:  # keep quads as planar quad panels (docs/polygons.md)
        options["polygons"] = True
    _remember(doc, "polygons", bool(polygons.CurrentValue))
    if abs_tol.CurrentValue > 0:
        options["tolerance_abs"] = float(abs_tol.CurrentValue)
    for key in ("tolerance", "classes", "max_classes", "oriented"):
        _remember(doc, key, options[key])
    _remember(doc, "tolerance_abs", abs_tol.CurrentValue)
    extra = {"labels": bool(labels.CurrentValue), "nesting": bool(nesting.CurrentValue)}
    for key, value in extra.items():
        _remember(doc, key, value)
    return options, extra, state["server"]


def select_meshes():
    go = GetObject()
    go.SetCommandPrompt("Select triangle meshes to discretize")
    go.GeometryFilter = Rhino.DocObjects.ObjectType.Mesh
    go.SubObjectSelect = False
    go.GroupSelect = True
    go.GetMultiple(1, 0)
    if go.CommandResult() != Rhino.Commands.Result.Success:
        return None
    return [go.Object(i).Object() for i in range(go.ObjectCount)]


def select_fixed_points():
    """Optional supports: point objects whose nearest vertices must not move.  A list of (x, y, z)
    (empty for Enter), or None when cancelled."""
    go = GetObject()
    go.SetCommandPrompt("Select points that must not move (supports), Enter for none")
    go.GeometryFilter = Rhino.DocObjects.ObjectType.Point
    go.EnablePreSelect(False, True)
    go.AcceptNothing(True)
    res = go.GetMultiple(1, 0)
    if res == GetResult.Nothing:
        return []
    if go.CommandResult() != Rhino.Commands.Result.Success:
        return None
    points = []
    for i in range(go.ObjectCount):
        p = go.Object(i).Point().Location
        points.append((p.X, p.Y, p.Z))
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


def clear_previous(doc, source_id, keep=()):
    """Delete every object an earlier run baked for the mesh ``source_id`` (wherever it is, hidden
    or locked too), never the objects in ``keep`` (str Ids of the meshes being processed).
    Returns (number deleted, number that could not be deleted, the parent layers they were under)."""
    deleted = failed = 0
    bases, paths = set(), {}
    for obj in _find(doc, transport.SOURCE_KEY, str(source_id)):
        if str(obj.Id) in keep:
            continue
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

    def mesh(self, mesh, att, what):
        self._check(self.doc.Objects.AddMesh(mesh, att), what)

    def curve(self, curve, att, what):
        self._check(self.doc.Objects.AddCurve(curve, att), what)

    def dot(self, dot, att, what):
        self._check(self.doc.Objects.AddTextDot(dot, att), what)


def bake(doc, base, source, result, options, keep=()):
    """Replace an earlier run's results of ``source`` (a mesh object) with ``result`` on the layers
    under ``base``; returns the Baker (what was added, what failed)."""
    mesh = _from_json(result.mesh, Mesh)
    if mesh.Faces.Count != result.n_faces:
        raise transport.ProtocolError("the optimized mesh has {0} faces but {1} labels came back".format(
            mesh.Faces.Count, result.n_faces))
    curves = [_from_json(s, Rhino.Geometry.Curve) for s in result.outlines]
    deleted, undeletable, old_bases = clear_previous(doc, source.Id, keep)
    if deleted:
        _say("equiclass: {0}: replaced the {1} objects of an earlier run".format(base, deleted))
    if undeletable:
        _say("equiclass: {0}: {1} objects of an earlier run could not be deleted".format(base, undeletable))
    paths = transport.layer_paths(base, result.n_classes)
    colours = transport.class_colors(result.n_classes)
    baker = Baker(doc, source.Id)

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
    purge_stale_layers(doc, old_bases | {base}, used)
    return baker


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
    answers = ask_options(doc, url)
    if answers is None:
        return Rhino.Commands.Result.Cancel
    options, extra, url = answers
    fixed = select_fixed_points()
    if fixed is None:
        return Rhino.Commands.Result.Cancel

    units = doc.ModelUnitSystem.ToString()
    layers = tuple(n for n in transport.EXTRA_LAYERS if extra[n])
    selected = set(str(obj.Id) for obj in objects)
    bases = transport.choose_bases([(str(obj.Id), obj.Attributes.Name) for obj in objects],
                                   result_owners(doc))
    failures = 0
    for obj, base in zip(objects, bases):
        mesh = obj.Geometry.DuplicateMesh()
        if mesh.Faces.QuadCount > 0 and not options.get("polygons"):
            mesh.Faces.ConvertQuadsToTriangles()
            _say("equiclass: {0}: split the quads into triangles".format(base))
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
            baker = bake(doc, base, obj, result, options, keep=selected)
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
