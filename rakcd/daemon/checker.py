"""Upload/start checks run in a separate process, so an offline simulation never takes the
GIL (or a CPU slice) from the real-time loop.

:func:`check_upload` parses a job (YAML or CSV of samples) and runs ``rakcd.run.check_job``
from the given joints with the servo's limits; it returns a plain dict (picklable).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def init_worker() -> None:
    """In the checker process: die with the daemon (PR_SET_PDEATHSIG), never outlive it."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def warm_up() -> bool:
    """Import the core in the checker process so the first upload is quick."""
    import rakcd.job  # noqa: F401
    import rakcd.run  # noqa: F401

    return True


def parse(name: str, fmt: str, content: str, default_robot: str,
          controller_defaults: dict | None = None):
    """A Job from uploaded text; raises rakcd.job.JobError.

    ``controller_defaults`` (the daemon's ``controller`` setting) fill the job's
    ``controller:`` keys it does not set. Errors are reported against the text as uploaded.
    """
    import yaml

    from rakcd.job import JobError, parse_job, parse_samples_job

    if fmt == "csv":
        extra = {"controller": dict(controller_defaults)} if controller_defaults else None
        return parse_samples_job(content, source=name, robot=default_robot, defaults=extra)
    job = parse_job(content, source=name, default_robot=default_robot)  # errors name lines
    if not controller_defaults:
        return job
    doc = yaml.safe_load(content)
    ctl = dict(controller_defaults)
    ctl.update(doc.get("controller") or {})
    doc["controller"] = ctl
    try:
        merged = parse_job(yaml.safe_dump(doc, sort_keys=False), source=name,
                           default_robot=default_robot)
    except JobError as exc:
        raise JobError("controller", f"with the daemon's controller defaults: {exc.message}",
                       name) from None
    merged.text = content
    return merged


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    return v


def check_upload(name: str, fmt: str, content: str, default_robot: str, n_servo: int,
                 theta0_servo: list[float], q_min: list[float] | None,
                 q_max: list[float] | None, qd_max: list[float] | None,
                 controller_defaults: dict | None = None,
                 period_s: float | None = None) -> dict[str, Any]:
    """Validate and simulate a job from ``theta0_servo`` (rad, servo joints).

    Returns ``{"ok": True, "duration", "robot", "summary"}``, or ``{"ok": False, "kind":
    "invalid"|"rejected", "message", "t_fail"}``.
    """
    from rakcd.job import JobError
    from rakcd.run import check_job

    try:
        job = parse(name, fmt, content, default_robot, controller_defaults)
    except JobError as exc:
        return {"ok": False, "kind": "invalid", "message": str(exc), "t_fail": None}
    robot = job.robot
    n = int(robot.n)
    servo_joints = int(getattr(robot, "servo_joints", n))
    if servo_joints != n_servo:
        return {"ok": False, "kind": "rejected", "t_fail": None,
                "message": f"job robot {job.robot_name} drives an arm of {servo_joints} joints; "
                           f"the servo has {n_servo}"}
    theta0 = np.asarray(theta0_servo[:n], dtype=float)

    def cut(v: list[float] | None) -> np.ndarray | None:
        return None if v is None else np.asarray(v[:n], dtype=float)

    # The tighter of the model's and the servo's limits applies.
    lo = robot.q_min if q_min is None else np.maximum(robot.q_min, cut(q_min))
    hi = robot.q_max if q_max is None else np.minimum(robot.q_max, cut(q_max))
    vmax = robot.qd_max if qd_max is None else np.minimum(robot.qd_max, cut(qd_max))
    res = check_job(job, theta0, q_min=lo, q_max=hi, qd_max=vmax, period=period_s)
    if not res.ok:
        t = res.t_fail
        at = f" at t = {t:.3f} s" if t is not None and "at t =" not in res.reason else ""
        return {"ok": False, "kind": "rejected", "message": f"{res.reason}{at}",
                "t_fail": None if t is None else float(t), "summary": _jsonable(res.summary)}
    return {"ok": True, "duration": float(job.duration), "robot": job.robot_name,
            "summary": _jsonable(res.summary)}
