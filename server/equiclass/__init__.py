"""equiclass: triangle surfaces with discrete equivalence classes (Singh & Schaefer 2010).

    >>> import equiclass
    >>> result = equiclass.discretize(vertices, faces, tolerance=0.05)
    >>> result.n_classes, result.stats["max_gap"], result.converged

The core (``equiclass.core``) takes and returns numpy arrays and knows nothing of files, Flask or
rhino3dm; ``equiclass.io`` converts to and from files and Rhino geometry; ``equiclass.app`` is the
local compute server; ``equiclass.cli`` the command line.

The names below are loaded on first use (PEP 562), so ``import equiclass`` and ``equiclass
--help`` do not pay for scipy and the compiled kernels; ``equiclass.discretize`` loads the engine.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    "MeshError": "core.mesh", "validate_mesh": "core.mesh",
    "Options": "core.options", "OptionsError": "core.options", "parse_options": "core.options",
    "OPTION_SPECS": "core.options",
    "CanonicalClass": "core.result", "Result": "core.result", "result_from_json": "core.result",
    "result_to_json": "core.result",
    "Cancelled": "core.pipeline", "discretize": "core.pipeline",
}

__all__ = ["discretize", "Result", "CanonicalClass", "MeshError", "OptionsError", "Options",
           "parse_options", "validate_mesh", "result_to_json", "result_from_json", "Cancelled",
           "OPTION_SPECS", "__version__"]


def __getattr__(name: str):
    modname = _EXPORTS.get(name)
    if modname is None:
        raise AttributeError(f"module 'equiclass' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{modname}"), name)
    globals()[name] = value   # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
