"""EQUICLASS_CI_STRICT=1 (set by .ci/run) turns the skips CI guarantees not to take into failures,
and leaves the others skips; the CPython 3.9 ones only while EQUICLASS_CI_NO_PYTHON39 does not say
why no 3.9 could be had."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

CASES = Path(__file__).with_name("strict_cases.py")


def outcomes(**env) -> dict:
    e = {k: v for k, v in os.environ.items() if not k.startswith("EQUICLASS_CI_")}
    e.update(env)
    p = subprocess.run([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", str(CASES)],
                       capture_output=True, text=True, timeout=120, env=e, cwd=CASES.parent)
    got = {}
    for name, word in re.findall(r"::(test_\w+) (PASSED|FAILED|ERROR|SKIPPED)", p.stdout):
        got[name] = word
    assert len(got) == 4, p.stdout
    return got


@pytest.mark.parametrize("no39", [None, "no CPython 3.9 could be installed"])
def test_strict_ci_fails_the_guaranteed_skips(no39):
    env = {"EQUICLASS_CI_STRICT": "1"}
    if no39:
        env["EQUICLASS_CI_NO_PYTHON39"] = no39
    got = outcomes(**env)
    assert got["test_reads_shared"] == "FAILED"
    assert got["test_needs_chromium"] in ("FAILED", "ERROR")      # a skipif fails at set-up
    assert got["test_needs_python39"] == ("SKIPPED" if no39 else "FAILED")
    assert got["test_needs_fork"] == "SKIPPED"


def test_outside_ci_they_skip():
    assert set(outcomes().values()) == {"SKIPPED"}
