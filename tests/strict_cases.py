"""Skips of each kind, run by test_ci_strict.py in a pytest of its own (not collected otherwise:
the name does not start with test_)."""
import pytest


def test_reads_shared():
    pytest.skip("../shared reference files not present")


@pytest.mark.skipif(True, reason="needs Chromium (Debian package chromium)")
def test_needs_chromium():
    pass


def test_needs_python39():
    pytest.skip("no CPython 3.9 on this machine (set PYTHON39 to one)")


def test_needs_fork():
    pytest.skip("needs fork to pass a patched engine to the workers")
