"""Server settings: one table of defaults, overridden by ``create_app(config)``.

Flask's own ``MAX_CONTENT_LENGTH`` is the request-size limit; the rest are equiclass settings.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional

MiB = 1024 * 1024

DEFAULTS: dict = {
    # largest request body accepted (bytes); larger ones get a JSON 413
    "MAX_CONTENT_LENGTH": 64 * MiB,
    # largest mesh accepted (triangles after quads are split); larger ones get a JSON 413
    "EQUICLASS_MAX_FACES": 500_000,
    # a Hops solve stops after this many seconds with the best result so far (Hops gives up at 100 s)
    "EQUICLASS_HOPS_TIME_BUDGET": 90.0,
    # synchronous REST / ComputeFetch runs: the longest time_limit a request may ask for
    "EQUICLASS_MAX_TIME_LIMIT": 3600.0,
    # meshes with quads: "refuse" (a 422 asking to triangulate) or "split" (with a warning)
    "EQUICLASS_QUADS": "refuse",
    # results kept in memory, keyed by a hash of mesh and options
    "EQUICLASS_CACHE_SIZE": 32,
    # ... and at most this many faces in all (the oldest entries go first)
    "EQUICLASS_CACHE_FACES": 1_000_000,
    # background jobs: worker threads, how many may wait or run, how many finished ones are kept
    "EQUICLASS_JOB_WORKERS": 2,
    "EQUICLASS_MAX_ACTIVE_JOBS": 16,
    "EQUICLASS_MAX_KEPT_JOBS": 64,
    # where solves run: worker processes (0: one per core), at most QUEUE_SIZE solves waiting for
    # one (None: 4 per worker; past it a JSON 503 with Retry-After); SCHEDULER None or "process",
    # "inline" (in the request thread), or a Dask scheduler ("local:N", "tcp://host:port")
    "EQUICLASS_WORKERS": 0,
    "EQUICLASS_QUEUE_SIZE": None,
    "EQUICLASS_SCHEDULER": None,
    # JSON bodies nested deeper than this are refused (400) before they are decoded
    "EQUICLASS_JSON_MAX_DEPTH": 64,
    # when set, every route but /health needs this key in the RhinoComputeKey header (else 401)
    "EQUICLASS_API_KEY": None,
    # web pages (Origin header values) allowed to call the server; requests from others get 403
    "EQUICLASS_ALLOWED_ORIGINS": (),
    # Host header names accepted (DNS rebinding); "*" accepts any (a server reached by many names)
    "EQUICLASS_ALLOWED_HOSTS": ("127.0.0.1", "localhost", "::1"),
}


def make_config(overrides: Optional[Mapping[str, Any]] = None) -> dict:
    cfg = dict(DEFAULTS)
    if overrides:
        unknown = [k for k in overrides if k.startswith("EQUICLASS_") and k not in DEFAULTS]
        if unknown:
            raise ValueError(f"unknown equiclass setting(s): {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(k for k in DEFAULTS if k.startswith('EQUICLASS_'))})")
        cfg.update(overrides)
    if cfg["EQUICLASS_QUADS"] not in ("refuse", "split"):
        raise ValueError("EQUICLASS_QUADS must be 'refuse' or 'split'")
    for k in ("EQUICLASS_MAX_FACES", "EQUICLASS_CACHE_SIZE", "EQUICLASS_CACHE_FACES",
              "EQUICLASS_JOB_WORKERS", "EQUICLASS_WORKERS", "EQUICLASS_JSON_MAX_DEPTH",
              "EQUICLASS_MAX_ACTIVE_JOBS", "EQUICLASS_MAX_KEPT_JOBS"):
        if int(cfg[k]) < (0 if k.startswith(("EQUICLASS_CACHE", "EQUICLASS_WORKERS")) else 1):
            raise ValueError(f"{k} must be a positive integer, got {cfg[k]!r}")
    if cfg["EQUICLASS_QUEUE_SIZE"] is not None and int(cfg["EQUICLASS_QUEUE_SIZE"]) < 0:
        raise ValueError(f"EQUICLASS_QUEUE_SIZE must be >= 0, got {cfg['EQUICLASS_QUEUE_SIZE']!r}")
    key = cfg["EQUICLASS_API_KEY"]
    if key is not None and (not isinstance(key, str) or not key.strip()):
        raise ValueError("EQUICLASS_API_KEY must be a non-empty string (or None: no key)")
    if key is not None:
        cfg["EQUICLASS_API_KEY"] = key.strip()
    for k in ("EQUICLASS_ALLOWED_ORIGINS", "EQUICLASS_ALLOWED_HOSTS"):
        v = cfg[k]
        if isinstance(v, str):
            v = [x for x in v.replace(",", " ").split() if x]
        cfg[k] = tuple(str(x).strip().rstrip("/").lower() for x in v)
    for k in ("EQUICLASS_HOPS_TIME_BUDGET", "EQUICLASS_MAX_TIME_LIMIT"):
        if not float(cfg[k]) > 0:
            raise ValueError(f"{k} must be > 0 seconds, got {cfg[k]!r}")
    return cfg
