"""Fabrication output of real engine results: labels follow the engine's panels and mirror flags."""
import json

import numpy as np
import pytest

import equiclass
from equiclass.core import examples as ex
from equiclass.core.result import dumps
from equiclass.fab import nest, panel_labels, write_fabrication
from fab_checks import check_layout


@pytest.fixture(scope="module")
def dome():
    V, F = ex.paraboloid_dome(8)
    return equiclass.discretize(V, F, tolerance=0.5, max_classes=8)


def test_labels_match_the_engine_panels(dome):
    labs = panel_labels(dome)
    assert len({lab.text for lab in labs}) == len(dome.faces)
    for lab in labs:
        c = dome.classes[lab.class_id]
        panel = np.asarray(dome.panels[lab.face])[list(lab.corners)]
        assert np.allclose(np.linalg.norm(panel[[1, 2, 0]] - panel, axis=1), c.edge_lengths, atol=1e-9)
        if len(set(np.round(c.edge_lengths, 9))) == 3:
            # the engine's mirror flag: corners A, B, C run against the face's winding
            k = lab.corners
            assert ((k[1] - k[0]) % 3 == 1) != lab.mirrored


def test_engine_result_nests(dome, tmp_path):
    lay = nest(dome, sheet=(3.0, 3.0), kerf=0.004, margin=0.02, spacing=0.01, units="m")
    check_layout(lay, dome)
    for c, row in zip(dome.classes, lay.classes):
        assert row["quantity"] == c.count and row["mirrored"] == c.mirrored
    # and through the saved JSON, as `equiclass nest` reads it
    from equiclass.cli import main
    p = tmp_path / "dome.json"
    p.write_text(dumps(dome))
    assert main(["nest", str(p), "-o", str(tmp_path / "cut"), "--sheet", "3x3", "--kerf", "0.004",
                 "--margin", "0.02", "--spacing", "0.01", "--units", "m", "-q"]) == 0
    rep = json.loads((tmp_path / "cut" / "nesting.json").read_text())
    assert rep["sheets"] == lay.n_sheets and rep["parts"] == len(dome.faces)
    direct = write_fabrication(dome, tmp_path / "direct", sheet=(3.0, 3.0), kerf=0.004, margin=0.02,
                               spacing=0.01, units="m")
    assert direct["yield"] == pytest.approx(rep["yield"])
