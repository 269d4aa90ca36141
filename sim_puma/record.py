"""``--record FILE``: JSON lines of every SETPOINT received and every FEEDBACK sent.

One object per line (docs/INTERFACES.md section 2). The first line is the header: the
servo's identity and its plant's name and main parameters (``Plant.describe``)::

    {"dir": "header", "identity": "sim-puma 0.1 (PUMA 560 emulator)",
     "plant": {"plant": "kinematic", "servo_rate_hz": 1000.0, ...}}

then one per SETPOINT received and FEEDBACK sent, one per other frame received (``cmd``: HELLO,
ENABLE, HOLD, ESTOP, RESET, HEARTBEAT) and one per FAULT sent (``fault``)::

    {"dir": "rx", "type": "SETPOINT", "seq": 12, "stamp_us": 80012, "cycle": 40, "t": 0.081234,
     "q": [...], "applied": true}
    {"dir": "tx", "type": "FEEDBACK", "seq": 13, "cycle": 40, "t": 0.081301, "q": [...],
     "reply_to": 12, "status": 1, "fault": 0}
    {"dir": "cmd", "type": "RESET", "seq": 14, "stamp_us": 82012, "t": 0.083301}
    {"dir": "fault", "code": 1, "name": "COMM_TIMEOUT", "joint": -1, "t": 0.2, "detail": "..."}

``seq`` is the frame's own sequence number (the controller's for rx and cmd, the servo's for tx),
``stamp_us`` the controller's header stamp (its clock, us, wraps at 2^32),
``cycle`` the SETPOINT cycle (rx) or the FEEDBACK's ``applied_cycle`` (tx), ``t`` seconds
since start-up (the time origin of the fault-injection times, just before the ready line):
for rx when the read that delivered the frame returned, for tx when the frame was written to
the link (queued, with ``--latency-ms``), so ``tx.t - rx.t`` of a reply is the servo's reply
latency. ``q`` joint angles in rad (commanded for rx, measured for tx). rx lines add
``applied``: whether the servo accepted and followed the set-point (false when it was
refused, stale, superseded in a backlog, or arrived while not enabled; then ``why`` says
which: ``refused``, ``stale``, ``superseded``, ``not_enabled``, ``no_session``). tx
lines add ``reply_to`` (seq of the frame answered), ``status`` and ``fault``; with the dynamic
plant also ``tau_peak``: per joint the largest |motor torque| the PID commanded (N m, after its
clip to the torque limit, so at most the header's ``tau_max``) over the servo ticks since the
previous FEEDBACK (the kinematic plant has no torques: no field). Frames dropped
by ``--drop-rx`` never arrived and are not recorded.

Lines are buffered in memory and written between cycles (:meth:`Recorder.flush`), never in
the reply path; the file is flushed and closed on exit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

from sim_puma.errors import SimPumaError


class RecordError(SimPumaError, OSError):
    """The record file cannot be opened or written; the message names the path."""


class Recorder:
    """Buffered JSON-lines writer.

    Args:
        path: file to create (truncated if it exists).
        t0: time origin (s, monotonic); ``t`` in the lines counts from it.
        header: the header line's fields besides ``dir`` (JSON values), written at once.
    """

    def __init__(self, path: str | Path, t0: float, header: dict[str, object] | None = None) -> None:
        self.path = Path(path)
        self.t0 = t0
        # Raw tuples; formatted to JSON only in flush(), off the reply path.
        self._buf: list[tuple] = []
        try:
            self._fh: IO[str] | None = open(self.path, "w", encoding="utf-8")
        except OSError as e:
            raise RecordError(f"--record {self.path}: cannot open: {e.strerror}") from e
        if header is not None:
            self._write(json.dumps({"dir": "header", **header}) + "\n")

    def _write(self, text: str) -> None:
        assert self._fh is not None
        try:
            self._fh.write(text)
            self._fh.flush()
        except OSError as e:
            raise RecordError(f"--record {self.path}: write failed: {e.strerror}") from e

    def rx(self, seq: int, cycle: int, t: float, q: tuple[float, ...], applied: bool, why: str = "",
           stamp_us: int = 0) -> None:
        """Note a SETPOINT received at time ``t`` (s, monotonic); ``applied``: accepted; ``why``:
        when not, one of superseded, stale, refused, not_enabled, no_session; ``stamp_us``: its
        header stamp."""
        self._buf.append(("rx", seq, cycle, t, q, applied, why, stamp_us))

    def cmd(self, kind: str, seq: int, stamp_us: int, t: float) -> None:
        """Note a controller frame other than SETPOINT (``kind``: its type's name) received at
        time ``t`` (s, monotonic)."""
        self._buf.append(("cmd", kind, seq, t, stamp_us))

    def fault(self, code: int, name: str, joint: int, detail: str, t: float) -> None:
        """Note a FAULT frame sent at time ``t`` (s, monotonic)."""
        self._buf.append(("fault", code, name, t, joint, detail))

    def tx(self, seq: int, cycle: int, t: float, q: tuple[float, ...], reply_to: int,
           status: int, fault: int, tau_peak: list[float] | None = None) -> None:
        """Note a FEEDBACK sent at time ``t`` (s, monotonic); ``tau_peak``: the dynamic plant's
        largest |motor torque| per joint (N m) since the previous FEEDBACK, None for the
        kinematic plant."""
        self._buf.append(("tx", seq, cycle, t, q, reply_to, status, fault, tau_peak))

    def pending(self) -> int:
        """Lines buffered and not yet written."""
        return len(self._buf)

    def flush(self) -> None:
        """Write the buffered lines to the file."""
        if self._fh is None or not self._buf:
            return
        try:
            self._fh.write("".join(self._format(item) for item in self._buf))
            self._fh.flush()
        except OSError as e:
            raise RecordError(f"--record {self.path}: write failed: {e.strerror}") from e
        self._buf.clear()

    def _format(self, item: tuple) -> str:
        t = round(item[3] - self.t0, 6)
        kind = item[0]
        if kind == "rx":
            obj = {"dir": "rx", "type": "SETPOINT", "seq": item[1], "stamp_us": item[7],
                   "cycle": item[2], "t": t, "q": list(item[4]), "applied": item[5]}
            if not item[5] and item[6]:
                obj["why"] = item[6]
        elif kind == "cmd":
            obj = {"dir": "cmd", "type": item[1], "seq": item[2], "stamp_us": item[4], "t": t}
        elif kind == "fault":
            obj = {"dir": "fault", "code": item[1], "name": item[2], "joint": item[4], "t": t,
                   "detail": item[5]}
        else:
            obj = {"dir": "tx", "type": "FEEDBACK", "seq": item[1], "cycle": item[2], "t": t,
                   "q": list(item[4]), "reply_to": item[5], "status": item[6], "fault": item[7]}
            if item[8] is not None:
                obj["tau_peak"] = [round(x, 3) for x in item[8]]
        return json.dumps(obj) + "\n"

    def close(self) -> None:
        """Flush and close the file."""
        if self._fh is None:
            return
        try:
            self.flush()
        finally:
            self._fh.close()
            self._fh = None
