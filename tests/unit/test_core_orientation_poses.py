"""Orientation that works in every pose: the iiwa14 holding its tool pointing down
(a 180 deg rotation) while it moves, and sweeping the tool axis through straight down (170-190 deg),
tracked offline within 0.5 mm / 0.1 deg with the rotation-vector task; the paper's equivalent-axis
vector diverges on the same jobs (which is why it is no longer the default)."""

import math

import numpy as np
import pytest

from rakcd.core.job.parse import parse_job
from rakcd.core.lie import rotvec_to_matrix
from rakcd.core.motion.runs import JobRun
from rakcd.offline.simulate import simulate

TOOL_DOWN_DEG = [0, 30, 0, -60, 0, 90, 0]
POS_MM, ORI_DEG = 0.5, 0.1


def job_text(start_deg, trajectory: str, representation: str | None = None, duration: float = 3.0,
             criterion: str = "joint_limits") -> str:
    rep = f", representation: {representation}" if representation else ""
    return f"""
name: tool-down
robot: iiwa14
start_deg: {list(start_deg)}
tasks:
  - {{type: position, point: flange}}
  - {{type: orientation{rep}}}
criterion: {criterion}
trajectory:
{trajectory}
duration_s: {duration}
"""


def tracking(res) -> tuple[float, float]:
    """Max position error (mm) and max orientation error angle (deg) over the run."""
    e = res.telemetry["err_cmd"]
    return float(np.max(np.linalg.norm(e[:, :3], axis=1)) * 1e3), float(np.degrees(np.max(np.linalg.norm(e[:, 3:6], axis=1))))


def tool_tilt_deg(res) -> np.ndarray:
    """Per cycle, the angle (deg) between the flange z axis and straight down."""
    z = np.array([rotvec_to_matrix(phi)[:, 2] for phi in res.telemetry["x"][:, 3:6]])
    return np.degrees(np.arccos(np.clip(-z[:, 2], -1.0, 1.0)))


MOVE = "  - {type: cycloidal, rows: [x, y, z], by: [100, 100, -100], duration_s: 2}"


@pytest.mark.parametrize("criterion", ["joint_limits", "none"])
def test_tool_down_hold_while_moving_tracks(criterion):
    res = simulate(parse_job(job_text(TOOL_DOWN_DEG, MOVE, criterion=criterion)))
    assert not res.summary["diverged"]
    pos, ori = tracking(res)
    assert pos <= POS_MM and ori <= ORI_DEG, (pos, ori)
    assert np.max(tool_tilt_deg(res)) < ORI_DEG          # the tool kept pointing down
    x = res.telemetry["x"][-1, :3] - res.telemetry["x"][0, :3]
    np.testing.assert_allclose(x * 1e3, [100, 100, -100], atol=POS_MM)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")         # the diverging run overflows, as it should
@pytest.mark.parametrize("jacobian", ["exact", "geometric"])
def test_the_papers_representation_diverges_on_the_same_job(jacobian):
    """The failure the new default fixes: eqs 55-57 wrap at 180 deg."""
    text = job_text(TOOL_DOWN_DEG, MOVE, representation="equivalent_axis").replace(
        "representation: equivalent_axis", f"representation: equivalent_axis, jacobian: {jacobian}")
    res = simulate(parse_job(text))
    assert res.summary["diverged"]


def settle(rotvec_deg, start_deg=TOOL_DOWN_DEG) -> list[float]:
    """Joints (deg) that put the iiwa14 flange at orientation exp(rotvec), position as at the start."""
    traj = f"  - {{type: cycloidal, rows: [rx, ry, rz], to: {list(rotvec_deg)}, duration_s: 2}}"
    run = JobRun(parse_job(job_text(start_deg, traj, duration=3.0)))
    while not run.done:
        run.step()
    assert np.max(np.abs(run.controller.e_prev)) < 1e-4
    return [float(v) for v in np.degrees(run.q)]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")         # the paper's run beside it diverges
@pytest.mark.parametrize("axis_deg", [90, 45, 135, 120])
def test_sweep_of_the_tool_axis_through_straight_down_tracks(axis_deg):
    """Orientation rot(theta, k), k horizontal, theta 170 -> 190 deg in 2 s: the tool axis sweeps 20 deg
    through straight down (theta = 180) and back out the other side, the position held. (k along x
    would need joint 7 at 180 deg, beyond its 175 deg limit, from this arm configuration.)"""
    a = math.radians(axis_deg)
    k = np.array([math.cos(a), math.sin(a), 0.0])
    start = settle(np.degrees(math.radians(170) * k).tolist())
    goal = (190.0 * k).tolist()
    traj = f"  - {{type: cycloidal, rows: [rx, ry, rz], to: {goal}, duration_s: 2}}"
    res = simulate(parse_job(job_text(start, traj)))
    assert not res.summary["diverged"]
    pos, ori = tracking(res)
    assert pos <= POS_MM and ori <= ORI_DEG, (pos, ori)
    tilt = tool_tilt_deg(res)
    assert tilt[0] == pytest.approx(10.0, abs=0.05) and tilt[-1] == pytest.approx(10.0, abs=ORI_DEG)
    assert np.min(tilt) < 0.1                             # it passed straight down
    np.testing.assert_allclose(rotvec_to_matrix(res.telemetry["x"][-1, 3:6]), rotvec_to_matrix(np.radians(goal)), atol=2e-3)
    paper = simulate(parse_job(job_text(start, traj, representation="equivalent_axis")))
    assert paper.summary["diverged"]


def test_relative_sweeps_from_straight_down_cross_180_both_ways():
    """From the tool-down start (X(0) = (0, 180, 0) deg), by: +10 deg then -20 deg about y: 180 -> 190 -> 170."""
    traj = ("  - {type: cycloidal, rows: [rx, ry, rz], by: [0, 10, 0], duration_s: 1}\n"
            "  - {type: cycloidal, rows: [rx, ry, rz], by: [0, -20, 0], duration_s: 2, start_s: 1}")
    res = simulate(parse_job(job_text(TOOL_DOWN_DEG, traj, duration=3.5)))
    np.testing.assert_allclose(np.degrees(res.telemetry["x"][0, 3:6]), [0, 180, 0], atol=1e-9)
    assert not res.summary["diverged"]
    pos, ori = tracking(res)
    assert pos <= POS_MM and ori <= ORI_DEG, (pos, ori)
    tilt = tool_tilt_deg(res)
    i_end1 = int(round(1.0 / 0.002))
    assert tilt[i_end1] == pytest.approx(10.0, abs=0.2) and tilt[-1] == pytest.approx(10.0, abs=ORI_DEG)
    assert np.min(tilt[i_end1:]) < 0.1                               # back through straight down, and out again
