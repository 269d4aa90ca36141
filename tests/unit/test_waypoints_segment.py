"""Tool paths through waypoints: the blended legs' geometry (rakcd.core.motion.blends), their
time law from toppra (rakcd.core.motion.timelaw), the ``waypoints`` segment of job files and its
refusals. Through rakcd and sim-puma: tests/e2e/test_waypoints_daemon.py."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

pytest.importorskip("toppra", reason="needs the 'paths' extra: pip install 'rakcd[paths]'")

from rakcd.core.job.errors import JobError  # noqa: E402
from rakcd.core.job.parse import parse_job  # noqa: E402
from rakcd.core.lie import rot, rotation_vector, rotvec_to_matrix  # noqa: E402
from rakcd.core.motion.blends import BlendedPath  # noqa: E402
from rakcd.core.motion.check import check_job  # noqa: E402
from rakcd.core.motion.timelaw import Limits, time_optimal  # noqa: E402

Z = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])
P = np.array([[0.5, 0.0, 0.4], [0.5, 0.2, 0.4], [0.5, 0.2, 0.2], [0.3, 0.25, 0.2]])
R = np.array([np.eye(3), rot(0.5, X), rot(0.5, X), rot(1.0, Z) @ rot(0.5, X)])
BLENDS = np.array([0.05, 0.03])
LIMITS = Limits(speed=0.25, accel=1.0, angular_speed=math.radians(45), angular_accel=math.radians(180))


@pytest.fixture(scope="module")
def path() -> BlendedPath:
    return BlendedPath(P, R, BLENDS)


def _away_from_breaks(path: BlendedPath, n: int, gap: float) -> np.ndarray:
    u = np.linspace(0.0, path.length, n)
    b = path.breaks()
    return u[np.min(np.abs(u[:, None] - b[None, :]), axis=1) > gap]


def test_the_path_is_tangent_continuous_where_the_blends_join_the_legs(path: BlendedPath) -> None:
    for k in (1, 2):
        for join in (path.knots[k] - path.blends[k], path.knots[k] + path.blends[k]):
            before, after = path.at(np.array([join - 1e-9])), path.at(np.array([join + 1e-9]))
            assert np.allclose(before.p, after.p, atol=1e-8)
            assert np.allclose(before.dp, after.dp, atol=1e-7)          # the tangent, in u
            assert np.allclose(before.R, after.R, atol=1e-8)
            assert np.allclose(before.w, after.w, atol=1e-7)            # the angular velocity per u


def test_each_blend_stays_within_its_radius_and_passes_the_corner_as_its_geometry_says(path: BlendedPath) -> None:
    """Within r of the corner throughout; closest r/2 sin(alpha/2) (the parabola's vertex)."""
    for k in (1, 2):
        r = path.blends[k]
        u = np.linspace(path.knots[k] - r, path.knots[k] + r, 2001)
        dist = np.linalg.norm(path.at(u).p - P[k], axis=1)
        assert dist.max() <= r * (1 + 1e-9)
        assert dist[0] == pytest.approx(r) and dist[-1] == pytest.approx(r)
        a, b = P[k] - P[k - 1], P[k + 1] - P[k]
        alpha = math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
        assert dist.min() == pytest.approx(r / 2 * math.sin(alpha / 2), rel=1e-6)
        assert dist.min() == pytest.approx(path.corner_distance(k), rel=1e-6)


def test_the_path_starts_and_ends_at_the_first_and_last_pose(path: BlendedPath) -> None:
    ends = path.at(np.array([0.0, path.length]))
    assert np.allclose(ends.p, P[[0, -1]], atol=1e-12)
    assert np.allclose(ends.R, R[[0, -1]], atol=1e-12)


def test_the_derivatives_match_finite_differences(path: BlendedPath) -> None:
    """dp/du, d2p/du2, w (dR/du = S(w) R) and dw/du against central differences, away from the
    joins (where the second derivatives jump)."""
    h = 1e-6
    u = _away_from_breaks(path, 1500, 10 * h)
    lo, mid, hi = path.at(u - h), path.at(u), path.at(u + h)
    assert np.abs((hi.p - lo.p) / (2 * h) - mid.dp).max() < 1e-6
    assert np.abs((hi.dp - lo.dp) / (2 * h) - mid.ddp).max() < 1e-5
    w_fd = np.array([rotation_vector(hi.R[i] @ lo.R[i].T) / (2 * h) for i in range(len(u))])
    assert np.abs(w_fd - mid.w).max() < 1e-5
    assert np.abs((hi.w - lo.w) / (2 * h) - mid.dw).max() < 1e-4


def test_a_blend_wider_than_half_a_leg_or_a_repeated_pose_is_refused() -> None:
    with pytest.raises(ValueError, match="wider than half a leg"):
        BlendedPath(P, R, np.array([0.11, 0.03]))
    with pytest.raises(ValueError, match="same pose"):
        BlendedPath(P[[0, 1, 1]], R[[0, 1, 1]], np.array([0.0]))


def _sampled(path: BlendedPath, dt: float = 5e-4) -> dict[str, np.ndarray]:
    law = time_optimal(path, LIMITS)
    t = np.arange(0.0, law.duration + dt, dt)
    s, sd, sdd = law.at(t)
    at = path.at(s)
    return {"law": law, "t": t, "s": s, "sd": sd, "u": at.p,
            "v": np.linalg.norm(at.dp * sd[:, None], axis=1),
            "a": np.linalg.norm(at.dp * sdd[:, None] + at.ddp * (sd ** 2)[:, None], axis=1),
            "w": np.linalg.norm(at.w * sd[:, None], axis=1),
            "alpha": np.linalg.norm(at.w * sdd[:, None] + at.dw * (sd ** 2)[:, None], axis=1)}


def test_the_time_law_holds_the_limits_and_is_at_rest_at_both_ends(path: BlendedPath) -> None:
    got = _sampled(path)
    print(f"[waypoints] timed in {got['law'].duration:.3f} s: peak speed {got['v'].max() * 1e3:.2f} mm/s "
          f"(limit 250), acceleration {got['a'].max() * 1e3:.1f} mm/s^2 (1000), angular speed "
          f"{math.degrees(got['w'].max()):.2f} deg/s (45), angular acceleration {math.degrees(got['alpha'].max()):.1f} "
          f"deg/s^2 (180)")
    assert got["v"].max() <= LIMITS.speed * 1.01
    assert got["a"].max() <= LIMITS.accel * 1.01
    assert got["w"].max() <= LIMITS.angular_speed * 1.01
    assert got["alpha"].max() <= LIMITS.angular_accel * 1.01
    assert got["v"].max() > 0.9 * LIMITS.speed                     # and it goes as fast as they allow
    assert got["sd"][0] == 0.0 and got["sd"][-1] == 0.0
    assert got["s"][-1] == pytest.approx(path.length)
    # continuous in velocity: no jump between samples 0.5 ms apart beyond what the acceleration gives
    assert np.abs(np.diff(got["sd"])).max() <= 1.01 * LIMITS.accel * 5e-4 / min(
        np.linalg.norm(path.d, axis=1).min(), 1.0) + 1e-9


def test_the_blends_do_not_stop(path: BlendedPath) -> None:
    got = _sampled(path)
    for k in (1, 2):
        near = np.argmin(np.linalg.norm(got["u"] - P[k], axis=1))
        assert got["v"][near] > 0.05, (k, got["v"][near])


HEAD = """name: t
robot: iiwa14
start_deg: [10, 30, -10, -60, 20, 70, 0]
tasks:
  - {{type: position, point: flange}}
  - {{type: orientation}}
criterion: joint_limits
controller: {{kp: 50}}
trajectory:
  - type: waypoints
{body}
"""
START = np.radians([10, 30, -10, -60, 20, 70, 0])


def _pose() -> tuple[list[float], list[float]]:
    job = parse_job(HEAD.format(body="    points: [{position_mm: [0, 0, 0]}, {position_mm: [1, 0, 0]}]"), "t.yaml")
    x = job.posture().x(START)
    return [round(float(v), 6) for v in x[:3] * 1e3], [round(float(v), 6) for v in np.degrees(x[3:])]


def _job(points: list[str], extra: str = "blend_mm: 30\n    speed_mm_s: 100\n    accel_mm_s2: 800"):
    body = "    " + extra + "\n    points:\n" + "".join(f"      - {p}\n" for p in points)
    return parse_job(HEAD.format(body=body), "t.yaml")


def _square() -> tuple[list[str], np.ndarray]:
    p, r = _pose()
    corners = np.array(p) + np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, -50]])
    pts = [f"{{position_mm: {corners[0].tolist()}, rotvec_deg: {r}}}",
           f"{{position_mm: {corners[1].tolist()}}}",
           f"{{position_mm: {corners[2].tolist()}, blend_mm: 40}}",
           f"{{position_mm: {corners[3].tolist()}, rotvec_deg: {(np.array(r) + [5, -5, 10]).tolist()}}}"]
    return pts, corners / 1e3


def test_a_waypoints_job_starts_at_the_first_pose_ends_at_the_last_and_blends_without_stopping() -> None:
    pts, corners = _square()
    job = _job(pts)
    tr = job.make_trajectory()
    x0 = job.posture().x(START)
    tr.bind(x0)
    dt = job.params.period
    ts = np.arange(0.0, job.duration, dt)
    xd, xdd = tr.evaluate_many(ts)
    assert np.allclose(xd[0], x0, atol=1e-6)                           # from where the arm is
    assert np.allclose(xd[-1, :3], corners[-1], atol=1e-12)
    R_end = rotvec_to_matrix(np.radians(np.array(_pose()[1]) + [5, -5, 10]))
    assert np.allclose(rotvec_to_matrix(xd[-1, 3:6]), R_end, atol=1e-9)
    assert np.abs(xdd[-1]).max() == 0.0 and np.abs(xdd[0]).max() < 1e-9
    # dX_d/dt is the derivative of X_d (the rotation-vector rows too)
    fd = (xd[2:] - xd[:-2]) / (2 * dt)
    assert np.abs(fd - xdd[1:-1]).max() < 2e-3 * max(1.0, np.abs(xdd).max())
    speed = np.linalg.norm(xdd[:, :3], axis=1)
    for k, r in ((1, 0.03), (2, 0.04)):
        d = np.linalg.norm(xd[:, :3] - corners[k], axis=1)
        i = int(np.argmin(d))
        assert d[i] <= r and speed[i] > 0.03, (k, d[i], speed[i])
    assert speed.max() <= 0.1 * 1.01
    assert check_job(job, START).ok


def test_a_blend_of_zero_stops_at_its_waypoint() -> None:
    """The segment's blend_mm 0 at points[1] (a stop: two rest-to-rest paths), points[2]'s own 40 mm."""
    pts, corners = _square()
    job = _job(pts, "blend_mm: 0\n    speed_mm_s: 100")
    assert len(job.segment_specs[0].paths) == 2
    tr = job.make_trajectory()
    tr.bind(job.posture().x(START))
    xd, xdd = tr.evaluate_many(np.arange(0.0, job.duration, 0.001))
    d = [np.linalg.norm(xd[:, :3] - corners[k], axis=1) for k in (1, 2)]
    i1, i2 = int(np.argmin(d[0])), int(np.argmin(d[1]))
    assert d[0][i1] < 1e-6 and np.linalg.norm(xdd[i1, :3]) < 1e-3      # through it, at rest
    assert d[1][i2] > 0.005 and np.linalg.norm(xdd[i2, :3]) > 0.03     # cut, moving


def _refused(points: list[str], extra: str = "blend_mm: 30") -> str:
    with pytest.raises(JobError) as info:
        _job(points, extra)
    return str(info.value)


def test_the_refusals_name_the_field() -> None:
    pts, _ = _square()
    assert "trajectory[0].points: needs at least 2 waypoints" in _refused(pts[:1])
    msg = _refused(pts, "blend_mm: 60")
    assert "trajectory[0].blend_mm: 60 mm at points[1] is more than half the leg" in msg and "at most 50 mm" in msg
    msg = _refused([pts[0], pts[1], pts[2].replace("blend_mm: 40", "blend_mm: 80"), pts[3]])
    assert "trajectory[0].points[2].blend_mm: 80 mm at points[2] is more than half" in msg
    assert "points[0].blend_mm: the first and the last waypoint have no blend" in _refused(
        [pts[0].replace("}", ", blend_mm: 5}"), pts[1]])
    assert "points[0]: needs an orientation" in _refused([pts[1], pts[3]])
    assert "points[1]: is the same pose as points[0]" in _refused([pts[0], pts[0], pts[1]])
    assert "points[1]: give one orientation" in _refused(
        [pts[0], pts[1].replace("}", ", rotvec_deg: [0, 0, 0], axis: [0, 0, 1], deg: 10}")])
    assert "points[1].deg: an orientation as a turn needs both axis and deg" in _refused(
        [pts[0], pts[1].replace("}", ", axis: [0, 0, 1]}")])
    assert "trajectory[0].speed_mm_s: must be positive" in _refused(pts, "speed_mm_s: -1")
    assert "trajectory[0].points[1].rotvec_deg: must have 3 entries" in _refused(
        [pts[0], pts[1].replace("}", ", rotvec_deg: [1, 2]}")])
    # rows that are not the tool's position and orientation, in order
    tool_rows = "drives the tool's position rows x, y, z, and then its orientation rows rx, ry, rz"
    assert tool_rows in _refused(pts, "rows: [y, x, z, rx, ry, rz]")
    assert tool_rows in _refused(pts, "rows: [rx, ry, rz, x, y, z]")
    assert _job(pts, "rows: [x, y, z, rx, ry, rz]\n    blend_mm: 30\n    speed_mm_s: 100\n    accel_mm_s2: 800")


def test_without_toppra_a_waypoints_job_says_which_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    pts, _ = _square()
    monkeypatch.setitem(sys.modules, "toppra", None)      # import toppra raises ImportError
    msg = _refused(pts)
    assert "trajectory[0]: a waypoints path is timed by toppra" in msg and "pip install 'rakcd[paths]'" in msg
