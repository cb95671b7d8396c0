"""The one options schema of equiclass.

Every entry point (Python, CLI, REST, Hops) builds its options from the same table, so names,
defaults, ranges and messages are the same everywhere.  ``parse_options`` checks a mapping once,
at the door, and returns an :class:`Options`; everything inside trusts it.

Lengths that a user gives in percent are percent of the input's bounding-box diagonal, as in the
paper; the ``*_abs`` twins are in model units (what a designer in millimetres thinks in).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping, Optional, Sequence


class OptionsError(ValueError):
    """An option has a wrong type or value.  ``problems`` lists one sentence per bad option."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


@dataclass(frozen=True)
class OptionSpec:
    name: str
    type: str  # "float", "int", "bool", "fixed"
    default: Any
    help: str
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    exclusive_minimum: bool = False
    optional: bool = False  # None is an accepted value meaning "unused"
    advanced: bool = False  # hidden from Hops sliders, still accepted everywhere


OPTION_SPECS: tuple[OptionSpec, ...] = (
    OptionSpec("tolerance", "float", 0.05,
               "max panel gap, in percent of the bounding-box diagonal (the paper's epsilon)",
               minimum=0.0, maximum=100.0, exclusive_minimum=True),
    OptionSpec("tolerance_abs", "float", None,
               "max panel gap in model units; when given it replaces tolerance",
               minimum=0.0, exclusive_minimum=True, optional=True),
    OptionSpec("classes", "int", 1, "initial number of classes (clusters)", minimum=1, maximum=100000),
    OptionSpec("max_classes", "int", 200, "never use more classes than this", minimum=1, maximum=100000),
    OptionSpec("oriented", "bool", False,
               "one-sided panels: a triangle is never matched to its mirror image"),
    OptionSpec("fixed", "fixed", (),
               "vertex indices, or points snapped to the nearest vertex, that must not move"),
    OptionSpec("max_deviation", "float", None,
               "max distance of the result from the original surface, in percent of the diagonal "
               "(always reported; enforced when given)",
               minimum=0.0, exclusive_minimum=True, optional=True),
    OptionSpec("max_deviation_abs", "float", None,
               "max distance of the result from the original surface, in model units",
               minimum=0.0, exclusive_minimum=True, optional=True),
    OptionSpec("time_limit", "float", 600.0, "stop after this many seconds (best result so far)",
               minimum=0.0, exclusive_minimum=True),
    OptionSpec("max_iterations", "int", 2000, "stop after this many outer iterations", minimum=1,
               maximum=10**7, advanced=True),
    OptionSpec("merge", "bool", True,
               "after convergence, try to merge or remove classes while the tolerance holds",
               advanced=True),
    OptionSpec("restarts", "int", 1,
               "re-runs of the class climb, more patient, from its state at ~60% of its classes; "
               "kept when they need fewer classes", minimum=0, maximum=10, advanced=True),
    OptionSpec("merge_trials", "int", 4,
               "how many failed class removals the merge pass tolerates before it stops",
               minimum=0, maximum=10**6, advanced=True),
    OptionSpec("max_custom", "int", 0,
               "budget of one-off (custom) panels for outliers, used when that removes classes",
               minimum=0, maximum=10**7),
    OptionSpec("closeness", "float", 0.3,
               "weight of the closeness-to-original term (dimensionless; the paper's alpha)",
               minimum=0.0, advanced=True),
    OptionSpec("boundary", "float", 10.0,
               "weight of the boundary term (dimensionless; the paper's beta)",
               minimum=0.0, advanced=True),
    OptionSpec("normal_pull", "float", 0.1,
               "fraction of the angle by which placed canonical triangles are rotated toward the "
               "original normal before each solve (the paper uses 0.1)",
               minimum=0.0, maximum=1.0, advanced=True),
    OptionSpec("adaptive_pull", "bool", True,
               "turn faces that tilt more than 4 degrees off the original normal back harder "
               "(full rotation at 10 degrees); off = the paper's constant pull", advanced=True),
    OptionSpec("max_tilt", "float", 10.0,
               "faces turning more than this many degrees from their original normal hold their "
               "vertices closer to the surface (0 = off)", minimum=0.0, maximum=180.0, advanced=True),
    OptionSpec("pin_corners", "bool", True,
               "pin boundary corners (turning angle above 30 degrees)", advanced=True),
    OptionSpec("polygons", "bool", False,
               "keep quads and n-gons (3 to 8 sides) as planar polygon panels instead of "
               "splitting them into triangles"),
    OptionSpec("flips", "bool", False,
               "may flip interior edges where the surface is nearly flat, kept only when the "
               "certified result has fewer classes (off: the triangulation is the designer's)"),
)

SPEC_BY_NAME = {s.name: s for s in OPTION_SPECS}


@dataclass(frozen=True)
class Options:
    tolerance: float = 0.05
    tolerance_abs: Optional[float] = None
    classes: int = 1
    max_classes: int = 200
    oriented: bool = False
    fixed: tuple = field(default=())
    max_deviation: Optional[float] = None
    max_deviation_abs: Optional[float] = None
    time_limit: float = 600.0
    max_iterations: int = 2000
    merge: bool = True
    restarts: int = 1
    merge_trials: int = 4
    max_custom: int = 0
    closeness: float = 0.3
    boundary: float = 10.0
    normal_pull: float = 0.1
    adaptive_pull: bool = True
    max_tilt: float = 10.0
    pin_corners: bool = True
    polygons: bool = False
    flips: bool = False

    def to_dict(self) -> dict:
        """Plain-JSON form (lists, floats, ints, bools, None)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "fixed":
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[f.name] = v
        return out

    def tolerance_length(self, diagonal: float) -> float:
        """The tolerance in model units for a mesh whose bounding-box diagonal is ``diagonal``."""
        if self.tolerance_abs is not None:
            return float(self.tolerance_abs)
        return float(self.tolerance) / 100.0 * float(diagonal)

    def deviation_length(self, diagonal: float) -> Optional[float]:
        """The enforced max deviation in model units, or None when not enforced."""
        if self.max_deviation_abs is not None:
            return float(self.max_deviation_abs)
        if self.max_deviation is not None:
            return float(self.max_deviation) / 100.0 * float(diagonal)
        return None


def _coerce(spec: OptionSpec, value: Any) -> tuple[Any, Optional[str]]:
    """Return (value, None) or (None, problem sentence)."""
    if value is None:
        if spec.optional:
            return None, None
        return None, f"{spec.name} must be given (it has no 'unused' value)"
    if spec.type == "bool":
        if isinstance(value, bool):
            return value, None
        if isinstance(value, (int,)) and value in (0, 1):
            return bool(value), None
        if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.strip().lower() in ("true", "1", "yes"), None
        return None, f"{spec.name} must be true or false, got {value!r}"
    if spec.type in ("float", "int"):
        if isinstance(value, bool):
            return None, f"{spec.name} must be a number, got {value!r}"
        if isinstance(value, str):
            try:
                value = float(value.strip())
            except ValueError:
                return None, f"{spec.name} must be a number, got {value!r}"
        try:
            x = float(value)
        except (TypeError, ValueError):
            return None, f"{spec.name} must be a number, got {value!r}"
        except OverflowError:
            return None, f"{spec.name} must be finite, got a number too large for a float"
        if not math.isfinite(x):
            return None, f"{spec.name} must be finite, got {value!r}"
        if spec.type == "int":
            if x != int(x):
                return None, f"{spec.name} must be a whole number, got {value!r}"
            x = int(x)
        if spec.minimum is not None:
            if spec.exclusive_minimum and not x > spec.minimum:
                return None, f"{spec.name} must be > {spec.minimum:g}, got {value!r}"
            if not spec.exclusive_minimum and x < spec.minimum:
                return None, f"{spec.name} must be >= {spec.minimum:g}, got {value!r}"
        if spec.maximum is not None and x > spec.maximum:
            return None, f"{spec.name} must be <= {spec.maximum:g}, got {value!r}"
        return x, None
    if spec.type == "fixed":
        return _coerce_fixed(value)
    raise AssertionError(spec.type)


#: the largest vertex index any option accepts (meshes have fewer than 2**31 vertices)
MAX_INDEX = 2**31 - 1
#: the largest coordinate of a fixed point (squares of larger ones overflow float64)
MAX_COORDINATE = 1e150


def _coerce_fixed(value: Any) -> tuple[Any, Optional[str]]:
    """Fixed vertices: a list of vertex indices, or of 3D points (snapped later), not mixed."""
    try:
        if hasattr(value, "tolist"):
            value = value.tolist()
        items = list(value)
    except TypeError:
        return None, f"fixed must be a list of vertex indices or of [x, y, z] points, got {value!r}"
    out = []
    kinds = set()
    for it in items:
        if isinstance(it, bool):
            return None, f"fixed must hold vertex indices or points, got {it!r}"
        if isinstance(it, (int,)) or (hasattr(it, "__index__") and not hasattr(it, "__len__")):
            i = int(it)
            if i < 0:
                return None, f"fixed vertex indices must be >= 0, got {i}"
            if i > MAX_INDEX:
                return None, f"fixed vertex indices must be <= {MAX_INDEX}, got {str(i)[:40]}"
            out.append(i)
            kinds.add("index")
            continue
        if isinstance(it, float) and math.isfinite(it) and it == int(it):
            if not 0 <= it <= MAX_INDEX:
                return None, f"fixed vertex indices must be 0 .. {MAX_INDEX}, got {it!r}"
            out.append(int(it))
            kinds.add("index")
            continue
        try:
            p = [float(c) for c in it]
        except (TypeError, ValueError, OverflowError):
            return None, f"fixed must hold vertex indices or [x, y, z] points, got {it!r}"
        if len(p) != 3 or not all(math.isfinite(c) for c in p):
            return None, f"a fixed point must be 3 finite numbers, got {it!r}"
        if not all(abs(c) <= MAX_COORDINATE for c in p):  # its squared distances would overflow
            return None, (f"a fixed point's coordinates must be within +-{MAX_COORDINATE:g}, "
                          f"got {it!r}")
        out.append(tuple(p))
        kinds.add("point")
    if len(kinds) > 1:
        return None, "fixed must be all vertex indices or all points, not a mix"
    return tuple(out), None


def parse_options(options: Optional[Mapping[str, Any]] = None, **kwargs: Any) -> Options:
    """Check and complete options.  Unknown names and bad values raise :class:`OptionsError`
    listing every problem at once; ``None`` for an optional option means unused."""
    merged: dict = {}
    if options:
        if isinstance(options, Options):
            merged.update(options.to_dict())
        elif isinstance(options, Mapping):
            merged.update(options)
        else:
            raise OptionsError([f"options must be a mapping of names to values, got {type(options).__name__}"])
    merged.update(kwargs)
    problems: list[str] = []
    values: dict = {}
    for name, value in merged.items():
        spec = SPEC_BY_NAME.get(name)
        if spec is None:
            known = ", ".join(s.name for s in OPTION_SPECS)
            problems.append(f"unknown option {name!r} (known: {known})")
            continue
        v, problem = _coerce(spec, value)
        if problem:
            problems.append(problem)
        else:
            values[name] = v
    if not problems:
        mc = values.get("max_classes", SPEC_BY_NAME["max_classes"].default)
        c = values.get("classes", SPEC_BY_NAME["classes"].default)
        if c > mc:
            problems.append(f"classes ({c}) must be <= max_classes ({mc})")
        if values.get("flips") and values.get("polygons"):
            problems.append("flips applies to triangle meshes; it cannot be used with polygons")
    if problems:
        raise OptionsError(problems)
    return Options(**values)


#: options that do not change the answer of a converged run (how long it may take)
RUN_ONLY = ("time_limit", "max_iterations")


def same_request(opts: Options, previous, but: tuple = ()) -> bool:
    """A previous Result was solved, and converged, with these very options (time budgets aside,
    and the options named in ``but``): it is the answer again (a warm start returns it at
    once)."""
    st = getattr(previous, "stats", None) or {}
    prev = st.get("options")
    if not isinstance(prev, dict) or not st.get("converged"):
        return False
    now = opts.to_dict()
    return set(prev) == set(now) and all(prev.get(k) == v for k, v in now.items()
                                         if k not in RUN_ONLY and k not in but)


def options_schema_json() -> dict:
    """JSON Schema of the options object (used by the OpenAPI document)."""
    props = {}
    for s in OPTION_SPECS:
        if s.type == "fixed":
            prop = {"type": "array", "description": s.help,
                    "items": {"oneOf": [{"type": "integer", "minimum": 0},
                                        {"type": "array", "items": {"type": "number"},
                                         "minItems": 3, "maxItems": 3}]}}
        else:
            t = {"float": "number", "int": "integer", "bool": "boolean"}[s.type]
            prop = {"type": [t, "null"] if s.optional else t, "description": s.help}
            if s.default is not None:
                prop["default"] = s.default
            if s.minimum is not None:
                if s.exclusive_minimum:
                    prop["exclusiveMinimum"] = s.minimum
                else:
                    prop["minimum"] = s.minimum
            if s.maximum is not None:
                prop["maximum"] = s.maximum
        props[s.name] = prop
    return {"type": "object", "additionalProperties": False, "properties": props}
