"""The job commands: ``upload``, ``list``, ``delete_job`` and ``start`` (docs/SOCKET.md).

Everything slow happens here, in a client's thread of the service process: JSON, YAML, the
offline check (in the checker process, :mod:`.checkerpool`), compiling a job into a
:class:`~rakcd.ipc.messages.JobPlan` and its samples. The loop only receives
:class:`~rakcd.ipc.messages.StartJob`: the plan, its samples as a memfd.

A job is stored self-contained at upload (its text and every file it referred to, as
checked) and ``start`` runs exactly those bytes, checked again from the arm's joints when
the arm is elsewhere than where the upload was checked. A job whose run is streaming is not
deleted (BAD_STATE: stop it first), so ``runs`` never shows a running job that ``list`` does
not know; a deleted job's runs keep their records and telemetry.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import replace
from typing import Any, Callable

import numpy as np

from rakcd.core.job.errors import JobError
from rakcd.core.job.fields import fmt_num
from rakcd.core.job.parse import Job
from rakcd.core.job.schema import MAX_NAME_CHARS
from rakcd.core.motion.approach import AT_START_RAD, approach_duration, approach_joints, first_target
from rakcd.core.motion.runs import JobRun
from rakcd.daemon.config.load import Config
from rakcd.daemon.service import ranges as R
from rakcd.daemon.service.checker import check_upload, parse
from rakcd.daemon.service.checkerpool import CheckerPool
from rakcd.daemon.service.handlers.refusals import storage_error
from rakcd.daemon.service.jobfiles import StoredFiles, check_files_arg
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.storage import StorageHealth
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.store import JobRunning, NoSuchJob, Store, StoreError
from rakcd.ipc.codes import ErrorCode, RequestError, deg
from rakcd.ipc.messages import JobPlan, StartJob
from rakcd.ipc.samples import compile_job
from rakcd.ipc.shm import diag_names, motion_capacity

#: seconds an approach may take beyond its duration before the start gives up
APPROACH_GRACE_S = 5.0

log = logging.getLogger("rakcd")


class JobCommands:
    """``upload``, ``list``, ``delete_job``, ``start``."""

    def __init__(self, cfg: Config, n_servo: int, store: Store, view: LoopView, link: LoopLink,
                 runs: Runs, checker: CheckerPool, storage: StorageHealth,
                 movej: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        """``movej``: the movej command (a job's approach is one)."""
        self._cfg, self._n_servo, self._store = cfg, n_servo, store
        self._view, self._link, self._runs, self._checker = view, link, runs, checker
        self._storage = storage
        self._movej = movej

    def cmd_upload(self, args: dict[str, Any]) -> dict[str, Any]:
        name = R.request_text(args, "name", MAX_NAME_CHARS, "upload")
        fmt = args.get("format", "yaml")
        content = args.get("content")
        if fmt not in ("yaml", "csv"):
            raise RequestError(ErrorCode.BAD_REQUEST, f"upload 'format' must be yaml or csv, "
                               f"got {fmt_num(fmt)}")
        if not isinstance(content, str) or not content.strip():
            raise RequestError(ErrorCode.BAD_REQUEST, "upload needs 'content': the file's text")
        try:
            files = check_files_arg(args.get("files"))
        except ValueError as exc:
            raise RequestError(ErrorCode.BAD_REQUEST, f"upload {exc}") from None
        theta0 = self._link.need_ready("check the job")
        if self._store.count_jobs() >= self._cfg.max_jobs:
            raise RequestError(ErrorCode.TOO_LARGE, f"the state directory already holds "
                               f"{self._cfg.max_jobs} jobs (max_jobs)")
        res = self._check(name, fmt, content, theta0, files)
        # a job whose only problem is where the arm is now is stored: start it with approach
        far = not res["ok"] and bool(res.get("start_offset"))
        if not res["ok"] and not far:
            _refuse(res, "")
        try:   # the job is stored self-contained: its text and every file it referred to
            meta = self._store.save_job(name, fmt, content, {
                "duration": res["duration"], "robot": res["robot"],
                "file_sources": res.get("file_sources") or {}, "summary": res["summary"],
                "checked_from_deg": None if far else deg(theta0)}, files=res.get("files"))
        except OSError as exc:
            self._storage.failed("upload", exc.strerror or str(exc))
            raise storage_error(exc, "store the job") from None
        self._storage.wrote("upload")
        log.info("job %s (%s) accepted: %.3f s", meta["job_id"], name, res["duration"])
        out = {"job_id": meta["job_id"], "name": name, "duration": res["duration"],
               "summary": res["summary"], "warnings": list(res.get("warnings") or [])}
        if far:
            out["warnings"].append(f"stored, but {res['message']}".replace(
                "rakc start JOB", f"rakc start {meta['job_id']}"))
        return out

    def cmd_list(self, args: dict[str, Any]) -> dict[str, Any]:
        jobs = [{k: j.get(k) for k in ("job_id", "name", "uploaded", "duration", "robot",
                                       "file_sources", "format")} for j in self._store.list_jobs()]
        return {"jobs": jobs}

    def cmd_delete_job(self, args: dict[str, Any]) -> dict[str, Any]:
        """``{job_id}`` -> ``{job_id, name, deleted: true}`` (``rakc jobs rm ID``)."""
        job_id = args.get("job_id")
        if not isinstance(job_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "delete_job needs 'job_id' (see 'list')")
        try:
            name = self._store.delete_job(job_id, self._runs.running_of_job)
        except NoSuchJob:
            raise RequestError(ErrorCode.NOT_FOUND, f"no job {job_id!r} (see 'list')") from None
        except JobRunning as exc:
            raise RequestError(ErrorCode.BAD_STATE, f"job {job_id} is running (run "
                               f"{exc.run_id}); stop it first") from None
        except OSError as exc:
            raise RequestError(ErrorCode.STORAGE, f"cannot delete job {job_id}: "
                               f"{exc.strerror}") from None
        log.info("job %s (%s) deleted", job_id, name)
        return {"job_id": job_id, "name": name, "deleted": True}

    def cmd_start(self, args: dict[str, Any]) -> dict[str, Any]:
        job_id = args.get("job_id")
        if not isinstance(job_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "start needs 'job_id' (see 'list')")
        try:
            found = self._store.load_job(job_id)
        except StoreError as exc:
            raise RequestError(ErrorCode.REJECTED, f"rejected: {exc}") from None
        if found is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no job {fmt_num(job_id)} (see 'list')")
        meta, content, files = found      # exactly the bytes checked at upload (digest verified)
        self._view.require_idle("start")
        theta0 = self._link.need_ready("start")
        job = self._parse(meta, content, files)
        approach = None
        if args.get("approach"):
            approach = self._approach(meta["job_id"], job, theta0)
            if approach is not None:
                theta0 = self._link.need_ready("start")
        checked = meta.get("checked_from_deg")
        if checked is None or max(abs(a - b) for a, b in zip(deg(theta0) or [], checked)) > 0.1:
            # The arm is elsewhere than where the upload was checked: check again from here.
            res = self._check(meta["name"], meta.get("format", "yaml"), content, theta0, files,
                              stored=True)
            if not res["ok"]:
                _refuse(res, "from the arm's current joints: ")
        plan, fd = self._compile(job, theta0)
        try:
            try:
                run = self._runs.begin("job", meta["name"], job_id, float(job.duration),
                                       diag_names(plan.m), {"robot": job.robot_name,
                                                            "file_sources": meta.get("file_sources") or {},
                                                            "row_names": list(job.row_names),
                                                            "row_units": list(job.row_units),
                                                            "replay": self._replay_record(theta0)},
                                       posture=job.posture(), files=files or None)
            except OSError as exc:
                raise storage_error(exc, "start a run (its record and telemetry)") from None
            try:
                out = self._link.call(StartJob(plan=plan, serial=run.serial, run_id=run.run_id,
                                               theta0=tuple(theta0)), fds=[fd])
                if approach is not None:
                    out = dict(out, approach=approach)
                return out
            except RequestError as exc:
                self._runs.discard(run, exc.message)
                raise
        finally:
            os.close(fd)

    def _check(self, name: str, fmt: str, content: str, theta0: tuple[float, ...],
               files: dict[str, str] | None = None, stored: bool = False) -> dict:
        """The offline check in the checker process (see checker.check_upload)."""
        cfg = self._cfg
        lim = self._view.servo_limits or {}
        return self._checker.run(check_upload, name, fmt, content, cfg.robot, self._n_servo,
                                 list(theta0), lim.get("q_min"), lim.get("q_max"),
                                 lim.get("qd_max"), cfg.controller, cfg.period_s,
                                 files=files, jobs_dir=cfg.jobs_dir, stored=stored,
                                 qdd_max=lim.get("qdd_max"))

    def _replay_record(self, theta0: tuple[float, ...]) -> dict[str, Any]:
        """What ``rakc replay`` needs besides the stored job and the telemetry
        (:mod:`rakcd.offline.replay`): the start joints and the settings the job was compiled
        with."""
        cfg = self._cfg
        return {"theta0_rad": list(theta0), "robot": cfg.robot,
                "controller": cfg.controller, "loop_backend": cfg.loop_backend,
                "period_s": cfg.period_s, "feedback_mode": cfg.feedback_mode}

    def _parse(self, meta: dict[str, Any], content: str, files: dict[str, str]) -> Job:
        """A stored job as uploaded (INVALID_JOB when it no longer parses)."""
        cfg = self._cfg
        try:
            return parse(meta["name"], meta.get("format", "yaml"), content, cfg.robot,
                         cfg.controller, StoredFiles(files))
        except JobError as exc:
            raise RequestError(ErrorCode.INVALID_JOB, str(exc)) from None

    def _approach(self, job_id: str, job: Job, theta0: tuple[float, ...]) -> dict[str, Any] | None:
        """Move the arm to the job's start (its start_deg, else joints where its first target is)
        by a joint move within half the joints' limits, and wait for it to arrive; None when the
        arm is there already. RequestError when the start is out of reach or the move ends
        otherwise than arrived."""
        n = int(job.robot.n)
        here = np.asarray(theta0[:n], dtype=float)
        lim = self._view.servo_limits or {}
        robot = job.robot

        def servo(key: str, model: Any) -> np.ndarray:
            got = lim.get(key)
            return np.asarray(got[:n] if got else model[:n], dtype=float)
        lo = np.maximum(np.asarray(robot.q_min, float), servo("q_min", robot.q_min))
        hi = np.minimum(np.asarray(robot.q_max, float), servo("q_max", robot.q_max))
        if job.theta0 is not None:
            target = np.asarray(job.theta0, dtype=float)
        else:
            posture = job.posture()
            xd0 = first_target(job.make_trajectory(), posture.x(here))
            target = approach_joints(posture, xd0, here, lo, hi)
            if target is None:
                raise RequestError(ErrorCode.REJECTED, "rejected: the job's first target is out of "
                                   "the arm's reach from here (no joints found for it): approach "
                                   "it by hand (rakc movej) or change the job")
        if float(np.max(np.abs(target - here))) < AT_START_RAD:
            return None
        q_to = np.array(theta0, dtype=float)
        q_to[:n] = target
        vmax = servo("qd_max", robot.qd_max)
        amax = lim.get("qdd_max") or (list(robot.qdd_max) if robot.qdd_max is not None else None)
        dur = approach_duration(here, target, vmax, None if amax is None else np.asarray(amax[:n], float))
        started = self._movej({"joints_deg": [math.degrees(v) for v in q_to], "duration_s": dur})
        run_id = started["run_id"]
        log.info("approach of job %s: %s to %s deg in %.1f s", job_id, run_id,
                 deg(tuple(q_to)), dur)
        deadline = time.monotonic() + dur + APPROACH_GRACE_S
        while time.monotonic() < deadline:
            rec = self._store.read_run_meta(run_id) or {}
            if rec.get("outcome") not in (None, "running"):
                break
            time.sleep(0.02)
        rec = self._store.read_run_meta(run_id) or {}
        if rec.get("outcome") != "completed":
            raise RequestError(ErrorCode.BAD_STATE, f"the approach ({run_id}) ended "
                               f"{rec.get('outcome', 'not in time')}"
                               f"{': ' + rec['detail'] if rec.get('detail') else ''}; the job was not started")
        return {"run_id": run_id, "joints_deg": deg(tuple(q_to)), "duration_s": dur}

    def _compile(self, job: Job, theta0: tuple[float, ...]) -> tuple[JobPlan, int]:
        """The job as the loop runs it: a :class:`JobPlan` and a memfd of its samples."""
        n = int(job.robot.n)
        th = np.asarray(theta0[:n], dtype=float)
        period = self._cfg.period_s
        try:  # the same construction the loop does, and three steps (errors surface here);
            # on the loop's backend: loop_backend numpy runs the numpy reference whatever the job says
            params = replace(job.params, backend="numpy") if self._cfg.loop_backend == "numpy" else job.params
            trial = JobRun(job, theta0=th, period=period, backend=params.backend)
            for _ in range(3):
                trial.step(None, 1.0)
        except Exception as exc:  # RunError and friends: the job cannot run from here
            raise RequestError(ErrorCode.REJECTED, f"rejected: {exc}") from None
        m = len(job.row_names)
        if 3 * m + 6 > motion_capacity(self._n_servo):
            raise RequestError(ErrorCode.REJECTED, f"rejected: {m} posture rows are more than "
                               f"the telemetry ring row holds")
        return compile_job(job, th, period, params)


def _refuse(res: dict[str, Any], where: str) -> None:
    """Raise the RequestError of a failed check result."""
    kind = res.get("kind")
    if kind == "invalid":
        raise RequestError(ErrorCode.INVALID_JOB, res["message"])
    if kind == "too_large":
        raise RequestError(ErrorCode.TOO_LARGE, res["message"])
    raise RequestError(ErrorCode.REJECTED, f"rejected {where}{res['message']}"
                       if where else f"rejected: {res['message']}")
