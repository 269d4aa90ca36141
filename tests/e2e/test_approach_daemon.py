"""Getting to a job's start through the real path: rakcd driving sim-puma (the UR5 of
example-robot-data as both rakcd's model and the servo's arm) over a pty.

A job with absolute targets (``samples`` with ``absolute: true``) whose first target is another
pose than the arm's: the upload stores it with a warning naming the distance and ``approach``; a
plain ``start`` is refused saying the same; ``rakc start JOB --approach`` moves the arm there by a
joint move (inverse kinematics of the first target) and runs the job, which tracks it. A job
with ``start_deg`` and a relative trajectory: ``--approach`` goes to ``start_deg`` first.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
try:
    ERD = Path(importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots"))
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data (test extra) is not installed", allow_module_level=True)

from support.daemonruns import telemetry  # noqa: E402
from rakcd.core.posture import Posture  # noqa: E402
from rakcd.core.tasks import PositionTask, RotationVectorTask  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402
from rakcd.testing.testbed import Testbed  # noqa: E402

ROBOT = f"{ERD / 'ur_description/urdf/ur5_robot.urdf'}:base_link:tool0"
HERE = [0, -90, 90, -90, -90, 0]
THERE = [20, -80, 80, -95, -90, 10]
RAKC = [sys.executable, "-m", "rakcd.cli.main"]


def _absolute_job() -> str:
    post = Posture(load_robot(ROBOT), [PositionTask(), RotationVectorTask()])
    x = post.x(np.radians(THERE))
    p, r = x[:3] * 1000.0, np.degrees(x[3:6])
    rows = [[0.0, *p, *r], [2.0, p[0] + 40.0, p[1] - 30.0, p[2] - 20.0, *r]]
    return ("name: absolute line\ntasks:\n  - {type: position}\n  - {type: orientation}\n"
            "trajectory:\n  - {type: samples, rows: [x, y, z, rx, ry, rz], absolute: true, samples: "
            + json.dumps([[round(v, 4) for v in row] for row in rows]) + "}\nduration_s: 2.5\n")


def _rakc(tb: Testbed, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, RAKCD_SOCKET=str(tb.socket))
    return subprocess.run([*RAKC, *args], capture_output=True, text=True, env=env, timeout=120)


@pytest.mark.smoke("a job far from the arm: stored with a warning, start refused, --approach moves there and runs it")
def test_a_job_far_from_the_arm_is_approached_then_run(tmp_path: Path) -> None:
    with Testbed(base_dir=tmp_path, config={"robot": ROBOT},
                 sim_args=[f"--robot={ROBOT}", "--start-deg=" + ",".join(map(str, HERE))]) as tb:
        up = tb.call("upload", name="abs.yaml", format="yaml", content=_absolute_job())
        job_id = up["job_id"]
        (warning,) = [w for w in up["warnings"] if "where the arm is" in w]
        assert "from where the arm is" in warning and f"rakc start {job_id} --approach" in warning
        assert re.search(r"is \d+\.\d (mm|deg) from", warning), warning
        # rakc upload says it too (stderr; stdout stays the job id alone)
        path = tmp_path / "abs.yaml"
        path.write_text(_absolute_job())
        cli = _rakc(tb, "upload", str(path))
        cli_id = cli.stdout.strip()
        assert cli.returncode == 0 and re.fullmatch(r"j[0-9a-f]{11}", cli_id), cli
        assert f"rakc: warning: {path}: " in cli.stderr and f"rakc start {cli_id} --approach" in cli.stderr, cli
        assert "at t = " not in cli.stderr, cli.stderr      # where the arm is, not a time of the run
        r = tb.request("start", job_id=job_id)
        assert not r["ok"] and r["error"]["code"] == "REJECTED", r
        assert "where the arm is" in r["error"]["message"] and "--approach" in r["error"]["message"]
        assert tb.status()["joints_deg"] == pytest.approx(HERE, abs=0.05)   # nothing moved
        ran = _rakc(tb, "start", job_id, "--approach", "--follow")
        assert ran.returncode == 0, ran.stdout + ran.stderr
        assert "approached the job's start" in ran.stderr and "completed" in ran.stdout, ran.stdout
        run_id = ran.stdout.split()[0]
        cols, rows = telemetry(tb, run_id)
        err = [cols.index(f"err_cmd_{k}") for k in (1, 2, 3)]
        assert max(math.sqrt(sum(row[i] ** 2 for i in err)) for row in rows) < 1e-3   # tracked within 1 mm
        runs = tb.call("runs")["runs"]
        kinds = [(x["kind"], x["outcome"]) for x in runs]
        assert kinds[-2:] == [("movej", "completed"), ("job", "completed")], kinds


def test_approach_goes_to_start_deg_first(tmp_path: Path) -> None:
    job = ("name: from there\nstart_deg: " + json.dumps(THERE) + "\ntasks:\n  - {type: position}\n"
           "  - {type: orientation}\ntrajectory:\n  - {type: cycloidal, rows: [z], by: [-30], duration_s: 1}\n"
           "duration_s: 1.5\n")
    with Testbed(base_dir=tmp_path, config={"robot": ROBOT},
                 sim_args=[f"--robot={ROBOT}", "--start-deg=" + ",".join(map(str, HERE))]) as tb:
        job_id = tb.call("upload", name="there.yaml", format="yaml", content=job)["job_id"]
        res = tb.client.request("start", job_id=job_id, approach=True)
        assert res["ok"], res
        ap = res["result"]["approach"]
        assert ap["joints_deg"] == pytest.approx(THERE, abs=1e-6) and ap["duration_s"] >= 1.0
        st = tb.wait_state("IDLE", timeout=30)
        assert st["cause"] == "MOTION_DONE"
        cols, rows = telemetry(tb, res["result"]["run_id"])
        q0 = [rows[0][cols.index(f"q_cmd_{j}")] for j in range(1, 7)]
        assert np.degrees(q0) == pytest.approx(THERE, abs=0.05)     # the job ran from start_deg
