"""A third-party URDF arm through the real path: rakcd driving sim-puma over a kernel pty.

The UR5 of example-robot-data has 6 joints, like the emulated servo (a 7-joint arm needs the
emulator of issue 14 §3). Its classic pose (0, -90, 90, -90, -90, 0) deg points the tool straight
down, a 180 deg rotation: the job holds that orientation (rotation-vector task, the default) while
the tool moves 88 mm, through the daemon, the servo protocol and the emulator.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

pytest.importorskip("yourdfpy")
try:
    ERD = Path(importlib.metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots"))
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data (test extra) is not installed", allow_module_level=True)
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"

from rakcd.testing.testbed import Testbed  # noqa: E402

JOB = """\
name: ur5 tool-down line
tasks:
  - {type: position}
  - {type: orientation}
trajectory:
  - {type: cycloidal, rows: [x, y, z], by: [60, -40, -50], duration_s: 2}
duration_s: 2.5
"""


def test_a_urdf_arm_runs_a_job_through_the_daemon_and_the_emulator(tmp_path: Path) -> None:
    robot = f"{UR5}:base_link:tool0"
    with Testbed(base_dir=tmp_path, config={"robot": robot}, sim_args=["--start-deg=0,-90,90,-90,-90,0"]) as tb:
        up = tb.request("upload", name="ur5.yaml", format="yaml", content=JOB)
        assert up["ok"], up
        run_id = tb.call("start", job_id=up["result"]["job_id"])["run_id"]
        tb.wait_state("MOVING", "IDLE")
        st = tb.wait_state("IDLE", timeout=60)
        assert st["cause"] == "MOTION_DONE", st
        rows, cols = [], []
        while True:
            r = tb.call("telemetry", run_id=run_id, offset=len(rows), limit=5000)
            cols, rows = r["columns"], rows + r["rows"]
            if len(rows) >= r["total"] or not r["rows"]:
                break
        assert len(rows) == 1250
        pos = [cols.index(f"e_{k}") for k in (1, 2, 3)]
        ori = [cols.index(f"e_{k}") for k in (4, 5, 6)]
        assert max(sum(r[i] ** 2 for i in pos) ** 0.5 for r in rows) <= 0.5e-3
        assert max(sum(r[i] ** 2 for i in ori) ** 0.5 for r in rows) <= 0.1 * 3.141592653589793 / 180
        moved = [rows[-1][cols.index(f"x_{k}")] - rows[0][cols.index(f"x_{k}")] for k in (1, 2, 3)]
        assert moved == pytest.approx([0.060, -0.040, -0.050], abs=0.5e-3)
