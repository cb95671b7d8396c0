"""The OpenAPI 3.1 document of every route (``GET /api/v1/openapi.json``)."""
from __future__ import annotations

from typing import Optional

from .. import __version__
from ..core.options import options_schema_json
from .hops import COMPONENTS

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_POINT = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_ENCODED = {
    "type": "object",
    "description": "rhino3dm Encode() / RhinoCommon ToJSON form of a geometry object",
    "properties": {"version": _INT, "archive3dm": _INT, "opennurbs": _INT, "data": {"type": "string"}},
    "required": ["data"],
}


def _schemas() -> dict:
    stats = {"type": "object", "properties": {
        "tolerance": _NUM, "max_gap": _NUM, "mean_gap": _NUM, "max_deviation": _NUM,
        "mean_deviation": _NUM, "bbox_diagonal": _NUM, "iterations": _INT,
        "converged": {"type": "boolean"}, "seconds": _NUM,
        "history": {"type": "array", "items": {"type": "array", "items": _NUM}}}}
    cls = {"type": "object", "required": ["id", "edge_lengths", "outline", "count", "mirrored"],
           "properties": {"id": _INT, "edge_lengths": {"type": "array", "items": _NUM},
                          "outline": {"type": "array", "items": {"type": "array", "items": _NUM}},
                          "count": _INT, "mirrored": _INT, "custom": {"type": "boolean"}}}
    error = {"type": "object", "required": ["error"], "properties": {"error": {
        "type": "object", "required": ["code", "message"],
        "properties": {"code": {"type": "string"}, "message": {"type": "string"},
                       "problems": {"type": "array", "items": {"type": "string"},
                                    "description": "one sentence per bad option"},
                       "mesh": {"type": "object", "description": "mesh problem: problem, kind, "
                                                                 "indices (offending faces/vertices)"}}}}}
    tree = {"type": "object", "required": ["ParamName", "InnerTree"], "properties": {
        "ParamName": {"type": "string"},
        "InnerTree": {"type": "object", "description": "path ('0', '{0}', '{0;3}') -> items",
                      "additionalProperties": {"type": "array", "items": {
                          "type": "object", "required": ["data"],
                          "properties": {"type": {"type": "string"}, "data": {}}}}}}}
    hops_schema = {"type": "object", "description": "the compute/Hops Schema", "properties": {
        "pointer": {"type": ["string", "null"]}, "algo": {"type": ["string", "null"]},
        "modelunits": {"type": "string"}, "absolutetolerance": _NUM, "angletolerance": _NUM,
        "values": {"type": "array", "items": {"$ref": "#/components/schemas/DataTree"}},
        "warnings": {"type": "array", "items": {"type": "string"}},
        "errors": {"type": "array", "items": {"type": "string"}}}}
    param = {"type": "object", "required": ["Name", "ParamType"], "properties": {
        "Name": {"type": "string"}, "Nickname": {"type": "string"},
        "Description": {"type": "string"}, "ParamType": {"type": "string"},
        "AtLeast": _INT, "AtMost": _INT, "TreeAccess": {"type": "boolean"},
        "Default": {}, "Minimum": {}, "Maximum": {}}}
    description = {"type": "object", "required": ["Inputs", "Outputs"], "properties": {
        "Uri": {"type": "string"}, "Name": {"type": "string"}, "Description": {"type": "string"},
        "InputNames": {"type": "array", "items": {"type": "string"}},
        "OutputNames": {"type": "array", "items": {"type": "string"}},
        "Icon": {"type": "string"},
        "Inputs": {"type": "array", "items": {"$ref": "#/components/schemas/HopsParam"}},
        "Outputs": {"type": "array", "items": {"$ref": "#/components/schemas/HopsParam"}},
        "Warnings": {"type": "array", "items": {"type": "string"}},
        "Errors": {"type": "array", "items": {"type": "string"}}}}
    job = {"type": "object", "required": ["id", "state"], "properties": {
        "id": {"type": "string"},
        "state": {"type": "string", "enum": ["queued", "running", "done", "failed", "cancelled"]},
        "cancelling": {"type": "boolean"}, "deleted": {"type": "boolean"},
        "created": _NUM, "started": {"type": ["number", "null"]},
        "finished": {"type": ["number", "null"]},
        "progress": {"type": "object", "properties": {
            "iteration": _INT, "classes": _INT, "max_gap": {"type": ["number", "null"]}}},
        "cached": {"type": "boolean"}, "warnings": {"type": "array", "items": {"type": "string"}},
        "error": {"type": "object"}, "links": {"type": "object"},
        "result": {"$ref": "#/components/schemas/Result"}}}
    return {
        "Options": options_schema_json(),
        "DiscretizeRequest": {
            "type": "object", "required": ["vertices", "faces"], "additionalProperties": False,
            "properties": {
                "vertices": {"type": "array", "items": _POINT},
                "faces": {"type": "array", "items": {"type": "array", "items": _INT,
                                                     "minItems": 3, "maxItems": 4}},
                "options": {"$ref": "#/components/schemas/Options"}}},
        "Result": {
            "type": "object", "required": ["vertices", "faces", "labels", "classes", "panels", "stats"],
            "properties": {
                "vertices": {"type": "array", "items": _POINT},
                "faces": {"type": "array", "items": {"type": "array", "items": _INT}},
                "labels": {"type": "array", "items": _INT},
                "classes": {"type": "array", "items": cls},
                "panels": {"type": "array", "items": {"type": "array", "items": _POINT}},
                "mirrored": {"type": "array", "items": {"type": "boolean"}},
                "gaps": {"type": "array", "items": {"type": ["number", "null"]}},
                "stats": stats,
                "warnings": {"type": "array", "items": {"type": "string"}}}},
        "Error": error,
        "DataTree": tree,
        "HopsSchema": hops_schema,
        "HopsParam": param,
        "ComponentDescription": description,
        "Job": job,
        "FetchAnswer": {"type": "object", "properties": {
            "mesh": _ENCODED, "panels": _ENCODED, "outlines": {"type": "array", "items": _ENCODED},
            "outline_points": {"type": "array", "items": {"type": "array", "items": _POINT}},
            "labels": {"type": "array", "items": _INT}, "counts": {"type": "array", "items": _INT},
            "max_gap": _NUM, "classes": {"type": "array", "items": cls}, "stats": stats,
            "warnings": {"type": "array", "items": {"type": "string"}},
            "report": {"type": "string"}, "cached": {"type": "boolean"},
            "sheets": {"type": "array", "items": _ENCODED,
                       "description": "the Hops Sheets output: each sheet's border, then its parts"},
            "sheets_summary": {"type": ["object", "null"]}}},
    }


def _json(ref: str, description: str) -> dict:
    return {"description": description,
            "content": {"application/json": {"schema": {"$ref": f"#/components/schemas/{ref}"}}}}


def _errors(*codes: int) -> dict:
    words = {400: "malformed request or wrong type", 404: "unknown component, route or job",
             413: "request or mesh too large", 422: "mesh or option value refused",
             429: "too many jobs", 500: "internal error (JSON; the server keeps serving)",
             401: "API key missing or wrong (RhinoComputeKey header)",
             403: "a web page's Origin, or a Host that is not this server's name",
             503: "every solver busy and the queue full, or the solver process died (Retry-After)"}
    return {str(c): _json("Error", words[c]) for c in codes}


def _hops_errors(*codes: int) -> dict:
    words = {400: "malformed request or wrong input type (Hops envelope with errors)",
             404: "unknown pointer", 413: "request or mesh too large",
             422: "mesh or option value refused", 500: "internal error",
             401: "API key missing or wrong (RhinoComputeKey header)",
             403: "a web page's Origin, or a Host that is not this server's name",
             503: "every solver busy and the queue full, or the solver process died (Retry-After)"}
    return {str(c): _json("HopsSchema", words[c]) for c in codes}


def openapi_document(server_url: Optional[str] = None) -> dict:
    body = lambda ref, d="": {"required": True, "content": {  # noqa: E731
        "application/json": {"schema": {"$ref": f"#/components/schemas/{ref}"}}}, "description": d}
    job_id = {"name": "job_id", "in": "path", "required": True, "schema": {"type": "string"}}
    paths = {
        "/health": {"get": {"summary": "Liveness, job counts and cache statistics",
                            "operationId": "health",
                            "responses": {"200": {"description": "the server is up", "content": {
                                "application/json": {"schema": {"type": "object"}}}}}}},
        "/version": {"get": {"summary": "Versions of equiclass, Python and rhino3dm",
                             "operationId": "version",
                             "responses": {"200": {"description": "versions", "content": {
                                 "application/json": {"schema": {"type": "object"}}}}}}},
        "/": {"get": {"summary": "Hops function manager: the components of this server",
                      "operationId": "listComponents",
                      "responses": {"200": {"description": "component descriptions", "content": {
                          "application/json": {"schema": {"type": "array", "items": {
                              "$ref": "#/components/schemas/ComponentDescription"}}}}}}}},
        "/{name}": {"get": {
            "summary": "Hops component description (paste http://HOST:PORT/discretize into Hops)",
            "operationId": "describeComponent",
            "parameters": [{"name": "name", "in": "path", "required": True,
                            "schema": {"type": "string", "enum": sorted(COMPONENTS)}}],
            "responses": {"200": _json("ComponentDescription", "the component's inputs and outputs"),
                          **_errors(404)}}},
        "/solve": {"post": {
            "summary": "Hops solve: routes on 'pointer'; one output tree per output",
            "operationId": "hopsSolve",
            "requestBody": body("HopsSchema", "what Hops sends (any path key; empty trees take "
                                              "defaults)"),
            "responses": {"200": _json("HopsSchema", "output trees, warnings"),
                          **_hops_errors(400, 404, 413, 422, 500)}}},
        "/grasshopper": {"post": {
            "summary": "compute_rhino3d Grasshopper.EvaluateDefinition('http://HOST:PORT/discretize', trees)",
            "operationId": "evaluateDefinition",
            "requestBody": body("HopsSchema", "{algo: null, pointer: component URL, values}; "
                                              "keys without braces, items without type"),
            "responses": {"200": _json("HopsSchema", "output trees, warnings"),
                          **_hops_errors(400, 404, 413, 422, 500)}}},
        "/equiclass/discretize": {"post": {
            "summary": "compute_rhino3d Util.ComputeFetch('equiclass/discretize', [mesh, options])",
            "operationId": "computeFetchDiscretize",
            "requestBody": {"required": True, "description": "a JSON list [mesh, options]; sent "
                            "without Content-Type by compute_rhino3d",
                            "content": {"application/json": {"schema": {
                                "type": "array", "minItems": 1, "maxItems": 2,
                                "prefixItems": [_ENCODED, {"$ref": "#/components/schemas/Options"}]}}}},
            "responses": {"200": _json("FetchAnswer", "rhino3dm-decodable geometry and lists"),
                          **_errors(400, 413, 422, 500)}}},
        "/api/v1/discretize": {"post": {
            "summary": "Discretize a mesh given as vertex and face lists",
            "operationId": "discretize",
            "requestBody": body("DiscretizeRequest"),
            "responses": {"200": _json("Result", "the result JSON (X-Equiclass-Cache: hit|miss)"),
                          **_errors(400, 413, 422, 500)}}},
        "/api/v1/openapi.json": {"get": {
            "summary": "This document", "operationId": "openapi",
            "responses": {"200": {"description": "OpenAPI 3.1", "content": {
                "application/json": {"schema": {"type": "object"}}}}}}},
        "/api/v1/jobs": {
            "post": {"summary": "Start a background run; poll it with GET /api/v1/jobs/{job_id}",
                     "operationId": "createJob", "requestBody": body("DiscretizeRequest"),
                     "responses": {"202": _json("Job", "the job (Location: /api/v1/jobs/{id})"),
                                   **_errors(400, 413, 422, 429, 500)}},
            "get": {"summary": "All jobs kept by the server", "operationId": "listJobs",
                    "responses": {"200": {"description": "job summaries", "content": {
                        "application/json": {"schema": {"type": "object", "properties": {
                            "jobs": {"type": "array", "items": {"$ref": "#/components/schemas/Job"}}}}}}}}}},
        "/api/v1/jobs/{job_id}": {
            "get": {"summary": "State, progress (iteration, classes, max gap) and, when done, the result",
                    "operationId": "getJob",
                    "parameters": [job_id, {"name": "result", "in": "query", "required": False,
                                            "schema": {"type": "boolean", "default": True},
                                            "description": "false: leave the result out"}],
                    "responses": {"200": _json("Job", "the job"), **_errors(404)}},
            "delete": {"summary": "Cancel a running job (202), or forget a finished one (200)",
                       "operationId": "deleteJob", "parameters": [job_id],
                       "responses": {"200": _json("Job", "forgotten"),
                                     "202": _json("Job", "cancellation requested"),
                                     **_errors(404)}}},
    }
    doc = {
        "openapi": "3.1.0",
        "info": {"title": "equiclass local compute server", "version": __version__,
                 "description": "Hops components, compute_rhino3d-compatible routes and a JSON REST "
                                "API for discretizing triangle meshes into few congruent panel types."},
        "paths": paths,
        "components": {"schemas": _schemas(), "securitySchemes": {"RhinoComputeKey": {
            "type": "apiKey", "in": "header", "name": "RhinoComputeKey",
            "description": "needed when the server has an API key (equiclass serve --api-key-file)"}}},
        # the key is optional: servers on loopback usually have none
        "security": [{}, {"RhinoComputeKey": []}],
    }
    solving = ("/solve", "/grasshopper", "/equiclass/discretize", "/api/v1/discretize")
    # no key for /health and the component descriptions (Hops reads them without its key)
    open_paths = ("/health", "/", "/{name}")
    for path, ops in paths.items():
        for op in ops.values():
            hops_route = path in ("/solve", "/grasshopper")
            extra = (401, 403) if path not in open_paths else (403,)
            if path in solving:
                extra += (503,)
            more = _hops_errors(*extra) if hops_route else _errors(*extra)
            for code, resp in more.items():
                op["responses"].setdefault(code, resp)
        if path in open_paths:
            ops["get"]["security"] = []
    if server_url:
        doc["servers"] = [{"url": server_url}]
    return doc
