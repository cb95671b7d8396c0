"""What every route answers with: JSON bodies, the two error envelopes (Hops' and REST's), the
mapping of bad-input exceptions to statuses, and the request body and REST mesh parsing.  Every
answer is JSON, errors included (Hops cannot read an HTML error page)."""
from __future__ import annotations

from typing import Any, Mapping, Optional

from flask import Response, current_app, request

from ..core.mesh import MeshError
from ..core.options import OptionsError
from ..core.result import _plain, result_to_json
from . import hops, runner
from .hops import HopsError
from .service import Busy, Solver, WorkerLost, mesh_arrays_from_json


def json_response(body: Any, status: int = 200, headers: Optional[Mapping[str, str]] = None) -> Response:
    try:   # output items made once (hops.Raw) are written as their text
        text = hops.dumps(body)
    except (TypeError, ValueError):
        text = hops.dumps(_plain(body), default=str)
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
