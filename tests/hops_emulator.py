"""What Grasshopper's Hops component does on the wire, re-done in Python for the tests.

Mirrors the Hops C# client (compute.rhino3d ``src/hops``): ``RemoteDefinition.GetPathType`` (a GET
whose Content-Type must be JSON), ``GetRemoteDescription`` (a second GET, ``Inputs``/``Outputs``
must be arrays), ``CreateSolveInput`` (one tree per input, always, keyed by the real Grasshopper
path; items ``{"type": <.NET type>, "data": <ToJSON / Newtonsoft string>}``; the solve goes to
``POST http://<authority>/solve`` with ``pointer`` = the URL path) and ``GooFromResthopperObject``
(``data.Trim('"')``, ``int.Parse``, ``double.Parse``, text not unescaped, geometry through
``FromJSON``).  Everything Hops would choke on raises :class:`HopsFailure`.

Also here: the two transports the server tests drive it through (Flask's test client and a real
waitress server on a free loopback port) and the small generated meshes they use.
"""
from __future__ import annotations

import json
import math
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from typing import Any, Callable, Optional
from urllib.parse import urlparse

import numpy as np
import rhino3dm

# GH param TypeNames Hops can build (HopsComponent.ParamFromIoResponseSchema), case-insensitive
KNOWN_PARAM_TYPES = {"arc", "boolean", "box", "brep", "circle", "colour", "complex", "culture",
                     "curve", "field", "genericobject", "geometry", "group", "guid", "integer",
                     "interval", "interval2d", "latlonlocation", "line", "matrix", "mesh",
                     "meshface", "meshparameters", "number", "plane", "point", "rectangle",
                     "text", "structurepath", "subd", "surface", "time", "transform", "vector"}

GEOMETRY_OUTPUT_TYPES = {"Brep", "Curve", "Extrusion", "Mesh", "PolyCurve", "NurbsCurve",
                         "PolylineCurve", "LineCurve", "ArcCurve", "SubD", "PointCloud", "Surface",
                         "NurbsSurface"}

INT32_MAX = 2147483647


class HopsFailure(AssertionError):
    """Something the real Hops component would fail on (exception, unparsable value, ...)."""


# --------------------------------------------------------------------------------------------
# transports: (method, url, body bytes or None, headers) -> (status, content type, body bytes)

Transport = Callable[[str, str, Optional[bytes], dict], tuple]


def flask_transport(client) -> Transport:
    def send(method: str, url: str, body: Optional[bytes], headers: dict) -> tuple:
        path = urlparse(url).path or "/"
        r = client.open(path, method=method, data=body, headers=headers)
        return r.status_code, r.headers.get("Content-Type", ""), r.get_data()
    return send


def http_transport(timeout: float = 100.0) -> Transport:
    """A real HTTP client with Hops' default 100 s timeout."""
    def send(method: str, url: str, body: Optional[bytes], headers: dict) -> tuple:
        req = urllib.request.Request(url, data=body, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                return r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers.get("Content-Type", ""), e.read()
    return send


# --------------------------------------------------------------------------------------------
# request building (CreateSolveInput)


def newtonsoft_double(x: float) -> str:
    """JsonConvert.SerializeObject(double): always with a decimal point or exponent."""
    x = float(x)
    if math.isnan(x):
        return '"NaN"'
    r = repr(x)
    if "." not in r and "e" not in r and "inf" not in r:
        r += ".0"
    return r


def resthopper_object(value: Any) -> dict:
    """``new ResthopperObject(obj)``: the .NET type name and the serialized value."""
    if isinstance(value, bool):
        return {"type": "System.Boolean", "data": "true" if value else "false"}
    if isinstance(value, (int, np.integer)):
        return {"type": "System.Int32", "data": str(int(value))}
    if isinstance(value, (float, np.floating)):
        return {"type": "System.Double", "data": newtonsoft_double(value)}
    if isinstance(value, str):
        return {"type": "System.String", "data": json.dumps(value)}
    if isinstance(value, rhino3dm.Point3d):
        return {"type": "Rhino.Geometry.Point3d",
                "data": json.dumps({"X": float(value.X), "Y": float(value.Y), "Z": float(value.Z)},
                                   separators=(",", ":"))}
    if isinstance(value, rhino3dm.CommonObject):
        # Hops: ToJSON(new SerializationOptions{RhinoVersion = 7}), the same four keys of a version 7
        # archive.  rhino3dm writes version 6 archives only, and the blob says so ("archive3dm": 60):
        # a label it was not written with would tell the decoder a lie.  The type is the concrete class.
        return {"type": "Rhino.Geometry." + type(value).__name__,
                "data": json.dumps(value.Encode(), separators=(",", ":"))}
    if isinstance(value, dict) and "type" in value and "data" in value:
        return dict(value)  # a hand-made item (for sending what Hops would not)
    raise TypeError(f"the emulator cannot send {type(value).__name__}")


@dataclass
class Description:
    raw: dict
    inputs: list
    outputs: list

    @property
    def input_names(self) -> list:
        return [p["Name"] for p in self.inputs]

    @property
    def output_names(self) -> list:
        return [p["Name"] for p in self.outputs]

    def access(self, name: str) -> str:
        """AccessFromInput: item, list or tree."""
        p = next(p for p in self.inputs if p["Name"] == name)
        if p.get("TreeAccess"):
            return "tree"
        lo, hi = p.get("AtLeast", 1), p.get("AtMost", INT32_MAX)
        if lo == 1 and hi == 1:
            return "item"
        if lo == -1 and hi == -1:
            return "tree"
        return "list"

    def optional(self, name: str) -> bool:
        p = next(p for p in self.inputs if p["Name"] == name)
        return p.get("AtLeast", 1) == 0


@dataclass
class Response:
    status: int
    body: dict
    outputs: dict                    # output name -> {path tuple: [decoded values]}
    raw_items: dict                  # output name -> {path key: [raw items]}
    errors: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    rebuild: bool = False            # Hops would re-fetch the description and rebuild
    cacheable: bool = False          # Hops' memory cache keeps only 200 answers

    def single(self, name: str) -> Any:
        """The one value of an output that holds exactly one."""
        vals = [v for b in self.outputs[name].values() for v in b]
        if len(vals) != 1:
            raise AssertionError(f"{name}: expected one value, got {len(vals)}")
        return vals[0]

    def values(self, name: str) -> list:
        return [v for _, b in sorted(self.outputs[name].items()) for v in b]


class HopsEmulator:
    """One Hops component pointed at ``url``.  ``api_key``: Hops' *API key* setting, sent as
    ``RhinoComputeKey`` on the solve POSTs only (``Solve`` adds it to a new HttpClient, RD:463-464);
    the GETs of the component URL go through the shared client without it (RD:105-121, 244-250),
    as does the function manager's ``GET /`` (HC:568)."""

    def __init__(self, transport: Transport, url: str, api_key: Optional[str] = None,
                 culture: str = "en-US"):
        self.transport = transport
        self.url = url
        self.api_key = api_key
        self.culture = culture         # the PC's culture: double.Parse of Number outputs reads in it
        self.description: Optional[Description] = None
        self.memory_cache: dict = {}   # Hops.MemoryCache: request JSON -> 200 answer
        self.posts = 0                 # solve POSTs sent

    def function_list(self) -> list:
        """The function manager's ``GET /`` (HopsComponent.GenerateFunctionPathMenu): a JSON array
        of components, fetched without the API key."""
        root = "http://" + urlparse(self.url).netloc + "/"
        status, ctype, body = self.transport("GET", root, None, {})
        d = _parse_json(body, "function list")
        if status != 200 or not isinstance(d, list):
            raise HopsFailure(f"GET /: status {status}, the function manager lists nothing")
        return d

    # -- GetPathType + GetRemoteDescription (both GETs without the API key)
    def connect(self) -> Description:
        status, ctype, body = self.transport("GET", self.url, None, {})
        if "json" not in ctype.split(";")[0]:
            raise HopsFailure(f"GET {self.url}: Content-Type {ctype!r} is not JSON; Hops would treat "
                              "the URL as a Grasshopper definition")
        status, ctype, body = self.transport("GET", self.url, None, {})
        if not body:
            raise HopsFailure("Path appears valid, but to something that is not Hops related")
        d = _parse_json(body, "description")
        for key in ("Inputs", "Outputs"):
            if not isinstance(d.get(key), list):
                raise HopsFailure(f"description: {key} must be an array (Hops iterates over it)")
        if d.get("Errors"):
            raise HopsFailure(f"the component shows errors: {d['Errors']}")
        for p in d["Inputs"] + d["Outputs"]:
            if str(p.get("ParamType", "")).lower() not in KNOWN_PARAM_TYPES:
                raise HopsFailure(f"unknown ParamType {p.get('ParamType')!r} for {p.get('Name')!r}")
        for p in d["Inputs"]:
            if p.get("Default") is not None and p["ParamType"] in ("Number", "Integer"):
                lo, hi, df = p.get("Minimum"), p.get("Maximum"), p["Default"]
                if (lo is not None and df < lo) or (hi is not None and df > hi):
                    raise HopsFailure(f"{p['Name']}: default {df} outside [{lo}, {hi}]")
        self.description = Description(d, d["Inputs"], d["Outputs"])
        return self.description

    def check_min_max(self, name: str, value: Any) -> None:
        """CheckMinMax: Hops refuses to send a number outside the declared range."""
        p = next(p for p in self.description.inputs if p["Name"] == name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return
        if p.get("Minimum") is not None and value < p["Minimum"]:
            raise HopsFailure(f"{name} must be greater than the specified minimum {p['Minimum']}")
        if p.get("Maximum") is not None and value > p["Maximum"]:
            raise HopsFailure(f"{name} must be less than the specified maximum {p['Maximum']}")

    def build_request(self, inputs: dict, *, path_style: str = "{0}", modelunits: str = "Millimeters",
                      absolutetolerance: Optional[float] = 0.001,
                      angletolerance: Optional[float] = 1.0, cachesolve: bool = True) -> dict:
        """The solve body.  ``inputs`` maps input name -> a value, a list of values (one branch), or
        ``{path tuple: [values]}`` (a tree).  Unconnected inputs are sent as empty trees, as Hops does.
        ``path_style``: "{0}" (Hops >= 0.16.1), "0" (older Hops) or a template like "{0;%d}".
        ``cachesolve``: Hops' "Cache On Server" menu item (ticked by default).

        This is one request as the caller shapes it; :meth:`run` is what Hops sends for the data
        on the inputs (one request per Grasshopper iteration)."""
        if self.description is None:
            self.connect()
        values = []
        for name in self.description.input_names:
            tree: dict = {}
            if name in inputs and inputs[name] is not None:
                v = inputs[name]
                if isinstance(v, dict) and all(isinstance(k, tuple) for k in v):
                    branches = v
                else:
                    branches = {(0,): v if isinstance(v, list) else [v]}
                for path, items in branches.items():
                    for it in items:
                        self.check_min_max(name, it)
                    key = _path_key(path, path_style)
                    tree[key] = [resthopper_object(it) for it in items]
            values.append({"ParamName": name, "InnerTree": tree})
        body = {}
        if absolutetolerance:
            body["absolutetolerance"] = absolutetolerance
        if angletolerance:
            body["angletolerance"] = angletolerance
        body["modelunits"] = modelunits
        body["dataversion"] = 7
        body["algo"] = None
        body["pointer"] = urlparse(self.url).path[1:]
        body["cachesolve"] = bool(cachesolve)
        body["values"] = values
        body["warnings"] = []
        body["errors"] = []
        return body

    # -- SolveInstance, once per Grasshopper iteration
    def run(self, inputs: dict, *, cache_in_memory: bool = True, cache_on_server: bool = True,
            **kw) -> "Solution":
        """What the component does with the data on its inputs: Grasshopper iterates (item and list
        access inputs, longest list), and every iteration is one solve request (CreateSolveInput,
        RD:1183) and one SetComponentOutputs (RD:586-628).  ``inputs`` maps input name -> a value,
        a list (one branch ``{0}``) or ``{path tuple: [values]}``; an input left out holds its
        ``Default`` (PersistentData at ``{0}``) or nothing.

        The path each request carries is GetPathFromInputData's (RD:932): the input's
        ``Paths[DA.Iteration]`` when it has several branches, else its only path.  The answer's
        paths are used as given when any input has several branches (``hasDataTreeAsInput``) or
        the answer's tree has several; otherwise its last element becomes ``DA.Iteration``.  One
        item in all goes through ``DA.SetData``, which the model puts at that same path (where
        Grasshopper itself files it is its own business, not Hops').  ``cache_in_memory``: an
        identical request JSON answered 200 before is not sent again (Hops.MemoryCache)."""
        if self.description is None:
            self.connect()
        d = self.description
        trees = {}
        for p in d.inputs:
            name = p["Name"]
            v = inputs.get(name)
            if v is None:
                default = p.get("Default")
                if default is not None and p["ParamType"] == "Number":
                    default = float(default)      # a GH_Number: System.Double
                v = {} if default is None else {(0,): [default]}
            elif not (isinstance(v, dict) and all(isinstance(k, tuple) for k in v)):
                v = {(0,): v if isinstance(v, list) else [v]}
            trees[name] = {path: list(items) for path, items in sorted(v.items()) if items}
        access = {p["Name"]: d.access(p["Name"]) for p in d.inputs}
        for p in d.inputs:   # a required input without data: Grasshopper does not solve at all
            if not trees[p["Name"]] and not d.optional(p["Name"]):
                raise HopsFailure(f"Input parameter {p['Name']} failed to collect data")
        iterations = _iterations(trees, access)
        many_paths = any(len(t) > 1 for t in trees.values())   # hasDataTreeAsInput
        sol = Solution()
        for it, picks in enumerate(iterations):
            values = {}
            for name, tree in trees.items():
                if access[name] == "tree":
                    values[name] = dict(tree)
                    continue
                paths = list(tree)
                if not paths:
                    continue
                if len(paths) > 1 and it >= len(paths):
                    raise HopsFailure(f"{name}: Paths[{it}] is out of range (GetPathFromInputData "
                                      "indexes the input's paths by DA.Iteration)")
                sent_path = paths[it] if len(paths) > 1 else paths[0]
                b, k = picks[name]
                branch = tree[paths[b]]
                values[name] = {sent_path: [branch[k]] if access[name] == "item" else branch}
            body = self.build_request(values, cachesolve=cache_on_server, **kw)
            key = json.dumps(body, separators=(",", ":"))
            if cache_in_memory and key in self.memory_cache:
                r = self.memory_cache[key]
            else:
                r = self.post(body)
                if cache_in_memory and r.status == 200:
                    self.memory_cache[key] = r
            sol.requests.append(body)
            sol.responses.append(r)
            sol.errors += r.errors
            sol.warnings += r.warnings
            for name in d.output_names:
                got = r.outputs.get(name) or {}
                for path, goo in got.items():
                    if len(got) == 1 and not many_paths:
                        path = tuple(path[:-1]) + (it,)
                    sol.outputs.setdefault(name, {}).setdefault(tuple(path), []).extend(goo)
        return sol

    def solve_url(self) -> str:
        return "http://" + urlparse(self.url).netloc + "/solve"

    def post(self, body: Any, raw: Optional[bytes] = None) -> Response:
        data = raw if raw is not None else json.dumps(body, separators=(",", ":")).encode("utf-8")
        headers = {"Content-Type": "application/json; charset=utf-8"}
        if self.api_key:   # if (!String.IsNullOrEmpty(HopsAppSettings.APIKey)) ...
            headers["RhinoComputeKey"] = self.api_key
        self.posts += 1
        status, ctype, resp = self.transport("POST", self.solve_url(), data, headers)
        return self.decode_response(status, resp)

    def solve(self, inputs: dict, **kw) -> Response:
        """One request, as Hops sends it for one iteration: an item-access input carries one item
        per branch (several items are several iterations: :meth:`run`; compute_rhino3d-shaped
        requests: :meth:`build_request` and :meth:`post`)."""
        if self.description is None:
            self.connect()
        for name, v in inputs.items():
            if name in self.description.input_names and self.description.access(name) == "item":
                branches = v.values() if isinstance(v, dict) and all(
                    isinstance(k, tuple) for k in v) else [v if isinstance(v, list) else [v]]
                if any(len(b) > 1 for b in branches) or (isinstance(v, dict) and len(branches) > 1
                                                         and all(isinstance(k, tuple) for k in v)):
                    raise HopsFailure(f"Hops never sends several {name} items in one request "
                                      "(one request per iteration): use run()")
        return self.post(self.build_request(inputs, **kw))

    # -- Solve + SetComponentOutputs + GooFromResthopperObject
    def decode_response(self, status: int, raw: bytes) -> Response:
        body = _parse_json(raw, "solve response")  # a null schema => Hops exception
        if not isinstance(body, dict):
            raise HopsFailure("the solve response is not a Schema object")
        for key in ("errors", "warnings"):
            if key in body and not isinstance(body[key], list):
                raise HopsFailure(f"'{key}' must be a list of strings")
        errors, warnings = list(body.get("errors") or []), list(body.get("warnings") or [])
        values = body.get("values") or []
        if self.description is None:
            self.connect()
        names = self.description.output_names
        rebuild = bool(values) and len(values) != len(names)
        if status == 500 and errors and errors[0] == "Bad inputs":
            rebuild = True
        outputs = {n: {} for n in names}
        raw_items = {n: {} for n in names}
        types = {p["Name"]: p["ParamType"] for p in self.description.outputs}
        for tree in values:
            name = str(tree.get("ParamName", ""))
            if name.startswith("RH_OUT:"):
                name = name[len("RH_OUT:"):]
            if name not in outputs:
                raise HopsFailure(f"output tree {name!r} matches no output; Hops would write it "
                                  f"into output 0 ({names[0]!r})")
            for key, items in (tree.get("InnerTree") or {}).items():
                path = tuple(int(p) for p in str(key).strip("{}").split(";") if p != "")
                raw_items[name][key] = items
                outputs[name][path] = [goo_from_resthopper(it, types[name], self.culture)
                                       for it in items]
        return Response(status=status, body=body, outputs=outputs, raw_items=raw_items,
                        errors=errors, warnings=warnings, rebuild=rebuild,
                        cacheable=status == 200)


@dataclass
class Solution:
    """One solution of the component: every iteration's request and answer, and the output
    trees as Grasshopper holds them afterwards (output name -> {path: [values]})."""
    requests: list = field(default_factory=list)
    responses: list = field(default_factory=list)
    outputs: dict = field(default_factory=dict)
    errors: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    def tree(self, name: str) -> dict:
        return self.outputs.get(name, {})


def _iterations(trees: dict, access: dict) -> list:
    """Grasshopper's iteration over item and list access inputs (longest list): branch by branch
    (the branch count of the input with most; others repeat their last), item by item within a
    branch (the longest item-access branch; others repeat their last item).  Each iteration is
    {input name: (branch index, item index)}; tree access inputs take everything each time."""
    flat = {n: t for n, t in trees.items() if access[n] != "tree"}
    n_branches = max([len(t) for t in flat.values() if t] or [1])
    out = []
    for b in range(n_branches):
        length = 1
        for n, t in flat.items():
            if t and access[n] == "item":
                branch = list(t.values())[min(b, len(t) - 1)]
                length = max(length, len(branch))
        for k in range(length):
            pick = {}
            for n, t in flat.items():
                if not t:
                    continue
                bb = min(b, len(t) - 1)
                branch = list(t.values())[bb]
                pick[n] = (bb, min(k, len(branch) - 1) if access[n] == "item" else 0)
            out.append(pick)
    return out


def _path_key(path: tuple, style: str) -> str:
    inner = ";".join(str(int(p)) for p in path)
    if style == "0":
        return inner
    if style == "{0}":
        return "{" + inner + "}"
    if "%d" in style:
        return style % tuple(path)
    raise ValueError(style)


def _parse_json(raw: bytes, what: str) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise HopsFailure(f"{what} is not JSON (Hops would dereference a null schema): "
                          f"{raw[:120]!r}") from None


# --------------------------------------------------------------------------------------------
# .NET's culture-aware number parsing (double.Parse / int.Parse without a format provider)

#: NumberFormatInfo of a few cultures: decimal separator, group separator, negative and positive
#: sign.  ICU data, as .NET 5+ (Rhino 8) uses on Windows 10 1903 and later; "fr-FR-nls" is the
#: NLS data of .NET Framework (Rhino 7), whose French group separator is NBSP, not U+202F.
CULTURES = {
    "invariant": (".", ",", "-", "+"),
    "en-US": (".", ",", "-", "+"),
    "de-DE": (",", ".", "-", "+"),
    "fr-FR": (",", "\u202f", "-", "+"),
    "fr-FR-nls": (",", "\u00a0", "-", "+"),
    "sv-SE": (",", "\u00a0", "\u2212", "+"),
    "de-CH": (".", "\u2019", "-", "+"),
    "it-IT": (",", ".", "-", "+"),
}

#: NumberStyles: double.Parse(s) uses Float | AllowThousands, int.Parse(s) Integer
FLOAT_STYLE = frozenset({"white", "sign", "point", "exponent", "thousands"})
INTEGER_STYLE = frozenset({"white", "sign"})

_MINUS_LIKE = {"\u2012", "\u207b", "\u208b", "\u2212", "\u2796", "\ufe63", "\uff0d"}


def _match(s: str, p: int, value: str) -> int:
    """Number.MatchChars: the end of ``value`` at ``p`` in ``s``, or -1.  A space stands for a
    culture's NBSP or U+202F (a user cannot type those)."""
    if not value:
        return -1
    for v in value:
        c = s[p] if p < len(s) else "\0"
        if c != v and not (v in ("\u00a0", "\u202f") and c == " "):
            return -1
        p += 1
    return p


def _sign(s: str, p: int, pos: str, neg: str) -> tuple:
    """A leading positive or negative sign at ``p``: (the position after it, negative?)."""
    q = _match(s, p, pos)
    if q >= 0:
        return q, False
    q = _match_negative(s, p, neg)
    return (q, True) if q >= 0 else (p, False)


def _match_negative(s: str, p: int, neg: str) -> int:
    """MatchNegativeSignChars: the culture's sign, or '-' where it is a one-char minus
    (NumberFormatInfo.AllowHyphenDuringParsing, e.g. sv-SE's U+2212)."""
    q = _match(s, p, neg)
    if q < 0 and len(neg) == 1 and neg in _MINUS_LIKE and p < len(s) and s[p] == "-":
        return p + 1
    return q


def dotnet_parse(text: str, culture: str, styles=FLOAT_STYLE) -> float:
    """The value .NET's ``Number.TryParseNumber`` reads from ``text`` in ``culture`` (HopsFailure
    where ``double.Parse`` / ``int.Parse`` throw a FormatException).  Follows dotnet/runtime
    ``Number.Parsing.cs``: leading white space and sign; digits, where the group separator is
    skipped anywhere after the first digit and before the decimal separator (no check of group
    sizes); one decimal separator; an exponent 'e'/'E' with an optional sign, taken only when
    digits follow; trailing white space; nothing else.  Digits are ASCII only."""
    dec, grp, neg, pos = CULTURES[culture]
    s, p, n = text, 0, len(text)

    def white(ch):
        return ch == " " or "\t" <= ch <= "\r"
    while "white" in styles and p < n and white(s[p]):
        p += 1
    negative = False
    if "sign" in styles:
        p, negative = _sign(s, p, pos, neg)
    digits, scale, seen_digit, seen_point = "", 0, False, False
    while p < n:
        ch = s[p]
        if "0" <= ch <= "9":
            seen_digit = True
            digits += ch
            if seen_point:
                scale -= 1
            p += 1
            continue
        if "point" in styles and not seen_point and _match(s, p, dec) >= 0:
            seen_point, p = True, _match(s, p, dec)
            continue
        if "thousands" in styles and seen_digit and not seen_point and _match(s, p, grp) >= 0:
            p = _match(s, p, grp)
            continue
        break
    if not seen_digit:
        raise HopsFailure(f"{'double' if 'point' in styles else 'int'}.Parse({text!r}) throws "
                          f"in {culture}")
    if "exponent" in styles and p < n and s[p] in "eE":
        q, eneg = _sign(s, p + 1, pos, neg)
        if q < n and "0" <= s[q] <= "9":
            e0 = q
            while q < n and "0" <= s[q] <= "9":
                q += 1
            scale += (-1 if eneg else 1) * int(s[e0:q])
            p = q
    while "white" in styles and p < n and white(s[p]):
        p += 1
    if p != n:
        raise HopsFailure(f"{'double' if 'point' in styles else 'int'}.Parse({text!r}) throws "
                          f"in {culture} (stops at {s[p:p + 10]!r})")
    value = float(f"{'-' if negative else ''}{digits}e{scale}")
    return value


# --------------------------------------------------------------------------------------------
# .NET's Regex.Unescape (dotnet/runtime RegexParser.Unescape and ScanCharEscape)


def regex_unescape(text: str) -> str:
    """``System.Text.RegularExpressions.Regex.Unescape``: ``\\n \\t \\r \\f \\v \\a \\b \\e``, up to
    three octal digits, ``\\xHH``, ``\\uHHHH``, ``\\cX``; a backslash before any other non-word
    character stands for that character; before a word character (letter, digit, underscore) it
    throws ("Unrecognized escape sequence"), as do too few hex digits (HopsFailure: the output
    fails in Grasshopper).  A trailing backslash is dropped.  Unlike Python's unicode_escape it
    leaves every character that is not escaped as it is (no Latin-1 round trip)."""
    import unicodedata
    out, i, n = [], 0, len(text)
    simple = {"a": "\a", "b": "\b", "e": "\x1b", "f": "\f", "n": "\n", "r": "\r", "t": "\t",
              "v": "\v"}
    while i < n:
        ch = text[i]
        if ch != "\\":
            out.append(ch)
            i += 1
            continue
        i += 1
        if i >= n:
            break
        ch = text[i]
        if "0" <= ch <= "7":
            v, k = 0, 0
            while k < 3 and i < n and "0" <= text[i] <= "7":
                v, i, k = v * 8 + int(text[i]), i + 1, k + 1
            out.append(chr(v & 0xFF))
            continue
        i += 1
        if ch in "xu":
            k = 2 if ch == "x" else 4
            h = text[i:i + k]
            if len(h) < k or any(c not in "0123456789abcdefABCDEF" for c in h):
                raise HopsFailure(f"Regex.Unescape({text[:60]!r}) throws: insufficient hex digits")
            out.append(chr(int(h, 16)))
            i += k
        elif ch in simple:
            out.append(simple[ch])
        elif ch == "c":
            c = text[i] if i < n else ""
            if "a" <= c <= "z":
                c = c.upper()
            if not c or not (0 <= ord(c) - ord("@") < 32):
                raise HopsFailure(f"Regex.Unescape({text[:60]!r}) throws: bad control character")
            out.append(chr(ord(c) - ord("@")))
            i += 1
        elif ch == "_" or unicodedata.category(ch)[0] == "L" \
                or unicodedata.category(ch) in ("Mn", "Nd", "Pc"):
            raise HopsFailure(f"Regex.Unescape({text[:60]!r}) throws: unrecognized escape "
                              f"sequence \\{ch}")
        else:
            out.append(ch)
    return "".join(out)


def goo_from_resthopper(item: dict, param_type: str, culture: str = "en-US") -> Any:
    """``GooFromResthopperObject`` (RD:641-700): one output item as Grasshopper reads it on a PC
    whose culture is ``culture`` (``double.Parse`` and ``int.Parse`` without a format provider)."""
    if not isinstance(item, dict) or "type" not in item or "data" not in item:
        raise HopsFailure(f"an output item must have 'type' and 'data': {item!r}")
    t, data = item["type"], item["data"]
    if not isinstance(data, str):
        raise HopsFailure(f"'data' must be a string, got {type(data).__name__}")
    data = data.strip('"')
    if t == "System.Boolean":
        if data.lower() not in ("true", "false"):
            raise HopsFailure(f"bool.Parse({data!r}) throws")
        return data.lower() == "true"
    if t == "System.Int32":
        v = dotnet_parse(data, culture, INTEGER_STYLE)
        if not (-2**31 <= v < 2**31) or v != int(v):
            raise HopsFailure(f"int.Parse({data!r}) throws (send integers as \"3\")")
        return int(v)
    if t == "System.Double":
        return float(dotnet_parse(data, culture, FLOAT_STYLE))
    if t == "System.String":
        if data.strip().startswith("{") and "\\" in data:   # unescaped.Trim().StartsWith("{")
            return regex_unescape(data)
        return data
    short = t.rsplit(".", 1)[-1]
    if t in ("Rhino.Geometry.Point3d", "Rhino.Geometry.Vector3d"):
        d = json.loads(data)
        return rhino3dm.Point3d(d["X"], d["Y"], d["Z"])
    if t.startswith("Rhino.Geometry.") and short in GEOMETRY_OUTPUT_TYPES:
        try:
            d = json.loads(data)
        except ValueError:
            raise HopsFailure(f"{t}: data is not a JSON dictionary") from None
        if not isinstance(d, dict) or not all(isinstance(v, (str, int, float)) for v in d.values()):
            raise HopsFailure(f"{t}: data is not a Dictionary<string,string>")
        obj = rhino3dm.CommonObject.Decode({k: v for k, v in d.items()})
        if obj is None:
            raise HopsFailure(f"{t}: FromJSON returned null")
        return obj
    raise HopsFailure(f"unable to convert resthopper data of type {t!r}")


# --------------------------------------------------------------------------------------------
# a real server on a free loopback port


class LiveServer:
    """The app on waitress at 127.0.0.1:<free port>, in a thread; ``close()`` stops it."""

    def __init__(self, app, threads: int = 8):
        import waitress
        self.app = app
        self.server = waitress.create_server(app, host="127.0.0.1", port=0, threads=threads,
                                             max_request_body_size=4 * app.config["MAX_CONTENT_LENGTH"])
        self.port = self.server.effective_port
        self.url = f"http://127.0.0.1:{self.port}"
        self.thread = threading.Thread(target=self.server.run, name="waitress-test", daemon=True)
        self.thread.start()
        self._wait_up()

    def _wait_up(self, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        send = http_transport(timeout=2.0)
        while time.monotonic() < deadline:
            try:
                status, _, _ = send("GET", self.url + "/health", None, {})
                if status == 200:
                    return
            except OSError:
                pass
            time.sleep(0.05)
        raise RuntimeError("the test server did not come up")

    def close(self) -> None:
        self.app.extensions["equiclass"].shutdown(wait=False)
        self.server.close()
        self.thread.join(timeout=10)


# --------------------------------------------------------------------------------------------
# small generated meshes


def grid_mesh(n: int = 4, size: float = 1000.0, bulge: float = 0.15, seed: Optional[int] = None):
    """(vertices (n+1)^2 x 3, faces 2 n^2 x 3): a gently curved square, ``size`` model units wide.
    ``seed`` jitters the interior vertices so that faces differ (more classes)."""
    s = np.linspace(0.0, size, n + 1)
    X, Y = np.meshgrid(s, s, indexing="ij")
    Z = bulge * size * (1 - ((X / size - 0.5) ** 2 + (Y / size - 0.5) ** 2) * 2)
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    if seed is not None:
        rng = np.random.default_rng(seed)
        inner = np.ones((n + 1, n + 1), bool)
        inner[0, :] = inner[-1, :] = inner[:, 0] = inner[:, -1] = False
        V[inner.ravel()] += rng.normal(scale=0.08 * size / n, size=(int(inner.sum()), 3))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return V, F


def rhino_mesh(V, F, quads=None) -> "rhino3dm.Mesh":
    """A rhino3dm mesh in double precision; ``quads`` (k, 4) adds quad faces."""
    m = rhino3dm.Mesh()
    for x, y, z in np.asarray(V, float).tolist():
        m.Vertices.AddPoint3d(x, y, z)
    for a, b, c in np.asarray(F).tolist():
        m.Faces.AddFace(a, b, c)
    if quads is not None:
        for a, b, c, d in np.asarray(quads).tolist():
            m.Faces.AddFace(a, b, c, d)
    return m
