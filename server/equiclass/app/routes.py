"""The routes, one Flask blueprint per surface:

* ``hops``: what Grasshopper's Hops component calls: ``GET /`` (the function manager),
  ``GET /<component>`` (a component description), ``POST /solve``;
* ``compute``: compute_rhino3d's ``Grasshopper.EvaluateDefinition`` (``POST /grasshopper``) and
  ``Util.ComputeFetch`` (``POST /equiclass/discretize``);
* ``rest``: ``POST /api/v1/discretize``, the OpenAPI document, ``/health`` and ``/version``;
* ``jobs``: ``/api/v1/jobs`` and ``/api/v1/jobs/<id>``.

Routes parse the request, call :mod:`equiclass.app.service` / :mod:`equiclass.app.runner`, and
encode (:mod:`equiclass.app.responses`); what one application owns is its ``ServerState``
(``current_app.extensions["equiclass"]``).  Who may call, and the error pages, are the
application's (:func:`equiclass.app.factory.create_app`).
"""
from __future__ import annotations

import logging
import sys
import time
from typing import Any, Optional
from urllib.parse import urlparse

import rhino3dm
from flask import Blueprint, Response, current_app, request

from .. import __version__
from . import hops, runner
from .hops import HopsError
from .openapi import openapi_document
from .responses import BAD_INPUT, _body, _exception_response, _mesh_from_rest, _result_json, json_response, rest_error
from .service import FINISHED, JobsFull

log = logging.getLogger("equiclass.server")

hops_bp = Blueprint("hops", __name__)
compute = Blueprint("compute", __name__)
rest = Blueprint("rest", __name__)
jobs = Blueprint("jobs", __name__)

BLUEPRINTS = (hops_bp, compute, rest, jobs)


def _state():
    """The ServerState of the application serving this request."""
    return current_app.extensions["equiclass"]


def _budget() -> float:
    return float(current_app.config["EQUICLASS_HOPS_TIME_BUDGET"])


@rest.get("/health")
def health():
    state = _state()
    return json_response({"status": "ok", "uptime": round(time.time() - state.started, 3),
                          "jobs": state.jobs.counts(), "cache": state.solver.cache.stats(),
                          "solvers": state.executor.stats()})


@rest.get("/version")
def version():
    try:
        rv = getattr(rhino3dm, "__version__", None)
    except ImportError:  # pragma: no cover
        rv = None
    return json_response({"name": "equiclass", "version": __version__,
                          "python": sys.version.split()[0], "rhino3dm": rv,
                          "components": sorted(hops.COMPONENTS),
                          "api": "/api/v1/openapi.json"})


@hops_bp.get("/")
def component_list():
    return json_response(hops.component_list())


@hops_bp.get("/<name>", strict_slashes=False)  # a pasted URL may end with "/"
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
    ans = runner.run_discretize(req, _state().solver, _budget(), t0)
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


@hops_bp.post("/solve")
def solve():
    try:
        t0 = time.perf_counter()
        return _run_hops(_body(), t0)
    except BAD_INPUT as e:
        return _exception_response(e, hops_style=True)


@compute.post("/grasshopper")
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


@compute.post("/equiclass/discretize")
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
        solver = _state().solver
        mesh = runner._decode_mesh_item(item, solver, 0)
        opts = solver.options(options)
        vm = runner._mesh_arrays(mesh, solver, polygons=opts.polygons)
        # ?layers=labels,nesting&units=Millimeters: also the .3dm writer's labels / nesting layers
        layers = runner.parse_fetch_layers(request.args.get("layers"))
        out = solver.solve(vm, opts)
        return json_response(runner.fetch_answer(out, request.args.get("units"), layers), 200,
                             {"X-Equiclass-Cache": "hit" if out.cached else "miss"})
    except BAD_INPUT as e:
        return _exception_response(e, hops_style=False)


@rest.post("/api/v1/discretize")
def rest_discretize():
    try:
        solver = _state().solver
        vm, opts = _mesh_from_rest(_body(), solver)
        out = solver.solve(vm, opts)
    except BAD_INPUT as e:
        return _exception_response(e, hops_style=False)
    return json_response(_result_json(out), 200,
                         {"X-Equiclass-Cache": "hit" if out.cached else "miss"})


@rest.get("/api/v1/openapi.json")
def openapi():
    return json_response(openapi_document(request.host_url.rstrip("/")))


@jobs.post("/api/v1/jobs")
def job_create():
    try:
        state = _state()
        vm, opts = _mesh_from_rest(_body(), state.solver)
        job = state.jobs.submit(vm, opts)
    except JobsFull as e:
        resp = rest_error(429, "busy", str(e))
        resp.headers["Retry-After"] = "10"
        return resp
    except BAD_INPUT as e:
        return _exception_response(e, hops_style=False)
    return json_response(job.summary(), 202, {"Location": f"/api/v1/jobs/{job.id}"})


@jobs.get("/api/v1/jobs")
def job_list():
    return json_response({"jobs": [j.summary() for j in _state().jobs.list()]})


@jobs.get("/api/v1/jobs/<job_id>")
def job_get(job_id: str):
    job = _state().jobs.get(job_id)
    if job is None:
        kept = current_app.config["EQUICLASS_MAX_KEPT_JOBS"]
        return rest_error(404, "unknown_job", f"no job {job_id!r} (finished jobs are kept "
                                              f"until {kept} newer ones finish)")
    include = request.args.get("result", "true").lower() not in ("0", "false", "no")
    return json_response(job.to_json(include_result=include))


@jobs.delete("/api/v1/jobs/<job_id>")
def job_delete(job_id: str):
    jobs_ = _state().jobs
    job = jobs_.get(job_id)
    if job is None:
        return rest_error(404, "unknown_job", f"no job {job_id!r}")
    if job.state in FINISHED:
        jobs_.delete(job_id)
        d = job.summary()
        d["deleted"] = True
        return json_response(d, 200)
    jobs_.cancel(job_id)
    return json_response(job.summary(), 202)
