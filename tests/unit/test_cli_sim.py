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


def test_the_set_point_acceleration_line_says_when_the_model_has_no_limits() -> None:
    """A robot model with acceleration limits (the PUMA): the largest set-point acceleration over
    them; one without (the iiwa14's DH model): said, with who bounds the stream then."""
    from rakcd.cli.sim import format_details
    from rakcd.io.jobs import load_job
    from rakcd.offline.simulate import simulate

    puma = format_details([simulate(load_job(EXAMPLE))])
    assert "max set-point accel    0.9" in puma and "no acceleration limits" not in puma
    iiwa = load_job(REPO / "examples" / "iiwa14_waypoints.yaml")
    text = format_details([simulate(iiwa)])
    assert "max set-point accel    - (the robot model has no acceleration limits" in text
    assert "the daemon bounds the stream by the servo's declared ones" in text
