"""Upload/start checks run in a separate process, so an offline simulation never takes the
GIL (or a CPU slice) from the real-time loop.

:func:`check_upload` parses a job (YAML or CSV of samples) and runs ``rakcd.core.motion.check.check_job``
from the given joints with the servo's limits; it returns a plain dict (picklable), with the
referenced files it read (rakcd/daemon/service/jobfiles.py) so the job is stored self-contained.

The process is bounded: :func:`init_worker` makes it die with the daemon (PR_SET_PDEATHSIG),
caps its address space at :data:`MEMORY_LIMIT_BYTES` (``RLIMIT_AS``: ``file: /dev/zero`` or an
alias bomb ends in a MemoryError, not in the host's swap), and each check moves the soft
``RLIMIT_CPU`` to the CPU time used so far plus :data:`CPU_LIMIT_S` (the kernel kills a check
that spins). The service kills and replaces a worker whose check outlasts its wall-clock
timeout (rakcd/daemon/service/checkerpool.py).
"""

from __future__ import annotations

import math
import os
import resource
import threading
import time
from typing import Any

import numpy as np
import yaml

from rakcd.core.job.errors import JobError
from rakcd.core.job.parse import MAX_JOB_BYTES, JobLines, parse_document, parse_job, parse_samples_job
from rakcd.core.motion.check import check_job
from rakcd.daemon.service.jobfiles import StoredFiles, UploadFiles
from rakcd.io.robots import with_robot_files
from rakcd.rtsys.parent import die_with_parent

#: address-space cap of the checker process (bytes); numpy + scipy + the core map ~0.4 GiB
MEMORY_LIMIT_BYTES = 1536 << 20
#: CPU seconds one check may use (a 1-hour job with full diagnostics takes ~300 s of wall clock
#: on this 2-core VM under load; CPU time is less)
CPU_LIMIT_S = 600


def init_worker(memory_limit: int = MEMORY_LIMIT_BYTES) -> None:
    """In the checker process: die with the daemon, bounded memory, no resource tracker."""
    if not die_with_parent():      # the daemon died before the prctl took effect
        os._exit(1)
    parent = os.getppid()

    def orphan_watch() -> None:    # belt and braces: a reparented checker ends itself
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=orphan_watch, name="orphan-watch", daemon=True).start()
    try:
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        soft = memory_limit if hard == resource.RLIM_INFINITY else min(memory_limit, hard)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    except (OSError, ValueError):
        pass
    try:
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    except (OSError, ValueError):
        pass


def _cpu_budget(seconds: int = CPU_LIMIT_S) -> None:
    """Let this check use ``seconds`` more CPU time (soft RLIMIT_CPU; SIGXCPU kills beyond)."""
    try:
        used = resource.getrusage(resource.RUSAGE_SELF)
        spent = int(used.ru_utime + used.ru_stime) + 1
        _, hard = resource.getrlimit(resource.RLIMIT_CPU)
        soft = spent + seconds
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
        resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))
    except (OSError, ValueError):
        pass


def limits() -> dict[str, Any]:
    """This process's limits and pid (for tests and the log)."""
    return {"pid": os.getpid(), "ppid": os.getppid(),
            "as": resource.getrlimit(resource.RLIMIT_AS)[0],
            "cpu": resource.getrlimit(resource.RLIMIT_CPU)[0]}


def warm_up() -> bool:
    """Check a tiny job once in the checker process (its first check pays for the job schema's
    models and compiled code), so the first upload is quick and no check's time limit includes
    them."""
    job = ("name: warm-up\nrobot: puma562\ntasks: [{type: position}]\n"
           "trajectory: [{type: cycloidal, rows: [x], by: [1], duration_s: 0.05}]\n")
    try:
        check_upload("warm-up", "yaml", job, "puma562", 6,
                     [math.radians(x) for x in (-45, -20, -5, 0, 50, 0)], None, None, None)
    except Exception:  # noqa: BLE001 - a warm-up only; a real check reports its own errors
        pass
    return True


def parse(name: str, fmt: str, content: str, default_robot: str,
          controller_defaults: dict | None = None, files: Any = None):
    """A Job from uploaded text; raises rakcd.core.job.parse.JobError.

    ``controller_defaults`` (the daemon's ``controller`` setting) fill the job's
    ``controller:`` keys it does not set. ``files`` reads the files the job refers to
    (:mod:`.jobfiles`; never the disk directly). Every number is held to the ranges the job
    schema declares (:mod:`rakcd.core.job.schema`). Errors are reported against the text as uploaded.
    """



    given = files if files is not None else StoredFiles({})
    # the daemon's own robot (its setting, read from its disk) for a job that names none; a job
    # that names its robot reads every file through the upload's reader (even one named as the
    # daemon's robot file is)
    own = with_robot_files(default_robot, given)
    if fmt == "csv":
        extra = {"controller": dict(controller_defaults)} if controller_defaults else None
        job = parse_samples_job(content, source=name, robot=default_robot, defaults=extra, files=own)
    else:
        size = len(content.encode("utf-8", "replace"))
        if size > MAX_JOB_BYTES:
            raise JobError("", f"file too large ({size} bytes > {MAX_JOB_BYTES})", name)
        JobLines(name, content)            # refuses alias bombs and deep nesting before the load
        try:
            doc = yaml.safe_load(content)
        except Exception:                  # parse_job names the YAML error and its line
            doc = None
        files = given if isinstance(doc, dict) and "robot" in doc else own
        job = parse_job(content, source=name, default_robot=default_robot, files=files)
        if controller_defaults:
            doc["controller"] = {**controller_defaults, **(doc.get("controller") or {})}
            try:
                job = parse_document(doc, JobLines(name, ""), content, default_robot=default_robot, files=files)
            except JobError as exc:
                raise JobError("controller", f"with the daemon's controller defaults: "
                               f"{exc.message}", name) from None
    return job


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
                 period_s: float | None = None, files: dict[str, str] | None = None,
                 jobs_dir: str | None = None, stored: bool = False,
                 qdd_max: list[float] | None = None) -> dict[str, Any]:
    """Validate and simulate a job from ``theta0_servo`` (rad, servo joints), within the tighter
    of the model's and the servo's declared limits (``qdd_max``: its acceleration limits, which
    bound the set-points as the loop bounds them).

    ``files`` are the referenced files sent with the upload; others are read from
    ``jobs_dir`` when one is configured (:class:`.jobfiles.UploadFiles`). With ``stored`` the
    job is a stored one: ``files`` are all it may use.

    Returns ``{"ok": True, "duration", "robot", "summary", "files", "file_sources"}``
    (``robot``: the job's robot as it names it; ``files``: every referenced file as read, to store
    with the job; ``file_sources``: where each was read, :attr:`.jobfiles.UploadFiles.sources`,
    empty for a stored job), or ``{"ok": False, "kind":
    "invalid"|"rejected"|"too_large", "message", "t_fail"}``.
    """
    _cpu_budget()
    try:
        return _check(name, fmt, content, default_robot, n_servo, theta0_servo, q_min, q_max,
                      qd_max, controller_defaults, period_s, files, jobs_dir, stored, qdd_max)
    except MemoryError:
        return {"ok": False, "kind": "too_large", "t_fail": None,
                "message": f"the check of {name} needed more than the checker's "
                           f"{MEMORY_LIMIT_BYTES >> 20} MiB"}


def _check(name: str, fmt: str, content: str, default_robot: str, n_servo: int,
           theta0_servo: list[float], q_min: list[float] | None, q_max: list[float] | None,
           qd_max: list[float] | None, controller_defaults: dict | None,
           period_s: float | None, files: dict[str, str] | None, jobs_dir: str | None,
           stored: bool, qdd_max: list[float] | None = None) -> dict[str, Any]:


    reader = StoredFiles(files or {}) if stored else UploadFiles(files, jobs_dir)
    try:
        job = parse(name, fmt, content, default_robot, controller_defaults, reader)
    except JobError as exc:
        return {"ok": False, "kind": "invalid", "message": str(exc), "t_fail": None}
    used = dict(files or {}) if stored else reader.used
    sources = {} if stored else reader.sources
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
    res = check_job(job, theta0, q_min=lo, q_max=hi, qd_max=vmax, period=period_s,
                    qdd_max=cut(qdd_max))
    if not res.ok:
        t = res.t_fail
        at = f" at t = {t:.3f} s" if t is not None and "at t =" not in res.reason and not res.start_offset else ""
        return {"ok": False, "kind": "rejected", "message": f"{res.reason}{at}",
                "t_fail": None if t is None else float(t), "summary": _jsonable(res.summary),
                "start_offset": res.start_offset, "duration": float(job.duration),
                "robot": job.robot_name, "files": used, "file_sources": sources}
    return {"ok": True, "duration": float(job.duration), "robot": job.robot_name,
            "summary": _jsonable(res.summary), "files": used, "file_sources": sources}
