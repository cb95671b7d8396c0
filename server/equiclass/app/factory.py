"""``create_app(config)``: the Flask application.

Routes parse the request, call :mod:`equiclass.app.service` / :mod:`equiclass.app.runner`, and encode.
Every answer is JSON, errors included (Hops cannot read an HTML error page):

* Hops and compute_rhino3d EvaluateDefinition routes (``/solve``, ``/grasshopper``) answer errors
  in the Hops envelope ``{"values": [], "errors": [...], "warnings": [...]}``;
* everything else answers ``{"error": {"code", "message", ...}}``.

Statuses: 400 malformed request or wrong type (or JSON nested too deep), 401 missing or wrong API
key, 403 a foreign ``Origin`` or an unexpected ``Host``, 404 unknown component/route/job, 405 wrong
method, 413 request or mesh too large, 422 a mesh or option value the engine refuses, 429 job queue
full, 503 every solver busy and the waiting queue full (with ``Retry-After``) or a solver process
that died mid-solve, 500 a bug (logged with its traceback; the server keeps serving).

Who may call: with ``EQUICLASS_API_KEY`` set, every POST, ``/version`` and ``/api/*`` need the key
in the ``RhinoComputeKey`` header (what Hops and compute_rhino3d send), compared in constant time;
``/health`` and the component descriptions (GET, HEAD or OPTIONS of ``/`` and ``/<component>``, which
Hops fetches without its key) need none.  A
request with an ``Origin`` header (a web page) is refused unless that origin is allowed, and one
whose ``Host`` is not an allowed name (a DNS-rebinding page) too.
"""
from __future__ import annotations

import hmac
import json
import logging
import sys
import time
from typing import Any, Mapping, Optional
from urllib.parse import urlparse

from flask import Flask, Response, request
from werkzeug.exceptions import HTTPException

from ..core.mesh import MeshError
from ..core.options import OptionsError
from ..core.result import _plain, result_to_json
from . import hops, runner
from .config import make_config
from .hops import HopsError
from .service import Busy, FINISHED, JobManager, JobsFull, Solver, WorkerLost, \
    mesh_arrays_from_json

log = logging.getLogger("equiclass.server")

HOPS_PATHS = ("/solve", "/grasshopper")


class ServerState:
    """What one application owns: the solver (with its cache) and the job manager."""

    def __init__(self, config: dict):
        self.config = config
        self.solver = Solver(config)
        self.jobs = JobManager(self.solver, workers=config["EQUICLASS_JOB_WORKERS"],
                               max_active=config["EQUICLASS_MAX_ACTIVE_JOBS"],
                               max_kept=config["EQUICLASS_MAX_KEPT_JOBS"])
        self.started = time.time()

    @property
    def executor(self):
        return self.solver.executor

    def shutdown(self, wait: bool = True) -> None:
        """Cancel running jobs, stop the job threads and the solver processes."""
        self.jobs.shutdown(wait=wait)
        self.solver.shutdown(wait=wait)


def json_response(body: Any, status: int = 200, headers: Optional[Mapping[str, str]] = None) -> Response:
    try:
        text = json.dumps(body, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError):
        text = json.dumps(_plain(body), allow_nan=False, separators=(",", ":"), default=str)
    resp = Response(text, status=status, mimetype="application/json")
    for k, v in (headers or {}).items():
        resp.headers[k] = v
    return resp


def rest_error(status: int, code: str, message: str, **details: Any) -> Response:
    err = {"code": code, "message": message}
    err.update(details)
    return json_response({"error": err}, status)


def hops_error(status: int, message: str, component: Optional[hops.Component] = None,
               warnings=()) -> Response:
    return json_response(hops.envelope(component, errors=[message], warnings=warnings), status)


def _unavailable(e: Exception, hops_style: bool) -> Response:
    """Every solver busy (Busy) or a solver process lost (WorkerLost): a JSON 503."""
    if isinstance(e, Busy):
        code, retry = "busy", e.retry_after
    else:
        code, retry = "worker_lost", 1.0
    msg = str(e)
    resp = hops_error(503, msg) if hops_style else rest_error(503, code, msg)
    resp.headers["Retry-After"] = str(max(1, int(round(retry))))
    return resp


def _exception_response(e: Exception, hops_style: bool) -> Response:
    """Map a bad-input exception to its JSON answer."""
    if isinstance(e, (Busy, WorkerLost)):
        return _unavailable(e, hops_style)
    status = runner.status_of(e)
    if hops_style:
        msg = runner.hops_words(str(e)) if isinstance(e, OptionsError) else str(e)
        return hops_error(status, msg)
    if isinstance(e, MeshError):
        return rest_error(status, "mesh_too_large" if e.problem == "too_large" else "bad_mesh",
                          str(e), mesh=e.to_json())
    if isinstance(e, OptionsError):
        return rest_error(status, "bad_options", str(e), problems=list(e.problems))
    if isinstance(e, HopsError):
        return rest_error(status, e.code, str(e))
    return rest_error(500, "internal", f"{type(e).__name__}: {e}")


#: what routes answer with a JSON 4xx (bad input) or 503 (no solver free, or one lost)
BAD_INPUT = (HopsError, MeshError, OptionsError, Busy, WorkerLost)


def _body() -> Any:
    """The request body as JSON, whatever the Content-Type (compute_rhino3d sends none), refused
    when nested deeper than ``EQUICLASS_JSON_MAX_DEPTH``."""
    from flask import current_app
    return hops.load_json_body(request.get_data(cache=False),
                               max_depth=int(current_app.config["EQUICLASS_JSON_MAX_DEPTH"]))


def _mesh_from_rest(body: Any, solver: Solver):
    if not isinstance(body, dict):
        raise HopsError(f"the body must be a JSON object with 'vertices', 'faces' and optional "
                        f"'options', got {type(body).__name__}", code="bad_request")
    unknown = sorted(set(body) - {"vertices", "faces", "options"})
    if unknown:
        raise HopsError(f"unknown field(s) {', '.join(map(repr, unknown))}; expected 'vertices', "
                        "'faces' and optional 'options'", code="bad_request")
    for k in ("vertices", "faces"):
        if k not in body:
            raise HopsError(f"missing field {k!r}", code="bad_request")
        if not isinstance(body[k], list):
            raise HopsError(f"{k!r} must be a list of {'[x, y, z] points' if k == 'vertices' else 'index triples'}, "
                            f"got {type(body[k]).__name__}", code="bad_request")
    solver.check_face_count(len(body["faces"]))  # cheap refusal before validating a huge list
    opts = solver.options(body.get("options"))
    V, F = mesh_arrays_from_json(body["vertices"], body["faces"])
    vm = solver.validate(V, F, polygons=opts.polygons)
    return vm, opts


def _result_json(out) -> dict:
    d = dict(out.entry.extra("result_json", lambda: result_to_json(out.result)))
    d["warnings"] = list(out.warnings)
    return d


def create_app(config: Optional[Mapping[str, Any]] = None) -> Flask:
    """The equiclass server.  ``config`` overrides :data:`equiclass.app.config.DEFAULTS`."""
    cfg = make_config(config)
    app = Flask("equiclass")
    app.config.update(cfg)
    app.json.sort_keys = False
    state = ServerState(cfg)
    app.extensions["equiclass"] = state
    budget = float(cfg["EQUICLASS_HOPS_TIME_BUDGET"])

    # ---------------------------------------------------------------- errors (never HTML)
    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException):
        status = e.code or 500
        msg = e.description or e.name
        if status == 413:
            msg = (f"the request is larger than this server accepts "
                   f"({app.config['MAX_CONTENT_LENGTH']} bytes; equiclass serve --max-request-mb)")
        if request.path in HOPS_PATHS:
            return hops_error(status, msg)
        code = {404: "not_found", 405: "method_not_allowed", 413: "request_too_large"}.get(
            status, e.name.lower().replace(" ", "_"))
        resp = rest_error(status, code, msg)
        if status == 405 and e.get_response().headers.get("Allow"):
            resp.headers["Allow"] = e.get_response().headers["Allow"]
        return resp

    @app.errorhandler(Exception)
    def internal_error(e: Exception):
        log.exception("unhandled error on %s %s", request.method, request.path)
        msg = f"internal error ({type(e).__name__}: {e}); the server keeps running"
        if request.path in HOPS_PATHS:
            return hops_error(500, msg)
        return rest_error(500, "internal", msg)

    # ---------------------------------------------------------------- who may call
    api_key = cfg["EQUICLASS_API_KEY"]
    allowed_origins = set(cfg["EQUICLASS_ALLOWED_ORIGINS"])
    allowed_hosts = set(cfg["EQUICLASS_ALLOWED_HOSTS"])

    def _refuse(status: int, code: str, message: str) -> Response:
        log.warning("refused %s %s from %s: %s", request.method, request.path,
                    request.remote_addr, message)
        if request.path in HOPS_PATHS:
            resp = hops_error(status, message)
            resp.headers["X-Equiclass-Error"] = code
        elif request.method == "GET" and not request.path.startswith("/api/"):
            # a component description: shaped so that Hops shows the message
            resp = json_response({"error": {"code": code, "message": message}, "Description": "",
                                  "Inputs": [], "Outputs": [], "Errors": [message],
                                  "Warnings": []}, status)
        else:
            resp = rest_error(status, code, message)
        if status == 401:
            resp.headers["WWW-Authenticate"] = 'RhinoComputeKey realm="equiclass"'
        return resp

    def _describes_components() -> bool:
        """GET/HEAD/OPTIONS of ``/`` or ``/<component>``: a component description, which Hops
        fetches without its API key (only its POSTs carry ``RhinoComputeKey``), so it needs none."""
        rule = request.url_rule
        return request.method in ("GET", "HEAD", "OPTIONS") and rule is not None \
            and rule.endpoint in ("component_list", "component")

    @app.before_request
    def check_caller():
        origin = request.headers.get("Origin")
        if origin is not None and "*" not in allowed_origins \
                and origin.strip().rstrip("/").lower() not in allowed_origins:
            return _refuse(403, "forbidden_origin",
                           f"requests from web pages are refused (Origin {origin[:100]!r}); "
                           "Hops and compute_rhino3d send no Origin. To allow this page, start "
                           "the server with --allow-origin ORIGIN")
        if "*" not in allowed_hosts:
            host = _host_name(request.host)
            if host not in allowed_hosts:
                return _refuse(403, "forbidden_host",
                               f"the Host {request.host[:100]!r} is not a name of this server "
                               f"(accepted: {', '.join(sorted(allowed_hosts))}); connect to "
                               "http://127.0.0.1:PORT, or start the server with --allow-host NAME")
        if api_key is not None and request.path != "/health" and not _describes_components():
            given = request.headers.get("RhinoComputeKey")
            if not given:
                return _refuse(401, "missing_api_key",
                               "this server needs an API key: set it in Hops' preferences (API "
                               "key) or compute_rhino3d.Util.apiKey; it is sent in the "
                               "RhinoComputeKey header")
            if not hmac.compare_digest(given.strip().encode("utf-8", "replace"),
                                       api_key.encode("utf-8")):
                return _refuse(401, "wrong_api_key", "the API key (RhinoComputeKey header) is wrong")
        return None

    # ---------------------------------------------------------------- service
    @app.get("/health")
    def health():
        return json_response({"status": "ok", "uptime": round(time.time() - state.started, 3),
                              "jobs": state.jobs.counts(), "cache": state.solver.cache.stats(),
                              "solvers": state.executor.stats()})

    @app.get("/version")
    def version():
        from .. import __version__
        try:
            import rhino3dm
            rv = getattr(rhino3dm, "__version__", None)
        except ImportError:  # pragma: no cover
            rv = None
        return json_response({"name": "equiclass", "version": __version__,
                              "python": sys.version.split()[0], "rhino3dm": rv,
                              "components": sorted(hops.COMPONENTS),
                              "api": "/api/v1/openapi.json"})

    # ---------------------------------------------------------------- Hops
    @app.get("/")
    def component_list():
        return json_response(hops.component_list())

    @app.get("/<name>", strict_slashes=False)  # a pasted URL may end with "/"
    def component(name: str):
        try:
            return json_response(hops.component_description(name))
        except hops.UnknownComponent as e:
            # shaped so that Hops shows the error, and a person reads it
            return json_response({"error": {"code": e.code, "message": str(e)},
                                  "Description": "", "Inputs": [], "Outputs": [],
                                  "Errors": [str(e)], "Warnings": []}, 404)

    def _run_hops(body: Any, t0: float, pointer: Optional[str] = None) -> Response:
        t1 = time.perf_counter()
        req = hops.parse_solve_request(body, pointer=pointer)
        ans = runner.run_discretize(req, state.solver, budget, t0)
        t2 = time.perf_counter()
        resp = json_response(ans.body, ans.status,
                             {"X-Equiclass-Cache": "hit" if ans.cached else "miss"})
        tm = dict(ans.timings)
        tm["decode"] += t1 - t0              # reading and parsing the JSON body
        tm["encode"] += time.perf_counter() - t2  # serializing the response
        resp.headers["Server-Timing"] = ", ".join(
            f"{k};dur={1000.0 * v:.1f}" for k, v in tm.items())
        log.info("%s %s: status %d%s, decode %.2f s, solve %.2f s, encode %.2f s",
                 request.path, req.pointer, ans.status, " (cache)" if ans.cached else "",
                 tm["decode"], tm["solve"], tm["encode"])
        return resp

    @app.post("/solve")
    def solve():
        try:
            t0 = time.perf_counter()
            return _run_hops(_body(), t0)
        except BAD_INPUT as e:
            return _exception_response(e, hops_style=True)

    @app.post("/grasshopper")
    def grasshopper():
        """compute_rhino3d ``Grasshopper.EvaluateDefinition(url, trees)``."""
        try:
            t0 = time.perf_counter()
            body = _body()
            if not isinstance(body, dict):
                raise HopsError("the body must be a JSON object {algo, pointer, values}")
            pointer = body.get("pointer")
            if not pointer:
                if body.get("algo"):
                    raise HopsError(
                        "this server runs its own components, not Grasshopper definitions: "
                        "call EvaluateDefinition('http://HOST:PORT/discretize', trees)",
                        status=400, code="definitions_not_supported")
                raise HopsError("no 'pointer': pass the component URL, e.g. "
                                "http://127.0.0.1:8750/discretize", status=404,
                                code="unknown_component")
            try:
                name = urlparse(str(pointer)).path.strip("/") if "://" in str(pointer) \
                    else str(pointer).strip("/")
            except ValueError:  # e.g. "http://127.0.0.1:8]50/discretize"
                raise HopsError(f"the pointer {hops._short(pointer)} is not a URL; pass the "
                                "component URL, e.g. http://127.0.0.1:8750/discretize",
                                status=404, code="unknown_component") from None
            return _run_hops(body, t0, pointer=name)
        except BAD_INPUT as e:
            return _exception_response(e, hops_style=True)

    @app.post("/equiclass/discretize")
    def compute_fetch():
        """compute_rhino3d ``Util.ComputeFetch("equiclass/discretize", [mesh, options])``."""
        try:
            body = _body()
            if isinstance(body, dict) and "mesh" in body:
                args = [body["mesh"], body.get("options")]
            elif isinstance(body, list) and 1 <= len(body) <= 2:
                args = list(body) + [None] * (2 - len(body))
            else:
                raise HopsError("expected a JSON list [mesh, options] (what "
                                "ComputeFetch('equiclass/discretize', [mesh, options]) sends)")
            mesh_data, options = args
            item = hops.Item(path=(0,), index=0, type=None, data=mesh_data)
            mesh = runner._decode_mesh_item(item, state.solver, 0)
            opts = state.solver.options(options)
            vm = runner._mesh_arrays(mesh, state.solver, polygons=opts.polygons)
            # ?layers=labels,nesting&units=Millimeters: also the .3dm writer's labels / nesting layers
            layers = runner.parse_fetch_layers(request.args.get("layers"))
            out = state.solver.solve(vm, opts)
            return json_response(runner.fetch_answer(out, request.args.get("units"), layers), 200,
                                 {"X-Equiclass-Cache": "hit" if out.cached else "miss"})
        except BAD_INPUT as e:
            return _exception_response(e, hops_style=False)

    # ---------------------------------------------------------------- REST
    @app.post("/api/v1/discretize")
    def rest_discretize():
        try:
            vm, opts = _mesh_from_rest(_body(), state.solver)
            out = state.solver.solve(vm, opts)
        except BAD_INPUT as e:
            return _exception_response(e, hops_style=False)
        return json_response(_result_json(out), 200,
                             {"X-Equiclass-Cache": "hit" if out.cached else "miss"})

    @app.get("/api/v1/openapi.json")
    def openapi():
        from .openapi import openapi_document
        return json_response(openapi_document(request.host_url.rstrip("/")))

    @app.post("/api/v1/jobs")
    def job_create():
        try:
            vm, opts = _mesh_from_rest(_body(), state.solver)
            job = state.jobs.submit(vm, opts)
        except JobsFull as e:
            resp = rest_error(429, "busy", str(e))
            resp.headers["Retry-After"] = "10"
            return resp
        except BAD_INPUT as e:
            return _exception_response(e, hops_style=False)
        return json_response(job.summary(), 202, {"Location": f"/api/v1/jobs/{job.id}"})

    @app.get("/api/v1/jobs")
    def job_list():
        return json_response({"jobs": [j.summary() for j in state.jobs.list()]})

    @app.get("/api/v1/jobs/<job_id>")
    def job_get(job_id: str):
        job = state.jobs.get(job_id)
        if job is None:
            return rest_error(404, "unknown_job", f"no job {job_id!r} (finished jobs are kept "
                                                  f"until {cfg['EQUICLASS_MAX_KEPT_JOBS']} newer ones finish)")
        include = request.args.get("result", "true").lower() not in ("0", "false", "no")
        return json_response(job.to_json(include_result=include))

    @app.delete("/api/v1/jobs/<job_id>")
    def job_delete(job_id: str):
        job = state.jobs.get(job_id)
        if job is None:
            return rest_error(404, "unknown_job", f"no job {job_id!r}")
        if job.state in FINISHED:
            state.jobs.delete(job_id)
            d = job.summary()
            d["deleted"] = True
            return json_response(d, 200)
        state.jobs.cancel(job_id)
        return json_response(job.summary(), 202)

    import weakref
    weakref.finalize(app, state.shutdown, False)  # an app dropped without shutdown: stop its workers
    return app


def _host_name(host: str) -> str:
    """The name part of a Host header ("127.0.0.1:8750" -> "127.0.0.1", "[::1]:80" -> "::1")."""
    h = (host or "").strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    if h.count(":") == 1:
        h = h.split(":", 1)[0]
    return h.rstrip(".")

