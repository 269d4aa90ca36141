"""`rakc sim` as a user runs it, the console script in a subprocess: the offline run of Example 1
Case A prints its tracking table; its help names its usage. (The offline core's own tests:
tests/unit/test_core_simulate.py.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
EXAMPLE = REPO / "examples" / "ex1_case_a_100ms.yaml"


def test_sim_passthrough() -> None:
    r = subprocess.run([str(BIN / "rakc"), "sim", str(EXAMPLE)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "x (mm)" in r.stdout
    r = subprocess.run([str(BIN / "rakc"), "sim", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "usage: rakc sim" in r.stdout
