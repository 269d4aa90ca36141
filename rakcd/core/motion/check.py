"""The upload check: a job simulated offline from the arm's joints, refused with a time and a
sentence for anything the arm must not do (a joint limit, a speed, an acceleration the servo would
refuse, a tracking error beyond the job's limits, a non-finite value).

The daemon's checker (rakcd/daemon/service/checker.py) calls :func:`check_job` before storing an
upload and again before a start; it is pure and deterministic, like the runs it steps
(:class:`rakcd.core.motion.runs.JobRun`).
"""

from __future__ import annotations

import math

import numpy as np

from protocol import ACCEL_LSB_RAD_S2, max_speed_change  # the servo's own acceleration rule (PROTOCOL.md 6.5)
from rakcd.core.motion.approach import start_offset
from rakcd.core.motion.runs import JobRun, RunError


class CheckResult:
    """Outcome of :func:`check_job`: ``ok``, a ``reason`` sentence, the failure time ``t_fail`` (s)."""

    def __init__(self, ok: bool, reason: str = "", t_fail: float | None = None, summary: dict | None = None,
                 start_offset: bool = False) -> None:
        self.ok, self.reason, self.t_fail, self.summary = ok, reason, t_fail, summary or {}
        #: refused only because the job's first target is far from where the arm is
        self.start_offset = start_offset

    def __repr__(self) -> str:
        return f"CheckResult(ok={self.ok}, reason={self.reason!r}, t_fail={self.t_fail})"


def check_job(job, theta0: np.ndarray | None = None, q_min: np.ndarray | None = None,
              q_max: np.ndarray | None = None, qd_max: np.ndarray | None = None,
              period: float | None = None, qdd_max: np.ndarray | None = None) -> CheckResult:
    """Simulate ``job`` offline from ``theta0`` and refuse what the arm must not do.

    Fails, with the time and a sentence, on: a joint leaving [q_min, q_max] (the tighter of the
    model's and the given limits), a joint speed above qd_max, a tracking error beyond the job's
    limits (target out of reach or too fast: diverged), or a non-finite value. ``period`` (s), when
    given, is the loop's: a job written for another period is refused. The set-points are bounded
    by the tighter of the model's and the given acceleration limits ``qdd_max`` (the servo's
    declared ones), as the loop bounds them (:mod:`rakcd.core.motion.shaping`).
    """
    robot = job.robot
    lo = robot.q_min if q_min is None else np.maximum(robot.q_min, np.asarray(q_min, float)[: robot.n])
    hi = robot.q_max if q_max is None else np.minimum(robot.q_max, np.asarray(q_max, float)[: robot.n])
    vmax = robot.qd_max if qd_max is None else np.minimum(robot.qd_max, np.asarray(qd_max, float)[: robot.n])
    amax = np.asarray(getattr(robot, "qdd_max", None) if getattr(robot, "qdd_max", None) is not None
                      else np.full(robot.n, np.inf), float)
    if qdd_max is not None:
        amax = np.minimum(amax, np.asarray(qdd_max, float)[: robot.n])
    try:
        run = JobRun(job, theta0, period=period, diagnostics="off")
    except RunError as exc:
        return CheckResult(False, str(exc), 0.0)
    posture, trajectory = job.posture(), job.make_trajectory()
    rows = (list(job.row_units), list(job.row_names), job.max_error_m, job.max_error_rad)
    if job.theta0 is not None:   # the job's own start: --approach goes there, the job must start there
        own = start_offset(posture, trajectory, np.asarray(job.theta0, float), *rows)
        if own is not None:
            return CheckResult(False, f"the job's start_deg and its first target disagree: "
                               f"{own.text('the pose of its start_deg')}; give start_deg the joints of "
                               f"its first target, or leave start_deg out (the approach then goes to "
                               f"the first target)", 0.0)
    off = start_offset(posture, trajectory, run.q, *rows)
    if off is not None:   # where the arm is, not the controller: say so, and how to get there
        return CheckResult(False, f"the job cannot start from where the arm is: {off.text()}; "
                           f"bring the arm to the job's start first: rakc start JOB --approach "
                           f"(the socket's start with approach: true)", 0.0, start_offset=True)
    if qdd_max is not None and run.shaper is not None:   # the set-points bounded as the loop bounds them
        run.shaper.restrict(np.asarray(qdd_max, float)[: robot.n], run.period, resolution=ACCEL_LSB_RAD_S2)
    units = job.row_units
    limit = np.array([job.max_error_m if u == "m" else job.max_error_rad for u in units])
    names = job.row_names
    q_prev = run.q.copy()
    v_prev = np.zeros(robot.n)  # the arm starts at rest
    dv_max = np.array([max_speed_change(a, run.period) if np.isfinite(a) else np.inf for a in amax])
    max_err = np.zeros(len(units))
    max_speed = np.zeros(robot.n)
    steps = int(math.ceil(job.duration / run.period - 1e-9))
    for _ in range(steps):
        t = run.t
        q = run.step()
        e = np.abs(run.controller.e_prev)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(e))):
            return CheckResult(False, f"the controller diverged (non-finite joints) at t = {t:.3f} s", t)
        np.maximum(max_err, e, out=max_err)
        bad = np.nonzero(e > limit)[0]
        if bad.size:
            r = int(bad[0])
            unit, f = ("mm", 1e3) if units[r] == "m" else ("deg", 180 / math.pi)
            return CheckResult(False, f"tracking error of {names[r]} reached {e[r] * f:.1f} {unit} (limit {limit[r] * f:g} {unit}) "
                               f"at t = {t:.3f} s: the target is out of reach or moves too fast", t)
        for j in np.nonzero((q < lo) | (q > hi))[0]:
            lim = lo[j] if q[j] < lo[j] else hi[j]
            return CheckResult(False, f"joint {j + 1} would reach {math.degrees(q[j]):.1f} deg, beyond its limit "
                               f"{math.degrees(lim):g} deg, at t = {t:.3f} s", t)
        speed = np.abs(q - q_prev) / run.period
        np.maximum(max_speed, speed, out=max_speed)
        for j in np.nonzero(speed > vmax)[0]:
            return CheckResult(False, f"joint {j + 1} would move at {math.degrees(speed[j]):.1f} deg/s, above its limit "
                               f"{math.degrees(vmax[j]):g} deg/s, at t = {t:.3f} s", t)
        v = (q - q_prev) / run.period
        for j in np.nonzero(np.abs(v - v_prev) > dv_max)[0]:
            return CheckResult(False, f"joint {j + 1} would change its speed from {math.degrees(v_prev[j]):.1f} to "
                               f"{math.degrees(v[j]):.1f} deg/s in one period, beyond its acceleration limit "
                               f"{math.degrees(amax[j]):g} deg/s^2, at t = {t:.3f} s", t)
        v_prev = v
        q_prev = q.copy()
    summary = {"cycles": steps, "duration_s": job.duration,
               "max_abs_error": [float(v) for v in max_err], "rows": names, "units": units,
               "max_joint_speed_deg_s": [math.degrees(v) for v in max_speed],
               "final_joints_deg": [math.degrees(v) for v in run.q]}
    return CheckResult(True, "", None, summary)
