"""A third-party URDF arm through the real path: rakcd driving sim-puma over a kernel pty.

The UR5 of example-robot-data has 6 joints, like the emulated servo (a 7-joint arm needs the
emulator for any arm). Its classic pose (0, -90, 90, -90, -90, 0) deg points the tool straight
down, a 180 deg rotation: the job holds that orientation (rotation-vector task, the default) while
the tool moves 88 mm, through the daemon, the servo protocol and the emulator.
"""

from __future__ import annotations

import importlib.metadata
import time
from pathlib import Path

import pytest

pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
try:
    ERD = Path(importlib.metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots"))
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data (test extra) is not installed", allow_module_level=True)
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"

from rakcd.testing.testbed import Testbed  # noqa: E402
from support.daemonruns import wait_run_outcome  # noqa: E402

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
        pos = [cols.index(f"err_cmd_{k}") for k in (1, 2, 3)]
        ori = [cols.index(f"err_cmd_{k}") for k in (4, 5, 6)]
        assert max(sum(r[i] ** 2 for i in pos) ** 0.5 for r in rows) <= 0.5e-3
        assert max(sum(r[i] ** 2 for i in ori) ** 0.5 for r in rows) <= 0.1 * 3.141592653589793 / 180
        moved = [rows[-1][cols.index(f"x_{k}")] - rows[0][cols.index(f"x_{k}")] for k in (1, 2, 3)]
        assert moved == pytest.approx([0.060, -0.040, -0.050], abs=0.5e-3)


PANDA = ERD / "panda_description/urdf/panda.urdf"
PANDA_READY = "0,-45,0,-135,0,90,45"  # deg: Franka's ready pose, tool pointing down
PANDA_JOB = """\
name: panda tool-down line
tasks:
  - {type: position}
  - {type: orientation}
trajectory:
  - {type: cycloidal, rows: [x, y, z], by: [50, 40, -60], duration_s: 2}
duration_s: 2.5
"""


def test_a_7_joint_urdf_arm_runs_a_job_through_the_daemon_and_the_emulator(tmp_path: Path) -> None:
    """The Panda (7 joints, example-robot-data) through rakcd and sim-puma --robot on a pty:
    the emulator takes its joint count and limits from the same URDF; a 7-joint job runs to
    MOTION_DONE holding the tool-down orientation, then a live twist moves the tool."""
    robot = f"{PANDA}:panda_link0:panda_hand_tcp"
    with Testbed(base_dir=tmp_path, config={"robot": robot},
                 sim_args=["--robot", robot, f"--start-deg={PANDA_READY}"]) as tb:
        st = tb.status()
        assert len(st["joints_deg"]) == 7, st
        up = tb.request("upload", name="panda.yaml", format="yaml", content=PANDA_JOB)
        assert up["ok"], up
        run_id = tb.call("start", job_id=up["result"]["job_id"])["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        assert st["state"] == "IDLE" and st["cause"] == "MOTION_DONE", st
        rows, cols = [], []
        while True:
            r = tb.call("telemetry", run_id=run_id, offset=len(rows), limit=5000)
            cols, rows = r["columns"], rows + r["rows"]
            if len(rows) >= r["total"] or not r["rows"]:
                break
        assert len(rows) == 1250 and "q_cmd_7" in cols
        pos = [cols.index(f"err_cmd_{k}") for k in (1, 2, 3)]
        ori = [cols.index(f"err_cmd_{k}") for k in (4, 5, 6)]
        e_pos = max(sum(r[i] ** 2 for i in pos) ** 0.5 for r in rows)
        e_ori = max(sum(r[i] ** 2 for i in ori) ** 0.5 for r in rows)
        moved = [rows[-1][cols.index(f"x_{k}")] - rows[0][cols.index(f"x_{k}")] for k in (1, 2, 3)]
        print(f"[urdf] Panda (7 joints) through rakcd + sim-puma: position error max "
              f"{e_pos * 1e3:.4f} mm, orientation {e_ori * 180 / 3.141592653589793:.4f} deg")
        assert e_pos <= 0.5e-3 and e_ori <= 0.1 * 3.141592653589793 / 180
        assert moved == pytest.approx([0.050, 0.040, -0.060], abs=0.5e-3)
        # live mode on the 7-joint arm: a short tool twist, then stop
        from rakcd.client import Client

        with Client(tb.socket) as c:
            c.live_start(job_id=up["result"]["job_id"])  # the job's tasks and controller
            import time

            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                res = c.live(linear_mm_s=[0.0, 0.0, 20.0])
                time.sleep(0.01)
            assert res["mode"] == "TWIST", res
            c.stop()
            st = c.wait_idle()
        assert st["state"] == "IDLE" and st["cause"] == "STOPPED", st


def test_a_urdf_job_is_recorded_with_its_robot_as_the_job_names_it(tmp_path: Path) -> None:
    """A job naming its URDF by a relative path (``robot: {urdf: arm/ur5.urdf, ...}``), uploaded
    with its file by the client (relative to the job file) and, a second time, read by the daemon
    from its ``jobs_dir``: the job list, the run record (``runs`` and runs/RUN/meta.json) name the
    robot as the job does, and ``file_sources`` says where the daemon read the file (``upload``, or
    its real path under jobs_dir), not a path resolved against the daemon's working directory."""
    import json

    from rakcd.client import Client

    jobs = tmp_path / "jobs"
    (jobs / "arm").mkdir(parents=True)
    (jobs / "arm" / "ur5.urdf").write_text(UR5.read_text())      # a regular file (jobs_dir follows no link)
    text = JOB.replace("tasks:", "robot: {urdf: arm/ur5.urdf, base: base_link, tip: tool0}\ntasks:", 1)
    (jobs / "ur5.yaml").write_text(text)
    named = "arm/ur5.urdf:base_link:tool0"
    with Testbed(base_dir=tmp_path, config={"robot": f"{UR5}:base_link:tool0", "jobs_dir": str(jobs)},
                 sim_args=["--start-deg=0,-90,90,-90,-90,0"]) as tb:
        with Client(tb.socket) as c:
            sent = c.upload(jobs / "ur5.yaml")                       # the client sends arm/ur5.urdf
        read = tb.request("upload", name="ur5-jobs-dir.yaml", format="yaml", content=text)   # jobs_dir's
        assert read["ok"] and read["result"]["job_id"] != sent["job_id"], read
        listed = {j["job_id"]: j for j in tb.call("list")["jobs"]}
        assert listed[sent["job_id"]]["robot"] == named
        assert listed[sent["job_id"]]["file_sources"] == {"arm/ur5.urdf": "upload"}
        real = str((jobs / "arm" / "ur5.urdf").resolve())
        assert listed[read["result"]["job_id"]]["file_sources"] == {"arm/ur5.urdf": real}
        run_id = tb.call("start", job_id=read["result"]["job_id"])["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        assert st["cause"] == "MOTION_DONE", st
        rec = next(r for r in tb.call("runs")["runs"] if r["run_id"] == run_id)
        on_disk = json.loads((Path(tb.state_dir) / "runs" / run_id / "meta.json").read_text())
        # the job whose URDF came with the upload (not on the daemon's disk as written): its
        # run's MCAP draws the arm from the stored file (the 3D frames, the description)
        up_run = tb.call("start", job_id=sent["job_id"])["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        assert st["cause"] == "MOTION_DONE", st
        wait_run_outcome(tb, up_run)
        topics = _mcap_topics(Path(tb.state_dir) / "runs" / up_run / "telemetry.mcap")
        # live mode on the same job: its run record says where the URDF came from too
        live_run = tb.call("live_start", job_id=sent["job_id"])["run_id"]
        tb.call("stop")
        tb.wait_state("IDLE", "FAULT", timeout=30)
        live_rec = next(r for r in tb.call("runs")["runs"] if r["run_id"] == live_run)
    assert live_rec["robot"] == named and live_rec["file_sources"] == {"arm/ur5.urdf": "upload"}, live_rec
    for r in (rec, on_disk):
        assert r["robot"] == named and r["file_sources"] == {"arm/ur5.urdf": real}, r
    assert Path(real).is_file()
    assert topics.get("/tf", 0) > 500 and topics.get("/robot_description") == 1, topics


def _mcap_topics(path: Path) -> dict[str, int]:
    """Messages per topic of an MCAP file (after the run's writer closed it)."""
    from mcap.reader import make_reader

    deadline = time.monotonic() + 10
    while True:
        try:
            with open(path, "rb") as f:
                counts: dict[str, int] = {}
                for _schema, channel, _msg in make_reader(f).iter_messages():
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
                return counts
        except Exception:  # noqa: BLE001 - not yet closed by the service
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
