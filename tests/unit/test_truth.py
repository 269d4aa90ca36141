"""The arm's truth from telemetry rows, without a daemon: the error from the measured joints against
a direct FK computation, the joint following error, the angle rows continuous across the service's
drained blocks, the actual on the desired's branch, and the columns the CSV and MCAP carry. Through
the daemon: tests/e2e/test_truth_daemon.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.continuity import ContinuousRows
from rakcd.core.lie import rotation_vector, rotvec_to_matrix
from rakcd.core.posture import Posture
from rakcd.core.robots.descriptions import load_robot
from rakcd.core.tasks import ElbowHeightTask, JointTask, OrientationTask, PositionTask, RotationVectorTask
from rakcd.daemon.service.telemetry.csvfile import RunFile, canonical_names, columns_for, header_names
from rakcd.daemon.service.telemetry.mcapfile import channels_for
from rakcd.daemon.service.truth import RunTruth, following_error, measured_error
from rakcd.ipc.shm import ROW_HEAD, ROW_TAIL, ROW_WIDTH, diag_names

TOOL_DOWN = np.radians([0, 30, 0, -60, 0, 90, 0])
TURN = 2 * math.pi


def iiwa_posture(rep=RotationVectorTask) -> Posture:
    return Posture(load_robot("iiwa14"), [PositionTask("flange"), rep(), JointTask(7)])


def sweep_joints(k: int, seed: int = 1) -> np.ndarray:
    """k joint vectors near the tool-down pose, joint 6 sweeping the tool through straight down."""
    rng = np.random.default_rng(seed)
    q = np.tile(TOOL_DOWN, (k, 1))
    q[:, 5] += np.radians(np.linspace(-12, 12, k))
    return q + rng.normal(0, 1e-4, q.shape)


def principal(xs: np.ndarray, post: Posture) -> np.ndarray:
    """Rows as a fresh FK gives them: the rotation vector on its principal branch."""
    out = xs.copy()
    for i in range(len(out)):
        out[i, 3:6] = rotation_vector(rotvec_to_matrix(out[i, 3:6]))
    return out


# ----------------------------------------------------------------------------- the errors

@pytest.mark.parametrize("rep", [RotationVectorTask, OrientationTask])
def test_the_measured_error_is_the_task_error_of_fk_of_the_measured_joints(rep) -> None:
    post = iiwa_posture(rep)
    q_cmd = sweep_joints(40)
    q_meas = q_cmd + np.radians(0.05) * np.sin(np.arange(40))[:, None]
    q_meas[7, 2] = np.nan                                   # a cycle without FEEDBACK
    xd = np.array([post.x(q) for q in q_cmd])
    got = measured_error(post, xd, q_meas)
    for i in range(40):
        if i == 7:
            assert np.isnan(got[i]).all()
            continue
        want = post.error(xd[i].copy(), post.x(q_meas[i]))   # the direct computation, row by row
        np.testing.assert_allclose(got[i], want, atol=1e-12)
    assert np.abs(got[np.isfinite(got)]).max() > 1e-5      # the joints differ: so do the poses


def test_the_servo_joints_beyond_the_model_are_ignored_and_elbow_rows_count() -> None:
    post = Posture(load_robot("puma562"), [PositionTask("plate"), ElbowHeightTask()])
    q = np.array([[0.1, -0.4, 0.2, 0.0, 0.5, 0.0, 99.0]])  # a 7th servo joint the model lacks
    np.testing.assert_allclose(post.values(q)[0], post.x(q[0, :6]), atol=0)


def test_the_following_error_is_the_answered_set_point_minus_the_measured() -> None:
    ref = np.array([[0.1, 0.2], [np.nan, 0.3]])
    meas = np.array([[0.09, 0.25], [0.1, 0.3]])
    np.testing.assert_allclose(following_error(ref, meas), [[0.01, -0.05], [np.nan, 0.0]],
                               atol=1e-15)


# ----------------------------------------------------------------------------- branches

def test_rotation_vector_branch_is_along_its_axis_and_keeps_the_orientation() -> None:
    task = RotationVectorTask()
    u = np.array([0.3, 0.9, 0.1]) / np.linalg.norm([0.3, 0.9, 0.1])
    ref = np.radians(185) * u[None]
    x = np.radians(-175) * u[None]                          # the principal value of 185 deg
    near = task.nearest_branch(x, ref)
    np.testing.assert_allclose(near, ref, atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(near[0]), rotvec_to_matrix(x[0]), atol=1e-12)
    # per-row turns would not be the same orientation: the axis moves as one
    assert not np.allclose(rotvec_to_matrix(x[0] + TURN * np.round((ref[0] - x[0]) / TURN)),
                           rotvec_to_matrix(x[0]), atol=1e-3)
    zero = task.nearest_branch(np.zeros((1, 3)), ref)      # no axis: left as it is
    np.testing.assert_array_equal(zero, 0.0)
    np.testing.assert_array_equal(task.nearest_branch(x, np.full((1, 3), np.nan)), x)


def test_an_angle_row_moves_by_whole_turns_and_a_length_row_never() -> None:
    post = Posture(load_robot("puma562"), [PositionTask("plate"), JointTask(4)])
    x = np.array([[0.5, 0.1, 0.2, -3.0]])
    ref = np.array([[0.5 + 10.0, 0.1, 0.2, 3.2]])
    np.testing.assert_allclose(post.nearest_branch(x, ref), [[0.5, 0.1, 0.2, -3.0 + TURN]])


def test_desired_rows_unwrap_the_same_across_any_block_boundaries() -> None:
    post = iiwa_posture()
    u = np.array([math.cos(0.4), math.sin(0.4), 0.0])
    ang = np.radians(np.concatenate([np.linspace(170, 195, 60), np.linspace(195, 160, 90)]))
    true = np.column_stack([np.zeros((150, 3)), ang[:, None] * u, np.linspace(0, 7, 150)])
    raw = principal(true, post)
    raw[:, 6] = (raw[:, 6] + math.pi) % TURN - math.pi       # the joint row wrapped as well
    assert np.abs(np.diff(raw[:, 3:], axis=0)).max() > math.radians(90)   # the jumps, as recorded
    whole = ContinuousRows(post).desired(raw)
    np.testing.assert_allclose(whole, true, atol=1e-9)
    for sizes in ([1] * 150, [7] * 22, [59, 1, 1, 89], [150]):
        rows = ContinuousRows(post)
        out, i = [], 0
        for k in sizes:
            out.append(rows.desired(raw[i:i + k]))
            i += k
        np.testing.assert_allclose(np.vstack(out)[:150], true, atol=1e-9)


def test_the_actual_goes_on_the_desireds_branch() -> None:
    post = iiwa_posture()
    u = np.array([0.0, 1.0, 0.0])
    ang = np.radians(np.linspace(175, 190, 50))
    xd = np.column_stack([np.zeros((50, 3)), ang[:, None] * u, np.zeros(50)])
    x_true = xd + np.radians(0.3) * np.array([0, 0, 0, 0.2, 1.0, 0.1, 0])
    x = principal(x_true, post)
    rows = ContinuousRows(post)
    on = rows.actual(x, rows.desired(xd))
    np.testing.assert_allclose(on, x_true, atol=1e-9)
    assert np.abs(on - xd)[:, 3:].max() < math.radians(1)


# ----------------------------------------------------------------------------- the run's rows

def ring_rows(post: Posture, q_cmd: np.ndarray, q_meas: np.ndarray, q_ref: np.ndarray,
              n: int) -> np.ndarray:
    """Ring rows as the loop writes them (:mod:`rakcd.ipc.shm`): X_d, X, E from the set-points."""
    m, k = post.m, len(q_cmd)
    h = len(ROW_HEAD)
    rows = np.full((k, ROW_WIDTH), np.nan)
    rows[:, 0] = 1
    rows[:, 1] = 0.002 * np.arange(k)
    rows[:, 2] = np.arange(k)
    rows[:, h:h + n] = q_cmd
    rows[:, h + n:h + 2 * n] = q_meas
    d0 = h + 2 * n + len(ROW_TAIL)
    x = np.array([post.x(q) for q in q_cmd])
    xd = x + 1e-5
    raw_x = principal(x, post)
    rows[:, d0:d0 + m] = principal(xd, post)
    rows[:, d0 + m:d0 + 2 * m] = raw_x
    rows[:, d0 + 2 * m:d0 + 3 * m] = post.errors(xd, x)
    rows[:, d0 + 3 * m + 6:d0 + 3 * m + 6 + n] = q_ref
    return rows


def test_run_truth_fills_the_columns_and_the_maxima_block_by_block(tmp_path: Path) -> None:
    post, n = iiwa_posture(), 7
    q_cmd = sweep_joints(120)
    q_ref = np.vstack([q_cmd[:1], q_cmd[:-1]])               # FEEDBACK answers the cycle before
    q_meas = q_ref + np.radians(0.02)
    q_meas[50] = np.nan
    rows = ring_rows(post, q_cmd, q_meas, q_ref, n)
    d0 = len(ROW_HEAD) + 2 * n + len(ROW_TAIL)
    assert np.abs(np.diff(rows[:, d0 + 3:d0 + 6], axis=0)).max() > math.radians(90)  # xd wraps
    truth = RunTruth(post, n, len(diag_names(post.m)))
    f = RunFile(tmp_path / "telemetry.csv", n, diag_names(post.m), post.row_names, post.row_units,
                computed=truth.names)
    for a, b in ((0, 33), (33, 34), (34, 120)):
        block = rows[a:b].copy()
        f.append(block, truth.block(block))
    f.close()
    lines = (tmp_path / "telemetry.csv").read_text().splitlines()
    head = lines[0].split(",")
    body = np.array([[float(v) for v in r.split(",")] for r in lines[1:]])
    c = {name: i for i, name in enumerate(head)}
    assert head[c["q_ref_7"] + 1:c["q_ref_7"] + 8] == [f"follow_err_{j}" for j in range(1, 8)]
    rn = ["x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad", "theta7_rad"]
    assert head[c["err_cmd_x_m"]:c["err_cmd_x_m"] + 14] == \
        [f"err_cmd_{r}" for r in rn] + [f"err_meas_{r}" for r in rn]
    xd = body[:, [c[f"xd_{r}"] for r in rn]]
    want = post.errors(xd, post.nearest_branch(post.values(q_meas), xd))
    got = body[:, [c[f"err_meas_{r}"] for r in rn]]
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], atol=1e-9)
    assert np.isnan(got[50]).all()
    for kind in ("xd", "x"):                                  # continuous across the blocks
        ang = body[:, [c[f"{kind}_{r}"] for r in rn[3:6]]]
        assert np.degrees(np.abs(np.diff(ang, axis=0))).max() < 1.0, kind
    follow = body[:, [c[f"follow_err_{j}"] for j in range(1, 8)]]
    np.testing.assert_allclose(follow[~np.isnan(follow)], -math.radians(0.02), atol=1e-9)
    st = truth.status(err_cmd_max_m=0.0)
    assert st["follow_err_deg_max"] == [pytest.approx(0.02, abs=1e-6)] * 7
    e_meas_max = np.nanmax(np.abs(got[:, :3]))
    assert st["err_meas_mm_max"] == pytest.approx(e_meas_max * 1e3, abs=1e-4)
    assert st["err_meas_mm_max"] > st["err_cmd_mm_max"] > 0
    assert st["err_meas_deg_max"] == pytest.approx(
        math.degrees(np.nanmax(np.abs(got[:, 3:]))), abs=1e-4)
    rec = truth.record(err_cmd_mm_max=5.0)                   # the loop's, larger: it counts
    assert rec["err_cmd_mm_max"] == 5.0 and rec["err_meas_mm_max"] == st["err_meas_mm_max"]


def test_the_names_round_trip_and_the_mcap_channels_carry_both_errors() -> None:
    names, units = ["x", "y", "rx"], ["m", "m", "rad"]
    computed = ["err_meas_1", "err_meas_2", "err_meas_3", "follow_err_1", "follow_err_2"]
    cols, order = columns_for(2, diag_names(3), computed)
    assert [c for c in cols if c.startswith("err_")] == \
        ["err_cmd_1", "err_cmd_2", "err_cmd_3", "err_meas_1", "err_meas_2", "err_meas_3"]
    assert order[cols.index("err_meas_1")] == ROW_WIDTH and order[cols.index("follow_err_2")] == ROW_WIDTH + 4
    named = header_names(cols, names, units)
    assert "err_meas_rx_rad" in named and "err_cmd_x_m" in named and "follow_err_1" in named
    assert canonical_names(named) == cols
    old = ["wall_s", "xd_x_m", "x_x_m", "e_x_m", "compute_us"]   # a run recorded before
    assert canonical_names(old) == ["wall_s", "xd_1", "x_1", "err_cmd_1", "compute_us"]
    ch = {c.topic: c for c in channels_for(cols, names, units)}
    post = ch["/rakcd/posture"].schema["properties"]
    assert list(post) == ["cycle", "xd", "x", "err_cmd", "err_meas"]
    assert list(post["err_meas"]["properties"]) == ["x_m", "y_m", "rx_rad"]
    assert list(ch["/rakcd/feedback"].schema["properties"]["follow_err_rad"]["properties"]) == ["j1", "j2"]


# ----------------------------------------------------------------------------- many rows at once

@pytest.mark.parametrize("name", ["iiwa14", "puma562", "puma562_extra_link"])
@pytest.mark.parametrize("framed", [False, True])
def test_the_vectorised_posture_values_equal_the_per_row_fk(name: str, framed: bool) -> None:
    from rakcd.core.robots.chain import rpy_matrix, transform
    from rakcd.core.robots.frames import FramedRobot

    robot = load_robot(name)
    if framed:
        robot = FramedRobot(robot, base=transform(rpy_matrix(0.1, 0.2, 0.3), [0.1, 0.0, 0.2]),
                            tool=transform(rpy_matrix(0.3, 0.0, 0.0), [0.0, 0.0, 0.1]))
    pts = list(robot.point_names)
    for rep in (RotationVectorTask, OrientationTask):
        post = Posture(robot, [PositionTask(pts[-1]), rep(), ElbowHeightTask(pts[1]), JointTask(2)])
        qs = np.random.default_rng(3).uniform(robot.q_min, robot.q_max, (40, robot.n))
        want = np.array([post.x(q) for q in qs])
        got = post.values(qs)
        np.testing.assert_allclose(post.nearest_branch(got, want), want, atol=1e-12)


def test_the_batched_rotation_maps_equal_the_scalar_ones() -> None:
    from rakcd.core.lie import rotation_vectors, rotvec_error, rotvec_errors

    rng = np.random.default_rng(0)
    phi = rng.normal(0, 1.5, (500, 3))
    phi[:4] = [[0, math.pi, 0], [math.pi, 0, 0], [0, 0, 0], [1e-9, 0, 0]]
    Rs = np.array([rotvec_to_matrix(p) for p in phi])
    back = np.array([rotvec_to_matrix(v) for v in rotation_vectors(Rs)])
    np.testing.assert_allclose(back, Rs, atol=1e-14)
    np.testing.assert_allclose(rotation_vectors(Rs[4:]), [rotation_vector(R) for R in Rs[4:]], atol=1e-14)
    other = rng.normal(0, 1.5, (500, 3))
    np.testing.assert_allclose(rotvec_errors(phi, other),
                               [rotvec_error(a, b) for a, b in zip(phi, other)], atol=1e-14)
    assert np.isnan(rotation_vectors(np.full((1, 3, 3), np.nan))).all()


# ----------------------------------------------------------------------------- rakc sim --telemetry

def test_rakc_sims_telemetry_keeps_the_angle_rows_continuous_through_180_deg(tmp_path: Path) -> None:
    """The tool-down iiwa14 tilting 10 deg about y and back through straight down to 10 deg the other
    way (180 -> 190 -> 170 deg): the recorded actual orientation, on its principal branch, would jump
    from +180 to -180 deg; the telemetry (arrays and the CSV rakc sim writes) does not, the same
    orientations."""
    from rakcd.cli.sim import write_telemetry
    from rakcd.core.job.parse import parse_job
    from rakcd.offline.simulate import simulate

    job = parse_job("""
name: tilt through straight down
robot: iiwa14
start_deg: [0, 30, 0, -60, 0, 90, 0]
tasks:
  - {type: position, point: flange}
  - {type: orientation}
trajectory:
  - {type: cycloidal, rows: [rx, ry, rz], by: [0, 10, 0], duration_s: 1}
  - {type: cycloidal, rows: [rx, ry, rz], by: [0, -20, 0], duration_s: 2, start_s: 1}
duration_s: 3.2
""")
    res = simulate(job)
    tel = res.telemetry
    raw = principal(tel["x"], job.posture())
    assert np.degrees(np.abs(np.diff(raw[:, 3:6], axis=0))).max() > 90      # as FK gives it
    for key in ("xd", "x"):
        assert np.degrees(np.abs(np.diff(tel[key][:, 3:6], axis=0))).max() < 1.0, key
    assert np.degrees(np.linalg.norm(tel["xd"][:, 3:6], axis=1)).max() > 189
    for a, b in zip(tel["x"][::50, 3:6], raw[::50, 3:6]):
        np.testing.assert_allclose(rotvec_to_matrix(a), rotvec_to_matrix(b), atol=1e-12)
    write_telemetry(res, tmp_path / "t.csv")
    lines = (tmp_path / "t.csv").read_text().splitlines()
    head = lines[0].split(",")
    body = np.array([[float(v) for v in r.split(",")] for r in lines[1:]])
    ang = [head.index(f"{k}_{r}_rad") for k in ("xd", "x") for r in ("rx", "ry", "rz")]
    assert np.degrees(np.abs(np.diff(body[:, ang], axis=0))).max() < 1.0
    assert "err_cmd_rx_rad" in head
