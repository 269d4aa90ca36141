"""The control socket's commands, served in the service process (docs/SOCKET.md).

Everything slow happens here, in a client's thread of the service process: JSON, YAML, the
offline check (in the checker process), compiling a job into a :class:`~.plan.JobPlan` and its
samples, telemetry pages. The loop only receives small messages: ``start_job`` (the plan, its
samples as a memfd), ``movej`` (from, to, duration), ``stop``, ``hold``, ``resume``,
``reset``, ``reset_stats``.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import os
from typing import Any, Callable

import numpy as np

from . import ranges as R
from .states import ErrorCode, RequestError, State
from .supervisor import deg

log = logging.getLogger("rakcd")

CHECK_TIMEOUT_S = 300.0


class Commands:
    """Mixin of :class:`~.service.Service`: one ``cmd_*`` method per socket command."""

    cfg: Any
    store: Any
    robot: Any
    n_servo: int
    servo_limits: dict[str, list[float]] | None
    _pool: Any
    _pool_lock: Any

    # ------------------------------------------------------------------ the checker

    def _pool_submit(self, fn: Callable, *args: Any) -> Any:
        with self._pool_lock:
            if self._pool is None:
                self._pool = self._new_pool()  # type: ignore[attr-defined]
            pool = self._pool
        try:
            return pool.submit(fn, *args).result(timeout=CHECK_TIMEOUT_S)
        except cf.process.BrokenProcessPool:
            with self._pool_lock:
                self._pool = None
            raise RequestError(ErrorCode.INTERNAL, "the job checker process died; try again") \
                from None
        except cf.TimeoutError:
            raise RequestError(ErrorCode.INTERNAL, f"the job check took longer than "
                               f"{CHECK_TIMEOUT_S:g} s") from None

    def check(self, name: str, fmt: str, content: str, theta0: tuple[float, ...]) -> dict:
        from .checker import check_upload

        lim = self.servo_limits or {}
        return self._pool_submit(check_upload, name, fmt, content, self.cfg.robot, self.n_servo,
                                 list(theta0), lim.get("q_min"), lim.get("q_max"),
                                 lim.get("qd_max"), self.cfg.controller, self.cfg.period_s)

    def _require_idle(self, what: str) -> None:
        st = self.state  # type: ignore[attr-defined]
        if st != State.IDLE:
            fault = self.fault  # type: ignore[attr-defined]
            extra = f" ({fault['message']}; reset first)" if st == State.FAULT and fault else ""
            raise RequestError(ErrorCode.BAD_STATE, f"cannot {what}: state is {st.name}{extra}")

    # ------------------------------------------------------------------ jobs

    def cmd_upload(self, args: dict[str, Any]) -> dict[str, Any]:
        name = R.request_text(args, "name", R.MAX_NAME_CHARS, "upload")
        fmt = args.get("format", "yaml")
        content = args.get("content")
        if fmt not in ("yaml", "csv"):
            raise RequestError(ErrorCode.BAD_REQUEST, f"upload 'format' must be yaml or csv, "
                               f"got {fmt!r}")
        if not isinstance(content, str) or not content.strip():
            raise RequestError(ErrorCode.BAD_REQUEST, "upload needs 'content': the file's text")
        theta0 = self.need_ready("check the job")  # type: ignore[attr-defined]
        if self.store.count_jobs() >= self.cfg.max_jobs:
            raise RequestError(ErrorCode.TOO_LARGE, f"the state directory already holds "
                               f"{self.cfg.max_jobs} jobs (max_jobs)")
        res = self.check(name, fmt, content, theta0)
        if not res["ok"]:
            if res["kind"] == "invalid":
                raise RequestError(ErrorCode.INVALID_JOB, res["message"])
            raise RequestError(ErrorCode.REJECTED, f"rejected: {res['message']}")
        meta = self.store.save_job(name, fmt, content, {
            "duration": res["duration"], "robot": res["robot"], "summary": res["summary"],
            "checked_from_deg": deg(theta0)})
        log.info("job %s (%s) accepted: %.3f s", meta["job_id"], name, res["duration"])
        return {"job_id": meta["job_id"], "name": name, "duration": res["duration"],
                "summary": res["summary"]}

    def cmd_list(self, args: dict[str, Any]) -> dict[str, Any]:
        jobs = [{k: j.get(k) for k in ("job_id", "name", "uploaded", "duration", "robot",
                                       "format")} for j in self.store.list_jobs()]
        return {"jobs": jobs}

    def cmd_runs(self, args: dict[str, Any]) -> dict[str, Any]:
        out = [{k: m.get(k) for k in ("run_id", "job_id", "name", "kind", "started", "ended",
                                      "cycles", "outcome", "error_mm_max", "duration")}
               for m in self.store.list_runs()]
        st = self.status(with_loop=False)  # type: ignore[attr-defined]
        run = st.get("run")
        for r in out:
            if run is not None and r["run_id"] == run["run_id"]:
                r["cycles"] = run["cycles"]
        return {"runs": out}

    def cmd_telemetry(self, args: dict[str, Any]) -> dict[str, Any]:
        from .telemetry import read_telemetry

        run_id = args.get("run_id")
        if not isinstance(run_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "telemetry needs 'run_id'")
        offset = R.request_int(args, "offset", 0, R.MAX_TELEMETRY_OFFSET, "telemetry", 0)
        limit = min(R.request_int(args, "limit", 0, R.MAX_TELEMETRY_OFFSET, "telemetry", 1000),
                    20000)
        meta = self.store.read_run_meta(run_id)
        if meta is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no run {run_id!r} (see 'runs')")
        cols, rows, total = read_telemetry(self.store.run_dir(run_id) / "telemetry.csv",
                                           offset, limit)
        out = {"run_id": run_id, "columns": cols, "rows": rows, "total": total,
               "offset": offset, "outcome": meta.get("outcome")}
        if meta.get("robot"):
            out["robot"] = meta["robot"]
        if meta.get("row_names") is not None:   # posture rows of a job run (SI units: m, rad)
            out["row_names"], out["row_units"] = meta["row_names"], meta.get("row_units")
        return out

    # ------------------------------------------------------------------ motion

    def cmd_start(self, args: dict[str, Any]) -> dict[str, Any]:
        from .checker import parse
        from .plan import diag_names

        job_id = args.get("job_id")
        if not isinstance(job_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "start needs 'job_id' (see 'list')")
        found = self.store.load_job(job_id)
        if found is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no job {job_id!r} (see 'list')")
        meta, content = found
        self._require_idle("start")
        theta0 = self.need_ready("start")  # type: ignore[attr-defined]
        checked = meta.get("checked_from_deg")
        if checked is None or max(abs(a - b) for a, b in zip(deg(theta0), checked)) > 0.1:
            # The arm is elsewhere than where the upload was checked: check again from here.
            res = self.check(meta["name"], meta.get("format", "yaml"), content, theta0)
            if not res["ok"]:
                code = ErrorCode.INVALID_JOB if res["kind"] == "invalid" else ErrorCode.REJECTED
                raise RequestError(code, f"rejected from the arm's current joints: "
                                   f"{res['message']}")
        from rakcd.job import JobError

        try:
            job = parse(meta["name"], meta.get("format", "yaml"), content, self.cfg.robot,
                        self.cfg.controller)
        except JobError as exc:
            raise RequestError(ErrorCode.INVALID_JOB, str(exc)) from None
        plan, fd = self._compile(job, theta0)
        try:
            run = self.new_run("job", meta["name"], job_id, float(job.duration),  # type: ignore[attr-defined]
                               diag_names(plan.m), {"robot": job.robot_name,
                                                     "row_names": list(job.row_names),
                                                     "row_units": list(job.row_units)})
            try:
                return self.call("start_job", fds=[fd], plan=plan, serial=run.serial,  # type: ignore[attr-defined]
                                 run_id=run.run_id, theta0=list(theta0))
            except RequestError as exc:
                self.discard_run(run, exc.message)  # type: ignore[attr-defined]
                raise
        finally:
            os.close(fd)

    def _compile(self, job: Any, theta0: tuple[float, ...]) -> tuple[Any, int]:
        """The job as the loop runs it: a :class:`JobPlan` and a memfd of its samples."""
        from rakcd.run import JobRun

        from .plan import JobPlan, samples_needed, write_samples

        n = int(job.robot.n)
        th = np.asarray(theta0[:n], dtype=float)
        period = self.cfg.period_s
        try:  # the same construction the loop does, and three steps (errors surface here)
            trial = JobRun(job, theta0=th, period=period)
            for _ in range(3):
                trial.step(None, 1.0)
        except Exception as exc:  # RunError and friends: the job cannot run from here
            raise RequestError(ErrorCode.REJECTED, f"rejected: {exc}") from None
        posture = job.posture()
        m = posture.m
        if 3 * m + 6 > _capacity(self.n_servo):
            raise RequestError(ErrorCode.REJECTED, f"rejected: {m} posture rows are more than "
                               f"the telemetry ring row holds")
        trajectory = job.make_trajectory()
        trajectory.bind(trial.x0)
        n_samples = samples_needed(float(job.duration), period)
        fd = os.memfd_create("rakcd-job", os.MFD_CLOEXEC)
        try:
            write_samples(fd, trajectory, n_samples, period, m)
        except BaseException:
            os.close(fd)
            raise
        plan = JobPlan(name=job.name, posture=posture, criterion=job.make_criterion(),
                       params=job.params, theta0=th, duration=float(job.duration),
                       period=period, m=m, n_samples=n_samples,
                       row_names=list(job.row_names), row_units=list(job.row_units))
        return plan, fd

    def cmd_movej(self, args: dict[str, Any]) -> dict[str, Any]:
        from rakcd.run import JointMove

        target = R.request_numbers(args, "joints_deg", self.n_servo, -R.MAX_JOINT_DEG,
                                   R.MAX_JOINT_DEG, "deg", "movej")
        dur = R.request_number(args, "duration_s", *R.MOVEJ_DURATION_S, "s", "movej")
        self._require_idle("move")
        theta0 = self.need_ready("move")  # type: ignore[attr-defined]
        q_to = np.radians(np.asarray(target, dtype=float))
        lim = self.servo_limits
        lo = np.asarray(lim["q_min"]) if lim else np.asarray(self.robot.q_min)
        hi = np.asarray(lim["q_max"]) if lim else np.asarray(self.robot.q_max)
        vmax = np.asarray(lim["qd_max"]) if lim else np.asarray(self.robot.qd_max)
        for j in range(self.n_servo):
            if not lo[j] <= q_to[j] <= hi[j]:
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} target "
                                   f"{target[j]:g} deg is outside the servo's limits "
                                   f"[{math.degrees(lo[j]):.1f}, {math.degrees(hi[j]):.1f}] deg")
        peak = JointMove.peak_speed(np.asarray(theta0), q_to, float(dur))
        for j in range(self.n_servo):
            if peak[j] > vmax[j]:
                need = 2 * abs(q_to[j] - theta0[j]) / vmax[j]
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} would reach "
                                   f"{math.degrees(peak[j]):.4g} deg/s > "
                                   f"{math.degrees(vmax[j]):.4g} deg/s; use duration_s >= "
                                   f"{need:.3g}")
        amax = (lim or {}).get("qdd_max") or getattr(self.robot, "qdd_max", None)
        if amax is not None:  # the cycloid's peak acceleration is 2 pi |dq| / duration^2
            for j in range(self.n_servo):
                acc = 2 * math.pi * abs(q_to[j] - theta0[j]) / float(dur) ** 2
                if np.isfinite(amax[j]) and acc > amax[j]:
                    need = math.sqrt(2 * math.pi * abs(q_to[j] - theta0[j]) / amax[j])
                    raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} would "
                                       f"accelerate at {math.degrees(acc):.4g} deg/s^2 > "
                                       f"{math.degrees(amax[j]):.4g} deg/s^2; use duration_s >= "
                                       f"{need:.3g}")
        run = self.new_run("movej", f"movej {', '.join(f'{x:g}' for x in target)} deg",  # type: ignore[attr-defined]
                           None, float(dur), [], {"target_deg": list(map(float, target))})
        try:
            return self.call("movej", serial=run.serial, run_id=run.run_id,  # type: ignore[attr-defined]
                             theta0=list(theta0), q_to=q_to.tolist(), duration=float(dur))
        except RequestError as exc:
            self.discard_run(run, exc.message)  # type: ignore[attr-defined]
            raise

    def cmd_stop(self, args: dict[str, Any]) -> dict[str, Any]:
        return self.call("stop")  # type: ignore[attr-defined]

    def cmd_hold(self, args: dict[str, Any]) -> dict[str, Any]:
        return self.call("hold")  # type: ignore[attr-defined]

    def cmd_resume(self, args: dict[str, Any]) -> dict[str, Any]:
        return self.call("resume")  # type: ignore[attr-defined]

    def cmd_reset(self, args: dict[str, Any]) -> dict[str, Any]:
        if self.loop_dead is not None:  # type: ignore[attr-defined]
            log.info("reset: starting a new real-time loop")
            return self.restart_loop()  # type: ignore[attr-defined]
        return self.call("reset")  # type: ignore[attr-defined]

    def cmd_estop(self, args: dict[str, Any]) -> dict[str, Any]:
        """ESTOP to the servo at once (its brakes stop the arm), a fault latched until reset."""
        return self.call("estop")  # type: ignore[attr-defined]

    def cmd_reset_stats(self, args: dict[str, Any]) -> dict[str, Any]:
        return self.call("reset_stats")  # type: ignore[attr-defined]


def _capacity(n_joints: int) -> int:
    from .shm import motion_capacity

    return motion_capacity(n_joints)

