"""The real-time loop's side of the gate (:mod:`rakcd.daemon.gate`): a second command channel.

The gate sends only ``stop``, ``hold`` and ``estop``; the loop serves them in the same cycle
as it polls its service channel, with the same supervisor calls, and answers on the gate's
channel at once (never queued behind the service's events). Anything else is refused.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from .channel import Channel, ChannelClosed
from .states import ErrorCode, RequestError

log = logging.getLogger("rakcd.loop")

#: what the gate may ask for
GATE_OPS = ("stop", "hold", "estop")


class GateCommands:
    """Mixin of :class:`rakcd.daemon.loop.Loop`; needs its ``_command(op, msg, fds, now)``."""

    gate_chan: Channel | None = None

    def _gate_commands(self, now: int) -> None:
        ch = self.gate_chan
        if ch is None:
            return
        try:
            ch.flush()
            got = ch.poll(4)
        except ChannelClosed:
            self.gate_chan = None
            return
        for msg, fds in got:
            for fd in fds:
                os.close(fd)
            op = msg.get("op")
            reply: dict[str, Any]
            try:
                if op not in GATE_OPS:
                    raise RequestError(ErrorCode.UNKNOWN_COMMAND,
                                       f"the gate may not ask for {op!r}")
                result = self._command(op, msg, [], now)  # type: ignore[attr-defined]
                reply = {"op": "reply", "id": msg.get("id"), "ok": True, "result": result}
            except RequestError as exc:
                reply = {"op": "reply", "id": msg.get("id"), "ok": False,
                         "error": exc.as_dict()}
            except Exception as exc:  # never let a command kill the loop
                log.exception("gate command %s failed in the loop", op)
                reply = {"op": "reply", "id": msg.get("id"), "ok": False,
                         "error": {"code": ErrorCode.INTERNAL.name,
                                   "message": f"internal error: {exc}"}}
            try:
                ch.send(reply)
            except ChannelClosed:
                self.gate_chan = None
                return
