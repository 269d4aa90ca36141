"""Receiver-side plausibility rules for SETPOINT (PROTOCOL.md section 5.4), shared by both ends.

The servo must refuse a set-point it cannot follow safely rather than follow it; the controller
may run the same check before sending to report a bug of its own instead of a servo fault.
Pure functions, SI units (rad, rad/s, s).
"""

from __future__ import annotations

from typing import Sequence

from .messages import FaultCode

# A step may exceed qd_max * period * cycles by this fraction (discretisation, clock jitter).
STEP_MARGIN = 0.25
# Added to every limit: two fixed-point LSBs (rounding of both ends), in rad.
QUANT_ALLOWANCE_RAD = 2e-6


def cycles_elapsed(cycle: int, last_cycle: int) -> int:
    """Cycles from ``last_cycle`` to ``cycle`` with u32 wrap-around; <= 0 means stale/duplicate.

    The difference is taken as a signed 32-bit number, so a cycle up to 2**31 - 1 ahead is new.
    """
    d = (cycle - last_cycle) & 0xFFFFFFFF
    return d - 0x100000000 if d >= 0x80000000 else d


def step_cycles(cycle: int, last_cycle: int, consecutive_missed: int) -> int:
    """Periods a set-point step may cover: min(cycles elapsed, consecutive missed + 1), >= 1.

    The cap on the servo's own count of missed periods stops a controller from jumping far
    ahead by skipping cycle numbers. Returns 0 for a stale or duplicate ``cycle``.
    """
    d = cycles_elapsed(cycle, last_cycle)
    if d <= 0:
        return 0
    return max(1, min(d, consecutive_missed + 1))


def max_step(qd_max: float, period_s: float, cycles: int = 1) -> float:
    """Largest accepted change of one joint's set-point (rad) over ``cycles`` periods."""
    return qd_max * period_s * cycles * (1.0 + STEP_MARGIN) + QUANT_ALLOWANCE_RAD


def check_setpoint(
    q: Sequence[float],
    q_last: Sequence[float],
    q_min: Sequence[float],
    q_max: Sequence[float],
    qd_max: Sequence[float],
    period_s: float,
    cycles: int = 1,
    qd: Sequence[float] | None = None,
) -> tuple[FaultCode, int]:
    """Apply the SETPOINT plausibility rules; return (FaultCode.NONE, -1) or (code, joint).

    For each joint in order 0..n-1 the first failing rule wins, checked in this order:
    JOINT_LIMIT (q outside [q_min, q_max] by more than QUANT_ALLOWANCE_RAD),
    STEP_TOO_LARGE (|q - q_last| > max_step(qd_max, period_s, cycles)),
    VELOCITY_LIMIT (|qd| > qd_max * (1 + STEP_MARGIN) + QUANT_ALLOWANCE_RAD).
    A count mismatch between ``q`` and the limits is JOINT_COUNT_MISMATCH with joint -1.
    """
    n = len(q_min)
    if len(q) != n or len(q_last) != n or len(q_max) != n or len(qd_max) != n or (qd is not None and len(qd) != n):
        return FaultCode.JOINT_COUNT_MISMATCH, -1
    for i in range(n):
        qi = q[i]
        if not (q_min[i] - QUANT_ALLOWANCE_RAD <= qi <= q_max[i] + QUANT_ALLOWANCE_RAD):
            return FaultCode.JOINT_LIMIT, i
        if not abs(qi - q_last[i]) <= max_step(qd_max[i], period_s, cycles):
            return FaultCode.STEP_TOO_LARGE, i
        if qd is not None and not abs(qd[i]) <= qd_max[i] * (1.0 + STEP_MARGIN) + QUANT_ALLOWANCE_RAD:
            return FaultCode.VELOCITY_LIMIT, i
    return FaultCode.NONE, -1
