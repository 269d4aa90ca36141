"""What the supervisor checks on every FEEDBACK and every set-point: feedback age and silence,
following error, and our own plausibility check of a set-point (the servo's rules, PROTOCOL.md 6.5).

Pure: times are the loop's ``now`` (ns). The checks say what they found (a fault's message, the
worst joint); the supervisor decides what follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import protocol as P

from rakcd.daemon.loop.supervisor.arm import STALE_FEEDBACKS
from rakcd.daemon.loop.supervisor.sent import SentRecord


@dataclass(frozen=True)
class Excess:
    """A following error over the threshold: the worst joint (0-based, servo), its measured
    angle and its deviation from the set-point the FEEDBACK answers (rad)."""

    joint: int
    q_meas: float
    deviation: float
    first: bool        # the first period over the threshold
    persistent: bool   # over it for following_error_cycles periods: a fault unless absorbed


class FeedbackChecks:
    """The age, silence and following error of the servo's FEEDBACK, with their counters.

    ``following_error_rad`` for ``following_error_cycles`` periods in a row is a following
    error; no FEEDBACK for ``feedback_timeout_s`` (or the servo's miss limit, if shorter) is a
    feedback timeout."""

    def __init__(self, following_error_rad: float, following_error_cycles: int,
                 feedback_timeout_s: float, period_s: float) -> None:
        self.following_error_rad = following_error_rad
        self.following_error_cycles = following_error_cycles
        self.feedback_timeout_s = feedback_timeout_s
        self.period_s = period_s
        self._last_ns = 0          # arrival of the newest FEEDBACK
        self._since = 0            # periods since it
        self._stale = 0            # FEEDBACKs in a row that answer no recent set-point
        self._matched = False      # the servo has answered a set-point of this stream
        self._over = 0             # periods in a row over the following-error threshold

    # ------------------------------------------------------------------ silence

    @property
    def periods_since_feedback(self) -> int:
        return self._since

    @property
    def last_arrival(self) -> int:
        """When the newest FEEDBACK arrived (ns)."""
        return self._last_ns

    def arrived(self, t_arr: int) -> None:
        """A FEEDBACK arrived at ``t_arr`` (or the handshake restarts the clock)."""
        self._last_ns = t_arr
        self._since = 0

    def silent_period(self) -> None:
        """A period without FEEDBACK."""
        self._since += 1

    def timed_out(self, now: int, miss_limit: int) -> str | None:
        """The feedback timeout's message when the servo has been silent too long, else None.

        PROTOCOL.md 6.4: stop commanding after ``miss_limit`` periods without FEEDBACK."""
        timeout_s = self.feedback_timeout_s
        if miss_limit:
            timeout_s = min(timeout_s, miss_limit * self.period_s)
        min_cycles = max(2, int(round(timeout_s / self.period_s)))
        if now - self._last_ns > timeout_s * 1e9 and self._since >= min_cycles:
            gap = (now - self._last_ns) / 1e9
            return (f"no FEEDBACK from the servo for {gap * 1e3:.0f} ms "
                    f"({self._since} periods; limit {timeout_s * 1e3:g} ms, "
                    f"the servo's miss limit)")
        return None

    # ------------------------------------------------------------------ age

    def restart(self) -> None:
        """A new stream (the servo enabled): the counters start again."""
        self._over = self._stale = 0
        self._matched = False

    def fresh(self, fb: P.Feedback, sent: SentRecord, miss_limit: int) -> tuple[bool, str | None]:
        """Whether ``fb`` answers a set-point we sent at most the servo's miss limit periods
        before the newest one; with the FEEDBACK_STALE fault's message once
        :data:`STALE_FEEDBACKS` in a row did not."""
        c = fb.applied_cycle
        was_sent = sent.has(c)
        age = sent.age(c)
        limit = max(miss_limit or 10, 10)
        if sent.last is None or (was_sent and 0 <= age <= limit):
            self._stale = 0
            self._matched = sent.last is not None
            return True, None
        if not self._matched:  # the servo has not answered a set-point of this stream yet
            return False, None
        self._stale += 1
        if self._stale < STALE_FEEDBACKS:
            return False, None
        why = (f"{age} periods behind the newest (limit {limit}): the link is too slow "
               f"or set-points are not applied" if was_sent and age > limit else
               "which this controller never sent (a forged or corrupted frame)")
        return False, f"the servo reports applying set-point cycle {c}, {why}"

    # ------------------------------------------------------------------ following error

    def following_error(self, fb: P.Feedback, sent: SentRecord,
                        tolerated: Callable[[int, float], bool]) -> Excess | None:
        """The worst joint of ``fb`` against the set-point it answers when over the threshold
        (joints ``tolerated(joint, deviation)`` left out), else None."""
        q_sent = sent.q_of(fb.applied_cycle)
        if q_sent is None:
            return None
        worst_j, worst = -1, 0.0
        for j, (a, b) in enumerate(zip(q_sent, fb.q)):
            d = abs(a - b)
            if d > worst and not tolerated(j, d):
                worst, worst_j = d, j
        if worst <= self.following_error_rad:
            self._over = 0
            return None
        self._over += 1
        return Excess(worst_j, fb.q[worst_j], worst, self._over == 1,
                      self._over >= self.following_error_cycles)

    def forgive(self) -> None:
        """The excess was dealt with (a stuck joint absorbed): count afresh."""
        self._over = 0


def setpoint_problem(q: tuple[float, ...], qd: tuple[float, ...] | None, sent: SentRecord,
                     q_meas: tuple[float, ...] | None,
                     limits: dict[str, list[float] | None] | None, period_s: float) -> str | None:
    """Our own plausibility check of set-point ``q`` (and feed-forward ``qd``) before sending it,
    by the servo's rules: None when it passes, else why not (one sentence).

    The step is checked from the last set-point ``sent`` (from ``q_meas`` before the first), the
    change of speed from the step before it; ``limits`` are the servo's, from HELLO_ACK (None
    before the handshake: only finiteness is checked)."""
    for j, x in enumerate(q):
        if not math.isfinite(x):
            return f"set-point of joint {j + 1} is not finite"
    last = sent.last if sent.last is not None else q_meas
    if limits is None or last is None:
        return None
    step = None
    if limits.get("qdd_max") and sent.last is not None:
        prev = sent.before_last
        step = [0.0] * len(q) if prev is None else [a - b for a, b in zip(sent.last, prev)]
    code, j = P.check_setpoint(q, last, limits["q_min"], limits["q_max"], limits["qd_max"],
                               period_s, 1, qd,
                               qdd_max=limits.get("qdd_max") if step is not None else None,
                               last_step=step)
    if code == P.FaultCode.NONE:
        return None
    if code == P.FaultCode.JOINT_LIMIT:
        return (f"set-point of joint {j + 1} ({math.degrees(q[j]):.2f} deg) is outside the "
                f"servo's limits [{math.degrees(limits['q_min'][j]):.1f}, "
                f"{math.degrees(limits['q_max'][j]):.1f}] deg")
    if code == P.FaultCode.VELOCITY_LIMIT and qd is not None:
        return (f"velocity feed-forward of joint {j + 1} ({math.degrees(qd[j]):.1f} deg/s) "
                f"exceeds the servo's limit {math.degrees(limits['qd_max'][j]):.1f} deg/s")
    if code == P.FaultCode.STEP_TOO_LARGE:
        return (f"set-point step of joint {j + 1} "
                f"({math.degrees(abs(q[j] - last[j])):.3f} deg) exceeds what the joint can "
                f"move in one period")
    if code == P.FaultCode.ACCEL_LIMIT:
        return (f"set-point of joint {j + 1} changes its speed faster than the servo's "
                f"acceleration limit {math.degrees(limits['qdd_max'][j]):.0f} deg/s^2")
    return f"set-point refused by the plausibility check: {code.name} on joint {j + 1}"
