"""A spin about the tool's own axis through the real path, on a third-party URDF arm: the KUKA
iiwa 14 of rtb-data (7 joints) in rakcd's config and as sim-puma's arm (``--robot``), rakcd
driving sim-puma over a pty.

From three start poses (a ``movej`` to each): a 30 deg ``rotate`` about the tool's z axis
(``frame: tool``) in 4 s. Each telemetry row's set-point (``q_cmd_*``, what the servo was sent)
through the arm's forward kinematics: the tool's z axis stays within 0.01 deg of where it pointed
at the start, and the tool has turned 30 deg about it. The measured joints (``q_meas_*``, the
servo's FEEDBACK) keep it within 0.1 deg: the emulated servo's joints lag their set-points by
different amounts while they accelerate (up to 0.05 deg of tilt measured at the third pose).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
rtbdata = pytest.importorskip("rtbdata", reason="needs the test extra's URDF reference (rtb-data)")

from support.daemonruns import telemetry  # noqa: E402
from rakcd.core.lie import rotvec_to_matrix  # noqa: E402
from rakcd.core.tasks import PositionTask, RotationVectorTask  # noqa: E402
from rakcd.core.posture import Posture  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402
from rakcd.testing.testbed import Testbed  # noqa: E402

IIWA = Path(rtbdata.__file__).parent / "xacro/kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf"
ROBOT = f"{IIWA}:base_link:tool0"
POSES = ([10, 30, -10, -60, 20, 70, 0], [-30, 50, 20, -80, -40, 40, 30], [45, -20, 30, -100, 60, 90, -45])
SPIN = """name: spin about the tool axis
tasks:
  - {type: position}
  - {type: orientation}
criterion: joint_limits
controller: {kp: 50}
trajectory:
  - {type: rotate, axis: [0, 0, 1], frame: tool, deg: 30, duration_s: 4}
duration_s: 4.5
"""


def _tilt_turn(post: Posture, cols: list[str], rows: list[list], key: str) -> tuple[float, float]:
    """(largest tilt of the tool z axis from its first row's, deg; the turn from the first row to
    the last, deg) of the joints ``key``_1..7 through the forward kinematics."""
    qi = [cols.index(f"{key}_{j}") for j in range(1, 8)]
    R = [rotvec_to_matrix(post.x(np.array([r[i] for i in qi]))[3:6]) for r in rows
         if all(np.isfinite(r[i]) for i in qi)]
    z0 = R[0][:, 2]
    tilt = max(math.degrees(math.acos(min(1.0, float(r[:, 2] @ z0)))) for r in R)
    turn = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R[0].T @ R[-1]) - 1) / 2))))
    return tilt, turn


def _spins(poses: tuple, tmp_path: Path) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Per spin: ((tilt, turn) of the set-points, (tilt, turn) of the measured joints), deg."""
    start = ",".join(str(v) for v in poses[0])
    robot = load_robot(ROBOT)
    post = Posture(robot, [PositionTask(), RotationVectorTask()])
    out = []
    with Testbed(base_dir=tmp_path, config={"robot": ROBOT},
                 sim_args=[f"--robot={ROBOT}", f"--start-deg={start}"]) as tb:
        for pose in poses:
            if tb.status()["joints_deg"] != pytest.approx(pose, abs=0.05):
                tb.call("movej", joints_deg=pose, duration_s=3.0)
                assert tb.wait_state("IDLE", timeout=30)["cause"] == "MOTION_DONE"
                time.sleep(0.5)   # MOTION_DONE within 0.1 deg of the target: let the servo settle
            up = tb.request("upload", name="spin.yaml", format="yaml", content=SPIN)
            assert up["ok"], up
            run_id = tb.call("start", job_id=up["result"]["job_id"])["run_id"]
            tb.wait_state("MOVING", "IDLE")
            st = tb.wait_state("IDLE", timeout=30)
            assert st["cause"] == "MOTION_DONE", st
            cols, rows = telemetry(tb, run_id)
            out.append((_tilt_turn(post, cols, rows, "q_cmd"), _tilt_turn(post, cols, rows, "q_meas")))
    return out


@pytest.mark.smoke("a rotate segment about the tool axis on a URDF arm through rakcd and sim-puma")
def test_a_spin_about_the_tool_axis_keeps_the_axis_on_a_urdf_arm(tmp_path: Path) -> None:
    (cmd, meas), = _spins(POSES[:1], tmp_path)
    assert cmd[0] < 0.01 and cmd[1] == pytest.approx(30.0, abs=0.05), cmd
    assert meas[0] < 0.1 and meas[1] == pytest.approx(30.0, abs=0.05), meas


def test_the_spin_from_three_start_poses_keeps_the_tool_axis(tmp_path: Path) -> None:
    got = _spins(POSES, tmp_path)
    assert len(got) == 3
    for cmd, meas in got:
        assert cmd[0] < 0.01 and cmd[1] == pytest.approx(30.0, abs=0.05), got
        assert meas[0] < 0.1 and meas[1] == pytest.approx(30.0, abs=0.05), got
    print(f"[rotate] iiwa 14 URDF, 3 start poses, tool z tilt: set-points "
          f"{[round(c[0], 4) for c, _ in got]} deg, measured {[round(m[0], 4) for _, m in got]} deg")
