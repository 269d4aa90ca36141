"""The service's side of the gate (:mod:`rakcd.daemon.gate.process`).

:class:`GateLink` starts the gate process with the control socket's listening descriptor,
gives it the gate end of each real-time loop's priority channel (a new pair per loop: the
loop is restarted by ``reset`` after it died), and receives the connections the gate hands
over, each with the bytes it had read, for :meth:`ControlServer.adopt` (the messages:
:class:`~rakcd.ipc.messages.GateUp`, :class:`~rakcd.ipc.messages.GateStats`,
:class:`~rakcd.ipc.messages.HandOver` from the gate, :class:`~rakcd.ipc.messages.LoopChannel`
to it). A gate that dies is
started again by :meth:`watch` (main thread, every half second); the listener stays open in
the service meanwhile. A gate that dies is noticed at once (its channel closes): the service
then accepts and serves every connection itself (the server's standby acceptor, stop / hold /
estop included) until the new gate is up, so no request waits for the restart.
"""

from __future__ import annotations

import logging
import os
import pickle
import select
import socket
import subprocess
import sys
import threading
from typing import Any, Callable

from rakcd.ipc.channel import loads, pair
from rakcd.ipc.messages import GateStats, GateUp, HandOver, LoopChannel

log = logging.getLogger("rakcd.gate")

#: seconds the gate may take to start
GATE_START_TIMEOUT_S = 10.0


class GateLink:
    """Starts and feeds the gate; hands its connections to ``adopt(conn, buf)``."""

    def __init__(self, rt_priority: int = 10, nice: int | None = None) -> None:
        self.rt_priority = rt_priority
        self.nice = nice
        self.proc: subprocess.Popen | None = None
        self._chan: socket.socket | None = None      # service <-> gate
        self._loop_end: socket.socket | None = None  # gate's end of the loop's priority pair
        self._listener: socket.socket | None = None
        self._adopt: Callable[[socket.socket, bytes], None] | None = None
        self._standby: Callable[[bool], None] | None = None
        self._restarting = threading.Lock()
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self.cpus: list[int] = []
        #: the gate's :class:`GateUp` message: its pid and scheduling
        self.up: GateUp | None = None
        self.served = self.handed = 0       # this gate's, reported once a second
        self.restarts = 0

    # ------------------------------------------------------------------ the loop's pair

    def new_loop_pair(self) -> socket.socket:
        """A new priority pair: the gate's end goes to the gate, the loop's end is returned
        (inheritable, for the loop's ``--gate-fd``)."""
        ours, theirs = pair()            # ours: not inheritable; theirs: to the loop
        with self._lock:
            if self._loop_end is not None:
                self._loop_end.close()
            self._loop_end = ours
        self._send_loop_end()
        return theirs

    def _send_loop_end(self) -> None:
        with self._lock:
            chan, end = self._chan, self._loop_end
            if chan is None or end is None:
                return
            try:
                socket.send_fds(chan, [pickle.dumps(LoopChannel())], [end.fileno()])
            except OSError as exc:
                log.warning("cannot give the gate the loop's channel: %s", exc)

    # ------------------------------------------------------------------ the process

    def start(self, listener: socket.socket, adopt: Callable[[socket.socket, bytes], None],
              avoid_cpu: int | None = None, standby: Callable[[bool], None] | None = None) -> None:
        """Start the gate on ``listener``; raises OSError/RuntimeError when it cannot.
        ``standby(True)``: accept in the service while the gate is down; ``standby(False)``:
        the gate is back."""
        self._listener, self._adopt, self._standby = listener, adopt, standby
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except OSError:
            cpus = []
        if avoid_cpu is not None and len(cpus) > 1:
            cpus = [c for c in cpus if c != avoid_cpu]
        self.cpus = cpus
        self._spawn()
        self._thread = threading.Thread(target=self._receive, name="rakcd-gate-link",
                                        daemon=True)
        self._thread.start()

    def _spawn(self) -> None:
        assert self._listener is not None
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        ours.set_inheritable(False)
        lfd = self._listener.fileno()
        cmd = [sys.executable, "-m", "rakcd.daemon.gate.process", "--listen-fd", str(lfd),
               "--service-fd", str(theirs.fileno()), "--rt-priority", str(self.rt_priority),
               "--cpus", ",".join(map(str, self.cpus))]
        if self.nice is not None:
            cmd += ["--nice", str(self.nice)]
        try:
            proc = subprocess.Popen(cmd, pass_fds=(lfd, theirs.fileno()),
                                    stdin=subprocess.DEVNULL)
        finally:
            theirs.close()
        r, _, _ = select.select([ours], [], [], GATE_START_TIMEOUT_S)
        data = ours.recv(1 << 16) if r else b""
        up = loads(data) if data else None  # the gate: this program, a private socket pair
        if not isinstance(up, GateUp):
            proc.kill()
            proc.wait(5)
            ours.close()
            raise RuntimeError(f"the gate did not start within {GATE_START_TIMEOUT_S:g} s")
        self.up = up
        with self._lock:
            self._chan, self.proc = ours, proc
        self._send_loop_end()
        log.info("gate running as pid %d (%s): stop, hold and estop are served apart from "
                 "the service", proc.pid, up.rt)

    def watch(self) -> None:
        """Main thread, every half second: start a gate that died again, if its channel's
        close did not already (:meth:`_restart`)."""
        p = self.proc
        if p is None or self._closing.is_set() or p.poll() is None:
            return
        self._restart()

    def _restart(self) -> None:
        """The gate is gone: the service accepts meanwhile, a new gate is started."""
        if self._closing.is_set() or not self._restarting.acquire(blocking=False):
            return
        try:
            p = self.proc
            if p is None:
                return
            if self._standby is not None:
                self._standby(True)
            try:
                p.kill()          # its channel closed: it is dead or dying, never half alive
            except OSError:
                pass
            code = p.wait(5.0)
            log.error("the gate (pid %d) exited with %s; the service serves every connection "
                      "until a new gate is up", p.pid, code)
            with self._lock:
                if self._chan is not None:
                    self._chan.close()
                self._chan, self.proc = None, None
            self.restarts += 1
            self.served = self.handed = 0
            try:
                self._spawn()
            except (OSError, RuntimeError) as exc:
                log.error("cannot start the gate again: %s; the service goes on accepting", exc)
                return
            if self._standby is not None:
                self._standby(False)
        finally:
            self._restarting.release()

    def status(self) -> dict[str, Any]:
        """For ``status``: the gate's pid, scheduling and counters (docs/SOCKET.md)."""
        p = self.proc
        return {"pid": p.pid if p is not None and p.poll() is None else None,
                "scheduling": self.up.rt if self.up is not None else None, "served": self.served,
                "handed_over": self.handed, "restarts": self.restarts}

    def _receive(self) -> None:
        """Connections handed over by the gate -> ``adopt``."""
        while not self._closing.is_set():
            chan = self._chan
            if chan is None:
                self._closing.wait(0.1)
                continue
            try:
                r, _, _ = select.select([chan], [], [], 0.5)
                if not r:
                    continue
                data, fds, _, _ = socket.recv_fds(chan, 1 << 16, 4)
            except (OSError, ValueError):
                self._closing.wait(0.1)   # closed under us: watch() starts a new one
                continue
            if not data:
                for fd in fds:
                    os.close(fd)
                if chan is self._chan:   # the gate's end closed: it died
                    self._restart()
                else:
                    self._closing.wait(0.1)
                continue
            msg = loads(data)             # the gate: this program, a private socket pair
            if isinstance(msg, GateStats):
                self.served, self.handed = msg.served, msg.handed
            if isinstance(msg, HandOver) and fds:
                conn = socket.socket(fileno=fds[0])
                for fd in fds[1:]:
                    os.close(fd)
                assert self._adopt is not None
                self._adopt(conn, msg.buf)
            else:
                for fd in fds:
                    os.close(fd)

    def close(self) -> None:
        self._closing.set()
        p = self.proc
        if p is not None and p.poll() is None:
            p.terminate()
            try:
                p.wait(3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(2.0)
        if self._thread is not None:
            self._thread.join(2.0)
        with self._lock:
            for s in (self._chan, self._loop_end):
                if s is not None:
                    s.close()
            self._chan = self._loop_end = None
