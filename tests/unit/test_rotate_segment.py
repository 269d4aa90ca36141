"""Rotations on SO(3) in job files: the ``rotate`` segment (a turn about a base or tool axis along
the geodesic), position moves in the tool's frame, and the warning for a move of the
rotation-vector components that leaves the geodesic (rakcd.core.motion.trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rakcd.core.job.errors import JobError
from rakcd.core.job.parse import parse_job
from rakcd.core.lie import rot, rotvec_to_matrix
from rakcd.core.motion.runs import JobRun
from rakcd.core.motion.trajectory import GEODESIC_WARN_RAD, Rotation, Trajectory, geodesic_deviation

HEAD = """name: t
robot: iiwa14
start_deg: {start}
tasks:
  - {{type: position, point: flange}}
  - {{type: orientation}}
criterion: joint_limits
trajectory:
{segments}
duration_s: {duration}
"""
STARTS = ([10, 30, -10, -60, 20, 70, 0], [-30, 50, 20, -80, -40, 40, 30], [45, -20, 30, -100, 60, 90, -45])


def job(segments: str, start=STARTS[0], duration: float = 2.5, extra: str = ""):
    return parse_job(HEAD.format(start=list(start), segments=segments, duration=duration) + extra, "t.yaml")


def bound(j):
    tr = j.make_trajectory()
    tr.bind(j.posture().x(j.theta0))
    return tr


def tool_axes(rows: np.ndarray) -> np.ndarray:
    return np.array([rotvec_to_matrix(r)[:, 2] for r in rows])


def test_a_turn_about_the_tool_axis_keeps_that_axis_and_ends_where_it_should() -> None:
    tr = bound(job("  - {type: rotate, axis: [0, 0, 1], frame: tool, deg: 30, duration_s: 2}"))
    ts = np.linspace(0.0, 2.5, 401)
    xd, xdd = tr.evaluate_many(ts)
    z = tool_axes(xd[:, 3:6])
    assert np.degrees(np.arccos(np.clip(z @ z[0], -1, 1))).max() < 1e-6
    R0, R1 = rotvec_to_matrix(xd[0, 3:6]), rotvec_to_matrix(xd[-1, 3:6])
    assert np.allclose(R1, R0 @ rot(math.radians(30), np.array([0.0, 0.0, 1.0])), atol=1e-12)
    assert np.allclose(xd[:, :3], xd[0, :3])            # the position rows hold


@pytest.mark.parametrize("frame, axis", [("base", [1, 2, -0.5]), ("tool", [0.3, -1, 0.2])])
def test_the_rotation_vector_rate_is_the_derivative_of_the_rows(frame: str, axis: list) -> None:
    """dphi/dt of the segment against central differences of phi (a Jacobian-vs-FD check)."""
    tr = bound(job(f"  - {{type: rotate, axis: {axis}, frame: {frame}, deg: 150, duration_s: 2}}"))
    ts = np.linspace(0.05, 1.95, 97)
    h = 1e-6
    xd, xdd = tr.evaluate_many(ts)
    fd = (tr.evaluate_many(ts + h)[0] - tr.evaluate_many(ts - h)[0]) / (2 * h)
    assert np.abs(fd[:, 3:6] - xdd[:, 3:6]).max() < 1e-6


def test_a_turn_past_half_a_turn_stays_on_one_branch() -> None:
    """200 deg about the base z: the rows never jump (the rotation vector is unwrapped), the same
    values whether the times come in one block or one at a time."""
    tr = bound(job("  - {type: rotate, axis: [0, 0, 1], deg: 200, duration_s: 2}"))
    ts = np.linspace(0.0, 2.0, 801)
    xd, _ = tr.evaluate_many(ts)
    assert np.abs(np.diff(xd[:, 3:6], axis=0)).max() < 0.02
    one = np.array([tr.evaluate_many(np.array([t]))[0][0] for t in ts[::40]])
    assert np.array_equal(one, xd[::40])


@pytest.mark.parametrize("start", STARTS)
def test_the_tracked_spin_keeps_the_tool_axis_within_a_hundredth_of_a_degree(start: list) -> None:
    """The controller's set-points (forward kinematics of each Theta_i+1) for a 30 deg spin about
    the tool's own axis, from three start poses: the tool z axis within 0.01 deg of its start.
    With K_P = 50 (the paper's K_P = 0 leaves the adaptive term alone: 0.013 deg at the second
    pose, the tracking error of the controller, not of the segment, whose X_d keeps the axis
    to 1e-6 deg)."""
    j = job("  - {type: rotate, axis: [0, 0, 1], frame: tool, deg: 30, duration_s: 2}", start,
            extra="controller: {kp: 50}\n")
    run = JobRun(j, diagnostics="basic")
    post = j.posture()
    z0 = rotvec_to_matrix(post.x(run.q)[3:6])[:, 2]
    worst = 0.0
    while not run.done:
        q = run.step(None, 1.0)
        z = rotvec_to_matrix(post.x(q)[3:6])[:, 2]
        worst = max(worst, math.degrees(math.acos(min(1.0, float(z @ z0)))))
    spun = rotvec_to_matrix(post.x(run.q)[3:6]).T @ rotvec_to_matrix(post.x(j.theta0)[3:6])
    assert worst < 0.01, worst
    assert math.degrees(math.acos((np.trace(spun) - 1) / 2)) == pytest.approx(30.0, abs=0.01)


def test_a_position_move_in_the_tool_frame_goes_along_the_tools_axes() -> None:
    tr = bound(job("  - {type: cycloidal, rows: [x, y, z], by: [0, 0, 50], frame: tool, duration_s: 1}"))
    xd, _ = tr.evaluate_many(np.array([0.0, 1.5]))
    z = rotvec_to_matrix(xd[0, 3:6])[:, 2]
    assert np.allclose(xd[1, :3] - xd[0, :3], 0.05 * z, atol=1e-12)


def test_components_moved_one_by_one_warn_when_they_leave_the_geodesic() -> None:
    off = bound(job("  - {type: cycloidal, rows: [rx, ry, rz], by: [20, -15, 10], duration_s: 2}"))
    assert len(off.warnings) == 1 and "trajectory[0]" in off.warnings[0] and "rotate" in off.warnings[0]
    on = bound(job("  - {type: rotate, axis: [1, 0, 0], deg: 20, duration_s: 2}"))
    assert on.warnings == []
    # about one fixed axis through the identity the components move on the geodesic
    assert geodesic_deviation(np.zeros(3), np.array([0.0, 0.0, 0.5])) < 1e-12
    assert geodesic_deviation(np.array([0.9, 0.0, 0.0]), np.array([0.9, 0.9, 0.0])) > GEODESIC_WARN_RAD


@pytest.mark.parametrize("segment, says", [
    ("{type: rotate, axis: [0, 0, 0], deg: 10, duration_s: 1}", "zero vector"),
    ("{type: rotate, axis: [0, 1], deg: 10, duration_s: 1}", "3 entries"),
    ("{type: rotate, axis: [0, 0, 1], frame: wrist, deg: 10, duration_s: 1}", "frame"),
    ("{type: cycloidal, rows: [x, y, z], to: [0, 0, 0], frame: tool, duration_s: 1}", "not to"),
    ("{type: cycloidal, rows: [x, y], by: [0, 0], frame: tool, duration_s: 1}", "x, y, z"),
])
def test_bad_rotations_are_refused_naming_the_field(segment: str, says: str) -> None:
    with pytest.raises(JobError) as e:
        job(f"  - {segment}")
    assert says in str(e.value) and "trajectory[0]" in str(e.value), str(e.value)


def test_a_rotate_segment_needs_an_orientation_task() -> None:
    text = HEAD.format(start=STARTS[0], segments="  - {type: rotate, axis: [0, 0, 1], deg: 10, duration_s: 1}",
                       duration=2).replace("  - {type: orientation}\n", "")
    with pytest.raises(JobError, match="needs an orientation task"):
        parse_job(text, "t.yaml")


def test_the_segment_is_a_pure_function_of_its_start() -> None:
    seg = Rotation(rows=[0, 1, 2], axis=np.array([0.0, 0.0, 1.0]), angle=math.pi / 3, duration=1.0, frame="tool")
    tr = Trajectory([seg], 3, rotation_rows=(0, 1, 2))
    tr.bind(np.array([0.1, -0.2, 0.3]))
    a, _ = tr.evaluate_many(np.array([0.5, 2.0]))
    b, _ = tr.evaluate_many(np.array([0.5, 2.0]))
    assert np.array_equal(a, b)
