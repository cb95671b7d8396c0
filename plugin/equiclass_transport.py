"""Talk to a running ``equiclass serve`` from Rhino: the request, the response, the errors.

Standard library only and Python 3.9 syntax, so that Rhino 8's CPython 3.9 imports it without any
package installed.  No RhinoCommon here either: geometry crosses this module as the JSON strings
RhinoCommon's ``CommonObject.ToJSON`` writes and ``CommonObject.FromJSON`` reads (rhino3dm's
``json.dumps(obj.Encode())`` is the same format), which is exactly what Hops sends and receives.  The
Rhino command (``equiclass_discretize.py``) turns those strings into geometry and bakes it; this module
also computes everything about the bake that needs no RhinoCommon (layer names, colours, user strings,
labels, the summary printed on the command line), so that all of it is tested outside Rhino.

The request is the one compute_rhino3d's ``ComputeFetch("equiclass/discretize", [mesh, options])``
sends: ``POST <server>/equiclass/discretize`` with the encoded mesh and the options.  Unlike a Hops
solve, its answer carries the whole result (mirrored counts, statistics), and it is not cut short by
Hops' 100 s budget.
"""
import colorsys
import json
import math
import socket
import threading
import time
import urllib.error
import urllib.parse
import urllib.request

#: The package version (pyproject.toml's; plugin/build_yak.py checks).  The command checks it: Rhino 8
#: keeps one CPython process, so a module imported by an older version may still be loaded.
VERSION = "0.1.0"
DEFAULT_URL = "http://127.0.0.1:8750"
COMPONENT = "discretize"
#: Seconds to wait for a solve.  The server stops a run at its own time limit and answers with the
#: best result so far, so this only has to outlast that limit.
DEFAULT_TIMEOUT = 660.0
START_HINT = ("Start it in a terminal with:  equiclass serve   "
              "(installing it: docs/grasshopper.md, step 1)")

#: The route compute_rhino3d's ``ComputeFetch("equiclass/discretize", [mesh, options])`` posts to.
FETCH_PATH = "/equiclass/discretize"
#: Options the command may send (the server's option names; it checks the values).
OPTIONS = ("tolerance", "tolerance_abs", "classes", "max_classes", "oriented", "polygons", "flips",
           "fixed", "max_deviation", "max_deviation_abs", "time_limit")


class TransportError(Exception):
    """The server could not be asked, or its answer could not be read."""


class ServerNotRunning(TransportError):
    """Nothing answers at the server's address."""

    def __init__(self, url, reason=""):
        self.url = url
        msg = "The equiclass server is not running at {0}.".format(url)
        if reason:
            msg += " ({0})".format(reason)
        super().__init__(msg + "\n" + START_HINT)


class ServerError(TransportError):
    """The server answered with errors (a bad mesh, a bad option, ...)."""

    def __init__(self, errors, status=None, warnings=None):
        self.errors = list(errors) or ["the server reported a failure without a message"]
        self.status = status
        self.warnings = list(warnings or [])
        head = "The equiclass server refused the request"
        if status is not None:
            head += " (HTTP {0})".format(status)
        super().__init__(head + ": " + "; ".join(self.errors))


class ProtocolError(TransportError):
    """The answer is not what an equiclass server sends."""


class BadAddress(TransportError, ValueError):
    """A server address that is not one (a typo in ``EQUICLASS_URL`` or in the Server option)."""


# ----------------------------------------------------------------------------------------------
# addresses and HTTP

def server_root(url=DEFAULT_URL):
    """``"127.0.0.1:8750"``, ``"http://127.0.0.1:8750/discretize"`` -> ``"http://127.0.0.1:8750"``.

    Hops always solves at the root of the server over plain http, so the command does too.  Raises
    BadAddress (a TransportError and a ValueError) for what is not a server address."""
    u = (url or DEFAULT_URL).strip()
    if "://" not in u:
        if ":/" in u:  # a mistyped scheme ("http:/host", "htp:/host")
            raise BadAddress("not a server address: {0!r} (expected e.g. {1})".format(url, DEFAULT_URL))
        u = "http://" + u
    try:
        p = urllib.parse.urlsplit(u)
        _port = p.port  # a port that is not a number raises here
        host = p.hostname
    except ValueError:
        p, host = None, None
    if (p is None or p.scheme not in ("http", "https") or not host or p.netloc.endswith(":")
            or any(c.isspace() for c in u)):
        raise BadAddress("not a server address: {0!r} (expected e.g. {1})".format(url, DEFAULT_URL))
    return "{0}://{1}".format(p.scheme, p.netloc)


#: Where the command's server address comes from, strongest first.
URL_ENV = "EQUICLASS_URL"


def resolve_server_url(option=None, environ=None):
    """``(server root, where it came from)``: the command's Server option (remembered in the
    document) if set, else the environment variable ``EQUICLASS_URL``, else DEFAULT_URL.

    A malformed address raises BadAddress naming where it came from, so that the user knows what to
    fix (on macOS, Rhino started from the Dock does not see variables set in a shell profile, which
    is why the option exists)."""
    env = environ if environ is not None else {}
    for value, origin in ((option, "the Server option"),
                          (env.get(URL_ENV), "the environment variable " + URL_ENV)):
        if value is not None and str(value).strip():
            try:
                return server_root(str(value)), origin
            except BadAddress as e:
                raise BadAddress("{0} ({1}); change it with the Server option of "
                                 "EquiclassDiscretize".format(e, origin)) from None
    return server_root(DEFAULT_URL), "the default"


# Requests go straight to the server: a system proxy (common on office machines) must never see, or
# swallow, a request meant for this computer.
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def _http(method, url, body=None, timeout=30.0):
    """(status, parsed JSON body).  Connection failures -> ServerNotRunning; time-outs ->
    TransportError; a non-JSON answer -> ProtocolError.  Error statuses are returned, not raised."""
    data = None
    headers = {"Accept": "application/json"}
    if body is not None:
        data = json.dumps(body, separators=(",", ":")).encode("utf-8")
        headers["Content-Type"] = "application/json; charset=utf-8"
    req = urllib.request.Request(url, data=data, headers=headers, method=method)
    root = server_root(url)
    try:
        resp = _OPENER.open(req, timeout=timeout)
        status, raw = resp.status, resp.read()
        resp.close()
    except urllib.error.HTTPError as e:
        status, raw = e.code, e.read()
        e.close()
    except urllib.error.URLError as e:
        reason = e.reason
        if isinstance(reason, (socket.timeout, TimeoutError)):
            raise TransportError(_timeout_message(root, timeout)) from None
        if isinstance(reason, (ConnectionRefusedError, ConnectionResetError, socket.gaierror, OSError)):
            raise ServerNotRunning(root, _reason_text(reason)) from None
        raise ServerNotRunning(root, str(reason)) from None
    except (socket.timeout, TimeoutError):
        raise TransportError(_timeout_message(root, timeout)) from None
    except (ConnectionError, OSError) as e:
        raise ServerNotRunning(root, _reason_text(e)) from None
    try:
        parsed = json.loads(raw.decode("utf-8-sig")) if raw else None
    except ValueError:
        snippet = raw[:200].decode("utf-8", "replace").strip()
        raise ProtocolError("{0} answered {1} {2} with something that is not JSON ({3!r}); is this "
                            "an equiclass server?".format(root, method, url, snippet)) from None
    return status, parsed


def _reason_text(e):
    if isinstance(e, ConnectionRefusedError):
        return "connection refused"
    return str(e) or type(e).__name__


def _timeout_message(root, timeout):
    return ("The equiclass server at {0} did not answer within {1:g} s. A large mesh can take longer: "
            "try a larger tolerance, fewer faces, or a longer time-out.".format(root, timeout))


# ----------------------------------------------------------------------------------------------
# the request

def mesh_dict(mesh_json):
    """The encoded mesh (``{"version", "archive3dm", "opennurbs", "data"}``) from RhinoCommon's
    ``ToJSON`` string (or rhino3dm's ``Encode()`` dict).  Refuses what is plainly not one."""
    if isinstance(mesh_json, dict):
        obj = mesh_json
    elif isinstance(mesh_json, str):
        try:
            obj = json.loads(mesh_json)
        except ValueError:
            raise ValueError("the mesh is not a ToJSON string (not JSON)") from None
    else:
        raise TypeError("the mesh must be the string of CommonObject.ToJSON, got {0}".format(
            type(mesh_json).__name__))
    if not isinstance(obj, dict) or "data" not in {str(k).lower() for k in obj}:
        raise ValueError("the mesh is not a ToJSON string (no 'data' field)")
    return obj


def build_request(mesh_json, options=None):
    """The body of ``POST /equiclass/discretize``: ``[mesh, options]``, what compute_rhino3d's
    ``ComputeFetch("equiclass/discretize", [mesh, options])`` sends.

    mesh_json : RhinoCommon ``mesh.ToJSON(SerializationOptions())`` (str)
    options   : {"tolerance": % of the diagonal, "tolerance_abs": model units, "classes": int,
                 "max_classes": int, "oriented": bool, "polygons": bool, "flips": bool,
                 "fixed": [(x, y, z) or vertex index, ...],
                 "max_deviation": %, "max_deviation_abs": model units, "time_limit": s}; None values
                are left out (the server's defaults apply).  The server checks the values.
    """
    options = dict(options or {})
    unknown = sorted(k for k in options if k not in OPTIONS)
    if unknown:
        raise ValueError("unknown option(s) {0}; known: {1}".format(
            ", ".join(unknown), ", ".join(OPTIONS)))
    opts = {}
    for k, v in options.items():
        if v is None:
            continue
        if k == "fixed":
            v = [p if isinstance(p, int) else [float(c) for c in p] for p in v]
        opts[k] = v
    return [mesh_dict(mesh_json), opts]


# ----------------------------------------------------------------------------------------------
# the response

class SolveResult:
    """The result of one solve.

    mesh           : ToJSON string of the optimized mesh (the faces sent, vertices moved)
    labels         : [int] class of each face
    classes        : [dict] per class: id, count, mirrored, edge_lengths, outline (DESIGN.md)
    counts         : [int] panels per class
    outlines       : [ToJSON string] per class a closed 4-point polyline (the first three points are
                     the canonical triangle's corners), laid flat in a grid beside the model
    outline_points : [[(x, y, z) * 4]] the same polylines as points
    panels         : ToJSON string of the placed canonical triangles (one mesh coloured by class)
    max_gap        : float (model units) or None
    stats          : dict, the result statistics (DESIGN.md)
    report         : str, the server's summary
    warnings       : [str]
    cached         : bool, answered from the server's cache
    layers         : {"labels": {"color": (r, g, b, a), "objects": [...]}, "nesting": {...}} the
                     .3dm writer's extra layers when asked for (see ``_layers``), and "warnings"
    """

    def __init__(self, body):
        try:
            self.mesh = _geometry_text(body["mesh"])
            self.labels = [int(x) for x in body["labels"]]
            self.classes = [dict(c) for c in body["classes"]]
            self.counts = [int(x) for x in body["counts"]]
            self.outlines = [_geometry_text(c) for c in body["outlines"]]
            self.outline_points = [[tuple(float(c) for c in p) for p in poly]
                                   for poly in body["outline_points"]]
            self.panels = _geometry_text(body["panels"]) if body.get("panels") else None
        except (KeyError, TypeError, ValueError) as e:
            raise ProtocolError("the answer is not an equiclass result ({0}: {1})".format(
                type(e).__name__, e)) from None
        gap = body.get("max_gap")
        self.max_gap = None if gap is None else float(gap)
        self.stats = dict(body.get("stats") or {})
        self.report = str(body.get("report") or "")
        self.warnings = [str(w) for w in body.get("warnings") or []]
        self.cached = bool(body.get("cached", False))
        self.layers = _layers(body.get("layers"))
        k = len(self.counts)
        if len(self.classes) != k or len(self.outlines) != k or len(self.outline_points) != k:
            raise ProtocolError("the answer has {0} counts, {1} classes and {2} outlines".format(
                k, len(self.classes), len(self.outlines)))
        if sum(self.counts) != len(self.labels):
            raise ProtocolError("the class counts add up to {0}, but there are {1} face labels".format(
                sum(self.counts), len(self.labels)))
        if any(lab < 0 or lab >= k for lab in self.labels):
            raise ProtocolError("a face label is not the index of a class")
        if any(len(p) < 3 for p in self.outline_points):
            raise ProtocolError("an outline has fewer than three corners")

    @property
    def n_classes(self):
        return len(self.counts)

    @property
    def n_faces(self):
        return len(self.labels)

    def mirrored(self, i):
        return int(self.classes[i].get("mirrored", 0))


def _layers(data):
    """The ``layers`` of an answer, checked: per layer its colour and objects, each
    ``{"kind": "dot", "text", "point": (x, y, z)}`` or ``{"kind": "polyline", "points": [(x, y, z)]}``
    with ``name``, ``user`` and ``geometry_user`` (dicts of str); plus ``warnings``."""
    if data is None:
        return {"warnings": []}
    if not isinstance(data, dict):
        raise ProtocolError("the answer's layers are not a JSON object")
    out = {"warnings": [str(w) for w in data.get("warnings") or []]}
    for name in EXTRA_LAYERS:
        if name not in data:
            continue
        layer = data[name]
        try:
            color = layer.get("color")
            color = tuple(int(c) for c in color) if color else None
            objects = []
            for obj in layer["objects"]:
                kind = obj["kind"]
                o = {"kind": kind, "name": str(obj.get("name") or ""),
                     "user": {str(k): str(v) for k, v in (obj.get("user") or {}).items()},
                     "geometry_user": {str(k): str(v) for k, v in (obj.get("geometry_user") or {}).items()}}
                if kind == "dot":
                    o["text"] = str(obj["text"])
                    o["point"] = tuple(float(c) for c in obj["point"])
                    if len(o["point"]) != 3:
                        raise ValueError("a dot's point has {0} coordinates".format(len(o["point"])))
                elif kind == "polyline":
                    o["points"] = [tuple(float(c) for c in p) for p in obj["points"]]
                    if len(o["points"]) < 2 or any(len(p) != 3 for p in o["points"]):
                        raise ValueError("a polyline needs two or more 3D points")
                else:
                    raise ValueError("unknown object kind {0!r}".format(kind))
                objects.append(o)
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise ProtocolError("the {0} layer of the answer cannot be read ({1}: {2})".format(
                name, type(e).__name__, e)) from None
        out[name] = {"color": color, "objects": objects}
    return out


def _geometry_text(g):
    """An encoded geometry as the string RhinoCommon's ``CommonObject.FromJSON`` reads."""
    if isinstance(g, str):
        json.loads(g)  # must be JSON
        return g
    if isinstance(g, dict) and "data" in {str(k).lower() for k in g}:
        return json.dumps(g, separators=(",", ":"))
    raise ValueError("not an encoded geometry: {0!r}".format(str(g)[:60]))


def parse_response(status, body):
    """SolveResult of a ``POST /equiclass/discretize`` answer; ServerError with the server's own
    message for an error answer."""
    if status != 200 or (isinstance(body, dict) and ("error" in body or body.get("errors"))):
        raise ServerError(_error_messages(body), status=status)
    if not isinstance(body, dict):
        raise ProtocolError("the answer is not a JSON object (HTTP {0})".format(status))
    return SolveResult(body)


def _error_messages(body):
    if isinstance(body, dict):
        err = body.get("error")
        if isinstance(err, dict) and err.get("message"):
            msgs = [str(err["message"])]
            return msgs
        if isinstance(err, str):
            return [err]
        if body.get("errors"):
            return [str(e) for e in body["errors"]]
    return []


def check_server(url=DEFAULT_URL, timeout=5.0):
    """``GET /version`` of the server: its answer, or ServerNotRunning / ProtocolError."""
    status, body = _http("GET", server_root(url) + "/version", timeout=timeout)
    if status != 200 or not isinstance(body, dict) or body.get("name") != "equiclass":
        raise ProtocolError("{0} answers, but it is not an equiclass server (GET /version gave HTTP "
                            "{1})".format(server_root(url), status))
    if COMPONENT not in (body.get("components") or []):
        raise ProtocolError("the equiclass server at {0} has no {1!r} component".format(
            server_root(url), COMPONENT))
    return body


#: The .3dm writer's layers the command asks the server for, besides panels, classes and outlines.
EXTRA_LAYERS = ("labels", "nesting")


def fetch_url(url, units=None, layers=()):
    """``<server>/equiclass/discretize`` with the query asking for ``layers`` (of EXTRA_LAYERS) sized
    in the document's ``units`` (``RhinoDoc.ModelUnitSystem.ToString()``)."""
    unknown = [n for n in layers if n not in EXTRA_LAYERS]
    if unknown:
        raise ValueError("unknown layers {0}; known: {1}".format(", ".join(unknown),
                                                                 ", ".join(EXTRA_LAYERS)))
    query = []
    if layers:
        query.append(("layers", ",".join(layers)))
    if units:
        query.append(("units", str(units)))
    tail = ("?" + urllib.parse.urlencode(query)) if query else ""
    return server_root(url) + FETCH_PATH + tail


def solve(mesh_json, options=None, url=DEFAULT_URL, timeout=DEFAULT_TIMEOUT, units=None, layers=()):
    """Discretize one mesh on the running server; returns a SolveResult.

    units, layers : also ask for the .3dm writer's ``labels`` / ``nesting`` layers (EXTRA_LAYERS),
                    the sheets sized in the document's units; they come back in ``result.layers``.

    Raises ServerNotRunning (nothing at ``url``), ServerError (the server refused: its message),
    ProtocolError (an answer that is not equiclass's), BadAddress or TransportError (a time-out)."""
    body = build_request(mesh_json, options)
    target = fetch_url(url, units, tuple(layers))
    limit = body[1].get("time_limit")
    if limit is not None:  # the server answers at its time limit: wait a little longer than that
        timeout = max(float(timeout), float(limit) + 60.0)
    status, answer = _http("POST", target, body, timeout=timeout)
    return parse_response(status, answer)


class PendingSolve:
    """A solve running on a background thread, so that Rhino keeps redrawing (and can stop waiting)
    while the server works.  Poll ``wait(seconds)``; then ``result()`` returns the SolveResult or raises
    what ``solve`` raised."""

    def __init__(self, mesh_json, options=None, url=DEFAULT_URL, timeout=DEFAULT_TIMEOUT, units=None,
                 layers=()):
        build_request(mesh_json, options)  # refuse a bad request here, not on the thread
        fetch_url(url, units, tuple(layers))
        self.started = time.time()
        self._done = threading.Event()
        self._result = None
        self._error = None
        self._thread = threading.Thread(target=self._run,
                                        args=(mesh_json, options, url, timeout, units, tuple(layers)),
                                        name="equiclass-solve", daemon=True)
        self._thread.start()

    def _run(self, mesh_json, options, url, timeout, units, layers):
        try:
            self._result = solve(mesh_json, options, url, timeout, units, layers)
        except BaseException as e:  # handed to result()
            self._error = e
        finally:
            self._done.set()

    @property
    def done(self):
        return self._done.is_set()

    @property
    def elapsed(self):
        return time.time() - self.started

    def wait(self, seconds):
        """True when the solve has finished (within ``seconds``)."""
        return self._done.wait(seconds)

    def result(self):
        if not self._done.is_set():
            raise RuntimeError("the solve is still running; wait() first")
        if self._error is not None:
            raise self._error
        return self._result


def solve_in_background(mesh_json, options=None, url=DEFAULT_URL, timeout=DEFAULT_TIMEOUT, units=None,
                        layers=()):
    """Start ``solve`` on a background thread; returns a PendingSolve."""
    return PendingSolve(mesh_json, options, url, timeout, units, layers)


# ----------------------------------------------------------------------------------------------
# what the command bakes (everything that needs no RhinoCommon)

def class_name(i):
    """``C00``, ``C07``, ... ``C123``: the name of class ``i`` (its layer, its outline), as in the
    .3dm files equiclass writes."""
    return "C{0:02d}".format(int(i))


def class_colors(k):
    """``k`` distinct (r, g, b, 255) colours, the same as the server paints its Panels mesh with:
    hues step by the golden angle, saturation and value cycle through three levels."""
    out, seen, i = [], set(), 0
    phi = 0.6180339887498949
    while len(out) < int(k):
        h = (0.02 + i * phi) % 1.0
        s = (0.75, 0.55, 0.95)[(i // 7) % 3]
        v = (0.95, 0.75, 0.6)[(i // 21) % 3]
        r, g, b = colorsys.hsv_to_rgb(h, s, v)
        c = (int(round(r * 255)), int(round(g * 255)), int(round(b * 255)), 255)
        i += 1
        if c not in seen:
            seen.add(c)
            out.append(c)
    return out


def points_on_mesh(points, distances, diagonal, absolute_tolerance=0.0):
    """The support points that belong to a mesh: those within 1 % of its bounding-box diagonal (or ten
    document tolerances, whichever is larger) of its surface.  The server snaps each point it is sent
    to the nearest vertex, so a point meant for another mesh must not be sent.

    points    : [(x, y, z)]
    distances : [float] distance of each point to the mesh (``mesh.ClosestPoint``)
    """
    limit = max(0.01 * float(diagonal), 10.0 * float(absolute_tolerance or 0.0))
    return [tuple(p) for p, d in zip(points, distances) if d <= limit]


#: The user string, on the attributes of every object the command bakes, holding the Id of the mesh
#: object it came from: a re-run deletes exactly the objects of the meshes it processes.
SOURCE_KEY = "equiclass.source"
#: The sub-layers a result is baked on, under its parent layer.
RESULT_SUBLAYERS = ("panels", "classes", "outlines", "labels", "nesting")
#: User strings that mark an object as a result even without SOURCE_KEY (an earlier version of the
#: command, or a .3dm file ``equiclass discretize`` wrote).
_RESULT_KEYS = ("class", "label", "sheet")


def clean_layer_name(object_name):
    """An object's name made a valid Rhino layer name, as the .3dm writer does: no control
    characters, ``::`` -> ``_``, no bracket at either end; "" when nothing is left."""
    name = "".join(c for c in (object_name or "") if ord(c) >= 32).replace("::", "_").strip()
    return name.strip("([{}])").strip()


def layer_key(path):
    """Rhino compares layer names without regard to case: the key to compare full paths by."""
    return str(path).lower()


def owner_of(user_strings):
    """Who baked an object, from its user strings (attributes and geometry together): the Id of the
    source mesh (lower case) for an object this command baked, "" for a result of unknown origin
    (earlier versions of the command, .3dm files written by equiclass), None for anything else."""
    keys = [str(k) for k in user_strings]
    if SOURCE_KEY in keys:
        return str(user_strings[SOURCE_KEY]).strip().lower()
    if any(k.startswith("equiclass.") or k in _RESULT_KEYS for k in keys):
        return ""
    return None


def owners_by_base(objects):
    """``{parent layer key: set of owners}`` of the results in a document.

    objects : [(layer full path, owner)]; entries whose owner is None are skipped."""
    out = {}
    for path, owner in objects:
        if owner is None:
            continue
        out.setdefault(layer_key(str(path).split("::", 1)[0]), set()).add(owner)
    return out


def choose_bases(sources, owners, reuse_own=True, preferred=None):
    """The parent layer of each processed mesh.

    sources : [(source object Id, object name or None)] in selection order
    owners  : ``owners_by_base`` of the document

    A named mesh gets its name (``clean_layer_name``), an unnamed one ``mesh01``, ``mesh02``...; when
    that layer holds results of another mesh (or of unknown origin) it gets the next of ``name_2``,
    ``name_3``... (``mesh02``, ``mesh03``...) that holds none, so that a run never replaces the
    results of a mesh it did not process.  The results of the mesh itself do not count: a re-run
    lands where the last one did (unless the name changed).  Unique within the run, ignoring case.

    reuse_own : False when the run keeps the mesh's earlier results (Keep): its own results count
                as taken too, so the new ones go beside them (``name_2``...)
    preferred : {source Id: parent layer} of the mesh's previous run: a run that replaces it lands
                there while that layer holds no other mesh's results"""
    used, out = set(), []
    preferred = {str(k).strip().lower(): v for k, v in (preferred or {}).items()}
    for sid, name in sources:
        me = {str(sid).strip().lower()}
        allowed = me if reuse_own else set()
        base = clean_layer_name(name)
        last = preferred.get(str(sid).strip().lower())
        if (reuse_own and last and _named_after(last, base) and layer_key(last) not in used
                and owners.get(layer_key(last), set()) <= me):
            used.add(layer_key(last))
            out.append(last)
            continue
        k = 1
        while True:
            if base:
                cand = base if k == 1 else "{0}_{1}".format(base, k)
            else:
                cand = "mesh{0:02d}".format(k)
            key = layer_key(cand)
            if key not in used and owners.get(key, set()) <= allowed:
                break
            k += 1
        used.add(key)
        out.append(cand)
    return out


def _named_after(layer, base):
    """Whether ``layer`` is one of the parent layers ``choose_bases`` gives a mesh named ``base``
    (``base``, ``base_2``...; ``mesh01``... for an unnamed one): a renamed mesh's previous layer is not."""
    key, stem = layer_key(layer), layer_key(base)
    if "::" in key:
        return False
    if not stem:
        return key.startswith("mesh") and key[4:].isdigit()
    return key == stem or (key.startswith(stem + "_") and key[len(stem) + 1:].isdigit())


def run_record(base, ids):
    """What the command remembers of a run for one mesh (a document string): the parent layer and
    the Ids of the objects it baked.  A later Replace deletes exactly those objects, so copies a
    designer made of them (which carry the same user strings) survive."""
    return json.dumps({"base": str(base), "ids": [str(i).lower() for i in ids]},
                      separators=(",", ":"))


def read_run_record(text):
    """``(base, set of lower-case Ids)`` of a ``run_record``, or None for nothing or something
    unreadable (then every object tagged with the mesh's Id counts as the previous run's, as
    before records were kept)."""
    if not text:
        return None
    try:
        data = json.loads(text)
        base = str(data["base"])
        ids = {str(i).lower() for i in data["ids"]}
    except (ValueError, KeyError, TypeError):
        return None
    return base, ids


def previous_run(tagged, record):
    """The objects a Replace deletes, of ``tagged`` (the str Ids of the objects carrying the mesh's
    source Id): those of the recorded previous run, or all of them without a record."""
    if record is None:
        return list(tagged)
    _, ids = record
    return [t for t in tagged if str(t).lower() in ids]


#: Above this many faces in a mesh, the Labels option (a text dot per face) defaults to off: tens of
#: thousands of dots clutter the view and take long to add and to draw.
LABEL_DOTS_LIMIT = 5000


def labels_setting_key(n_faces):
    """The document setting remembering the Labels answer, and its default: one for meshes up to
    LABEL_DOTS_LIMIT faces (default on), one for larger meshes (default off)."""
    if int(n_faces) > LABEL_DOTS_LIMIT:
        return "labels_large", False
    return "labels", True


def meshing_summary(style, params):
    """The line saying how a Brep, extrusion or SubD was meshed: ``style`` the document's render mesh
    style (``RhinoDoc.MeshingParameterStyle``), ``params`` the MeshingParameters' numbers by name
    (RefineAngle in radians, lengths in model units; 0 means "not used")."""
    def g(x):
        return "{0:.4g}".format(float(x))
    parts = []
    for key, label in (("RelativeTolerance", "density"), ("RefineAngle", "max angle"),
                       ("Tolerance", "max distance, edge to surface"),
                       ("MaximumEdgeLength", "max edge length"), ("MinimumEdgeLength", "min edge length"),
                       ("GridAspectRatio", "max aspect ratio")):
        if key not in params or params[key] is None:
            continue
        value = float(params[key])
        if key == "RefineAngle":
            parts.append("{0} {1} deg".format(label, g(math.degrees(value))) if value else label + " off")
        elif key == "RelativeTolerance":
            parts.append("{0} {1}".format(label, g(value)))
        else:
            parts.append("{0} {1}".format(label, g(value) if value else "off"))
    return "render mesh settings '{0}': {1}".format(str(style), ", ".join(parts) or "defaults")


def stale_layers(layers, old_bases, new_paths=()):
    """The layers left over once a mesh's earlier results are deleted, deepest first.

    layers    : {full path: number of objects still on it} of the document
    old_bases : parent layers that held the mesh's earlier results
    new_paths : the layers the new results go on (never stale)

    Stale: a result sub-layer (RESULT_SUBLAYERS, ``classes::Cnn``) of an old base that is empty
    with all its sub-layers and is not one of ``new_paths``: the class layers of classes the new
    result no longer has, and all the result layers of a base the mesh moved away from (renamed).
    The parent layers themselves, and any layer holding objects, stay."""
    keep = {layer_key(p) for p in new_paths}
    count = {layer_key(p): int(n) for p, n in layers.items()}
    original = {layer_key(p): p for p in layers}
    bases = {layer_key(b) for b in old_bases}
    stale = set()
    for key in count:
        for base in bases:
            if not key.startswith(base + "::"):
                continue
            rel = key[len(base) + 2:].split("::")
            ours = (len(rel) == 1 and rel[0] in RESULT_SUBLAYERS) or (len(rel) == 2 and rel[0] == "classes")
            if not ours:
                continue
            subtree = [k for k in count if k == key or k.startswith(key + "::")]
            if all(count[k] == 0 for k in subtree) and not any(k in keep for k in subtree):
                stale.add(original[key])
    return sorted(stale, key=lambda p: (-p.count("::"), layer_key(p)))


def layer_paths(base, n_classes):
    """Full layer paths, as the .3dm writer lays them out: panels, one sub-layer per class, outlines,
    labels, nesting."""
    return {"parent": base,
            "panels": base + "::panels",
            "classes": base + "::classes",
            "class": [base + "::classes::" + class_name(i) for i in range(n_classes)],
            "outlines": base + "::outlines",
            "labels": base + "::labels",
            "nesting": base + "::nesting"}


def faces_to_drop(labels, cls):
    """The faces not in class ``cls``, ascending: what to delete from a copy of the mesh so that it
    holds that class's faces (one ``MeshFaceList.DeleteFaces`` call instead of one per face)."""
    c = int(cls)
    return [f for f, lab in enumerate(labels) if lab != c]  # labels: ints (SolveResult.labels)


def failure_lines(base, failed):
    """What the command prints when RhinoCommon refused objects (``Guid.Empty`` from ``AddMesh``,
    ``AddCurve``, ``AddTextDot``): ``failed`` says what each one was."""
    if not failed:
        return []
    shown = ", ".join(str(f) for f in failed[:8]) + (", ..." if len(failed) > 8 else "")
    return ["equiclass: {0}: Rhino refused {1} of the result's objects ({2}); the result on the "
            "layers {0}::... is incomplete".format(base, len(failed), shown)]


def faces_by_class(labels, n_classes):
    """[[face index, ...] per class] in face order."""
    out = [[] for _ in range(int(n_classes))]
    for f, lab in enumerate(labels):
        out[int(lab)].append(f)
    return out


def edge_lengths(points):
    """|p1-p0|, |p2-p1|, |p0-p2| of a triangle's three corners (the first three points of an
    outline)."""
    p = [tuple(float(c) for c in q) for q in list(points)[:3]]
    if len(p) != 3:
        raise ValueError("an outline needs three corners")
    return [math.sqrt(sum((p[(k + 1) % 3][j] - p[k][j]) ** 2 for j in range(len(p[k]))))
            for k in range(3)]


def outline_label(i, count):
    """The text beside an outline: ``C07 x124``."""
    return "{0} x{1}".format(class_name(i), int(count))


def _g12(x):
    return float("{0:.12g}".format(float(x)))


def triangle_area(points):
    """Area of the triangle of an outline's first three corners."""
    return polygon_area(list(points)[:3])


def outline_corners(points):
    """The corners of an outline: its points as (x, y, z), without the closing point that repeats
    the first (an outline of a triangle has 4 points, of a quad 5)."""
    p = [tuple(float(c) for c in q) + (0.0,) * (3 - len(q)) for q in points]
    if len(p) > 3 and p[0] == p[-1]:
        p = p[:-1]
    return p


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _newell(p):
    """Twice the area vector of the polygon ``p`` (Newell's method): its normal times twice its area,
    for any simple planar polygon, convex or not."""
    n = [0.0, 0.0, 0.0]
    for k in range(len(p)):
        a, b = p[k], p[(k + 1) % len(p)]
        n[0] += (a[1] - b[1]) * (a[2] + b[2])
        n[1] += (a[2] - b[2]) * (a[0] + b[0])
        n[2] += (a[0] - b[0]) * (a[1] + b[1])
    return n


def polygon_area(points):
    """Area of the polygon through ``points`` (an outline, closed or not) in its plane."""
    p = outline_corners(points)
    if len(p) < 3:
        return 0.0
    return 0.5 * math.sqrt(sum(c * c for c in _newell(p)))


def polygon_centroid(points):
    """The area centroid of the polygon through ``points`` in its plane (the corners' mean for a
    degenerate polygon): the triangles of a fan from the first corner, weighted by their areas
    signed along the polygon's normal, so a concave polygon's centroid is right too."""
    p = outline_corners(points)
    mean = tuple(sum(q[j] for q in p) / float(len(p)) for j in range(3))
    n = _newell(p)
    if len(p) < 3 or sum(c * c for c in n) == 0.0:
        return mean
    total, acc = 0.0, [0.0, 0.0, 0.0]
    for k in range(1, len(p) - 1):
        a, b, c = p[0], p[k], p[k + 1]
        w = sum(x * y for x, y in zip(_cross([b[j] - a[j] for j in range(3)],
                                              [c[j] - a[j] for j in range(3)]), n))
        total += w
        for j in range(3):
            acc[j] += w * (a[j] + b[j] + c[j]) / 3.0
    if total == 0.0:
        return mean
    return tuple(x / total for x in acc)


# The user strings below are those of the .3dm files ``equiclass discretize model.3dm`` writes, so a
# result baked in Rhino and a converted file read the same way.

def mesh_user_strings(result, options=None):
    """On the baked panels mesh: ``equiclass.labels`` (JSON, one class id per face, in face order),
    ``equiclass.classes`` (JSON of the classes), ``equiclass.stats`` (JSON of the statistics),
    ``equiclass.warnings`` (JSON list) and, from the command, ``equiclass.options`` (what was sent)."""
    out = {"equiclass.labels": json.dumps(result.labels),
           "equiclass.classes": json.dumps(result.classes),
           "equiclass.stats": json.dumps(result.stats),
           "equiclass.warnings": json.dumps(result.warnings)}
    if options:
        out["equiclass.options"] = json.dumps({k: v for k, v in options.items() if v is not None})
    return out


def class_mesh_user_strings(i, result, faces):
    """On the mesh of class ``i``'s faces (layer ``...::classes::Cnn``)."""
    return {"equiclass.class": str(int(i)), "equiclass.count": str(len(faces)),
            "equiclass.mirrored": str(result.mirrored(i)),
            "equiclass.faces": json.dumps([int(f) for f in faces])}


def outline_user_strings(i, result):
    """On the outline of class ``i``: its name, quantity, mirrored count, edge lengths and area (of
    the whole polygon), and for polygon panels its number of ``sides``, as the .3dm writer writes
    them (``equiclass.io.model3dm``)."""
    c = result.classes[i]
    pts = result.outline_points[i]
    lengths = c.get("edge_lengths") or edge_lengths(pts)
    out = {"class": class_name(i), "quantity": str(int(result.counts[i])),
           "mirrored": str(result.mirrored(i)),
           "edge_lengths": json.dumps([_g12(x) for x in lengths]),
           "area": repr(_g12(polygon_area(pts)))}
    if c.get("sides") is not None:  # a polygon result (Polygons=Yes): every class has its sides
        out["sides"] = str(int(c["sides"]))
    if c.get("custom"):
        out["custom"] = "true"
    return out


def label_point(result, i):
    """Where the label of outline ``i`` goes: the centroid of its polygon (triangle, quad, ...)."""
    return polygon_centroid(result.outline_points[i])


UNIT_ABBREVIATIONS = {"millimeters": "mm", "centimeters": "cm", "meters": "m", "kilometers": "km",
                      "inches": "in", "feet": "ft", "microns": "um", "yards": "yd", "miles": "mi",
                      "none": ""}


def unit_abbreviation(units):
    """``"Millimeters"`` (``RhinoDoc.ModelUnitSystem.ToString()``) -> ``"mm"``; others unchanged."""
    u = (units or "").strip()
    return UNIT_ABBREVIATIONS.get(u.lower(), u)


def geometry_options(polygons, flips):
    """The options the Polygons and Flips toggles send, and what the command says about them
    (None, or a line).  Flips applies to triangle meshes only (the server refuses it with
    polygons): with Polygons=Yes it is not sent, and the line says so."""
    options = {}
    if polygons:  # keep quads as planar quad panels (docs/polygons.md)
        options["polygons"] = True
    if flips and not polygons:  # interior edges may flip where that pays (docs/flips.md)
        options["flips"] = True
    line = None
    if flips and polygons:
        line = ("equiclass: Flips applies to triangle meshes; with Polygons=Yes the panels are the "
                "mesh's own polygons and no edge is flipped")
    return options, line


def flips_line(stats):
    """The line about edge flips for a run that asked for them (None otherwise): how many edges
    were flipped, with the classes the run without flips had; the baked meshes hold the new
    faces."""
    flips = stats.get("flips")
    if flips is None:
        return None
    if not flips:
        return "  edge flips: none paid (the faces are the mesh's own)"
    before = stats.get("classes_without_flips")
    return "  edge flips: {0} edges flipped{1}; the panels and class meshes hold the new faces".format(
        int(flips), "" if before is None else " ({0} classes without flips)".format(int(before)))


def summary_lines(name, result, units="", seconds=None):
    """What the command prints for one mesh: faces, classes, gap against tolerance, deviation,
    time, the quantity of every class (most used first) and the warnings.  ``units``: the document's
    unit system name or abbreviation."""
    units = unit_abbreviation(units)
    u = (" " + units) if units else ""
    st = result.stats

    def length(x):
        return "n/a" if x is None else "{0:.6g}{1}".format(float(x), u)

    state = "converged" if st.get("converged") else "tolerance not reached"
    lines = ["equiclass: {0}: {1} faces -> {2} panel classes ({3})".format(
        name, result.n_faces, result.n_classes, state)]
    lines.append("  max gap {0} (tolerance {1}), mean gap {2}".format(
        length(result.max_gap), length(st.get("tolerance")), length(st.get("mean_gap"))))
    lines.append("  max deviation from the original {0}".format(length(st.get("max_deviation"))))
    t = "  {0} iterations".format(st.get("iterations", "n/a"))
    if seconds is not None:
        t += ", {0:.1f} s".format(seconds)
    if result.cached:
        t += " (from the server's cache)"
    lines.append(t)
    if flips_line(st):
        lines.append(flips_line(st))
    order = sorted(range(result.n_classes), key=lambda i: (-result.counts[i], i))
    lines.append("  panels per class: " + ", ".join(
        outline_label(i, result.counts[i]) +
        (" ({0} mirrored)".format(result.mirrored(i)) if result.mirrored(i) else "")
        for i in order))
    for w in result.warnings:
        lines.append("  warning: " + w)
    return lines
