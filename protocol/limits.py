"""Receiver-side plausibility rules for SETPOINT (PROTOCOL.md section 6.5), shared by both ends.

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
# The acceleration rule: a step's mean velocity may differ from the previous step's by what the
# joint gains at qdd_max in this time (s), or in the time between the two steps if longer. A
# velocity kink the joint absorbs within 20 ms costs at most qdd_max * (20 ms)^2 / 2 of
# following error (0.2 deg at 1000 deg/s^2); the paper's own streams kink by up to 45 % of it.
ACCEL_WINDOW_S = 0.02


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


def max_speed_change(qdd_max: float, period_s: float, cycles: int = 1, last_cycles: int = 1) -> float:
    """Largest accepted change (rad/s) of one joint's set-point velocity between two steps.

    The velocities are each step's mean (step / (cycles x period)); their change is allowed
    what the joint gains at ``qdd_max`` (rad/s^2) in ``max(ACCEL_WINDOW_S, time between the
    two steps' midpoints)``, plus STEP_MARGIN, plus the rounding of the three set-points
    involved (QUANT_ALLOWANCE_RAD per step).
    """
    dt = max(ACCEL_WINDOW_S, 0.5 * (cycles + last_cycles) * period_s)
    quant = QUANT_ALLOWANCE_RAD / (cycles * period_s) + QUANT_ALLOWANCE_RAD / (last_cycles * period_s)
    return qdd_max * dt * (1.0 + STEP_MARGIN) + quant


def _outside_ok(qi: float, last: float, lo: float, hi: float) -> bool:
    """Joint-limit rule with recovery: inside [lo, hi] (allowance included), or outside on the
    side where the last set-point already was and no further out than it (back toward the
    inside, or staying)."""
    a = QUANT_ALLOWANCE_RAD
    if lo - a <= qi <= hi + a:
        return True
    if qi > hi:
        return last > hi and qi <= last + a
    return last < lo and qi >= last - a


def check_setpoint(
    q: Sequence[float],
    q_last: Sequence[float],
    q_min: Sequence[float],
    q_max: Sequence[float],
    qd_max: Sequence[float],
    period_s: float,
    cycles: int = 1,
    qd: Sequence[float] | None = None,
    qdd_max: Sequence[float] | None = None,
    last_step: Sequence[float] | None = None,
    last_cycles: int = 1,
    accel_cycles: int | None = None,
) -> tuple[FaultCode, int]:
    """Apply the SETPOINT plausibility rules (PROTOCOL.md 6.5); return (NONE, -1) or (code, joint).

    For each joint in order 0..n-1 the first failing rule wins, checked in this order:

    1. JOINT_LIMIT: q outside [q_min, q_max] by more than QUANT_ALLOWANCE_RAD, unless the last
       set-point ``q_last`` was outside on the same side and q is no further out (recovery
       after a braking overshoot: moving back toward the inside is allowed);
    2. STEP_TOO_LARGE: |q - q_last| > max_step(qd_max, period_s, cycles);
    3. VELOCITY_LIMIT: |qd| > qd_max * (1 + STEP_MARGIN) + QUANT_ALLOWANCE_RAD (with ``qd``);
    4. ACCEL_LIMIT (only with ``qdd_max`` and ``last_step``): the step's mean velocity
       (q - q_last) / (accel_cycles period) differs from the previous step's,
       last_step / (last_cycles period), by more than max_speed_change(qdd_max, ...).
       ``last_step`` is q_last minus the set-point before it (rad), zeros when q_last was held
       at rest (the first set-point after ENABLE or HOLD). ``accel_cycles`` is the number of
       the controller's periods the step spans (its cycle difference, default ``cycles``):
       the velocity is the controller's, while ``cycles`` (the periods the servo saw pass)
       bounds the step itself.

    Units: rad, rad/s, rad/s^2, s. A count mismatch between ``q`` and the limits is
    JOINT_COUNT_MISMATCH with joint -1.
    """
    n = len(q_min)
    if len(q) != n or len(q_last) != n or len(q_max) != n or len(qd_max) != n or (qd is not None and len(qd) != n):
        return FaultCode.JOINT_COUNT_MISMATCH, -1
    accel = qdd_max is not None and last_step is not None
    if accel:
        if len(qdd_max) != n or len(last_step) != n:  # type: ignore[arg-type]
            return FaultCode.JOINT_COUNT_MISMATCH, -1
        # max_speed_change, hoisted out of the joint loop (the servo's reply path).
        d = cycles if accel_cycles is None else max(1, accel_cycles)
        inv_new, inv_old = 1.0 / (d * period_s), 1.0 / (last_cycles * period_s)
        k_acc = max(ACCEL_WINDOW_S, 0.5 * (d + last_cycles) * period_s) * (1.0 + STEP_MARGIN)
        quant = QUANT_ALLOWANCE_RAD * (inv_new + inv_old)
    for i in range(n):
        qi = q[i]
        if not _outside_ok(qi, q_last[i], q_min[i], q_max[i]):
            return FaultCode.JOINT_LIMIT, i
        if not abs(qi - q_last[i]) <= max_step(qd_max[i], period_s, cycles):
            return FaultCode.STEP_TOO_LARGE, i
        if qd is not None and not abs(qd[i]) <= qd_max[i] * (1.0 + STEP_MARGIN) + QUANT_ALLOWANCE_RAD:
            return FaultCode.VELOCITY_LIMIT, i
        if accel:
            dv = (qi - q_last[i]) * inv_new - last_step[i] * inv_old  # type: ignore[index]
            if not abs(dv) <= qdd_max[i] * k_acc + quant:  # type: ignore[index]
                return FaultCode.ACCEL_LIMIT, i
    return FaultCode.NONE, -1
