"""Prometheus metrics of the daemon: the ``metrics`` socket command and a node-exporter textfile.

The unit has no network (``PrivateNetwork=yes``), so nothing listens for a scraper: the service
process writes the text exposition format to ``metrics_file`` (a ``*.prom`` file in the
node-exporter textfile collector's directory) every :data:`WRITE_INTERVAL_S`, by writing a
temporary file beside it and renaming it over the old one (``prometheus_client``'s
``write_to_textfile``: a reader sees the old file or the new one, never half of one), and
answers the ``metrics`` command with the same text. Everything is built by ``prometheus_client``
from the loop's shared status block and histograms (:mod:`.shm`, read as ``status`` reads them)
and from the state events the service keeps (:mod:`.loopview`); nothing is formatted by hand.
``prometheus_client`` is the ``metrics`` extra: without it the collector is never collected,
the ``metrics`` command says what to install and ``metrics_file`` is not written.

Metrics (SI units: seconds):

- ``rakcd_loop_lateness_seconds``, ``rakcd_loop_compute_seconds``, ``rakcd_loop_cycle_seconds``,
  ``rakcd_servo_round_trip_seconds``, ``rakcd_live_command_latency_seconds``: histograms of the
  loop's wake-up lateness, controller compute, whole cycle, SETPOINT-to-FEEDBACK time, and the
  live mode's latency (the service reading a ``live_cmd`` to the write of the first SETPOINT
  computed with it: ``status`` ``loop.live_latency_us``; a command replaced before the loop's
  next cycle has no set-point of its own and is not counted), from the loop's own 1 us / 16 us
  bin histograms (so a bucket's bound is exact to 1 us below 1 ms, 16 us above);
- counters (``_total``): ``rakcd_cycles``, ``rakcd_frames_sent``, ``rakcd_feedback_received``,
  ``rakcd_bad_frames{receiver="rakcd"|"servo"}``, ``rakcd_missed_feedback``,
  ``rakcd_servo_missed_setpoints``, ``rakcd_loop_overruns{over="0.5ms"|"1ms"}``,
  ``rakcd_deadlines_skipped``, ``rakcd_link_losses``, ``rakcd_telemetry_rows_dropped``
  (the loop's counters: ``reset_stats`` resets them, which Prometheus reads as a counter
  reset), and ``rakcd_faults{cause}`` (entries into FAULT by cause since the service started,
  every fault cause listed, 0 until it happens);
- gauges: ``rakcd_state{state}`` (1 for the current state, 0 for the others),
  ``rakcd_loop_up``, ``rakcd_servo_connected``, ``rakcd_run_active``, ``rakcd_run_progress``
  (0..1), ``rakcd_run_err_cmd_meters`` and ``rakcd_run_err_cmd_max_meters`` (the current run's
  position error as the controller computed it, from the set-points with commanded feedback: now,
  at most 20 ms old, and its maximum so far; 0 without a run), ``rakcd_run_err_meas_meters`` and
  ``rakcd_run_err_meas_max_meters`` (the same from the measured joints),
  ``rakcd_run_err_cmd_max_radians`` and ``rakcd_run_err_meas_max_radians`` (the angle rows'),
  ``rakcd_run_follow_err_max_radians{joint}`` (each joint's largest following error so far);
- the gate (the process serving stop / hold / estop, ``status`` ``gate``): counters
  ``rakcd_gate_requests_served_total`` and ``rakcd_gate_connections_handed_over_total`` (the
  running gate's, reported by it once a second: they restart from 0 with the gate, which
  Prometheus reads as a counter reset), ``rakcd_gate_restarts_total`` (gates started again by the
  service); gauges ``rakcd_gate_up`` (a gate process runs) and ``rakcd_gate_sched_fifo`` (it runs
  under SCHED_FIFO). All 0 with ``gate: false``.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any, Iterator

from rakcd.daemon.service.gatelink import GateLink
from rakcd.daemon.service.handlers.status import StatusCommands
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.ipc.codes import Cause, Phase, State
from rakcd.ipc.histogram import Histogram
from rakcd.ipc.shm import F, HIST_NAMES

log = logging.getLogger("rakcd.metrics")

WRITE_INTERVAL_S = 1.0
#: histogram bucket bounds, us (bin edges of the loop's histograms: exact below 1024 us)
BUCKETS_US = (10, 25, 50, 100, 200, 250, 500, 1000, 2000, 5000, 10000, 20000)
HISTOGRAMS = (("late", "rakcd_loop_lateness_seconds", "wake-up of the loop after its deadline"),
              ("comp", "rakcd_loop_compute_seconds", "controller step and supervisor per cycle"),
              ("cycle", "rakcd_loop_cycle_seconds", "whole loop cycle, deadline to done"),
              ("rtt", "rakcd_servo_round_trip_seconds", "SETPOINT sent to its FEEDBACK received"),
              ("live", "rakcd_live_command_latency_seconds", "live mode: the service reading a "
               "live_cmd to the write of the first SETPOINT computed with it"))
COUNTERS: tuple[tuple[str, str, str, dict[str, str]], ...] = (("cycles", "rakcd_cycles", "control cycles run", {}),
            ("frames_sent", "rakcd_frames_sent", "frames sent to the servo", {}),
            ("feedback_received", "rakcd_feedback_received", "FEEDBACK frames received", {}),
            ("bad_frames", "rakcd_bad_frames", "frames received with a bad CRC or framing",
             {"receiver": "rakcd"}),
            ("servo_bad_frames", "rakcd_bad_frames", "", {"receiver": "servo"}),
            ("missed_feedback", "rakcd_missed_feedback", "cycles without a FEEDBACK", {}),
            ("servo_missed", "rakcd_servo_missed_setpoints",
             "set-point periods the servo reports missed", {}),
            ("over_05", "rakcd_loop_overruns", "cycles later than the bound", {"over": "0.5ms"}),
            ("over_1", "rakcd_loop_overruns", "", {"over": "1ms"}),
            ("deadlines_skipped", "rakcd_deadlines_skipped", "deadlines skipped after an overrun",
             {}),
            ("link_losses", "rakcd_link_losses", "serial link losses", {}),
            ("rows_dropped", "rakcd_telemetry_rows_dropped", "telemetry rows the full ring "
             "dropped", {}))
#: the causes that latch FAULT (the others are transitions of normal operation)
FAULT_CAUSES = (Cause.LINK_LOST, Cause.FEEDBACK_TIMEOUT, Cause.HANDSHAKE_FAILED,
                Cause.SERVO_FAULT, Cause.FOLLOWING_ERROR, Cause.SETPOINT_INVALID,
                Cause.CONTROLLER_ERROR, Cause.RECONNECTED, Cause.BAUD_TOO_LOW,
                Cause.SERVO_DISABLED, Cause.LOOP_DIED, Cause.FEEDBACK_STALE, Cause.ESTOP,
                Cause.NOT_ARRIVED)


def histogram_buckets(bins: Any, count: int) -> list[tuple[str, float]]:
    """Cumulative (le in seconds, count) of a loop histogram's bins (:class:`.rt.Histogram`:
    bin k from k us below 1024 us, 16 us wide above), ending with +Inf = ``count``."""
    cum = bins.cumsum()
    out = []
    for b in BUCKETS_US:
        k = Histogram.bin_of(b)  # first bin at or above b: the bins below hold values < b
        out.append((repr(b / 1e6), float(cum[min(k, len(cum)) - 1]) if k > 0 else 0.0))
    total = max(float(count), float(cum[-1]) if len(cum) else 0.0)
    out.append(("+Inf", total))
    return out


class DaemonCollector:
    """A ``prometheus_client`` collector reading the service's loop link, view and status when
    collected."""

    def __init__(self, link: LoopLink, view: LoopView, status: StatusCommands,
                 gate: GateLink | None) -> None:
        self._link, self._view, self._status, self._gate = link, view, status, gate

    def collect(self) -> Iterator[Any]:
        # the metrics extra: prometheus_client
        from prometheus_client.core import (CounterMetricFamily, GaugeMetricFamily,
                                            HistogramMetricFamily)

        link, view = self._link, self._view
        f = link.snapshot()
        shm = link.shm
        if f is not None and shm is not None:
            for i, name in enumerate(HIST_NAMES):
                for key, metric, doc in HISTOGRAMS:
                    if key != name:
                        continue
                    count, _, total_us = (float(x) for x in shm.hmeta[i])
                    h = HistogramMetricFamily(metric, doc + " (s)", unit="")
                    h.add_metric([], histogram_buckets(shm.hbins[i].copy(), int(count)),
                                 total_us / 1e6)
                    yield h
            fams: dict[str, Any] = {}
            for field, metric, doc, labels in COUNTERS:
                if metric not in fams:
                    fams[metric] = CounterMetricFamily(metric, doc, labels=list(labels))
                fams[metric].add_metric(list(labels.values()), float(f[F[field]]))
            yield from fams.values()
        faults = CounterMetricFamily("rakcd_faults", "entries into FAULT by cause since the "
                                     "service started", labels=["cause"])
        seen = dict(view.faults_by_cause)
        for c in FAULT_CAUSES:
            faults.add_metric([c.name], float(seen.pop(c.name, 0)))
        for name, n in seen.items():
            faults.add_metric([name], float(n))
        yield faults
        st = GaugeMetricFamily("rakcd_state", "the daemon's state (1: current)", labels=["state"])
        for s in State:
            st.add_metric([s.name], 1.0 if view.state == s else 0.0)
        yield st
        alive = bool(link.alive)
        yield GaugeMetricFamily("rakcd_loop_up", "the real-time loop process runs",
                                value=1.0 if alive else 0.0)
        ready = f is not None and alive and int(f[F["phase"]]) == Phase.READY
        yield GaugeMetricFamily("rakcd_servo_connected", "handshake done, FEEDBACK flowing",
                                value=1.0 if ready else 0.0)
        run = (self._status.status(with_loop=False).get("run") if f is not None else None) or {}
        yield GaugeMetricFamily("rakcd_run_active", "a motion is streamed",
                                value=1.0 if run else 0.0)
        yield GaugeMetricFamily("rakcd_run_progress", "the current run's progress (0..1)",
                                value=float(run.get("progress") or 0.0))
        for kind, what in (("cmd", "the controller's (from the set-points)"),
                           ("meas", "the arm's (from the measured joints)")):
            yield GaugeMetricFamily(f"rakcd_run_err_{kind}_max_meters", f"the current run's "
                                    f"largest position error so far, {what}",
                                    value=float(run.get(f"err_{kind}_mm_max") or 0.0) / 1000.0)
            yield GaugeMetricFamily(f"rakcd_run_err_{kind}_meters", f"the current run's position "
                                    f"error in the latest drained telemetry row (max |e| of the "
                                    f"position rows), {what}",
                                    value=float(run.get(f"err_{kind}_mm") or 0.0) / 1000.0)
            yield GaugeMetricFamily(f"rakcd_run_err_{kind}_max_radians", f"the current run's "
                                    f"largest orientation/angle row error so far, {what}",
                                    value=math.radians(float(run.get(f"err_{kind}_deg_max") or 0.0)))
        storage = self._status.storage.view()
        yield GaugeMetricFamily("rakcd_storage_degraded", "the state directory is not taking "
                                "some writes (status 'storage')",
                                value=1.0 if storage["state"] == "degraded" else 0.0)
        yield CounterMetricFamily("rakcd_telemetry_rows_lost", "telemetry rows the state "
                                  "directory did not take since the service started",
                                  value=float(storage["rows_lost"]))
        follow = GaugeMetricFamily("rakcd_run_follow_err_max_radians", "the current run's largest "
                                   "joint following error so far (set-point the FEEDBACK answered "
                                   "minus measured)", labels=["joint"])
        for j, v in enumerate(run.get("follow_err_deg_max") or []):
            follow.add_metric([str(j + 1)], math.radians(float(v or 0.0)))
        yield follow
        yield from gate_metrics(self._gate)


def gate_metrics(gate: Any) -> Iterator[Any]:
    """The gate's families (:class:`.gatelink.GateLink` ``status()``; all 0 without a gate)."""
    # the metrics extra: prometheus_client
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

    st = gate.status() if gate is not None else {}
    scheduling = str(st.get("scheduling") or "")
    fifo = "SCHED_FIFO" in scheduling and "no SCHED_FIFO" not in scheduling
    yield CounterMetricFamily("rakcd_gate_requests_served", "stop / hold / estop requests the "
                              "running gate answered itself (reported once a second)",
                              value=float(st.get("served") or 0))
    yield CounterMetricFamily("rakcd_gate_connections_handed_over", "connections the running "
                              "gate passed to the service (reported once a second)",
                              value=float(st.get("handed_over") or 0))
    yield CounterMetricFamily("rakcd_gate_restarts", "gate processes the service started again "
                              "after one ended", value=float(st.get("restarts") or 0))
    yield GaugeMetricFamily("rakcd_gate_up", "a gate process runs (0 with gate: false)",
                            value=1.0 if st.get("pid") else 0.0)
    yield GaugeMetricFamily("rakcd_gate_sched_fifo", "the gate runs under SCHED_FIFO "
                            "(gate_rt_priority, when permitted)", value=1.0 if fifo else 0.0)


def registry_for(collector: DaemonCollector) -> Any:
    """A ``CollectorRegistry`` holding only the daemon's collector (no process metrics);
    ImportError without the metrics extra."""
    from prometheus_client import CollectorRegistry  # the metrics extra: prometheus_client

    reg = CollectorRegistry(auto_describe=False)
    reg.register(collector)
    return reg


class TextfileWriter:
    """Writes ``path`` every :data:`WRITE_INTERVAL_S` from its own thread until :meth:`stop`."""

    def __init__(self, collector: DaemonCollector, path: str,
                 interval_s: float = WRITE_INTERVAL_S) -> None:
        self._collector, self.path, self.interval_s = collector, path, interval_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._registry: Any = None
        self.writes = 0
        self._last_error = ""

    def start(self) -> bool:
        """Start writing; False (logged once) when prometheus_client is missing."""
        try:
            self._registry = registry_for(self._collector)
        except ImportError as exc:
            log.warning("metrics_file %s is not written: the prometheus_client package is not "
                        "installed (%s; pip install 'rakcd[metrics]')", self.path, exc)
            return False
        self._thread = threading.Thread(target=self._main, name="rakcd-metrics", daemon=True)
        self._thread.start()
        log.info("metrics written to %s every %g s", self.path, self.interval_s)
        return True

    def write_once(self) -> None:
        from prometheus_client import write_to_textfile  # the metrics extra: prometheus_client

        try:
            write_to_textfile(self.path, self._registry)
            self.writes += 1
            self._last_error = ""
        except Exception as exc:  # noqa: BLE001 - metrics never stop the daemon
            if str(exc) != self._last_error:
                self._last_error = str(exc)
                log.error("cannot write the metrics file %s: %s", self.path, exc)

    def _main(self) -> None:
        while True:
            self.write_once()
            if self._stop.wait(self.interval_s):
                return

    def stop(self) -> None:
        """Stop the thread (the file keeps its last contents)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.interval_s + 2.0)
