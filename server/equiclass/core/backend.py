"""The kernel backend, chosen once for the core: the compiled kernels (numba) when they load,
else the numpy reference forms.

    from .backend import polygons as P     # every function of ``core.polygons``, its hot ones
                                           # replaced by ``core.polykernels`` when compiled

(``rotate_toward``, the normal pull of ``solve``, is in the namespace too.)
``COMPILED`` says which one was chosen (``kernels.AVAILABLE``: numba importable and
``EQUICLASS_NO_COMPILE`` unset); ``polygon_backends()`` gives both forms by name, for the tests
that hold the compiled kernels against their reference.
"""
from __future__ import annotations

from types import SimpleNamespace

from . import kernels
from . import polygons as _numpy_polygons
from . import solve as _solve

COMPILED = bool(kernels.AVAILABLE)

#: the functions of ``core.polygons`` that ``core.polykernels`` compiles, same signatures
POLYGON_KERNELS = ("polygon_normals", "planarity", "rotate_toward", "keep_twist", "face_frames",
                   "pair_distance",
                   "distance_matrix", "place", "placed_gap", "best_placement", "aligned_members", "pair_distances_sorted", "nearest_class",
                   "fit_canonical")


def _namespace(compiled: bool) -> SimpleNamespace:
    ns = {k: v for k, v in vars(_numpy_polygons).items() if not k.startswith("__")}
    ns["rotate_toward"] = _solve.rotate_toward     # the normal pull (section 3.2)
    if compiled:
        from . import polykernels
        ns.update({k: getattr(polykernels, k) for k in POLYGON_KERNELS})
    ns["COMPILED"] = compiled
    return SimpleNamespace(**ns)


polygons = _namespace(COMPILED)


def polygon_backends() -> dict:
    """{"numpy": the reference forms, "compiled": the kernels (when numba is available)}."""
    out = {"numpy": _namespace(False)}
    if COMPILED:
        out["compiled"] = polygons
    return out
