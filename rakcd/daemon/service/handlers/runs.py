"""The run commands: ``runs`` (the run records) and ``telemetry`` (a page of a run's rows)
(docs/SOCKET.md).

A run's record is in the state directory from its start; while it streams, ``runs`` reads
its cycles from the loop's status block and its rows on disk from its file, and a run whose
telemetry file was deleted says so. A telemetry page is read from the run's files by seek
(:func:`~rakcd.daemon.service.telemetry.csvfile.read_telemetry`), in slices.
"""

from __future__ import annotations

import logging
from typing import Any

from rakcd.daemon.service import ranges as R
from rakcd.daemon.service.handlers.status import StatusCommands
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.store import Store
from rakcd.daemon.service.telemetry.csvfile import read_telemetry
from rakcd.ipc.codes import ErrorCode, RequestError

log = logging.getLogger("rakcd")

#: telemetry rows read per call when serving a page
PAGE_SLICE_ROWS = 1000
#: most rows of one telemetry page
MAX_PAGE_ROWS = 20000


class RunCommands:
    """``runs``: the run records, the active run's progress in them."""

    def __init__(self, store: Store, runs: Runs, status: StatusCommands) -> None:
        self._store, self._runs, self._status = store, runs, status
        self._telemetry_gone: set[str] = set()   # runs whose lost file was logged

    def cmd_runs(self, args: dict[str, Any]) -> dict[str, Any]:
        keys = ("run_id", "job_id", "name", "kind", "robot", "file_sources", "started", "ended",
                "cycles", "outcome", "err_cmd_mm_max", "err_meas_mm_max", "err_cmd_deg_max", "err_meas_deg_max",
                "follow_err_deg_max", "accel_ratio_max", "duration", "rows_lost", "telemetry_error")
        out: list[dict[str, Any]] = [{k: m.get(k) for k in keys}
                                     for m in self._store.list_runs()]
        run = self._status.status(with_loop=False).get("run")
        written = self._runs.rows_written()
        for r in out:
            if run is not None and r["run_id"] == run["run_id"]:
                r["cycles"] = run["cycles"]
            rows = written.get(r["run_id"], r["cycles"]) if r["outcome"] == "running" \
                else r["cycles"]
            if isinstance(r["run_id"], str) and rows and r["outcome"] != "not_started" \
                    and self._store.telemetry_missing(r["run_id"]):
                r["telemetry_error"] = r["telemetry_error"] or "telemetry file deleted"
                self._note_telemetry_gone(r["run_id"])
        return {"runs": out}

    def _note_telemetry_gone(self, run_id: str) -> None:
        """Log (once per run) that a run's telemetry file is gone."""
        if run_id not in self._telemetry_gone:
            self._telemetry_gone.add(run_id)
            log.error("run %s: its telemetry file was deleted; rows written since are lost",
                      run_id)


class TelemetryCommands:
    """``telemetry``: a page of a run's rows."""

    def __init__(self, store: Store) -> None:
        self._store = store

    def cmd_telemetry(self, args: dict[str, Any]) -> dict[str, Any]:
        run_id = args.get("run_id")
        if not isinstance(run_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "telemetry needs 'run_id'")
        offset = R.request_int(args, "offset", 0, R.MAX_TELEMETRY_OFFSET, "telemetry", 0)
        limit = min(R.request_int(args, "limit", 0, R.MAX_TELEMETRY_OFFSET, "telemetry", 1000),
                    MAX_PAGE_ROWS)
        meta = self._store.read_run_meta(run_id)
        if meta is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no run {run_id!r} (see 'runs')")
        path = self._store.run_dir(run_id) / "telemetry.csv"
        cols, rows, total = read_telemetry(path, offset, min(limit, PAGE_SLICE_ROWS))
        # the rest in slices: one conversion of a whole 20000-row page holds the GIL ~170 ms,
        # and with it every other thread of the service (a stop among them)
        while len(rows) < limit and offset + len(rows) < total:
            _, more, _ = read_telemetry(path, offset + len(rows),
                                        min(limit - len(rows), PAGE_SLICE_ROWS))
            if not more:
                break
            rows.extend(more)
        out = {"run_id": run_id, "columns": cols, "rows": rows, "total": total,
               "offset": offset, "outcome": meta.get("outcome")}
        if meta.get("robot"):
            out["robot"] = meta["robot"]
        if meta.get("row_names") is not None:   # posture rows of a job run (SI units: m, rad)
            out["row_names"], out["row_units"] = meta["row_names"], meta.get("row_units")
        return out
