"""The package's modules import each other without circles: the static import graph, read from
the source (every ``import`` and ``from ... import`` statement, function-local ones included, since
a function-local import that only hides a circle is still a circle), is a DAG.

``ALLOWED`` lists circles being taken apart; it may only shrink: a circle found must lie inside
one of them, and an entry goes when its circle is gone.  It is empty: the graph is a DAG."""
from __future__ import annotations

import ast
import functools
from pathlib import Path

import equiclass

PACKAGE = Path(equiclass.__file__).resolve().parent

#: circles that remain for now (each a set of modules); remove an entry once its circle is gone
#: (the circles of app/executor-dask_executor, cluster-io/batch, core/pipeline-polypipeline and
#: the five fab modules are gone)
ALLOWED: tuple = ()


@functools.lru_cache(maxsize=None)
def tree_of(path: Path) -> ast.Module:
    """The parsed source of a module (parsed once for every test here)."""
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


@functools.lru_cache(maxsize=None)
def module_names() -> dict:
    """module name -> file, for every module of the package."""
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = list(f.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def imports_of(name: str, path: Path, modules: dict) -> set:
    """The package's modules that ``name`` imports anywhere in its source."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree_of(path)):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    found.add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)] if node.level > 1 else here
                mod = ".".join(base + (node.module.split(".") if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:   # ``from . import cluster`` imports the module cluster
                if f"{mod}.{a.name}" in modules:
                    found.add(f"{mod}.{a.name}")
                elif mod in modules:
                    found.add(mod)
    found.discard(name)
    return found


@functools.lru_cache(maxsize=None)
def import_graph() -> dict:
    modules = module_names()
    return {n: imports_of(n, p, modules) for n, p in modules.items()}


def circles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_reader_sees_every_kind_of_import():
    g = import_graph()
    assert "equiclass.batch.jobs" in g["equiclass.batch.cluster"]         # from .jobs import x
    assert "equiclass.batch.cluster" in g["equiclass.batch.run"]          # from . import cluster
    assert "equiclass.core.kernels" in g["equiclass.cli"]                 # inside a function
    assert "equiclass.core.options" in g["equiclass.batch.jobs"]          # from ..core.options
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]


def test_the_package_imports_without_circles():
    found = circles(import_graph())
    outside = [sorted(c) for c in found if not any(c <= a for a in ALLOWED)]
    assert outside == [], f"import circles: {outside}"


#: the layers, bottom up: a module imports only from its own layer or those below it (the package's
#: ``__init__`` and ``__main__`` stand above them all)
LAYERS = (("equiclass.files", "equiclass.core"), ("equiclass.fab",), ("equiclass.io",),
          ("equiclass.batch",), ("equiclass.app",), ("equiclass.cli",))


def _layer(module: str):
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def test_no_module_imports_from_a_layer_above_its_own():
    g = import_graph()
    up = sorted((a, b) for a, targets in g.items() for b in targets
                if _layer(a) is not None and _layer(b) is not None and _layer(b) > _layer(a))
    assert up == [], f"imports against the layers {LAYERS}: {up}"
    assert all(_layer(m) is not None for m in module_names()
               if m not in ("equiclass", "equiclass.__main__"))


#: what a function may import where it is used, not at its module's top: the optional extras and
#: the dependencies a light import of the package does not load (``import equiclass`` and
#: ``equiclass --help`` load no scipy, numba or rhino3dm)
DEFERRED_THIRD_PARTY = {"dask", "distributed", "ezdxf", "igl", "matplotlib", "mpl_toolkits",
                        "numba", "rhino3dm", "scipy", "waitress"}
#: standard-library modules the command line imports in the function that needs them: every
#: subcommand module loads for ``equiclass --help`` (ctypes and subprocess cost it 7%)
CLI_DEFERRED = {"ctypes", "ipaddress", "signal", "subprocess"}


@functools.lru_cache(maxsize=None)
def local_imports():
    """(module, line, the imported top-level name, whether it is the package's own) for every
    import inside a function."""
    out = []
    for name, path in module_names().items():
        tree = tree_of(path)
        seen = set()
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in seen:
                    continue
                seen.add(node.lineno)
                if isinstance(node, ast.Import):
                    tops = [a.name.split(".")[0] for a in node.names]
                else:
                    tops = ["equiclass" if node.level else (node.module or "").split(".")[0]]
                out += [(name, node.lineno, t, t == "equiclass") for t in tops]
    return tuple(out)


def test_function_local_imports_are_only_of_what_a_light_import_must_not_load():
    """The standard library and numpy are imported at the top of a module (a function-local
    import of them saves nothing); a function imports only the package's own modules (the layers
    the engine, the writers or a subcommand load late), the deferred third-party modules above,
    or, in the command line, the deferred standard-library ones."""
    bad = [f"{m}:{line} imports {t}" for m, line, t, own in local_imports()
           if not own and t not in DEFERRED_THIRD_PARTY
           and not (m.startswith("equiclass.cli") and t in CLI_DEFERRED)]
    assert bad == [], "imports to move to the module top: " + ", ".join(bad)
    assert any(t == "rhino3dm" for _, _, t, _ in local_imports())   # the reader sees them


def test_no_function_imports_again_what_its_module_imports_at_the_top():
    again = []
    for name, path in module_names().items():
        tree = tree_of(path)
        top = {ast.dump(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))}
        top_names = {a.asname or a.name for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))
                     for a in n.names}
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)) and (
                            ast.dump(node) in top
                            or all((a.asname or a.name) in top_names for a in node.names)):
                        again.append(f"{name}:{node.lineno}")
    assert again == [], f"imported again inside a function: {sorted(set(again))}"
