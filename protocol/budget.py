"""Link budget: bytes on the wire per message and the slowest UART that carries the stream.

Sizes are computed from the layouts in :mod:`protocol.messages` (PROTOCOL.md section 6), not
typed in: ``frame_size`` is checked against real encoded frames in the tests.
"""

from __future__ import annotations

import math
import operator

from .errors import ProtocolError
from .messages import (
    CRC_SIZE,
    FAULT_FIXED,
    FEEDBACK_FIXED,
    HEADER_SIZE,
    HELLO_ACK_FIXED,
    HELLO_FIXED,
    MAX_JOINTS,
    MAX_RAW_FRAME,
    SETPOINT_FIXED,
    MsgType,
)

# Fraction of each period the line is kept idle by default: room for a FAULT beside the
# FEEDBACK, a late controller wake-up and UART inter-byte gaps.
DEFAULT_MARGIN = 0.25
# 8N1: start bit + 8 data bits + stop bit.
DEFAULT_BITS_PER_BYTE = 10
STANDARD_BAUDS: tuple[int, ...] = (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000,
)


class BudgetError(ProtocolError, ValueError):
    """Bad arguments to a link-budget function; the text names the argument."""


def raw_size(mtype: MsgType, n_joints: int = 0, with_velocity: bool = False, text_bytes: int = 0) -> int:
    """Bytes of header + payload + CRC (before COBS) of one message.

    ``n_joints`` matters for SETPOINT, FEEDBACK and HELLO_ACK; ``text_bytes`` is the UTF-8 length
    of the identity (HELLO, HELLO_ACK) or detail (FAULT).
    """
    t = MsgType(mtype)
    if t in (MsgType.SETPOINT, MsgType.FEEDBACK, MsgType.HELLO_ACK) and not 0 <= n_joints <= MAX_JOINTS:
        raise BudgetError(f"n_joints = {n_joints!r}: expected 0..{MAX_JOINTS}")
    if t is MsgType.SETPOINT:
        payload = SETPOINT_FIXED.size + 4 * n_joints * (2 if with_velocity else 1)
    elif t is MsgType.FEEDBACK:
        payload = FEEDBACK_FIXED.size + 4 * n_joints
    elif t is MsgType.HELLO:
        payload = HELLO_FIXED.size + text_bytes
    elif t is MsgType.HELLO_ACK:
        payload = HELLO_ACK_FIXED.size + 12 * n_joints + 1 + text_bytes + 2 * n_joints  # + qdd_max (v2)
    elif t is MsgType.FAULT:
        payload = FAULT_FIXED.size + text_bytes
    else:
        payload = 0
    return HEADER_SIZE + payload + CRC_SIZE


def frame_size(mtype: MsgType, n_joints: int = 0, with_velocity: bool = False, text_bytes: int = 0) -> int:
    """Bytes on the wire of one message: COBS overhead and the 0x00 delimiter included.

    A raw frame is at most 254 bytes, so COBS adds exactly 1 byte; the delimiter adds 1.
    """
    if MsgType(mtype) in (MsgType.SETPOINT, MsgType.FEEDBACK, MsgType.HELLO_ACK) and not 1 <= n_joints <= MAX_JOINTS:
        raise BudgetError(f"{MsgType(mtype).name} needs 1..{MAX_JOINTS} joints, got {n_joints!r}")
    raw = raw_size(mtype, n_joints, with_velocity, text_bytes)
    if raw > MAX_RAW_FRAME:
        raise BudgetError(f"{MsgType(mtype).name} of {raw} raw bytes exceeds the {MAX_RAW_FRAME}-byte maximum")
    return raw + 2


def min_baud(
    n_joints: int,
    period_s: float,
    with_velocity: bool = False,
    bits_per_byte: int = DEFAULT_BITS_PER_BYTE,
    margin: float = DEFAULT_MARGIN,
) -> int:
    """Slowest line rate (bit/s) that carries one SETPOINT one way and one FEEDBACK the other way
    every ``period_s`` seconds (full duplex), keeping the fraction ``margin`` of each period idle.

    ``bits_per_byte``: UART bits per byte (10 for 8N1, 11 for 8E1/8N2). Returns the exact
    minimum, rounded up; compare it with the configured baud rate, or pick
    :func:`next_standard_baud`.
    """
    if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
        raise BudgetError(f"period_s = {period_s!r}: expected a positive number of seconds")
    if not 0 <= margin < 1:
        raise BudgetError(f"margin = {margin!r}: expected 0 <= margin < 1")
    if not isinstance(bits_per_byte, int) or bits_per_byte < 8:
        raise BudgetError(f"bits_per_byte = {bits_per_byte!r}: expected an integer >= 8")
    try:
        n_joints = operator.index(n_joints)   # numpy integers too
    except TypeError:
        pass
    if not isinstance(n_joints, int) or not 1 <= n_joints <= MAX_JOINTS:
        raise BudgetError(f"n_joints = {n_joints!r}: expected 1..{MAX_JOINTS}")
    worst = max(frame_size(MsgType.SETPOINT, n_joints, with_velocity), frame_size(MsgType.FEEDBACK, n_joints))
    return math.ceil(worst * bits_per_byte / (period_s * (1.0 - margin)) - 1e-9)


def next_standard_baud(bps: int) -> int | None:
    """Smallest rate in :data:`STANDARD_BAUDS` that is >= ``bps``, or None if none is."""
    for b in STANDARD_BAUDS:
        if b >= bps:
            return b
    return None


def link_budget_rows(
    joints: tuple[int, ...] = (5, 6, 7), periods_s: tuple[float, ...] = (0.001, 0.002, 0.004)
) -> list[dict[str, object]]:
    """Rows of the link-budget table in PROTOCOL.md: one per (joints, period, velocity)."""
    rows: list[dict[str, object]] = []
    for n in joints:
        for period in periods_s:
            for vel in (False, True):
                need = min_baud(n, period, vel)
                rows.append({
                    "joints": n, "period_ms": period * 1e3, "velocity": vel,
                    "setpoint_bytes": frame_size(MsgType.SETPOINT, n, vel),
                    "feedback_bytes": frame_size(MsgType.FEEDBACK, n),
                    "min_baud": need, "standard_baud": next_standard_baud(need),
                    "min_baud_no_margin": min_baud(n, period, vel, margin=0.0),
                })
    return rows


def format_link_budget(rows: list[dict[str, object]] | None = None) -> str:
    """The link-budget table as Markdown (8N1, default margin)."""
    rows = link_budget_rows() if rows is None else rows
    lines = [
        "| joints | period (ms) | velocity ff | SETPOINT (B) | FEEDBACK (B) | min baud, 0 % margin | "
        f"min baud, {DEFAULT_MARGIN:.0%} margin | smallest standard baud |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        std = r["standard_baud"] if r["standard_baud"] is not None else "none"
        lines.append(
            f"| {r['joints']} | {r['period_ms']:g} | {'yes' if r['velocity'] else 'no'} | {r['setpoint_bytes']} | "
            f"{r['feedback_bytes']} | {r['min_baud_no_margin']} | {r['min_baud']} | {std} |")
    return "\n".join(lines)
