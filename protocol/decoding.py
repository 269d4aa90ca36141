"""Payload decoders of the rakcd servo link (PROTOCOL.md sections 2 rule 6, 4, 5, 9).

``decode_payload`` turns one checked raw frame's payload into its message, applying the
check order of receiver rule 6: the fixed part's length (``bad_length``), the count fields'
domains (``bad_field``), the total length (``bad_length``), then every other field's domain
in offset order (``bad_field``, UTF-8 last). Handshakes of another version are decoded up
to their identity (section 9). Framing and the CRC are :mod:`protocol.framing`'s.
"""

from __future__ import annotations

import struct
from typing import Sequence

from .errors import ProtocolError
from .messages import (
    _ACCEL_SCALE,
    _FB_N,
    _SCALE,
    _SP_N,
    _T_FAULT,
    _T_FEEDBACK,
    _T_HELLO,
    _T_HELLO_ACK,
    _T_SETPOINT,
    FAULT_FIXED,
    FEEDBACK_FIXED,
    HELLO_ACK_FIXED,
    HELLO_FIXED,
    MAX_DETAIL_BYTES,
    MAX_IDENTITY_BYTES,
    MAX_JOINTS,
    PROTOCOL_VERSION,
    SETPOINT_FIXED,
    SETPOINT_FLAG_QD,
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
    MsgType,
    Reset,
    Setpoint,
    _i32s,
)

class PayloadError(ProtocolError):
    """A payload does not match its type's layout; ``kind`` is the Decoder stats key."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind


def _angles(ints: Sequence[int]) -> tuple[float, ...]:
    return tuple([k / _SCALE for k in ints])


def _utf8(b: bytes, what: str) -> str:
    try:
        return b.decode("utf-8")
    except UnicodeDecodeError:
        raise PayloadError("bad_field", f"{what}: invalid UTF-8") from None


def decode_payload(mtype: int, version: int, seq: int, stamp: int, p: bytes) -> Message:
    """Build the message of type ``mtype`` from payload ``p``. Raises PayloadError or KeyError."""
    L = len(p)
    if mtype == _T_SETPOINT:
        if L < _SP_N:
            raise PayloadError("bad_length", "SETPOINT shorter than its fixed part")
        cycle, n, flags = SETPOINT_FIXED.unpack_from(p)
        if not 1 <= n <= MAX_JOINTS or flags & ~SETPOINT_FLAG_QD:
            raise PayloadError("bad_field", f"SETPOINT n_joints={n} flags={flags:#x}")
        m = 2 * n if flags else n
        if L != _SP_N + 4 * m:
            raise PayloadError("bad_length", f"SETPOINT of {L} bytes for {m} values")
        vals = _i32s(m).unpack_from(p, _SP_N)
        q = tuple([k / _SCALE for k in vals[:n]])
        qd = tuple([k / _SCALE for k in vals[n:]]) if flags else None
        return Setpoint(seq, stamp, cycle, q, qd)
    if mtype == _T_FEEDBACK:
        if L < _FB_N:
            raise PayloadError("bad_length", "FEEDBACK shorter than its fixed part")
        applied, status, fault, fj, n, bad, missed = FEEDBACK_FIXED.unpack_from(p)
        if not 1 <= n <= MAX_JOINTS:
            raise PayloadError("bad_field", f"FEEDBACK n_joints={n}")
        if L != _FB_N + 4 * n:
            raise PayloadError("bad_length", f"FEEDBACK of {L} bytes for {n} joints")
        if not -1 <= fj < n:
            raise PayloadError("bad_field", f"FEEDBACK fault_joint={fj} for {n} joints")
        q = tuple([k / _SCALE for k in _i32s(n).unpack_from(p, _FB_N)])
        return Feedback(seq, stamp, applied, q, status, fault, bad, missed, fj)
    if mtype in _EMPTY:
        if L:
            raise PayloadError("bad_length", f"{MsgType(mtype).name} with a {L}-byte payload")
        return _EMPTY[mtype](seq, stamp)
    if mtype == _T_HELLO:
        if L < 6:
            raise PayloadError("bad_length", "HELLO shorter than its fixed part")
        n, period, ilen = HELLO_FIXED.unpack_from(p)
        if not 1 <= n <= MAX_JOINTS or ilen > MAX_IDENTITY_BYTES:
            raise PayloadError("bad_field", f"HELLO n_joints={n} identity of {ilen} bytes")
        end = 6 + ilen
        if L < end or (L != end and version == PROTOCOL_VERSION):
            raise PayloadError("bad_length", f"HELLO of {L} bytes, identity of {ilen}")
        if period == 0:
            raise PayloadError("bad_field", "HELLO period_us=0")
        return Hello(seq, stamp, version, n, period, _utf8(p[6:end], "HELLO.identity"))
    if mtype == _T_HELLO_ACK:
        return _decode_hello_ack(version, seq, stamp, p)
    if mtype == _T_FAULT:
        if L < 3:
            raise PayloadError("bad_length", "FAULT shorter than its fixed part")
        code, joint, dlen = FAULT_FIXED.unpack_from(p)
        if dlen > MAX_DETAIL_BYTES:
            raise PayloadError("bad_field", f"FAULT detail of {dlen} bytes")
        if L != 3 + dlen:
            raise PayloadError("bad_length", f"FAULT of {L} bytes, detail of {dlen}")
        if joint < -1:
            raise PayloadError("bad_field", f"FAULT joint={joint}")
        return Fault(seq, stamp, code, joint, _utf8(p[3:], "FAULT.detail"))
    raise KeyError(mtype)


def _decode_hello_ack(version: int, seq: int, stamp: int, p: bytes) -> HelloAck:
    """HELLO_ACK payload: checks in the order of PROTOCOL.md 2, rule 6 (fixed part, count
    fields, total length, other fields); ``qdd_max`` only in this version."""
    L = len(p)
    if L < 10:
        raise PayloadError("bad_length", "HELLO_ACK shorter than its fixed part")
    acc, err, n, period, miss = HELLO_ACK_FIXED.unpack_from(p)
    off = 9 + 12 * n
    if n > MAX_JOINTS:
        raise PayloadError("bad_field", f"HELLO_ACK n_joints={n}")
    if L < off + 1:
        raise PayloadError("bad_length", f"HELLO_ACK of {L} bytes for {n} joints")
    ilen = p[off]
    if ilen > MAX_IDENTITY_BYTES:
        raise PayloadError("bad_field", f"HELLO_ACK identity of {ilen} bytes")
    end = off + 1 + ilen
    same = version == PROTOCOL_VERSION
    want = end + 2 * n if same else end
    if L < want or (L != want and same):
        raise PayloadError("bad_length", f"HELLO_ACK of {L} bytes for {n} joints, identity of {ilen}")
    if acc > 1 or (acc == 1 and (err != FaultCode.NONE or n == 0)):
        raise PayloadError("bad_field", f"HELLO_ACK accepted={acc} error={err} n_joints={n}")
    vals = _i32s(3 * n).unpack_from(p, 9)
    qdd: tuple[float, ...] = ()
    if same:
        raw = struct.unpack_from(f"<{n}H", p, end)
        if 0 in raw:
            raise PayloadError("bad_field", "HELLO_ACK qdd_max of 0")
        qdd = tuple([k / _ACCEL_SCALE for k in raw])
    ident = _utf8(p[off + 1:end], "HELLO_ACK.identity")
    return HelloAck(seq, stamp, bool(acc), err, n, period, _angles(vals[:n]), _angles(vals[n:2 * n]),
                    _angles(vals[2 * n:]), miss, ident, version, qdd)


_EMPTY: dict[int, type[Message]] = {
    MsgType.ENABLE: Enable, MsgType.HOLD: Hold, MsgType.ESTOP: Estop,
    MsgType.RESET: Reset, MsgType.HEARTBEAT: Heartbeat,
}
HANDSHAKE_TYPES = frozenset((MsgType.HELLO, MsgType.HELLO_ACK))
