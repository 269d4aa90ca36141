"""`rakc teach`'s job text: the taught waypoints as a chain of joint moves at the teaching speed,
or one waypoints segment through the tool's poses.
Teaching on a pty against a daemon: tests/e2e/test_live_cli.py."""

from __future__ import annotations

import re

import numpy as np
import pytest

from rakcd.cli.teach import POSE_TASKS, teach_job, teach_waypoints_job
from rakcd.core.job.parse import parse_job


def test_teach_job_text_is_a_chain_of_joint_moves() -> None:
    text = teach_job("t", [0.0, 0.0], [[10.0, 0.0], [10.0, -20.0]], speed_deg_s=20.0)
    assert "start_deg: [0.0000, 0.0000]" in text
    assert "to: [10.0000, 0.0000], duration_s: 1.000, start_s: 0.000" in text
    assert "to: [10.0000, -20.0000], duration_s: 2.000, start_s: 1.000" in text
    assert "duration_s: 3.500" in text


def test_teach_waypoints_job_text_is_one_blended_path_through_the_poses_that_parses() -> None:
    """The tool's poses as a waypoints segment: a blend of at most half a leg, a repeated pose
    left out, none next to a leg that only turns the tool; the job parses (toppra times it)."""
    pytest.importorskip("toppra", reason="needs the 'paths' extra: pip install 'rakcd[paths]'")
    post = parse_job(POSE_TASKS, "t", default_robot="puma562").posture()
    joints = [[-30, -40, 10, 0, 60, 0], [-20, -40, 10, 0, 60, 0], [-20, -40, 10, 0, 60, 0],
              [-20, -30, 10, 0, 60, 0], [-20, -30, 10, 0, 60, 40]]
    poses = [([v * 1e3 for v in post.x(np.radians(q))[:3]], list(np.degrees(post.x(np.radians(q))[3:6])))
             for q in joints]
    text = teach_waypoints_job("t", joints[0], poses, blend_mm=500.0, speed_mm_s=150.0)
    assert "type: waypoints" in text and "speed_mm_s: 150" in text
    assert text.count("position_mm:") == 4                          # the repeated pose is left out
    blends = [float(m) for m in re.findall(r"blend_mm: ([0-9.]+)", text)]
    half = min(np.linalg.norm(np.subtract(poses[1][0], poses[0][0])), np.linalg.norm(np.subtract(poses[3][0], poses[1][0]))) / 2
    assert half - 0.01 <= blends[0] <= half                           # 500 mm asked: half the shorter leg
    assert blends[1] == 0.0                                           # the last leg only turns the tool
    job = parse_job("robot: puma562\n" + text, "t.yaml")
    tr = job.make_trajectory()
    tr.bind(job.posture().x(np.radians(joints[0])))
    xd, _ = tr.evaluate_many(np.array([job.duration]))
    assert np.allclose(xd[0, :3] * 1e3, poses[-1][0], atol=1e-3)
