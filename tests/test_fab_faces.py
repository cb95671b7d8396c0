"""One writer per output and one ``nest`` for both face models, and the fab package as a tree."""
import ast
import json
from pathlib import Path

import pytest

import equiclass.fab as fab
from equiclass import discretize
from equiclass.core import polygon_examples as E
from equiclass.fab import NestingError, fabrication_files, nest
from fab_support import congruent_result

FAB = Path(fab.__file__).resolve().parent


@pytest.fixture(scope="module")
def quads():
    V, F = E.mixed_grid(5, 5, "wavy", size=3000.0)
    return discretize(V, F, polygons=True, tolerance=0.1, time_limit=30)


@pytest.fixture(scope="module")
def tris():
    return congruent_result([(1000.0, 1100.0, 1200.0), (800.0, 800.0, 800.0)], [30, 12], [10, 0], seed=2)


@pytest.mark.parametrize("which", ["tris", "quads"])
def test_both_face_models_get_the_same_files(which, request):
    r = request.getfixturevalue(which)
    files, layout, report = fabrication_files(r, sheet=(3210, 6000), kerf=3, margin=20, spacing=5,
                                              method="shelves")
    sheets = [k for k in files if k.startswith("sheets/")]
    assert {k.rsplit(".", 1)[1] for k in sheets} == {"dxf", "svg"}
    assert len(sheets) == 2 * layout.n_sheets == 2 * report["sheets"]
    assert report["method"] == "shelves" == json.loads(files["nesting.json"])["method"]
    assert len(layout.parts) == len(r.labels)
    for k in sheets:
        if k.endswith(".svg"):            # the margin frame, dashed, on every sheet
            assert 'fill="none" stroke="#aaa" stroke-dasharray' in files[k]
            assert 'x="20" y="20" width="3170" height="5960"' in files[k]


@pytest.mark.parametrize("which", ["tris", "quads"])
def test_an_unknown_method_is_refused_for_both(which, request):
    with pytest.raises(NestingError, match="method"):
        nest(request.getfixturevalue(which), method="magic")
    with pytest.raises(NestingError, match="method"):
        fabrication_files(request.getfixturevalue(which), method="magic")


def _package_imports(path: Path):
    """(module-level imports of other fab modules, function-local ones) of a fab module."""
    tree = ast.parse(path.read_text())
    top, local = set(), set()

    def names(node):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            return [node.module] if node.module else [a.name for a in node.names]
        return []

    for node in tree.body:
        top.update(names(node))
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                local.update(names(sub))
    return top, local


def test_fab_is_a_tree():
    """fab's modules import each other at the top only, and the imports form no circle."""
    graph = {}
    for path in FAB.glob("*.py"):
        top, local = _package_imports(path)
        assert not local, f"{path.name} imports {sorted(local)} inside a function"
        graph[path.stem] = top - {"__init__"}
    assert {"layout", "nesting", "polygons", "output"} <= set(graph)
    done, busy = set(), []

    def visit(m):
        assert m not in busy, f"import circle: {' -> '.join(busy + [m])}"
        if m in done:
            return
        busy.append(m)
        for n in graph.get(m, ()):
            visit(n)
        busy.pop()
        done.add(m)

    for m in graph:
        visit(m)
    assert graph["layout"] == set()                  # the bottom of the tree
