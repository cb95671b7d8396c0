"""``create_app(config)``: the Flask application: its state, who may call it, its error pages, and
the routes of :mod:`equiclass.app.routes` (one blueprint per surface: Hops, compute_rhino3d, REST,
jobs).  Every answer is JSON, errors included (Hops cannot read an HTML error page):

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
Hops fetches without its key) need none.  A request with an ``Origin`` header (a web page) is
refused unless that origin is allowed, and one whose ``Host`` is not an allowed name (a
DNS-rebinding page) too.
"""
from __future__ import annotations

import hmac
import logging
import time
import weakref
from typing import Any, Mapping, Optional

from flask import Flask, Response, request
from werkzeug.exceptions import HTTPException

from .config import make_config
from .responses import hops_error, json_response, rest_error
from .routes import BLUEPRINTS
from .runner import warm_outputs
from .service import JobManager, Solver

log = logging.getLogger("equiclass.server")

HOPS_PATHS = ("/solve", "/grasshopper")


class ServerState:
    """What one application owns: the solver (with its cache) and the job manager."""

    def __init__(self, config: dict):
        self.config = config
        # each solver process loads the output builders before its first answer
        self.solver = Solver(config, warm=warm_outputs)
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


def create_app(config: Optional[Mapping[str, Any]] = None) -> Flask:
    """The equiclass server.  ``config`` overrides :data:`equiclass.app.config.DEFAULTS`."""
    cfg = make_config(config)
    app = Flask("equiclass")
    app.config.update(cfg)
    app.json.sort_keys = False
    state = ServerState(cfg)
    app.extensions["equiclass"] = state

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
            and rule.endpoint in ("hops.component_list", "hops.component")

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

    for bp in BLUEPRINTS:   # Hops, compute_rhino3d, REST, jobs: equiclass.app.routes
        app.register_blueprint(bp)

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

