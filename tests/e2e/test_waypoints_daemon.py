"""A tool path through waypoints with blends through the real path, on a third-party URDF arm: the
KUKA iiwa 14 of rtb-data (7 joints) in rakcd's config and as sim-puma's arm (``--robot``), rakcd
driving sim-puma over a pty.

From the arm's pose, a ``waypoints`` job: three legs (100 mm, 100 mm, 112 mm) with 30 and 40 mm
blends at the two inner waypoints and a 10 deg turn of the tool on the last leg, timed by toppra
within 100 mm/s and 800 mm/s^2. The measured joints (``q_meas_*``) through the arm's forward
kinematics: the tool passes each inner waypoint at the blend's distance from it (the parabola's
vertex, r/2 sin(alpha/2)) without stopping, and ends at the last pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
pytest.importorskip("toppra", reason="needs the 'paths' extra: pip install 'rakcd[paths]'")
rtbdata = pytest.importorskip("rtbdata", reason="needs the test extra's URDF reference (rtb-data)")

from support.daemonruns import telemetry  # noqa: E402
from rakcd.core.lie import rotation_error, rotation_vector, rotvec_to_matrix  # noqa: E402
from rakcd.core.posture import Posture  # noqa: E402
from rakcd.core.tasks import PositionTask, RotationVectorTask  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402
from rakcd.testing.testbed import Testbed  # noqa: E402

IIWA = Path(rtbdata.__file__).parent / "xacro/kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf"
ROBOT = f"{IIWA}:base_link:tool0"
START = [10, 30, -10, -60, 20, 70, 0]
#: the waypoints from the start pose (mm) and the blend radius at each inner one (mm)
OFFSETS = np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, -50]], dtype=float)
BLENDS = {1: 30.0, 2: 40.0}


def _job(p0: np.ndarray, r0: np.ndarray) -> str:
    pts = p0 * 1e3 + OFFSETS
    rv = [round(float(v), 6) for v in np.degrees(r0)]
    end = rotation_vector(_end_rotation(r0))          # the last orientation as an axis and an angle
    axis = [round(float(v), 9) for v in end / np.linalg.norm(end)]
    deg = round(math.degrees(float(np.linalg.norm(end))), 9)
    lines = [f"      - {{position_mm: {[round(float(v), 6) for v in pts[0]]}, rotvec_deg: {rv}}}",
             f"      - {{position_mm: {[round(float(v), 6) for v in pts[1]]}, blend_mm: {BLENDS[1]}}}",
             f"      - {{position_mm: {[round(float(v), 6) for v in pts[2]]}, blend_mm: {BLENDS[2]}}}",
             f"      - {{position_mm: {[round(float(v), 6) for v in pts[3]]}, axis: {axis}, deg: {deg}}}"]
    return ("name: blended square\ntasks:\n  - {type: position}\n  - {type: orientation}\n"
            "criterion: joint_limits\ncontroller: {kp: 50}\ntrajectory:\n  - type: waypoints\n"
            "    speed_mm_s: 100\n    accel_mm_s2: 800\n    points:\n" + "\n".join(lines) + "\n")


def _end_rotation(r0: np.ndarray) -> np.ndarray:
    """The last waypoint's orientation: the start's turned 10 deg about the base's z axis."""
    c, s = math.cos(math.radians(10)), math.sin(math.radians(10))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ rotvec_to_matrix(r0)


@pytest.mark.smoke("a waypoints job with blends, timed by toppra, on a URDF arm through rakcd and sim-puma")
def test_a_blended_waypoints_job_passes_its_waypoints_without_stopping(tmp_path: Path) -> None:
    post = Posture(load_robot(ROBOT), [PositionTask(), RotationVectorTask()])
    x0 = post.x(np.radians(START))
    p0, r0 = x0[:3], x0[3:6]
    with Testbed(base_dir=tmp_path, config={"robot": ROBOT},
                 sim_args=[f"--robot={ROBOT}", "--start-deg=" + ",".join(map(str, START))]) as tb:
        up = tb.request("upload", name="square.yaml", format="yaml", content=_job(p0, r0))
        assert up["ok"], up
        run_id = tb.call("start", job_id=up["result"]["job_id"])["run_id"]
        tb.wait_state("MOVING", "IDLE")
        st = tb.wait_state("IDLE", "FAULT", timeout=30)
        assert st["state"] == "IDLE" and st["cause"] == "MOTION_DONE", st
        cols, rows = telemetry(tb, run_id)
    qi = [cols.index(f"q_meas_{j}") for j in range(1, 8)]
    ti = cols.index("wall_s")
    data = np.array([[r[ti]] + [r[i] for i in qi] for r in rows if all(np.isfinite(r[i]) for i in qi)])
    t, poses = data[:, 0], np.array([post.x(q) for q in data[:, 1:]])
    p = poses[:, :3]
    corners = p0 + OFFSETS / 1e3
    report = []
    for k, r in BLENDS.items():
        a, b = corners[k] - corners[k - 1], corners[k + 1] - corners[k]
        alpha = math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
        expect = r / 2 * math.sin(alpha / 2)                       # mm: the blend's closest point
        d = np.linalg.norm(p - corners[k], axis=1) * 1e3
        i = int(np.argmin(d))
        lo, hi = max(i - 10, 0), min(i + 10, len(t) - 1)            # 20 rows: ~40 ms around it
        speed = np.linalg.norm(p[hi] - p[lo]) / (t[hi] - t[lo]) * 1e3
        report.append(f"waypoint {k}: closest {d[i]:.2f} mm (blend {expect:.2f} mm), {speed:.1f} mm/s")
        assert abs(d[i] - expect) < 1.5, report
        assert speed > 20.0, report                                   # through it, not stopped
    err = np.linalg.norm(p[-1] - corners[-1]) * 1e3
    turn = math.degrees(np.linalg.norm(rotation_error(_end_rotation(r0), rotvec_to_matrix(poses[-1, 3:6]))))
    print(f"[waypoints] iiwa 14: {'; '.join(report)}; end {err:.3f} mm, {turn:.4f} deg from the last pose")
    assert err < 0.5 and turn < 0.05
