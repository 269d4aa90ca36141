"""The runs the loop streams, as the service records them: the run record, the telemetry files.

A command begins a run here (:meth:`Runs.begin`: its record in the state directory, its CSV
file, the MCAP file and the live view's channels when those extras are there) before it asks
the loop to stream it, under a serial number the loop tags each telemetry row with. The pump
thread (:mod:`.looplink`) drains the loop's telemetry ring into the runs' files every 20 ms
(:meth:`Runs.drain`) and ends a run when the loop reports it finished, so a run's rows are on
disk before its end is recorded; a loop that died or a daemon that stops ends them all.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from typing import Any

import numpy as np

from rakcd.core.posture import Posture
from rakcd.daemon.config.load import Config
from rakcd.daemon.service.store import Store, utc_now
from rakcd.daemon.service.telemetry import foxglove, mcapfile
from rakcd.daemon.service.storage import StorageHealth
from rakcd.daemon.service.telemetry.csvfile import RunFile
from rakcd.daemon.service.truth import RunTruth
from rakcd.ipc.codes import Cause, State
from rakcd.ipc.messages import RunFinished
from rakcd.ipc.shm import SharedBlock

log = logging.getLogger("rakcd")


class ActiveRun:
    """What the service knows of a run the loop streams (or is about to)."""

    def __init__(self, serial: int, run_id: str, kind: str, name: str, job_id: str | None,
                 duration: float, meta: dict[str, Any], file: RunFile,
                 truth: RunTruth | None = None) -> None:
        self.serial, self.run_id, self.kind, self.name = serial, run_id, kind, name
        self.job_id, self.duration, self.meta, self.file = job_id, duration, meta, file
        self.truth = truth   # a job or live run's measured errors (None: a movej)
        self.failed_truth = 0  # the computed columns' count once computing them failed (NaN)


class Runs:
    """The active runs by serial, their files, and the live view they also feed."""

    def __init__(self, cfg: Config, robot_name: str, n_servo: int, store: Store,
                 health: StorageHealth) -> None:
        self._cfg = cfg
        self._health = health
        self._robot_name = robot_name
        self._n_servo = n_servo
        self._store = store
        self._live: foxglove.LiveView | None = None
        self._serials = itertools.count(1)
        self._runs: dict[int, ActiveRun] = {}
        self._lock = threading.Lock()
        self._drain_lock = threading.Lock()

    # ------------------------------------------------------------------ the live view

    def start_live_view(self) -> None:
        """The Foxglove server of the ``live_view`` setting (off by default)."""
        self._live = foxglove.start(self._cfg.live_view)

    def stop_live_view(self) -> None:
        if self._live is not None:
            self._live.stop()

    # ------------------------------------------------------------------ a run

    def begin(self, kind: str, name: str, job_id: str | None, duration: float,
              diag_names: list[str], extra: dict[str, Any],
              posture: Posture | None = None, files: dict[str, str] | None = None) -> ActiveRun:
        """A new run's record and files (raises OSError when the state directory cannot);
        ``posture``: the run's tasks on the robot model, for the errors from the measured joints
        and the continuous angle rows (:mod:`.truth`; a run without posture rows has none);
        ``files``: those stored with its job (reference -> text), for the robot's 3D frames."""
        run_id = self._store.new_run_id()
        cfg = self._cfg
        meta = {"run_id": run_id, "job_id": job_id, "name": name, "kind": kind,
                "started": utc_now(), "started_unix_ns": time.time_ns(), "ended": None,
                "duration": duration, "cycles": 0,
                "outcome": "running", "feedback_mode": cfg.feedback_mode,
                "period_s": cfg.period_s, "robot": extra.pop("robot", self._robot_name),
                "columns_doc": "docs/TELEMETRY.md", **extra}
        try:
            self._store.write_run_meta(run_id, meta)
        except OSError as exc:
            self._health.failed("run_record", exc.strerror or str(exc))
            raise
        self._health.wrote("run_record")
        truth = RunTruth(posture, self._n_servo, len(diag_names)) \
            if posture is not None and diag_names else None
        f = RunFile(self._store.run_dir(run_id) / "telemetry.csv", self._n_servo, diag_names,
                    meta.get("row_names"), meta.get("row_units"), meta["started_unix_ns"],
                    truth.names if truth is not None else ())
        f.mcap = mcapfile.for_run(f.path.with_name(mcapfile.MCAP_NAME), f.columns, meta, files)
        live = self._live
        f.live = live.run(f.columns, meta, files) if live is not None else None
        r = ActiveRun(next(self._serials), run_id, kind, name, job_id, duration, meta, f, truth)
        with self._lock:
            self._runs[r.serial] = r
        return r

    def discard(self, r: ActiveRun, why: str) -> None:
        """A run the loop refused to start: its record says ``not_started``."""
        with self._lock:
            self._runs.pop(r.serial, None)
        r.file.close()
        self._store.write_run_meta(r.run_id, dict(r.meta, outcome="not_started", detail=why,
                                                  ended=utc_now()))

    def get(self, serial: int) -> ActiveRun | None:
        with self._lock:
            return self._runs.get(serial)

    def running_of_job(self, job_id: str) -> list[str]:
        """The run ids of the active runs of a job."""
        with self._lock:
            return [r.run_id for r in self._runs.values() if r.job_id == job_id]

    def rows_written(self) -> dict[str, int]:
        """{run id: telemetry rows on disk} of the active runs."""
        with self._lock:
            return {a.run_id: a.file.rows for a in self._runs.values()}

    # ------------------------------------------------------------------ the pump's side

    def drain(self, shm: SharedBlock | None) -> None:
        """Move the ring's rows into their runs' files."""
        if shm is None or shm.ring is None:
            return
        with self._drain_lock:
            rows = shm.ring_take()
            if not len(rows):
                return
            serials = rows[:, 0]
            with self._lock:
                runs = dict(self._runs)
            for s in np.unique(serials):
                r = runs.get(int(s))
                if r is not None:
                    mine = rows[serials == s]
                    computed = None
                    if r.truth is not None:
                        width = len(r.truth.names)
                        try:
                            computed = r.truth.block(mine)
                        except Exception as exc:  # noqa: BLE001 - telemetry never stops a run
                            log.error("run %s: the measured errors failed: %s", r.run_id, exc)
                            r.truth = None
                            r.failed_truth = width
                    if r.truth is None and r.failed_truth:
                        computed = np.full((len(mine), r.failed_truth), np.nan)
                    before, mcap_before = r.file.errors, r.file.mcap_errors
                    r.file.append(mine, computed)
                    health = self._health
                    if r.file.errors > before:
                        health.lost_rows(r.file.errors - before, r.file.last_error)
                    else:
                        health.wrote("telemetry")
                    if r.file.mcap_errors > mcap_before:
                        health.failed("mcap", r.file.mcap_last_error)

    def finished(self, ev: RunFinished, shm: SharedBlock | None) -> None:
        """The loop's :class:`RunFinished` event: the rows drained, then the record closed."""
        self.drain(shm)
        with self._lock:
            r = self._runs.pop(ev.serial, None)
        if r is not None:
            self._end(r, ev.outcome, ev.detail, ev.cycles, ev.t_reached, ev.error_mm_max, ev.accel_ratio_max)

    def end_all(self, outcome: str, detail: str, shm: SharedBlock | None) -> None:
        """End every active run (the loop died, or the daemon stops)."""
        self.drain(shm)
        with self._lock:
            runs = list(self._runs.values())
            self._runs.clear()
        for r in runs:
            self._end(r, outcome, detail, r.file.rows)

    def state_event(self, state: State, cause: Cause, fault: dict[str, Any] | None,
                    since: float | None) -> None:
        """A state change of the loop, on the live view's and the runs' MCAP event channels;
        MOVING starts the CSV's absolute time at the loop's instant."""
        with self._lock:
            mcaps = [r.file.mcap for r in self._runs.values() if r.file.mcap is not None]
            if state == State.MOVING:
                for r in self._runs.values():
                    r.file.loop_started(since)
        live = self._live
        if live is not None:
            live.state_event(state.name, cause.name, fault, since)
        for m in mcaps:
            m.state_event(state.name, cause.name, fault, since)

    def _end(self, r: ActiveRun, outcome: str, detail: str | None, cycles: int,
             t_reached: float | None = None, error_mm_max: float | None = None,
             accel_ratio_max: float | None = None) -> None:
        """Close the run's record: ``cycles`` streamed (rows beyond the file's were lost),
        ``t_reached`` (s) and ``accel_ratio_max`` (the largest set-point acceleration over the
        joint's limit) when the loop reported them, the largest errors (:meth:`.truth.RunTruth.record`;
        ``error_mm_max``, the loop's largest controller error, mm, is part of ``err_cmd_mm_max``)."""
        meta = dict(r.meta)
        meta.update(outcome=outcome, cycles=r.file.rows, ended=utc_now(), t_reached=t_reached,
                    accel_ratio_max=accel_ratio_max)
        if r.truth is not None:
            meta.update(r.truth.record(error_mm_max))
        elif error_mm_max is not None and r.meta.get("row_names"):
            meta["err_cmd_mm_max"] = error_mm_max
        lost = (cycles or r.file.rows) - r.file.rows
        if lost > 0:
            meta["rows_lost"] = lost
            log.error("run %s: %d telemetry rows lost (ring full or write errors)", r.run_id, lost)
        if detail:
            meta["detail"] = detail
        if r.file.errors:   # disk full or I/O error: the motion went on, the loss is counted
            meta["telemetry_error"] = r.file.last_error
        if r.file.rows and not os.path.lexists(r.file.path):
            meta["telemetry_error"] = "telemetry file deleted"
            log.error("run %s: its telemetry file %s was deleted during the run; its rows "
                      "are lost", r.run_id, r.file.path)
        r.file.close(meta)
        if r.file.mcap_errors:
            self._health.failed("mcap", r.file.mcap_last_error)
        try:
            self._store.write_run_meta(r.run_id, meta)
        except OSError as exc:
            log.error("cannot write the record of run %s: %s", r.run_id, exc)
            self._health.failed("run_record", exc.strerror or str(exc))
        else:
            self._health.wrote("run_record")
