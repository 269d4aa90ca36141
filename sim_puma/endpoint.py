"""The servo's protocol endpoint: the I/O shell around :class:`~sim_puma.servo.ServoController`.

One thread, one loop, blocking in ``select`` on the link fd with a timeout tied to the next
servo tick (1 ms at the default rate; at most 50 ms while the drives are off and the arm is
at rest) or the next due event; it never busy-polls. Per wake-up:

1. read what has arrived, inject rx faults, decode;
2. answer each frame at once: HELLO -> HELLO_ACK (+ FAULT with the reason if refused);
   SETPOINT / HEARTBEAT / ENABLE / HOLD / ESTOP / RESET -> FEEDBACK (preceded by a FAULT
   frame when the frame latched a fault or was refused);
3. run the model ticks that are due (the FEEDBACK carries the encoder reading of the latest
   tick, at most one tick old, like a real drive's sampled encoder), send a FAULT when the
   watchdog latched one;
4. between frames: write the record buffer (every 10 ms: a few lines) and collect young garbage
   (once a second, a full pass every 30 s; automatic collection is off, so it never pauses
   the reply path).

Answering before catching the model up keeps the reply path short. After a gap (the
watchdog deadline passed before the read: this process stalled, or the line delivered a late
burst) it is the other way round (PROTOCOL.md 6.4): the ticks and the watchdog run first (a
gap of miss_limit periods is a COMM_TIMEOUT), the input is drained, and the backlog acts as a
whole: a HOLD or ESTOP anywhere in it wins, else only its newest set-point is applied; one
FEEDBACK answers it.
"""

from __future__ import annotations

import gc
import select
import sys
import time
from typing import Callable

from protocol import (
    MAX_DETAIL_BYTES,
    PROTOCOL_VERSION,
    max_identity_bytes,
    Decoder,
    Enable,
    Estop,
    Fault,
    FaultCode,
    Feedback,
    Heartbeat,
    Hello,
    HelloAck,
    Hold,
    Message,
    Reset,
    Setpoint,
    encode_frame,
)
from sim_puma.faults import FaultInjector
from sim_puma.link import REOPEN_INTERVAL_S, Link, LinkDropped
from sim_puma.record import Recorder
from sim_puma.servo import FaultReport, ServoController, backlog_plan

U32 = 0xFFFFFFFF
RECORD_FLUSH_S = 0.01
# Young-generation garbage collection between frames (automatic gc is off in sim-puma).
GC_EVERY_S = 1.0
FULL_GC_EVERY = 30
# Longest select timeout when nothing is due (s): bounds the reaction to a stop request.
MAX_WAIT_S = 0.05
# A partial frame older than this (s) is discarded when new bytes arrive.
STALE_PARTIAL_S = 0.5
# On SIGTERM: keep serving while braking for at most this long (s).
BRAKE_TIMEOUT_S = 1.0
# Draining a backlog: read on until the input is quiet this long (s), at most this many reads
# (x READ_CHUNK bytes); a pty passes a backlog on in 4 KB pieces.
DRAIN_QUIET_S = 0.001
MAX_DRAIN_READS = 64
# Frames answered with FEEDBACK (HELLO gets HELLO_ACK; servo-to-controller types nothing).
_ANSWERED = (Setpoint, Heartbeat, Enable, Hold, Estop, Reset)
# Controller frames other than SETPOINT, by the name the record gives them.
_COMMANDS = {Hello: "HELLO", Enable: "ENABLE", Hold: "HOLD", Estop: "ESTOP", Reset: "RESET",
             Heartbeat: "HEARTBEAT"}


def _code_name(code: int) -> str:
    try:
        return FaultCode(code).name
    except ValueError:
        return f"code {code}"


class Endpoint:
    """Serve one link until stopped.

    Args:
        link: the opened link (pty or port).
        servo: the servo controller (owns the model).
        faults: fault-injection decisions.
        recorder: the ``--record`` writer, or None.
        clock: monotonic clock in seconds.
        log: where to print notices (stderr by default).
    """

    def __init__(self, link: Link, servo: ServoController, faults: FaultInjector,
                 recorder: Recorder | None = None, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] | None = None) -> None:
        self.link = link
        self.servo = servo
        self.faults = faults
        self.recorder = recorder
        self.clock = clock
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.decoder = Decoder()
        self.seq = 0
        self.stop_requested = False
        self.unexpected = 0  # frames of a type a servo never receives
        self.stale_partials = 0  # partial frames discarded after a silence
        self._last_rx = clock()
        self._tx_delayed: list[tuple[float, bytes]] = []
        self._last_flush = clock()
        self._last_gc = clock()
        self._gc_rounds = 0
        self._next_reopen = 0.0
        self.frames_in = 0
        self.frames_out = 0
        self.backlogs = 0  # drains acted on as a backlog (after a gap)
        self._refusal: str | None = None  # detail of the last HELLO refusal (logged once)
        self._refusal_repeats = 0

    # --- sending --------------------------------------------------------------------------
    def _stamp(self) -> int:
        return int(self.clock() * 1e6) & U32

    def _send(self, msg: Message, now: float) -> None:
        data = self.faults.corrupt_out(encode_frame(msg))
        self.frames_out += 1
        if self.faults.cfg.latency_s > 0.0:
            self._tx_delayed.append((now + self.faults.cfg.latency_s, data))
            return
        self._write(data)

    def _write(self, data: bytes) -> None:
        try:
            self.link.write(data)
        except LinkDropped as e:
            self._lost(e)

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & U32
        return self.seq

    def _send_faults(self, reports: list[FaultReport], now: float) -> None:
        for r in reports:
            detail = r.detail.encode("utf-8")[:MAX_DETAIL_BYTES].decode("utf-8", "ignore")
            self._send(Fault(self._next_seq(), self._stamp(), r.code, r.joint, detail), now)
            if self.recorder is not None:
                self.recorder.fault(int(r.code), _code_name(r.code), r.joint, detail, now)

    def _feedback(self, now: float, reply_to: int) -> None:
        s = self.servo
        q = s.model.measured()
        status = s.status()
        fb = Feedback(self._next_seq(), self._stamp(), s.applied_cycle, q, status, s.fault,
                      self.bad_frames(), s.missed_total, s.fault_joint)
        self._send(fb, now)
        if self.recorder is not None:  # t: when the frame was written (queued, with --latency-ms)
            take = getattr(s.model, "take_tau_peak", None)  # the dynamic plant's torques
            self.recorder.tx(fb.seq, fb.applied_cycle, self.clock(), q, reply_to, status, s.fault,
                             take() if take is not None else None)

    def bad_frames(self) -> int:
        """FEEDBACK ``bad_frames``: frames dropped by the decoder (all kinds but unknown type,
        PROTOCOL.md 2), frames of a servo-to-controller type, and partial frames discarded
        after a silence."""
        return (self.decoder.errors + self.unexpected + self.stale_partials) & U32

    # --- receiving ------------------------------------------------------------------------
    def handle(self, msg: Message, now: float, superseded: bool = False, after_gap: bool = False,
               answer: bool = True, backlog: int = 1) -> None:
        """Act on one decoded frame and answer it.

        ``superseded``: a SETPOINT of a backlog that is not acted on (recorded, not applied);
        ``after_gap``: the newest SETPOINT of a backlog of ``backlog`` SETPOINTs; ``answer``: send this frame's FEEDBACK
        (False inside a backlog, which is answered once, see :meth:`_act`).
        """
        s = self.servo
        t = type(msg)
        if self.recorder is not None and t in _COMMANDS:
            self.recorder.cmd(_COMMANDS[t], msg.seq, msg.stamp_us, now)
        if t is Setpoint:
            if superseded:
                s.last_applied, s.last_outcome = False, "superseded"
                s.superseded_total += 1
                reports = []
            else:
                reports = s.setpoint(msg.cycle, msg.q, msg.qd, now, after_gap, backlog)
            if self.recorder is not None:
                self.recorder.rx(msg.seq, msg.cycle, now, msg.q, s.last_applied, s.last_outcome,
                                 msg.stamp_us)
            self._send_faults(reports, now)
        elif t is Heartbeat:
            s.heartbeat(now)
        elif t is Hello:
            self._hello(msg, now)  # type: ignore[arg-type]
            return  # answered by HELLO_ACK, not FEEDBACK
        elif t is Enable:
            self._send_faults(s.enable(now), now)
        elif t is Hold:
            s.hold(now)
        elif t is Estop:
            self._send_faults(s.estop(now), now)
        elif t is Reset:
            s.reset(now)
        else:
            self.unexpected += 1  # HELLO_ACK, FEEDBACK, FAULT: servo-to-controller types
            return
        if answer:
            self._feedback(now, msg.seq)

    def _hello(self, msg: Hello, now: float) -> None:
        s = self.servo
        res = s.hello(msg.version, msg.n_joints, msg.period_us, now)
        cfg = s.cfg
        ident = cfg.identity.encode("utf-8")[:max_identity_bytes(cfg.n_joints)].decode("utf-8", "ignore")
        self._send(HelloAck(self._next_seq(), self._stamp(), res.accepted, res.error, cfg.n_joints,
                            cfg.period_us, cfg.q_min, cfg.q_max, cfg.qd_max, cfg.miss_limit,
                            ident, PROTOCOL_VERSION, s.qdd_declared), now)
        if res.accepted:
            self._end_refusals()
            self.log(f"sim-puma: session opened by {msg.identity!r}")
        elif res.detail == self._refusal:  # the same refusal again: counted, not repeated
            self._refusal_repeats += 1
        else:
            self._end_refusals()
            self._refusal = res.detail
            self._send_faults([FaultReport(res.error, -1, "HELLO refused: " + res.detail)], now)
            self.log(f"sim-puma: HELLO refused: {res.detail} (repeats are counted, not logged)")

    def _end_refusals(self) -> None:
        """Log how often the last HELLO refusal repeated, and forget it (PROTOCOL.md 6.4)."""
        if self._refusal_repeats:
            self.log(f"sim-puma: the same HELLO refusal repeated {self._refusal_repeats} more time(s)")
        self._refusal = None
        self._refusal_repeats = 0

    def _act(self, msgs: list[Message], now: float, gap: bool) -> None:
        """Act on the frames of one drain of the input. After a gap a drain of more than one
        frame is a backlog (PROTOCOL.md 6.4): HOLD or ESTOP anywhere in it supersedes every
        SETPOINT in it, else only the newest SETPOINT is applied; other frames act in order;
        the backlog is answered with one FEEDBACK (to its newest answerable frame)."""
        if not gap or len(msgs) < 2:
            for msg in msgs:
                self._guarded(msg, now)
            return
        self.backlogs += 1
        reply_to = None
        n_sp = sum(type(m) is Setpoint for m in msgs)
        for msg, (superseded, newest) in zip(msgs, backlog_plan(msgs)):
            self._guarded(msg, now, superseded=superseded, after_gap=newest, answer=False, backlog=n_sp)
            if type(msg) in _ANSWERED:
                reply_to = msg.seq
        if reply_to is not None:
            self._feedback(now, reply_to)

    def _guarded(self, msg: Message, now: float, **kw: bool | int) -> None:
        try:
            self.handle(msg, now, **kw)
        except Exception as e:  # a servo bug must not kill the servo: latch INTERNAL, go on
            self.internal_error(msg, e, now)

    def _receive(self, now: float) -> float:
        """Read, decode and act on what has arrived; returns the time the frames were taken."""
        try:
            data = self.link.read()
            if not data:
                return now
            # The time the frames were taken: a stall before the read (this process stopped
            # between waking and reading) must count, or a backlog would act on an old clock.
            now = self.clock()
            gap = self.servo.gap(now)
            if gap:
                data = self._drain(data)
                now = self.clock()  # the drain takes time, and a stall can fall inside it
        except LinkDropped as e:
            self._lost(e)
            return now
        if self.decoder.pending and now - self._last_rx > STALE_PARTIAL_S:
            # A frame begun long ago (e.g. by a controller that has since closed the port)
            # must not swallow the next controller's first frame.
            self.decoder.reset()
            self.stale_partials += 1
        self._last_rx = now
        if gap:  # the watchdog looks at the clock before a backlog is acted on
            self._send_faults(self.servo.advance(now), now)
        msgs = []
        for msg in self.decoder.feed(self.faults.corrupt_in(bytes(data))):
            if self.faults.drop():
                continue
            self.frames_in += 1
            msgs.append(msg)
        self._act(msgs, now, gap)
        return now

    def _drain(self, data: bytes) -> bytes:
        """After a gap: read on until the input stays quiet for DRAIN_QUIET_S, so that the
        whole backlog is known before any of it acts (a pty hands it over in 4 KB pieces)."""
        buf = bytearray(data)
        fd = self.link.fileno()
        for _ in range(MAX_DRAIN_READS):
            if fd is None or not select.select([fd], [], [], DRAIN_QUIET_S)[0]:
                break
            chunk = self.link.read()
            if not chunk:
                break
            buf += chunk
        return bytes(buf)

    def internal_error(self, msg: Message, e: Exception, now: float) -> None:
        """Latch INTERNAL after an unexpected error while handling ``msg``; log one line."""
        self.log(f"sim-puma: internal error handling {type(msg).__name__} seq {msg.seq}: "
                 f"{type(e).__name__}: {e}")
        self.servo.model.brake()
        reports = self.servo.latch_internal(f"{type(e).__name__} handling {type(msg).__name__}")
        try:
            self._send_faults(reports, now)
            self._feedback(now, msg.seq)
        except Exception as e2:  # noqa: BLE001 - last resort, keep serving
            self.log(f"sim-puma: internal error while reporting it: {type(e2).__name__}: {e2}")

    def _lost(self, e: OSError) -> None:
        self.log(f"sim-puma: link lost ({e}); waiting for {self.link.path} to come back")
        self.link.lost()
        self.decoder.reset()
        self._next_reopen = self.clock() + REOPEN_INTERVAL_S

    # --- the loop -------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """Do what is due at ``now`` apart from reading (ticks, delayed frames, record)."""
        self._send_faults(self.servo.advance(now), now)
        if self._tx_delayed:
            while self._tx_delayed and self._tx_delayed[0][0] <= now:
                self._write(self._tx_delayed.pop(0)[1])
        if self.link.want_write():
            try:
                self.link.flush_out()
            except LinkDropped as e:
                self._lost(e)
        if self.recorder is not None and now - self._last_flush >= RECORD_FLUSH_S:
            self.recorder.flush()
            self._last_flush = now
        if now - self._last_gc >= GC_EVERY_S:
            self._gc_rounds += 1
            # Young generation every second; a full pass (cheap: the start-up heap is frozen)
            # every FULL_GC_EVERY rounds catches any reference cycle that got older.
            gc.collect(2 if self._gc_rounds % FULL_GC_EVERY == 0 else 0)
            self._last_gc = now

    def _wait_until(self, now: float, stalled: bool) -> float:
        due = now + MAX_WAIT_S
        if not self.servo.quiescent():
            due = min(due, self.servo.next_tick())
        if self._tx_delayed and not stalled:
            due = min(due, self._tx_delayed[0][0])
        w = self.faults.stall_window()
        if w is not None:
            if now < w[0]:
                due = min(due, w[0])
            elif now < w[1]:
                due = min(due, w[1])
        t_exit = self.faults.exit_time()
        if t_exit is not None:
            due = min(due, t_exit)
        if self.link.fileno() is None:
            due = min(due, self._next_reopen)
        return due

    def run_once(self) -> None:
        """One wait + service round."""
        now = self.clock()
        stalled = self.faults.stalled(now)
        fd = self.link.fileno()
        if fd is None and now >= self._next_reopen:
            if self.link.try_reopen():
                self.log(f"sim-puma: reattached {self.link.path}")
                fd = self.link.fileno()
            else:
                self._next_reopen = now + REOPEN_INTERVAL_S
        timeout = max(0.0, self._wait_until(now, stalled) - now)
        rlist = [fd] if fd is not None and not stalled else []
        wlist = [fd] if fd is not None and not stalled and self.link.want_write() else []
        if rlist or wlist:
            r, _, _ = select.select(rlist, wlist, [], timeout)
        else:
            time.sleep(timeout)
            r = []
        now = self.clock()
        if r and not self.faults.stalled(now):
            now = self._receive(now)
        if not self.faults.stalled(now):
            self.step(now)
        else:
            self._send_faults_held(now)

    def _send_faults_held(self, now: float) -> None:
        # Stalled: the model and watchdog run; anything to send waits for the stall to end.
        reports = self.servo.advance(now)
        if reports:
            latency = self.faults.cfg.latency_s
            end = self.faults.stall_window()[1]  # type: ignore[index]
            for r in reports:
                detail = r.detail.encode("utf-8")[:MAX_DETAIL_BYTES].decode("utf-8", "ignore")
                frame = encode_frame(Fault(self._next_seq(), self._stamp(), r.code, r.joint, detail))
                self._tx_delayed.append((max(end, now + latency), self.faults.corrupt_out(frame)))
                self.frames_out += 1

    def exit_due(self, now: float) -> bool:
        """True once ``--exit-after`` has elapsed."""
        t = self.faults.exit_time()
        return t is not None and now >= t

    def serve(self) -> str:
        """Serve until a stop request or ``--exit-after``; returns why ("stop" / "exit-after")."""
        while True:
            if self.stop_requested:
                return "stop"
            if self.exit_due(self.clock()):
                return "exit-after"
            self.run_once()

    def brake_and_drain(self) -> None:
        """Brake to rest while still answering frames (bounded by BRAKE_TIMEOUT_S)."""
        self.servo.brake()
        t_end = self.clock() + BRAKE_TIMEOUT_S
        while self.clock() < t_end and not self.servo.model.at_rest():
            self.run_once()

    def close(self) -> None:
        """Flush the record and close the link."""
        self._end_refusals()
        try:
            if self.recorder is not None:
                self.recorder.close()
        finally:
            self.link.close()
