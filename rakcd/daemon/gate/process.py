"""The gate: a lean process that owns the control socket's listener and serves ``stop``,
``hold`` and ``estop`` without the service's interpreter (stop within 100 ms).

Why a process: the service's threads share one interpreter lock; a client paging telemetry,
an upload being compiled or 200 connections arriving keep it busy, and a ``stop`` waited
behind them (median 30 ms, tail 650 ms measured on this VM). The gate imports no numpy, runs
one thread with a selector and, where permitted, ``SCHED_FIFO`` at a priority below the servo's
and the loop's (``gate_rt_priority``), off the loop's CPU.

What it does with each accepted connection (docs/ARCHITECTURE.md, "The gate"):

- it reads up to the first newline. A first line that is exactly ``{"cmd": "stop"|"hold"|
  "estop"}`` with an optional scalar ``id`` (:func:`classify`) goes to the real-time loop over
  the gate's own command channel (as a :class:`~rakcd.ipc.messages.Stop`,
  :class:`~rakcd.ipc.messages.Hold` or :class:`~rakcd.ipc.messages.Estop`), and the loop's
  :class:`~rakcd.ipc.messages.Reply` is written back as the service would write it. The
  connection stays with the gate for the next line;
- anything else, a line longer than :data:`PEEK_BYTES`, or no complete line within
  :data:`HANDOFF_S` hands the connection to the service (a :class:`~rakcd.ipc.messages.HandOver`:
  its descriptor over ``SCM_RIGHTS``, with the bytes read so far), which serves it exactly as
  before;
- with no loop to ask (it died, or it does not answer within :data:`LOOP_REPLY_S`) the request
  is handed to the service with its bytes, which answers it (with the loop's error).

It exits when the service's end of its channel closes (and, spawned from the service's main
thread, on PR_SET_PDEATHSIG). Started as ``python -m rakcd.daemon.gate.process --listen-fd L
--service-fd S [--rt-priority P] [--cpus 0,1]``; the loop's end arrives over the service channel
(:class:`~rakcd.ipc.messages.LoopChannel`). The messages are those of :mod:`rakcd.ipc.messages`,
pickled (both ends are this program, on private socket pairs).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import selectors
import signal
import socket
import sys
import time
from typing import Any

from rakcd.ipc.channel import loads
from rakcd.ipc.codes import PRIORITY_COMMANDS, RequestError
from rakcd.daemon.requests import parse_request, valid_id
from rakcd.ipc.messages import (PRIORITY_REQUESTS, GateStats, GateUp, HandOver, LoopChannel, Message,
                                Reply)
from rakcd.rtsys.parent import die_with_parent
from rakcd.rtsys.sched import set_affinity, set_fifo, set_nice

#: the commands served here (the service serves them too, on connections it holds)
PRIORITY = PRIORITY_COMMANDS
#: bytes read before deciding; a priority request is far shorter
PEEK_BYTES = 4096
#: a connection with no complete line for this long goes to the service
HANDOFF_S = 0.2
#: the loop answers within a period or two; beyond this the service takes the request
LOOP_REPLY_S = 2.0
#: seconds between the counters sent to the service (when they changed)
STATS_S = 1.0

def classify(line: bytes) -> tuple[str, Any] | None:
    """``(cmd, id)`` when ``line`` is a plain priority request, else None (the service's).

    Plain: a JSON object with key ``cmd`` in :data:`PRIORITY` and at most an ``id`` besides,
    the id null, a bool, an integer, a finite float or a string of at most 128 characters.
    """
    if len(line) > PEEK_BYTES:
        return None
    try:
        req = parse_request(line)          # strict: a duplicate key or NaN goes to the service
    except RequestError:
        return None
    if not set(req) <= {"id", "cmd"}:
        return None
    cmd, rid = req.get("cmd"), req.get("id")
    if cmd not in PRIORITY or not valid_id(rid):
        return None
    return cmd, rid


def response(rid: Any, reply: Reply) -> bytes:
    """The JSON line the service would write for the loop's ``reply``."""
    if reply.ok:
        obj = {"id": rid, "ok": True, "result": reply.result}
    else:
        obj = {"id": rid, "ok": False, "error": reply.error or {
            "code": "INTERNAL", "message": "the control loop did not answer"}}
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode()


class _Conn:
    """A connection the gate holds: bytes read so far, when to hand it off, a pending ask."""

    __slots__ = ("sock", "buf", "since", "ask", "out", "out_since")

    def __init__(self, sock: socket.socket, now: float) -> None:
        self.sock = sock
        self.buf = bytearray()
        self.since = now                 # start of the wait for a complete line
        self.ask: tuple[int, Any, bytes, float] | None = None  # (gate id, client id, line, t)
        self.out = b""                   # an answer the client's socket has not taken yet
        self.out_since = 0.0


class Gate:
    """The selector loop (see module docstring)."""

    def __init__(self, listener: socket.socket, service: socket.socket) -> None:
        self.listener, self.service = listener, service
        self.loop: socket.socket | None = None
        self.sel = selectors.DefaultSelector()
        self.conns: dict[int, _Conn] = {}
        self.asks: dict[int, _Conn] = {}
        self._ids = 0
        self.served = self.handed = 0
        listener.setblocking(False)
        self.sel.register(listener, selectors.EVENT_READ, "listen")
        self.sel.register(service, selectors.EVENT_READ, "service")

    # ------------------------------------------------------------------ the loop

    def run(self) -> None:
        said, said_at = (0, 0), time.monotonic()
        while True:
            now = time.monotonic()
            if now - said_at >= STATS_S and (self.served, self.handed) != said:
                said, said_at = (self.served, self.handed), now
                self._tell(GateStats(served=self.served, handed=self.handed))
            for key, mask in self.sel.select(self._timeout()):
                what = key.data
                if what == "listen":
                    self._accept()
                elif what == "service":
                    if not self._from_service():
                        return
                elif what == "loop":
                    self._from_loop()
                elif mask & selectors.EVENT_WRITE:
                    self._writable(what)
                else:
                    self._readable(what)
            self._expire(time.monotonic())

    def _tell(self, msg: Message) -> None:
        try:
            self.service.send(pickle.dumps(msg))
        except OSError:
            pass                          # the service is gone: we exit on its EOF

    def _timeout(self) -> float:
        if not self.conns:
            return STATS_S
        now = time.monotonic()
        nxt = min((c.ask[3] + LOOP_REPLY_S) if c.ask else (c.out_since + LOOP_REPLY_S)
                  if c.out else (c.since + HANDOFF_S) for c in self.conns.values())
        return max(0.0, min(STATS_S, nxt - now))

    def _accept(self) -> None:
        for _ in range(64):
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                time.sleep(0.01)          # EMFILE and friends: the service logs its own
                return
            sock.setblocking(False)
            c = _Conn(sock, time.monotonic())
            self.conns[sock.fileno()] = c
            self.sel.register(sock, selectors.EVENT_READ, c)

    def _readable(self, c: _Conn) -> None:
        try:
            chunk = c.sock.recv(PEEK_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:
            self._close(c)
            return
        c.buf += chunk
        if c.ask is None and not c.out:
            self._decide(c)

    def _decide(self, c: _Conn) -> None:
        """Serve the first complete line if it is a plain priority request, else hand off."""
        nl = c.buf.find(b"\n")
        if nl < 0:
            if len(c.buf) > PEEK_BYTES:
                self._hand_off(c)
            return
        line = bytes(c.buf[:nl]).strip()
        got = classify(line)               # a blank line too goes to the service, which answers it
        if got is None or self.loop is None:
            self._hand_off(c)
            return
        self._ids += 1
        try:
            self.loop.send(pickle.dumps(PRIORITY_REQUESTS[got[0]](id=self._ids)))
        except OSError:
            self._loop_gone()
            self._hand_off(c)
            return
        c.ask = (self._ids, got[1], bytes(c.buf[:nl + 1]), time.monotonic())
        del c.buf[:nl + 1]
        self.asks[self._ids] = c

    def _from_loop(self) -> None:
        assert self.loop is not None
        try:
            data = self.loop.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._loop_gone()
            return
        reply = loads(data)               # the loop: this program, a private socket pair
        if not isinstance(reply, Reply):
            return
        c = self.asks.pop(reply.id, None)
        if c is None or c.ask is None:
            return
        rid = c.ask[1]
        c.ask = None
        c.out, c.out_since = response(rid, reply), time.monotonic()
        self._writable(c)

    def _writable(self, c: _Conn) -> None:
        """Write what the client's socket takes of its answer, never waiting: the rest when it
        is writable again (a client that takes none of it for LOOP_REPLY_S is closed)."""
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self._close(c)
            return
        c.out = c.out[n:]
        if c.out:
            self.sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)
            return
        self.sel.modify(c.sock, selectors.EVENT_READ, c)
        self.served += 1
        c.since = time.monotonic()
        self._decide(c)

    def _from_service(self) -> bool:
        """Messages from the service: the loop's end of a new gate channel
        (:class:`LoopChannel`). EOF: exit."""
        try:
            data, fds, _, _ = socket.recv_fds(self.service, 1 << 16, 4)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        if not data:
            return False
        msg = loads(data)
        if isinstance(msg, LoopChannel) and fds:
            self._loop_gone()
            self.loop = socket.socket(fileno=fds[0])
            self.loop.setblocking(False)
            self.sel.register(self.loop, selectors.EVENT_READ, "loop")
        else:
            for fd in fds:
                os.close(fd)
        return True

    def _loop_gone(self) -> None:
        """The loop's channel closed: pending asks go to the service with their bytes."""
        if self.loop is not None:
            try:
                self.sel.unregister(self.loop)
            except (KeyError, ValueError):
                pass
            self.loop.close()
            self.loop = None
        for c in list(self.asks.values()):
            self._give_back(c)
        self.asks.clear()

    def _give_back(self, c: _Conn) -> None:
        if c.ask is not None:
            self.asks.pop(c.ask[0], None)
            c.buf[:0] = c.ask[2]
            c.ask = None
        self._hand_off(c)

    def _expire(self, now: float) -> None:
        for c in list(self.conns.values()):
            if c.out:
                if now - c.out_since > LOOP_REPLY_S:
                    self._close(c)        # it does not read its answers
            elif c.ask is not None:
                if now - c.ask[3] > LOOP_REPLY_S:
                    self._give_back(c)
            elif now - c.since > HANDOFF_S:
                self._hand_off(c)

    def _hand_off(self, c: _Conn) -> None:
        """The connection and its bytes to the service (it serves it as if it accepted it)."""
        self._forget(c)
        try:
            socket.send_fds(self.service, [pickle.dumps(HandOver(buf=bytes(c.buf)))],
                            [c.sock.fileno()])
            self.handed += 1
        except OSError:
            pass                          # the service is gone: we exit on its EOF
        c.sock.close()

    def _close(self, c: _Conn) -> None:
        self._forget(c)
        c.sock.close()

    def _forget(self, c: _Conn) -> None:
        self.conns.pop(c.sock.fileno(), None)
        if c.ask is not None:
            self.asks.pop(c.ask[0], None)
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass


def _realtime(prio: int, cpus: list[int], nice: int | None) -> str:
    """FIFO at ``prio`` (0: none) on ``cpus``; returns what took effect, for the log."""
    said = []
    if nice is not None:
        try:
            set_nice(nice)
        except OSError:
            pass
    if cpus:
        try:
            set_affinity(cpus)
            said.append(f"CPUs {','.join(map(str, cpus))}")
        except OSError:
            pass
    if prio > 0:
        try:
            set_fifo(prio)
            said.append(f"SCHED_FIFO {prio}")
        except OSError as exc:
            said.append(f"no SCHED_FIFO ({exc.strerror})")
    return ", ".join(said) or "normal scheduling"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rakcd-gate")
    ap.add_argument("--listen-fd", type=int, required=True)
    ap.add_argument("--service-fd", type=int, required=True)
    ap.add_argument("--rt-priority", type=int, default=0)
    ap.add_argument("--cpus", default="")
    ap.add_argument("--nice", type=int, default=None)
    ns = ap.parse_args(argv)
    if not die_with_parent():
        sys.exit(0)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl-C reaches the service, not here
    listener = socket.socket(fileno=ns.listen_fd)
    service = socket.socket(fileno=ns.service_fd)
    cpus = [int(x) for x in ns.cpus.split(",") if x.strip()]
    how = _realtime(ns.rt_priority, cpus, ns.nice)
    service.send(pickle.dumps(GateUp(pid=os.getpid(), rt=how)))
    try:
        Gate(listener, service).run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
