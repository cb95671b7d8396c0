"""A small model of the RhinoCommon the EquiclassDiscretize command calls, to run the command itself
outside Rhino.

It is written from RhinoCommon's documentation, not from Rhino, and models only what the command
relies on: ``ObjectTable.Delete(obj, quiet, ignoreModes)`` refuses hidden or locked objects (or
objects on hidden or locked layers) unless ``ignoreModes``; ``FindByUserString`` (``*``/``?``
wildcards) and the object enumerator skip hidden objects unless ``HiddenObjects``; ``AddMesh`` and
friends return ``Guid.Empty`` for what they refuse; a layer holding objects, or the current layer,
cannot be deleted; layer paths compare without regard to case.  Geometry crosses the wire through
rhino3dm, as RhinoCommon's ``ToJSON``/``FromJSON`` would.  Passing here shows the command's own logic
works against this model; it does not show that Rhino behaves like the model.

The pages each behaviour follows (RhinoCommon API reference, developer.rhino3d.com/api/rhinocommon):

- ``GetBaseClass.SetDefaultString`` / ``SetDefaultNumber``: "If the user presses ENTER to accept the
  default string, GetResult.String is returned and RhinoGet.GotDefault() will return true" (Number
  for a default number); ``GetBaseClass.GotDefault``.  Enter gives ``GetResult.Nothing`` only on a
  get with no default (``AcceptNothing``).
- ``ObjectTable.FindByUserString(key, value, caseSensitive, searchGeometry, searchAttributes,
  filter)``: key and value are "search patterns ... supported wildcards are: ? = any single
  character, * = any sequence of characters" -- nothing else is special (no ``[...]`` sets).
- ``Mesh.ClosestPoint(Point3d)``: "Gets the point on the mesh that is closest to a given test
  point" -- on a face, not the nearest vertex.
- ``MeshFaceList.ConvertQuadsToTriangles`` and ``MeshFace``: a quad face keeps its four indices
  (``IsQuad``) until converted; opennurbs splits each quad along its shorter diagonal (0-2 on a
  tie), which rhino3dm 8 (the same opennurbs) shows: ``tests/test_plugin_command.py`` checks the
  model against it.

``install(answers)`` puts fake ``Rhino`` and ``System`` modules in ``sys.modules``; ``answers`` is the
list of what the user types, in order: ``("objects", [obj, ...])`` for a selection, ``("number", x)``,
``("string", s)``, ``("option", "Name")``, ``("enter",)`` or ``("escape",)``.
"""
from __future__ import annotations

import enum
import json
import sys
import types
import uuid

import rhino3dm

# ------------------------------------------------------------------------------------------------
# System

class Guid:
    def __init__(self, value=None):
        if isinstance(value, str):  # System.Guid(string): a FormatException for what is no Guid
            value = uuid.UUID(value)
        self._u = value if isinstance(value, uuid.UUID) else uuid.UUID(int=0)

    @classmethod
    def NewGuid(cls):
        return cls(uuid.uuid4())

    def __str__(self):
        return str(self._u)

    def __eq__(self, other):
        return isinstance(other, Guid) and other._u == self._u

    def __hash__(self):
        return hash(self._u)


Guid.Empty = Guid()


class Color:
    def __init__(self, a, r, g, b):
        self.A, self.R, self.G, self.B = a, r, g, b

    @staticmethod
    def FromArgb(a, r, g, b):
        return Color(a, r, g, b)

    def __eq__(self, other):
        return isinstance(other, Color) and (self.A, self.R, self.G, self.B) == (other.A, other.R, other.G, other.B)

    def __ne__(self, other):
        return not self == other

    def rgba(self):
        return (self.R, self.G, self.B, self.A)


class _ArrayType:
    def __getitem__(self, item_type):
        return lambda values: [item_type(v) for v in values]


class Event:
    def __init__(self):
        self.handlers = []

    def __iadd__(self, h):
        self.handlers.append(h)
        return self

    def __isub__(self, h):
        self.handlers.remove(h)
        return self


class NameValues(dict):
    @property
    def AllKeys(self):
        return list(self.keys())


class UserStrings:
    def __init__(self):
        self._user = {}

    def SetUserString(self, key, value):
        self._user[str(key)] = str(value)
        return True

    def GetUserString(self, key):
        return self._user.get(str(key))

    def GetUserStrings(self):
        return NameValues(self._user)


# ------------------------------------------------------------------------------------------------
# geometry

class Point3d:
    def __init__(self, x=0.0, y=0.0, z=0.0):
        self.X, self.Y, self.Z = float(x), float(y), float(z)

    def DistanceTo(self, other):
        return ((self.X - other.X) ** 2 + (self.Y - other.Y) ** 2 + (self.Z - other.Z) ** 2) ** 0.5


class _Faces:
    def __init__(self, mesh):
        self.m = mesh

    @property
    def Count(self):
        return len(self.m.faces)

    @property
    def QuadCount(self):
        return sum(1 for f in self.m.faces if len(f) == 4)

    @property
    def TriangleCount(self):
        return sum(1 for f in self.m.faces if len(f) == 3)

    def ConvertQuadsToTriangles(self):
        """Each quad split along its shorter diagonal, 0-2 on a tie (what opennurbs does)."""
        out = []
        for f in self.m.faces:
            out += [f] if len(f) == 3 else list(split_quad(self.m.vertices, f))
        self.m.faces = out
        return True

    def DeleteFaces(self, indices, compact=True):
        drop = set(int(i) for i in indices)
        self.m.calls.append(("DeleteFaces", len(drop)))
        self.m.faces = [f for i, f in enumerate(self.m.faces) if i not in drop]
        if compact:
            used = sorted({v for f in self.m.faces for v in f})
            new = {v: k for k, v in enumerate(used)}
            self.m.vertices = [self.m.vertices[v] for v in used]
            self.m.faces = [tuple(new[v] for v in f) for f in self.m.faces]
        return len(drop)


def _d2(p, q):
    return sum((a - b) ** 2 for a, b in zip(p, q))


def split_quad(vertices, f):
    """The two triangles opennurbs makes of quad ``f``: along 1-3 when it is shorter than 0-2."""
    a, b, c, d = f
    if _d2(vertices[b], vertices[d]) < _d2(vertices[a], vertices[c]):
        return (a, b, d), (b, c, d)
    return (a, b, c), (a, c, d)


def _sub(p, q):
    return (p[0] - q[0], p[1] - q[1], p[2] - q[2])


def _dot(p, q):
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2]


def closest_on_triangle(p, a, b, c):
    """The point of triangle abc nearest to p (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab, ac, ap = _sub(b, a), _sub(c, a), _sub(p, a)
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    if d1 <= 0 and d2 <= 0:
        return a
    bp = _sub(p, b)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    if d3 >= 0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        t = d1 / (d1 - d3)
        return tuple(a[k] + t * ab[k] for k in range(3))
    cp = _sub(p, c)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    if d6 >= 0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        t = d2 / (d2 - d6)
        return tuple(a[k] + t * ac[k] for k in range(3))
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return tuple(b[k] + t * (c[k] - b[k]) for k in range(3))
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return tuple(a[k] + ab[k] * v + ac[k] * w for k in range(3))


def wildcard_match(pattern, text, case_sensitive):
    """FindByUserString's patterns: ``?`` one character, ``*`` any run of them, everything else
    (``[``, ``]`` included) only itself."""
    if not case_sensitive:
        pattern, text = pattern.lower(), text.lower()
    p, t, star, mark = 0, 0, -1, 0
    while t < len(text):
        if p < len(pattern) and (pattern[p] == "?" or pattern[p] == text[t]):
            p, t = p + 1, t + 1
        elif p < len(pattern) and pattern[p] == "*":
            star, mark, p = p, t, p + 1
        elif star >= 0:
            p, mark = star + 1, mark + 1
            t = mark
        else:
            return False
    while p < len(pattern) and pattern[p] == "*":
        p += 1
    return p == len(pattern)


class _Vertices:
    def __init__(self, mesh):
        self.m = mesh

    @property
    def Count(self):
        return len(self.m.vertices)

    def CombineIdentical(self, ignore_normals, ignore_additional):
        """Merge vertices at the same location (what welds the faces of a Brep's render meshes)."""
        index, new, remap = {}, [], []
        for v in self.m.vertices:
            if v not in index:
                index[v] = len(new)
                new.append(v)
            remap.append(index[v])
        changed = len(new) != len(self.m.vertices)
        self.m.vertices = new
        self.m.faces = [tuple(remap[i] for i in f) for f in self.m.faces]
        return changed


class _Normals:
    def ComputeNormals(self):
        return True


class GeometryBase(UserStrings):
    pass


class Mesh(GeometryBase):
    def __init__(self, vertices=(), faces=()):
        super().__init__()
        self.vertices = [tuple(map(float, v)) for v in vertices]
        self.faces = [tuple(f) for f in faces]
        self.Faces = _Faces(self)
        self.Vertices = _Vertices(self)
        self.Ngons = types.SimpleNamespace(Count=0)  # MeshNgonList: n-gons over tri/quad faces
        self.Normals = _Normals()
        self.calls = []

    def Append(self, other):
        k = len(self.vertices)
        self.vertices += list(other.vertices)
        self.faces += [tuple(i + k for i in f) for f in other.faces]

    def DuplicateMesh(self):
        m = Mesh(self.vertices, self.faces)
        m._user = dict(self._user)
        m.Ngons.Count = self.Ngons.Count
        return m

    def to_rhino3dm(self):
        m = rhino3dm.Mesh()
        for v in self.vertices:
            m.Vertices.AddPoint3d(*v)
        for f in self.faces:
            m.Faces.AddFace(*f)
        return m

    def ToJSON(self, options=None):
        return json.dumps(self.to_rhino3dm().Encode())

    def GetBoundingBox(self, accurate):
        xs = list(zip(*self.vertices))
        d = sum((max(c) - min(c)) ** 2 for c in xs) ** 0.5
        return types.SimpleNamespace(Diagonal=types.SimpleNamespace(Length=d))

    def ClosestPoint(self, p):
        """The point on the mesh's faces nearest to ``p`` (a quad as opennurbs' two triangles)."""
        q = (p.X, p.Y, p.Z)
        best = None
        for f in self.faces:
            for tri in ([f] if len(f) == 3 else split_quad(self.vertices, f)):
                c = closest_on_triangle(q, *(self.vertices[i] for i in tri))
                if best is None or _d2(c, q) < _d2(best, q):
                    best = c
        return Point3d(*best)


class Curve(GeometryBase):
    pass


class Point(GeometryBase):
    """Rhino.Geometry.Point: the geometry of a point object."""

    def __init__(self, location):
        super().__init__()
        self.Location = location


class MeshingParameters:
    """The numbers of a render mesh setting (Rhino's "Smooth and slower" defaults, roughly)."""

    def __init__(self, **values):
        self.RelativeTolerance, self.RefineAngle, self.Tolerance = 0.5, 0.35, 0.0
        self.MaximumEdgeLength, self.MinimumEdgeLength, self.GridAspectRatio = 0.0, 0.0001, 0.0
        for k, v in values.items():
            setattr(self, k, v)


class Brep(GeometryBase):
    """A Brep (or extrusion, SubD) object's geometry: what Rhino meshes for rendering is given by the
    test as ``render_meshes`` (one mesh per Brep face, unwelded at the face edges, as Rhino makes
    them); they exist once ``CreateMeshes`` ran (a Brep never shaded has none)."""

    def __init__(self, render_meshes, shaded=False):
        super().__init__()
        self.render_meshes = list(render_meshes)
        self.shaded = shaded


class SubD(Brep):
    pass


class MeshType(enum.Enum):
    Default, Render, Analysis, Preview, Any = range(5)


class ObjectType(enum.IntFlag):
    Point = 1
    Curve = 4
    Brep = 16
    Mesh = 32
    Extrusion = 1073741824
    SubD = 262144


class Polyline(list):
    def Add(self, x, y, z):
        self.append(Point3d(x, y, z))


class PolylineCurve(Curve):
    def __init__(self, points):
        super().__init__()
        self.points = [p if isinstance(p, Point3d) else Point3d(*p) for p in points]


class TextDot(GeometryBase):
    def __init__(self, text, point):
        super().__init__()
        self.Text, self.Point = text, point


def from_json(text):
    g = rhino3dm.CommonObject.Decode(json.loads(text))
    if isinstance(g, rhino3dm.Mesh):
        faces = []
        for i in range(len(g.Faces)):  # rhino3dm writes a triangle as (a, b, c, c)
            f = tuple(g.Faces[i])
            faces.append(f[:3] if len(f) == 3 or f[2] == f[3] else f[:4])
        m = Mesh([(p.X, p.Y, p.Z) for p in g.Vertices.ToPoint3dArray()], faces)
    elif isinstance(g, rhino3dm.PolylineCurve):
        m = PolylineCurve([Point3d(g.Point(k).X, g.Point(k).Y, g.Point(k).Z) for k in range(g.PointCount)])
    else:
        raise TypeError(type(g).__name__)
    for k, v in g.GetUserStrings():
        m.SetUserString(k, v)
    return m


# ------------------------------------------------------------------------------------------------
# the document

class Attributes(UserStrings):
    def __init__(self):
        super().__init__()
        self.LayerIndex = 0
        self.Name = ""


class RhinoObject:
    def __init__(self, geometry, attributes, hidden=False, locked=False):
        self.Id = Guid.NewGuid()
        self.Geometry = geometry
        self.Attributes = attributes
        self.hidden, self.locked = hidden, locked
        self.mesh_calls = []

    # RhinoObject.GetRenderMeshParameters: "If this object does not have per-object meshing
    # parameters, then the document's meshing parameters are returned."
    def GetRenderMeshParameters(self):
        return self.custom_meshing or self.doc_meshing

    custom_meshing = None
    doc_meshing = None

    # RhinoObject.GetMeshes(MeshType) / CreateMeshes(MeshType, MeshingParameters, bool)
    def GetMeshes(self, mesh_type):
        g = self.Geometry
        if not isinstance(g, Brep) or not g.shaded or mesh_type != MeshType.Render:
            return []
        return [m.DuplicateMesh() for m in g.render_meshes]

    def CreateMeshes(self, mesh_type, parameters, ignore_custom):
        self.mesh_calls.append((mesh_type, parameters, ignore_custom))
        if isinstance(self.Geometry, Brep):
            self.Geometry.shaded = True
            return len(self.Geometry.render_meshes)
        return 0


class Layer:
    def __init__(self):
        self.Name = ""
        self.ParentLayerId = Guid.Empty
        self.Color = Color(255, 0, 0, 0)
        self.Id = Guid.NewGuid()
        self.Index = -1
        self.IsDeleted = False
        self.IsVisible = True
        self.IsLocked = False
        self.table = None

    @property
    def FullPath(self):
        parent = self.table.by_id(self.ParentLayerId) if self.table else None
        return (parent.FullPath + "::" if parent else "") + self.Name


class ObjectEnumeratorSettings:
    def __init__(self):
        self.NormalObjects = True
        self.LockedObjects = True
        self.HiddenObjects = False   # RhinoCommon's default: hidden objects are not returned
        self.DeletedObjects = False
        self.ReferenceObjects = False
        self.IncludeLights = False
        self.IncludeGrips = False
        self.LayerIndexFilter = -1


class LayerTable:
    def __init__(self, doc):
        self.doc = doc
        self.layers = []
        self.current = None
        default = Layer()
        default.Name = "Default"
        self.Add(default)
        self.current = 0

    def by_id(self, gid):
        return next((l for l in self.layers if l.Id == gid and not l.IsDeleted), None)

    def Add(self, layer):
        if not layer.Name or layer.Name.strip("([{}])") != layer.Name:
            return -1
        layer.table = self
        path = layer.FullPath.lower()
        if any(l.FullPath.lower() == path for l in self.layers if not l.IsDeleted):
            return -1
        layer.Index = len(self.layers)
        self.layers.append(layer)
        return layer.Index

    def FindByFullPath(self, path, not_found):
        for l in self.layers:
            if not l.IsDeleted and l.FullPath.lower() == str(path).lower():
                return l.Index
        return not_found

    def FindIndex(self, i):
        return self.layers[i] if 0 <= i < len(self.layers) else None

    def Delete(self, index, quiet):
        layer = self.layers[index]
        if index == self.current or any(o.Attributes.LayerIndex == index for o in self.doc.Objects.objects):
            return False
        if any(l.ParentLayerId == layer.Id and not l.IsDeleted for l in self.layers):
            return False
        layer.IsDeleted = True
        return True

    def __getitem__(self, i):
        return self.layers[i]

    def __iter__(self):
        return iter(list(self.layers))


class ObjectTable:
    def __init__(self, doc):
        self.doc = doc
        self.objects = []
        self.refuse = lambda geometry, attributes: False  # tests make Rhino refuse some objects

    def _add(self, geometry, attributes):
        if self.refuse(geometry, attributes):
            return Guid.Empty
        att = Attributes()
        att.LayerIndex, att.Name = attributes.LayerIndex, attributes.Name
        att._user = dict(attributes._user)
        obj = RhinoObject(geometry, att)
        self.objects.append(obj)
        return obj.Id

    def AddMesh(self, mesh, attributes):
        if not mesh.faces:
            return Guid.Empty  # an invalid mesh
        return self._add(mesh, attributes)

    def AddCurve(self, curve, attributes):
        return self._add(curve, attributes)

    def AddTextDot(self, dot, attributes):
        return self._add(dot, attributes)

    def _modes(self, obj):
        layer = self.doc.Layers[obj.Attributes.LayerIndex]
        return obj.hidden or not layer.IsVisible, obj.locked or layer.IsLocked

    def FindId(self, gid):
        return next((o for o in self.objects if o.Id == gid), None)

    def Delete(self, obj, quiet, ignore_modes=False):
        if isinstance(obj, Guid):  # Delete(Guid, quiet)
            obj = self.FindId(obj)
            if obj is None:
                return False
        hidden, locked = self._modes(obj)
        if (hidden or locked) and not ignore_modes:
            return False
        self.objects.remove(obj)
        return True

    def _passes(self, obj, s):
        hidden, locked = self._modes(obj)
        if hidden and not s.HiddenObjects:
            return False
        if locked and not s.LockedObjects:
            return False
        return s.LayerIndexFilter < 0 or obj.Attributes.LayerIndex == s.LayerIndexFilter

    def FindByUserString(self, key, value, case_sensitive, geometry, attributes, settings):
        def match(text, pattern):
            return wildcard_match(pattern, text, case_sensitive)
        found = []
        for obj in self.objects:
            if not self._passes(obj, settings):
                continue
            holders = ([obj.Geometry] if geometry else []) + ([obj.Attributes] if attributes else [])
            if any(match(k, key) and match(v, value) for h in holders for k, v in h._user.items()):
                found.append(obj)
        return found or None

    def ObjectCount(self, settings):
        return sum(1 for o in self.objects if self._passes(o, settings))

    def add_mesh_object(self, mesh, name="", layer_index=0):
        """Put a user's mesh (or Brep, SubD, Point) into the document (not through the command)."""
        att = Attributes()
        att.Name, att.LayerIndex = name, layer_index
        obj = RhinoObject(mesh, att)
        obj.doc_meshing = self.doc.meshing
        self.objects.append(obj)
        return obj

    def add_point_object(self, x, y, z):
        return self.add_mesh_object(Point(Point3d(x, y, z)))


class Strings:
    def __init__(self):
        self.values = {}

    def GetValue(self, section, key):
        return self.values.get((section, key))

    def SetString(self, section, key, value):
        self.values[(section, key)] = value


class Doc:
    def __init__(self):
        self.Objects = ObjectTable(self)
        self.Layers = LayerTable(self)
        self.Strings = Strings()
        self.ModelUnitSystem = types.SimpleNamespace(ToString=lambda: "Millimeters")
        self.ModelAbsoluteTolerance = 0.01
        self.Views = types.SimpleNamespace(Redraw=lambda: None)
        self.MeshingParameterStyle = "Quality"   # RhinoDoc.MeshingParameterStyle (an enum in Rhino)
        self.meshing = MeshingParameters()

    def CreateDefaultAttributes(self):
        return Attributes()

    # what a test reads back
    def on(self, path):
        i = self.Layers.FindByFullPath(path, -1)
        return [o for o in self.Objects.objects if o.Attributes.LayerIndex == i] if i >= 0 else []

    def layer_paths(self):
        return sorted(l.FullPath for l in self.Layers.layers if not l.IsDeleted)


# ------------------------------------------------------------------------------------------------
# the user

class GetResult:
    Nothing, Number, String, Option, Object, Cancel = "nothing", "number", "string", "option", "object", "cancel"


class CommandResult:
    Success, Cancel, Failure = "success", "cancel", "failure"


class _Option:
    def __init__(self, value, *rest):
        self.CurrentValue = value


class _Get:
    def __init__(self):
        self.options = []
        self.prompt = ""
        self._number = self._string = self._option = None
        self._default = None       # ("number", x) or ("string", s): what Enter returns
        self._got_default = False
        self.accept_nothing = False

    def SetCommandPrompt(self, p):
        self.prompt = p

    def AcceptNothing(self, on):
        self.accept_nothing = bool(on)

    def SetLowerLimit(self, *a):
        pass

    def SetDefaultNumber(self, x):
        self._default = ("number", x)

    def SetDefaultInteger(self, x):
        self._default = ("number", int(x))

    def SetDefaultString(self, s):
        self._default = ("string", str(s))

    def GotDefault(self):
        return self._got_default

    def _add(self, name, option=None):
        self.options.append((name, option))
        return len(self.options)  # Rhino's option indices start at 1

    def AddOption(self, name):
        return self._add(name)

    def AddOptionToggle(self, name, opt):
        return self._add(name, opt)

    def AddOptionDouble(self, name, opt):
        return self._add(name, opt)

    def AddOptionInteger(self, name, opt):
        return self._add(name, opt)

    def OptionIndex(self):
        return self._option

    def Get(self):
        answer = USER.next(self.prompt)
        kind = answer[0]
        self._got_default = False
        if kind == "enter" and self._default is not None:  # SetDefault*: Enter returns the default
            self._got_default = True
            answer = self._default
            kind = answer[0]
        if kind == "number":
            self._number = answer[1]
            return GetResult.Number
        if kind == "string":
            self._string = answer[1]
            return GetResult.String
        if kind == "option":
            names = [n for n, _ in self.options]
            self._option = names.index(answer[1]) + 1
            opt = self.options[self._option - 1][1]
            if opt is not None and len(answer) > 2:
                opt.CurrentValue = answer[2]
            return GetResult.Option
        if kind == "enter":
            return GetResult.Nothing
        return GetResult.Cancel

    def Number(self):
        return self._number

    def StringResult(self):
        return self._string


class GetObject(_Get):
    def __init__(self):
        super().__init__()
        self.GeometryFilter = None
        self.SubObjectSelect = True
        self.GroupSelect = False
        self._objects = []
        self._result = CommandResult.Cancel

    def EnablePreSelect(self, *a):
        pass

    def GetMultiple(self, lo, hi):
        answer = USER.next(self.prompt)
        if answer[0] == "objects":
            wanted = self.GeometryFilter
            for obj in answer[1]:  # the test selects only what the filter lets through
                kind = {Mesh: ObjectType.Mesh, Point: ObjectType.Point, SubD: ObjectType.SubD,
                        Brep: ObjectType.Brep}.get(type(obj.Geometry))
                assert wanted is None or (kind is not None and kind & wanted), (kind, wanted)
            self._objects, self._result = list(answer[1]), CommandResult.Success
            return GetResult.Object
        if answer[0] == "option":
            names = [n for n, _ in self.options]
            self._option = names.index(answer[1]) + 1
            self._result = CommandResult.Success
            return GetResult.Option
        self._result = CommandResult.Cancel
        return GetResult.Nothing if answer[0] == "enter" else GetResult.Cancel

    def CommandResult(self):
        return self._result

    @property
    def ObjectCount(self):
        return len(self._objects)

    def Object(self, i):
        obj = self._objects[i]  # an ObjRef
        return types.SimpleNamespace(Object=lambda: obj, ObjectId=obj.Id, Point=lambda: obj.Geometry)


class User:
    """The scripted answers, and everything the command printed."""

    def __init__(self, answers):
        self.answers = list(answers)
        self.prompts = []
        self.lines = []

    def next(self, prompt):
        self.prompts.append(prompt)
        if not self.answers:
            raise AssertionError(f"the command asked {prompt!r} and the test has no answer left")
        return self.answers.pop(0)


USER = User([])


def install(doc, answers):
    """Fake ``Rhino`` and ``System`` modules for ``doc``; returns the User (answers, printed lines)."""
    global USER
    USER = User(answers)
    app = types.SimpleNamespace(WriteLine=USER.lines.append, Wait=lambda: None,
                                SetCommandPrompt=lambda p: None, EscapeKeyPressed=Event())
    mods = {n: types.ModuleType(n) for n in (
        "Rhino", "Rhino.Geometry", "Rhino.DocObjects", "Rhino.Input", "Rhino.Input.Custom",
        "Rhino.Commands", "Rhino.FileIO", "Rhino.Runtime", "System", "System.Drawing")}
    R = mods["Rhino"]
    R.RhinoApp, R.RhinoDoc = app, types.SimpleNamespace(ActiveDoc=doc)
    for sub in ("Geometry", "DocObjects", "Input", "Commands", "FileIO", "Runtime"):
        setattr(R, sub, mods["Rhino." + sub])
    mods["Rhino.Input"].Custom = mods["Rhino.Input.Custom"]
    G = mods["Rhino.Geometry"]
    G.Mesh, G.Point3d, G.Curve, G.Polyline, G.PolylineCurve, G.TextDot = (
        Mesh, Point3d, Curve, Polyline, PolylineCurve, TextDot)
    G.MeshType, G.Brep, G.SubD, G.Point = MeshType, Brep, SubD, Point
    D = mods["Rhino.DocObjects"]
    D.ObjectEnumeratorSettings, D.Layer = ObjectEnumeratorSettings, Layer
    D.ObjectType = ObjectType
    mods["Rhino.Input"].GetResult = GetResult
    C = mods["Rhino.Input.Custom"]
    C.GetObject = GetObject
    C.GetNumber = C.GetInteger = C.GetString = _Get
    C.OptionDouble = C.OptionInteger = C.OptionToggle = _Option
    mods["Rhino.Commands"].Result = CommandResult
    mods["Rhino.FileIO"].SerializationOptions = lambda: types.SimpleNamespace(RhinoVersion=8)
    mods["Rhino.Runtime"].CommonObject = types.SimpleNamespace(FromJSON=from_json)
    S = mods["System"]
    S.Guid, S.Int32, S.Array, S.Drawing = Guid, int, _ArrayType(), mods["System.Drawing"]
    mods["System.Drawing"].Color = Color
    sys.modules.update(mods)
    return USER
