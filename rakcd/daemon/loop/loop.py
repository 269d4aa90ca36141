"""The real-time loop of one arm: a deadline every period, the cycle in its order, nothing else.

Each period, at an absolute deadline:

    commands (gate, then service; non-blocking) -> FEEDBACK (port, non-blocking)
    -> supervisor.cycle -> one frame written -> telemetry row into the ring
    -> status block -> events sent -> systemd watchdog ping

:class:`Loop` owns the deadline, that order, the status block, the events and the watchdog ping;
its collaborators own the rest: the supervisor (:mod:`.supervisor.supervisor`: states, faults,
motion), the serial link (:class:`~.linkio.LinkSide`), the gate's channel
(:class:`~.gatecmds.GateChannel`), the service's commands (:class:`~.commands.Commands`) and the
loop's own figures (:class:`~.stats.LoopStats`).

If the service process goes away (the channel closes), the loop stops any motion smoothly (the
stop ramp), closes the session (HOLD, then RESET once at rest: the servo is left disabled, with
no fault, PROTOCOL.md 6.6) and exits; :attr:`Loop.stop_flag` (SIGTERM/SIGINT, ``shutdown``)
does the same. Every period carries one frame to the end, and two frames are never less than
half a period apart (a cycle that ends late in its period skips the next deadline).
"""

from __future__ import annotations

import gc
import logging
import os
import time
from typing import Any

import numpy as np

import protocol as P

from rakcd.daemon.loop.commands import Commands
from rakcd.daemon.loop.gatecmds import GateChannel
from rakcd.daemon.loop.linkio import LinkSide
from rakcd.daemon.loop.stats import LoopStats
from rakcd.daemon.loop.supervisor.arm import Run
from rakcd.daemon.loop.supervisor.closing import CLOSE_TIMEOUT_S
from rakcd.daemon.loop.supervisor.supervisor import Supervisor
from rakcd.ipc.channel import Channel, ChannelClosed
from rakcd.ipc.codes import Cause, State
from rakcd.ipc.messages import LoopSettings
from rakcd.ipc.shm import F, HIST_NAMES, NO_LIVE_FIELDS, ROW_HEAD, ROW_TAIL, SharedBlock
from rakcd.rtsys.notify import Notifier
from rakcd.rtsys.sched import wait_until

log = logging.getLogger("rakcd")

#: seconds the shutdown may take beyond the stop ramp before the loop exits anyway
SHUTDOWN_GRACE_S = 1.5
#: a wake-up this late (us) is logged (at most once every STALL_LOG_EVERY_NS): a host stall
STALL_LOG_US = 10_000.0
STALL_LOG_EVERY_NS = 5_000_000_000


def next_deadline(deadline: int, t_end: int, period: int) -> tuple[int, int]:
    """The deadline after ``deadline`` for a cycle that ended at ``t_end`` (ns), and how many
    deadlines were skipped: none when the cycle ended at least half a period before the next
    deadline, else as many as put the next frame at least half a period after this one
    (PROTOCOL.md R13: no burst, frames at least half a period apart)."""
    nxt = deadline + period
    if t_end <= nxt - period // 2:
        return nxt, 0
    missed = (t_end - nxt + period // 2) // period + 1
    return nxt + missed * period, missed


class Loop:
    """The real-time loop of one arm (``n_servo`` joints; ``cfg``: the loop's settings)."""

    def __init__(self, cfg: LoopSettings, robot: Any, n_servo: int, chan: Channel,
                 shm: SharedBlock, notifier: Notifier, gate_chan: Channel | None = None) -> None:
        self.cfg = cfg
        self.chan = chan
        self.shm = shm
        self.n = n_servo
        self.notifier = notifier
        self.period_ns = int(round(cfg.period_s * 1e9))
        self.spin_ns = int(cfg.spin_us * 1000)
        self.stop_flag = False
        self.service_gone = False
        self.sup = Supervisor(cfg, robot, n_servo, row_sink=self._row)
        self.stats = LoopStats(shm.hbins)
        self.sup.rtt_sink = self.stats.hist["rtt"].add
        self.link = LinkSide(cfg, self.sup, n_servo)
        self.gate = GateChannel(gate_chan)
        self.commands = Commands(self.sup, self.link, self.stats, self.request_stop,
                                 cfg.period_s, n_servo)
        self._wd_next_ns = 0
        self._wd_cycles = self._wd_skipped = 0
        self._last_collect_ns = 0
        self._stall_logged_ns = -STALL_LOG_EVERY_NS
        self._q_nan = np.full(n_servo, np.nan)
        self._pid = os.getpid()   # for the status block (a system call per cycle otherwise)

    def request_stop(self) -> None:
        """Stop any motion smoothly, close the session and end the loop."""
        self.stop_flag = True

    # ================================================================== the loop

    def run(self) -> int:
        period, clock = self.period_ns, time.monotonic_ns
        deadline = clock() + period
        self._wd_next_ns = deadline
        shutdown_deadline = 0
        sup, stats, link = self.sup, self.stats, self.link
        while True:
            fd = link.fileno()
            wait_until(deadline, self.spin_ns, fd, link.on_readable if fd is not None else None)
            t0 = clock()
            late_us = (t0 - deadline) / 1000.0
            stats.woke(late_us)
            if late_us >= STALL_LOG_US and t0 >= self._stall_logged_ns + STALL_LOG_EVERY_NS:
                self._stall_logged_ns = t0
                log.warning("the loop woke %.1f ms late (a host stall): the servo may fall behind", late_us / 1000.0)
            try:
                comp_us = self._cycle(t0, late_us)
            except Exception as exc:  # a bug in one cycle: fault, keep the loop alive
                log.exception("error in control cycle")
                sup.latch_fault(Cause.CONTROLLER_ERROR, f"internal error in the control cycle: {exc}")
                comp_us = 0.0
            t1 = clock()
            stats.hist["cycle"].add((t1 - t0) / 1000.0)
            if comp_us:
                stats.hist["comp"].add(comp_us)
            self._publish(t0)
            self._send_events()
            self._watchdog(t1)
            if self.stop_flag or self.service_gone:
                if not shutdown_deadline:
                    shutdown_deadline = t1 + int((self.cfg.stop_time_s + SHUTDOWN_GRACE_S) * 1e9)
                    why = "service process ended" if self.service_gone else "daemon stopped"
                    log.info("shutdown requested (%s)", why)
                    sup.begin_shutdown(Cause.SHUTDOWN, why)
                if t1 > shutdown_deadline and (sup.run is not None or sup.braking):
                    sup.end_motion()
                if sup.run is None and not sup.braking:
                    sup.close_session(t1)  # the goodbye, one frame a period (PROTOCOL.md 6.6)
                if (sup.session_closed or not link.is_open
                        or t1 > shutdown_deadline + int((CLOSE_TIMEOUT_S + 0.1) * 1e9)):
                    self._end()
                    return 0
            deadline, missed = next_deadline(deadline, t1, period)
            if missed:
                stats.deadlines_skipped += missed
            elif sup.state not in (State.MOVING, State.STOPPING, State.HELD):
                self._maybe_collect(t1, deadline)

    def _cycle(self, now: int, late_us: float) -> float:
        """One period in its order; the motion's compute time (us)."""
        self._commands(now)
        sup, link = self.sup, self.link
        if not link.is_open:
            sup.tick()  # the loop's period count goes on while the port is down
            link.try_open(now)
            return 0.0
        if not link.read(now):
            return 0.0
        frame, comp_us = sup.cycle(now, late_us)
        if sup.drop_request is not None:
            link.drop()
            return comp_us
        if frame is not None:
            link.send(frame, now)
            run = sup.run
            if run is not None and run.kind == "live" and isinstance(frame, P.Setpoint):
                rx = run.motion.take_latency_start()  # live command received -> on the wire
                if rx:
                    self.stats.hist["live"].add((time.monotonic_ns() - rx) / 1000.0)
        link.estop_if_asked(now)
        return comp_us

    def _commands(self, now: int) -> None:
        """The gate's commands first (stop / hold / estop), then the service's."""
        self.gate.serve(now, self.commands.answer)
        if self.service_gone:
            return
        try:
            got = self.chan.poll()
        except ChannelClosed:
            self.service_gone = True
            return
        for msg, fds in got:
            reply = self.commands.answer(msg, fds, now)
            if reply is not None:
                self.sup.events.append(reply)

    def _end(self) -> None:
        self.sup.end_motion()  # a run still under way ends here; no frame goes out after this
        self._publish(time.monotonic_ns())
        self.shm.fields[F["loop_exiting"]] = 1.0
        self._send_events()
        log.info("loop ended")
        try:
            self.chan.flush()
        except ChannelClosed:
            pass
        self.link.close()

    def _maybe_collect(self, now: int, deadline: int) -> None:
        """gc.collect only when no motion is streamed, at most once a second, with time left."""
        stats = self.stats
        if now - self._last_collect_ns > 1_000_000_000 and deadline - now > self.period_ns // 2:
            self._last_collect_ns = now
            stats.gc_collections += 1
            t0 = time.monotonic_ns()
            gc.collect(2 if stats.gc_collections % 10 == 0 else 1)
            stats.gc_max_us = max(stats.gc_max_us, (time.monotonic_ns() - t0) / 1000.0)

    # ================================================================== shared memory

    def _row(self, run: Run, now: int, rate: float, q: tuple[float, ...],
             q_meas: tuple[float, ...] | None, comp_us: float, late_us: float,
             rtt: float | None) -> None:
        """One telemetry row into the ring (dropped and counted when the ring is full)."""
        row = self.shm.ring_push()
        if row is None:
            self.stats.rows_dropped += 1
            return
        n = self.n
        h = len(ROW_HEAD)
        row[:h] = (run.serial, (now - run.t0_ns) / 1e9, self.sup.cycles, run.motion.t, rate)
        row[h:h + n] = q
        row[h + n:h + 2 * n] = q_meas if q_meas is not None else self._q_nan
        o = h + 2 * n
        row[o:o + len(ROW_TAIL)] = (comp_us, late_us, np.nan if rtt is None else rtt)
        o += len(ROW_TAIL)
        write_diag = getattr(run.motion, "write_diag", None)
        if write_diag is not None:  # a job run: its diagnostics, then the set-point the
            o += write_diag(row[o:])  # FEEDBACK answered (measured mode's reference; replay)
            ref = self.sup.q_meas_ref
            row[o:o + n] = ref if ref is not None and len(ref) == n else self._q_nan
        self.shm.ring_commit()

    def _publish(self, now: int) -> None:
        """The status block (seqlock): what ``status`` shows."""
        sup, shm, st, link = self.sup, self.shm, self.stats, self.link
        f = shm.fields
        shm.begin()
        run = sup.run
        live = run.motion.status_fields() if run is not None and run.kind == "live" else NO_LIVE_FIELDS
        f[:len(F)] = (
            self._pid, int(sup.state), int(sup.cause), int(sup.phase), sup.cycles, now,
            0.0, sup.servo_status, link.losses, link.frames_sent, sup.feedback_received,
            sup.missed_feedback, link.decode_errors, sup.servo_bad_frames, sup.servo_missed,
            st.over_05, st.over_1, st.deadlines_skipped, st.gc_collections,
            st.gc_max_us, st.rows_dropped, st.since,
            sup.q_meas is not None, sup.q_cmd is not None,
            run.serial if run else 0, run.motion.t if run else 0.0, sup.current_rate(),
            run.cycles if run else 0, run.err_max_m if run else 0.0, sup.fault_serial,
            f[F["loop_exiting"]], sup.periods_since_feedback, *live,
            run.accel_ratio_max if run else 0.0, sup.accel_ratio_max, sup.speed)
        if sup.q_meas is not None:
            shm.q_meas[:] = sup.q_meas
        q_cmd = sup.q_cmd
        if q_cmd is not None:
            shm.q_cmd[:] = q_cmd
        for i, name in enumerate(HIST_NAMES):
            h = st.hist[name]
            shm.hmeta[i] = (h.count, h.max, h.total)
        shm.end()

    def _send_events(self) -> None:
        ev = self.sup.events
        if not ev and not self.chan.backlog:
            return
        if self.service_gone:
            ev.clear()
            return
        try:
            self.chan.flush()
            for e in ev:
                self.chan.send(e)
        except ChannelClosed:
            self.service_gone = True
        ev.clear()

    # ================================================================== watchdog

    def _watchdog(self, now: int) -> None:
        """WATCHDOG=1 every third of WATCHDOG_USEC, unless most deadlines were missed since."""
        iv = self.notifier.watchdog_interval_ns
        if not iv or now < self._wd_next_ns:
            return
        self._wd_next_ns = now + iv
        skipped_now = self.stats.deadlines_skipped
        ran = self.sup.cycles - self._wd_cycles
        skipped = skipped_now - self._wd_skipped
        self._wd_cycles, self._wd_skipped = self.sup.cycles, skipped_now
        if skipped > max(10, ran):
            log.error("not pinging the watchdog: the loop missed %d of %d deadlines", skipped,
                      ran + skipped)
            return
        self.notifier.watchdog()
