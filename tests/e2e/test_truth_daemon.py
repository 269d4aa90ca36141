"""The arm's truth beside the controller's, through the real path: rakcd driving sim-puma (the
iiwa14, 7 joints) over a kernel pty, a tool-down job whose orientation passes 180 deg twice (the
flange tilts 10 deg about y and back through straight down to 10 deg the other way) while the tool
moves 80 mm along a line.

Checked: the CSV header and the MCAP schema carry both errors (``err_cmd_*``, the controller's from
the set-points; ``err_meas_*``, from the measured joints) and the joint following error;
``rakc status --json`` during the run has both; the run record has both maxima; the measured error
is the FK of the measured joints (recomputed here from the CSV's own q_meas); and no angle column
of the CSV, the MCAP posture channel or the arrays ``rakc report`` plots steps by more than 10 deg
between consecutive cycles. The pure functions: tests/unit/test_truth.py.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap", reason="needs the 'mcap' extra: pip install 'rakcd[mcap]'")

from rakcd.cli.telemetry import telemetry_arrays  # noqa: E402
from rakcd.core.job.parse import parse_job  # noqa: E402
from rakcd.testing.testbed import RequestFailed, Testbed  # noqa: E402
from support.daemonruns import telemetry  # noqa: E402
from support.mcapread import read_mcap  # noqa: E402

pytestmark = pytest.mark.smoke("the measured errors and continuous angles of a job run that "
                               "passes 180 deg, in the CSV, the MCAP, status and the run record")

TOOL_DOWN = "0,30,0,-60,0,90,0"
JOB = """\
name: iiwa14 line and tilt through straight down
robot: iiwa14
tasks:
  - {type: position, point: flange}
  - {type: orientation}
criterion: joint_limits
trajectory:
  - {type: cycloidal, rows: [x, y, z], by: [80, 0, -40], duration_s: 3}
  - {type: cycloidal, rows: [rx, ry, rz], by: [0, 10, 0], duration_s: 1}
  - {type: cycloidal, rows: [rx, ry, rz], by: [0, -20, 0], duration_s: 2, start_s: 1}
duration_s: 3.5
"""
STEP_DEG = 10.0


def _max_step_deg(a: np.ndarray) -> float:
    """The largest change (deg) between consecutive finite values of each column of ``a`` (rad)."""
    worst = 0.0
    for col in np.atleast_2d(a.T):
        v = col[np.isfinite(col)]
        if len(v) > 1:
            worst = max(worst, float(np.degrees(np.max(np.abs(np.diff(v))))))
    return worst


def _start(tb: Testbed, job_id: str) -> str:
    """Start the job; reset first when a host stall has tripped the servo's 20 ms watchdog
    (this shared VM's, environmental) while idle."""
    for _ in range(3):
        if tb.status()["state"] == "FAULT":
            tb.call("reset")
            tb.wait_state("IDLE", timeout=30)
        try:
            return tb.call("start", job_id=job_id)["run_id"]
        except RequestFailed as exc:
            if "FAULT" not in str(exc):
                raise
    raise AssertionError("the daemon kept faulting before the start (host stalls)")


def _run_json(tb: Testbed, *args: str) -> dict:
    env = dict(os.environ, RAKCD_SOCKET=tb.socket)
    out = subprocess.run([sys.executable, "-m", "rakcd.cli.main", *args], capture_output=True,
                         text=True, timeout=60, env=env)
    assert out.returncode == 0, (out.stderr, out.stdout)
    return json.loads(out.stdout)


def test_a_job_through_180_deg_reports_both_errors_and_continuous_angles(tmp_path: Path) -> None:
    with Testbed(base_dir=tmp_path, config={"robot": "iiwa14"},
                 sim_args=["--robot", "iiwa14", f"--start-deg={TOOL_DOWN}"]) as tb:
        up = tb.request("upload", name="tilt.yaml", format="yaml", content=JOB)
        assert up["ok"], up
        run_id = _start(tb, up["result"]["job_id"])
        tb.wait_until(lambda s: (s.get("run") or {}).get("err_meas_mm") is not None,
                      timeout=30)
        st = _run_json(tb, "status", "--json")            # rakc status --json, mid-run
        run = st["run"]
        for key in ("err_cmd_mm", "err_cmd_mm_max", "err_meas_mm", "err_meas_mm_max",
                    "err_cmd_deg", "err_cmd_deg_max", "err_meas_deg", "err_meas_deg_max",
                    "follow_err_deg", "follow_err_deg_max"):
            assert key in run, (key, run)
        assert isinstance(run["err_meas_mm_max"], float) and len(run["follow_err_deg_max"]) == 7
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        deadline = time.monotonic() + 10
        run_dir = Path(tb.state_dir) / "runs" / run_id
        while True:
            meta = json.loads((run_dir / "meta.json").read_text())
            if meta["outcome"] != "running" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        # completed; or a fault when a host stall trips the servo's watchdog mid-run (environmental):
        # every recorded row is checked either way
        assert meta["outcome"] in ("completed", "fault"), (st, meta)
        done = meta["outcome"] == "completed"
        for key in ("err_cmd_mm_max", "err_meas_mm_max", "err_cmd_deg_max", "err_meas_deg_max"):
            assert isinstance(meta[key], float), (key, meta)
        assert len(meta["follow_err_deg_max"]) == 7 and "error_mm_max" not in meta

        with open(run_dir / "telemetry.csv", newline="") as f:
            table = list(csv.reader(f))
        head, body = table[0], np.array([[float(v) for v in r] for r in table[1:]])
        assert len(body) == meta["cycles"] and (len(body) == 1750 or not done)
        col = {c: i for i, c in enumerate(head)}
        rows = ("x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad")
        for kind in ("xd", "x", "err_cmd", "err_meas"):
            assert all(f"{kind}_{r}" in col for r in rows), (kind, head)
        assert [f"follow_err_{j}" for j in range(1, 8)] == \
            head[col["follow_err_1"]:col["follow_err_1"] + 7]

        # err_meas is the FK of the measured joints, err_cmd the controller's
        job = parse_job(JOB)
        post = job.posture()
        q_meas = body[:, [col[f"q_meas_{j}"] for j in range(1, 8)]]
        xd = body[:, [col[f"xd_{r}"] for r in rows]]
        want = post.errors(xd, post.values(q_meas))
        got = body[:, [col[f"err_meas_{r}"] for r in rows]]
        ok = np.isfinite(want).all(axis=1)
        np.testing.assert_allclose(got[ok], want[ok], atol=1e-9)
        q_ref = body[:, [col[f"q_ref_{j}"] for j in range(1, 8)]]
        follow = body[:, [col[f"follow_err_{j}"] for j in range(1, 8)]]
        np.testing.assert_allclose(follow, q_ref - q_meas, rtol=0, atol=2e-9, equal_nan=True)  # %.10g
        e_cmd = np.nanmax(np.abs(body[:, [col[f"err_cmd_{r}"] for r in rows[:3]]]))
        e_meas = np.nanmax(np.abs(got[:, :3]))
        print(f"[truth] iiwa14 line and tilt through 180 deg: max |err_cmd| {e_cmd * 1e3:.4f} mm, "
              f"max |err_meas| {e_meas * 1e3:.4f} mm; record {meta['err_cmd_mm_max']} / "
              f"{meta['err_meas_mm_max']} mm, following max "
              f"{max(v for v in meta['follow_err_deg_max'] if v is not None):.4f} deg")
        assert meta["err_meas_mm_max"] == pytest.approx(e_meas * 1e3, abs=1e-3)
        # the arm lags its set-points: what the arm did is not what the daemon meant (either
        # maximum may be the larger one; where the lag points decides)
        err_cmd = body[:, [col[f"err_cmd_{r}"] for r in rows[:3]]]
        lag_mm = np.nanmax(np.abs(got[:, :3] - err_cmd)) * 1e3
        assert lag_mm > 0.01, f"measured and commanded errors differ by {lag_mm:.6f} mm at most"

        # the orientation passed 180 deg: |xd| went beyond it, and no angle column jumps
        ori = [col[f"{k}_{r}"] for k in ("xd", "x") for r in rows[3:]]
        theta_d = np.degrees(np.linalg.norm(body[:, [col[f"xd_{r}"] for r in rows[3:]]], axis=1))
        assert theta_d.max() > 185 and (theta_d.min() < 175 or not done)
        assert _max_step_deg(body[:, ori]) < STEP_DEG
        x_meas = np.array([post.nearest_branch(post.values(q_meas[i:i + 1]), xd[i:i + 1])[0]
                           for i in range(len(q_meas))])
        assert _max_step_deg(x_meas[ok, 3:]) < STEP_DEG   # what err_meas compares, too

        # MCAP: both errors in the posture schema, the following error in the feedback's
        msgs, schemas, _ = read_mcap(run_dir / "telemetry.mcap")
        props = schemas["/rakcd/posture"]["properties"]
        assert {"xd", "x", "err_cmd", "err_meas"} <= set(props)
        assert list(props["err_meas"]["properties"]) == list(rows)
        assert "follow_err_rad" in schemas["/rakcd/feedback"]["properties"]
        post_msgs = [m for _, m in msgs["/rakcd/posture"]]
        assert len(post_msgs) == len(body)
        mc = np.array([[np.nan if m[k][r] is None else m[k][r] for k in ("xd", "x") for r in rows[3:]]
                       for m in post_msgs])
        assert _max_step_deg(mc) < STEP_DEG

        # the arrays rakc report plots (telemetry pages -> telemetry_arrays)
        cols, prow = telemetry(tb, run_id)
        arrays = telemetry_arrays(cols, prow)
        assert arrays["err_cmd"].shape == arrays["err_meas"].shape == (len(body), 6)
        assert _max_step_deg(arrays["xd"][:, 3:]) < STEP_DEG
        assert _max_step_deg(arrays["x"][:, 3:]) < STEP_DEG
        assert math.isfinite(float(np.nanmax(arrays["err_meas"])))
