"""The end of a session (PROTOCOL.md 6.6): the servo left disabled and at rest, with no fault.

A servo counts missed periods only while it is enabled (6.4), so a controller that simply falls
silent leaves an enabled servo to fault COMM_TIMEOUT. :class:`SessionClose` walks the goodbye
one frame per period instead: HOLD (if the servo still follows set-points), HEARTBEAT until a
FEEDBACK shows the servo holding at rest, RESET (the disable: 6.3), HEARTBEAT until a FEEDBACK
shows it neither enabled nor braking; then nothing more is sent. A servo that is not enabled
(faulted, never enabled, link down) needs no goodbye.

Pure: times are the loop's ``now`` (ns); the FEEDBACK status comes from the supervisor.
"""

from __future__ import annotations

import logging
from enum import Enum

import protocol as P

log = logging.getLogger("rakcd")

#: the goodbye may take this long (s) before the loop ends anyway (the servo then times out)
CLOSE_TIMEOUT_S = 1.5


class Step(Enum):
    HOLD = "hold"    # HOLD goes out next
    REST = "rest"    # waiting for HOLDING and not IN_MOTION
    RESET = "reset"  # RESET goes out next
    OFF = "off"      # waiting for neither ENABLED nor BRAKING
    DONE = "done"    # the servo is disabled (or needs no goodbye): send nothing more


class SessionClose:
    """The goodbye of one session, begun by :meth:`begin`; :meth:`frame` each period."""

    def __init__(self) -> None:
        self.step: Step | None = None
        self.outcome = ""           # what :attr:`step` DONE came from (the log line's words)
        self._deadline = 0
        self._fb_at_send = 0        # FEEDBACKs received when the last command went out

    @property
    def active(self) -> bool:
        """The goodbye is under way (frames still to send)."""
        return self.step is not None and self.step is not Step.DONE

    @property
    def done(self) -> bool:
        return self.step is Step.DONE

    def begin(self, now: int, status: int, streaming: bool, enabling: bool, feedbacks: int) -> None:
        """Start the goodbye: ``status`` the newest FEEDBACK's, ``streaming`` whether the servo
        follows our set-points, ``enabling`` whether an ENABLE is unanswered, ``feedbacks`` the
        count of FEEDBACKs received so far."""
        if self.step is not None:
            return
        self._deadline = now + int(CLOSE_TIMEOUT_S * 1e9)
        self._fb_at_send = feedbacks
        if streaming:
            self.step = Step.HOLD
        elif status & P.Status.ENABLED:
            self.step = Step.REST   # already held (a fault of ours sent HOLD)
        elif enabling:
            self.step = Step.RESET  # RESET in any state ends disabled
        else:
            self._finish("the servo was not enabled")

    def frame(self, now: int, status: int, feedbacks: int) -> P.Message | None:
        """This period's frame of the goodbye (None once done); ``feedbacks``: the count of
        FEEDBACKs received so far (a step is judged only on a FEEDBACK newer than its command)."""
        st = self.step
        if st is None or st is Step.DONE:
            return None
        if now > self._deadline:
            self._finish(f"the servo did not confirm within {CLOSE_TIMEOUT_S:g} s; its watchdog "
                         f"will fault COMM_TIMEOUT", warn=True)
            return None
        answered = feedbacks > self._fb_at_send
        if st is Step.HOLD:
            return self._send(P.Hold(), Step.REST, feedbacks)
        if st is Step.REST:
            if answered and status & P.Status.FAULTED:
                self._finish("the servo faulted (it runs no watchdog then)")
                return None
            if answered and status & P.Status.HOLDING and not status & P.Status.IN_MOTION:
                return self._send(P.Reset(), Step.OFF, feedbacks)
            return P.Heartbeat()
        if st is Step.RESET:
            return self._send(P.Reset(), Step.OFF, feedbacks)
        if answered and not status & (P.Status.ENABLED | P.Status.BRAKING):
            self._finish("the servo is disabled and at rest")
            return None
        return P.Heartbeat()

    def link_gone(self) -> None:
        """The link went down during the goodbye: nothing more can be sent."""
        if self.active:
            self._finish("the link went down")

    def _send(self, msg: P.Message, then: Step, feedbacks: int) -> P.Message:
        self.step = then
        self._fb_at_send = feedbacks
        return msg

    def _finish(self, why: str, warn: bool = False) -> None:
        self.step = Step.DONE
        self.outcome = why
        (log.warning if warn else log.info)("session closed: %s", why)
