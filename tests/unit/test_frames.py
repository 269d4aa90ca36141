"""The arm's frames for Foxglove's 3D panel (rakcd/daemon/service/telemetry/frames.py): a row's
foxglove.FrameTransforms composes into the model's forward kinematics, a row without FEEDBACK
has none, a robot that does not load here gives no frames; and a run's MCAP file written here
carries them (its /tf once per row with FEEDBACK, its URDF once)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rakcd.daemon.service.telemetry import frames
from rakcd.daemon.service.telemetry.csvfile import columns_for
from rakcd.io.robots import load_robot


def _compose(doc: dict, tip: str, base: str) -> np.ndarray:
    parents = {t["child_frame_id"]: t for t in doc["transforms"]}
    T = np.eye(4)
    while tip != base:
        t = parents[tip]
        x, y, z, w = (t["rotation"][k] for k in "xyzw")
        M = np.eye(4)
        M[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
        M[:3, 3] = [t["translation"][k] for k in "xyz"]
        T = M @ T
        tip = t["parent_frame_id"]
    return T


def test_a_rows_frames_are_the_forward_kinematics() -> None:
    cols, _ = columns_for(6, [])
    fr = frames.for_run({"robot": "puma562_extra_link"}, cols)
    robot = load_robot("puma562_extra_link")
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(robot.q_min, robot.q_max)
        row = np.zeros(len(cols))
        row[[cols.index(f"q_meas_{j + 1}") for j in range(5)]] = q
        doc = json.loads(fr.message(row.tolist(), 1_766_000_000_123_000_000))
        assert doc["transforms"][0]["timestamp"] == {"sec": 1_766_000_000, "nsec": 123_000_000}
        T = _compose(doc, "tool0", "base_link")
        kin = robot.kinematics(q)
        assert np.allclose(T[:3, 3], kin.point("tip"), atol=1e-12)
        assert np.allclose(T[:3, :3], kin.rotation, atol=1e-12)
    row[cols.index("q_meas_2")] = np.nan
    assert fr.message(row.tolist(), 0) is None                  # no FEEDBACK that cycle
    assert "<robot" in json.loads(fr.description())["data"]


def test_a_robot_that_does_not_load_here_has_no_frames() -> None:
    cols, _ = columns_for(6, [])
    assert frames.for_run({"robot": "/nowhere/arm.urdf"}, cols) is None
    assert frames.for_run({}, cols) is None


def test_a_runs_mcap_carries_the_frames(tmp_path: Path) -> None:
    pytest.importorskip("mcap", reason="needs the 'mcap' extra")
    from mcap.reader import make_reader

    from rakcd.daemon.service.telemetry import mcapfile

    cols, _ = columns_for(6, [])
    rows = np.zeros((30, len(cols)))
    rows[:, cols.index("wall_s")] = 0.002 * np.arange(30)
    rows[:, cols.index("cycle")] = np.arange(30)
    rows[5, cols.index("q_meas_3")] = np.nan
    meta = {"run_id": "r1", "robot": "puma562", "started_unix_ns": 1_766_000_000_000_000_000}
    path = tmp_path / "t.mcap"
    assert mcapfile.export(path, cols, rows.tolist(), meta) == 30
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, _msg in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/tf":
                assert schema.name == "foxglove.FrameTransforms"
    assert counts["/tf"] == 29 and counts["/robot_description"] == 1


def test_a_jobs_uploaded_urdf_gives_its_frames_from_the_stored_files(tmp_path: Path, monkeypatch) -> None:
    """A run of a job whose URDF came with the upload (``arm/ur5.urdf``, relative, not on this
    host's disk): the frames are built from the text stored with the job, with the file's own
    link names, and equal the model's forward kinematics; without the stored files there are none."""
    import importlib.metadata

    pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
    try:
        erd = importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data (test extra) is not installed")
    text = (Path(erd) / "ur_description/urdf/ur5_robot.urdf").read_text()
    monkeypatch.chdir(tmp_path)                    # no arm/ur5.urdf where the daemon runs
    spec = "arm/ur5.urdf:base_link:tool0"
    cols, _ = columns_for(6, [])
    assert frames.for_run({"robot": spec}, cols) is None
    fr = frames.for_run({"robot": spec}, cols, {"arm/ur5.urdf": text})
    assert fr is not None and json.loads(fr.description())["data"] == text
    from rakcd.core.robots.descriptions import load_robot as load_from
    robot = load_from(spec, {"arm/ur5.urdf": text}.__getitem__)
    q = np.array([0.3, -1.2, 1.1, -0.7, -1.4, 0.5])
    row = np.zeros(len(cols))
    row[[cols.index(f"q_meas_{j + 1}") for j in range(6)]] = q
    T = _compose(json.loads(fr.message(row.tolist(), 0)), "tool0", "base_link")
    kin = robot.kinematics(q)
    assert np.allclose(T[:3, 3], kin.point("tip"), atol=1e-12)
    assert np.allclose(T[:3, :3], kin.rotation, atol=1e-12)
