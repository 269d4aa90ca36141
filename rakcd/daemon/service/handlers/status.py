"""The ``status`` command (and the ``subscribe`` stream's events): the loop's shared status block
and histograms, with what its events said (docs/SOCKET.md)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import protocol as P

from rakcd.daemon.config.load import Config
from rakcd.daemon.service.gatelink import GateLink
from rakcd.daemon.service.handlers.live import live_view
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.storage import StorageHealth
from rakcd.ipc.codes import Phase, deg
from rakcd.ipc.histogram import Histogram
from rakcd.ipc.shm import F, HIST_NAMES


class StatusCommands:
    """``status``; :meth:`status` and :meth:`loop_stats` also feed subscribers and metrics."""

    def __init__(self, cfg: Config, robot_name: str, n_servo: int, link: LoopLink,
                 view: LoopView, runs: Runs, gate: GateLink | None, storage: StorageHealth) -> None:
        self._cfg, self._robot_name, self._n_servo = cfg, robot_name, n_servo
        self._link, self._view, self._runs, self._gate = link, view, runs, gate
        self.storage = storage

    def cmd_status(self, args: dict[str, Any]) -> dict[str, Any]:
        return self.status()

    def loop_stats(self, max_age_s: float = 0.1) -> dict[str, Any]:
        """The loop's counters and timing histograms (``status`` ``loop``)."""
        shm = self._link.shm
        f = self._link.snapshot()
        if f is None or shm is None:
            return {}
        h = {}
        for i, name in enumerate(HIST_NAMES):
            hist = Histogram(bins=shm.hbins[i].copy())
            hist.count, hist.max, hist.total = int(shm.hmeta[i][0]), float(shm.hmeta[i][1]), \
                float(shm.hmeta[i][2])
            h[name] = hist
        up = self._link.up
        rt = up.rt if up is not None else {}
        return {
            "cycles": h["late"].count, "period_us": int(round(self._cfg.period_s * 1e6)),
            "lateness_us": h["late"].summary(),
            "overruns_over_0_5ms": int(f[F["over_05"]]), "overruns_over_1ms": int(f[F["over_1"]]),
            "deadlines_skipped": int(f[F["deadlines_skipped"]]),
            "compute_us": h["comp"].summary(p999=False), "cycle_us": h["cycle"].summary(p999=False),
            "rtt_us": h["rtt"].summary(p999=False), "frames_sent": int(f[F["frames_sent"]]),
            "live_latency_us": dict(h["live"].summary(), count=h["live"].count),
            "feedback_received": int(f[F["feedback_received"]]),
            "bad_frames": int(f[F["bad_frames"]]), "servo_bad_frames": int(f[F["servo_bad_frames"]]),
            "servo_missed": int(f[F["servo_missed"]]),
            "missed_feedback": int(f[F["missed_feedback"]]),
            "telemetry_rows_dropped": int(f[F["rows_dropped"]]),
            "setpoint_accel_ratio_max": round(float(f[F["accel_ratio_max"]]), 4),
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(f[F["stats_since"]])),
            "gc_collections": int(f[F["gc_collections"]]), "gc_max_us": round(float(f[F["gc_max_us"]]), 1),
            "realtime": rt, "loop_pid": self._link.pid,
        }

    def status(self, with_loop: bool = True) -> dict[str, Any]:
        """The ``status`` answer (without ``loop`` statistics: the stream's cheaper event)."""
        f = self._link.snapshot()
        n = self._n_servo
        q_meas = q_cmd = None
        phase = Phase.DOWN
        status_bits = 0
        run = None
        if f is not None:
            if f[F["q_meas_valid"]]:
                q_meas = f[len(F):len(F) + n]
            if f[F["q_cmd_valid"]]:
                q_cmd = f[len(F) + n:len(F) + 2 * n]
            phase = Phase(int(f[F["phase"]])) if self._link.dead is None else Phase.DOWN
            status_bits = int(f[F["servo_status"]])
            run = self._run(f)
        view = self._view
        out = {
            "state": view.state.name, "state_code": int(view.state),
            "cause": view.cause.name, "cause_code": int(view.cause),
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(view.since)),
            "fault": ({k: view.fault.get(k) for k in ("code", "message", "joint", "servo_code",
                                                      "time")} if view.fault else None),
            "joints_deg": deg(q_meas), "commanded_deg": deg(q_cmd), "run": run,
            "link": {"port": self._cfg.port, "connected": phase == Phase.READY,
                     "phase": phase.name, "servo_identity": view.servo_identity or None,
                     "servo_status": status_bits,
                     "servo_status_flags": [s.name for s in P.Status if status_bits & s],
                     "link_losses": int(f[F["link_losses"]]) if f is not None else 0},
            "speed_pct": round(float(f[F["speed"]]) * 100.0, 3) if f is not None else 100.0,
            "robot": self._robot_name, "feedback_mode": self._cfg.feedback_mode,
            "cycle": int(f[F["cycles"]]) if f is not None else 0,
        }
        out["storage"] = self.storage.view()
        out["warnings"] = self.storage.warnings()
        if with_loop:
            out["loop"] = self.loop_stats()
        gate = self._gate   # stop / hold / estop served apart (gatelink.py)
        out["gate"] = gate.status() if gate is not None and gate.up is not None else None
        return out

    def _run(self, f: np.ndarray) -> dict[str, Any] | None:
        """The ``run`` block: the run the loop streams now (status block ``f``), or None."""
        serial = int(f[F["run_serial"]])
        r = self._runs.get(serial) if serial else None
        if r is None:
            return None
        t = float(f[F["run_t"]])
        run: dict[str, Any] = {
            "run_id": r.run_id, "job_id": r.job_id, "name": r.name, "kind": r.kind,
            "t": round(t, 4), "duration": r.duration,
            "progress": round(min(1.0, t / r.duration), 4) if r.duration else 1.0,
            "rate": round(float(f[F["run_rate"]]), 4),
            "cycles": int(f[F["run_cycles"]]),
            "accel_ratio_max": round(float(f[F["run_accel_ratio"]]), 4)}
        if r.truth is not None:   # the controller's errors and the arm's (docs/SOCKET.md)
            run.update(r.truth.status(float(f[F["run_err_max_m"]])))
        if r.kind == "live":
            run["live"] = live_view(f)
        return run
