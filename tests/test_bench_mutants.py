"""``bench/bench_mutants.py`` plants wrong answers to show which tests notice them.  A mutant whose
function has moved from under it changes nothing and would be reported as survived every test;
each mutant must change what its consumers read (a result's field, a Hops answer's Mesh, the REST
JSON, the nesting, the DXF sheets, the cut list), checked here on a small example in a process of its own with the mutant installed."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import bench_mutants  # noqa: E402


@pytest.mark.parametrize("mutant", sorted(bench_mutants.MUTANTS))
def test_every_mutant_is_planted(mutant):
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        (site / "sitecustomize.py").write_text(bench_mutants.SITECUSTOMIZE)
        assert bench_mutants.check_planted(mutant, site) == ""


def test_a_mutant_that_changes_nothing_is_not_planted():
    """The check itself: with the Hops mutant made a no-op (its sitecustomize plants nothing),
    the check says so."""
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        (site / "sitecustomize.py").write_text(bench_mutants.SITECUSTOMIZE.replace(
            "bench_mutants.install(", "(lambda name: None)("))
        assert "not the input" in bench_mutants.check_planted("hops_mesh_is_input", site)
