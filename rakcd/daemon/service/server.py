"""The control socket: a Unix stream socket speaking JSON lines (docs/SOCKET.md).

An acceptor thread hands each connection to its own thread (at most ``max_clients``). A
client thread reads request lines (capped at ``max_request_bytes``), dispatches each through
the service's one table of commands (:attr:`.service.Service.commands`: name -> handler
method) and writes one response line each; ``subscribe`` turns the connection into an event
stream, which then counts against ``max_subscribers`` instead of ``max_clients``. Sends have a
timeout: a client that stops reading is dropped, and nothing else ever waits for it. Nothing
here runs on the loop thread.

Slots cannot lock the operator out: a connection over ``max_clients`` goes to
:class:`.overflow.Overflow`, which still serves ``stop``, ``hold`` and ``estop`` on it. The
idle timeout (``client_idle_timeout_s``) bounds the time to a *complete* request, counted from
the previous response: a client sending a byte a second is closed like a silent one.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import select
import socket
import stat
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from rakcd.daemon.service.gatelink import GateLink
from rakcd.daemon.service.overflow import Overflow
from rakcd.errors import RakcdError
from rakcd.ipc.codes import ErrorCode, RequestError
from rakcd.daemon.requests import MAX_ID_CHARS, check_request, parse_request, valid_id

log = logging.getLogger("rakcd.server")


#: a client that sends no request for this long is disconnected (subscriptions excepted)
IDLE_TIMEOUT_S = 120.0

class ServerError(RakcdError):
    """The control socket cannot be served (names the path and the reason)."""


#: rows of a response's ``result.rows`` encoded per json.dumps call: one call holds the GIL
#: throughout (a 20000-row telemetry page: ~450 ms on this VM), which would hold up every
#: other thread of the service, a ``stop`` among them; slices of this many take a few ms each
ROWS_PER_ENCODE = 200


def _dumps(obj: Any) -> bytes:
    res = obj.get("result") if isinstance(obj, dict) else None
    rows = res.get("rows") if isinstance(res, dict) else None
    if not isinstance(res, dict) or not isinstance(rows, list) or len(rows) <= ROWS_PER_ENCODE:
        return (_enc(obj) + "\n").encode()
    shell = dict(obj, result={**{k: v for k, v in res.items() if k != "rows"}, "rows": []})
    head, marker, tail = _enc(shell).rpartition('"rows":[]')   # the last key: rows
    parts = [_enc(rows[i:i + ROWS_PER_ENCODE])[1:-1]            # the GIL can pass between
             for i in range(0, len(rows), ROWS_PER_ENCODE)]
    return "".join((head, '"rows":[', ",".join(parts), "]", tail, "\n")).encode()


def _enc(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_default)


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


#: a socket command's handler: the request's arguments -> the result (raises RequestError)
Command = Callable[[dict[str, Any]], dict[str, Any]]


class StatusSource(Protocol):
    """What a ``subscribe`` stream sends (:class:`.handlers.status.StatusCommands`)."""

    def status(self, with_loop: bool = True) -> dict[str, Any]: ...

    def loop_stats(self, max_age_s: float = 0.1) -> dict[str, Any]: ...


class ControlServer:
    """Serves the daemon's commands on a Unix socket: ``commands`` (name -> handler), and
    ``subscribe`` streams of ``status`` events every so many cycles of ``period_s``."""

    def __init__(self, commands: Mapping[str, Command], status: StatusSource, period_s: float,
                 path: str, mode: int = 0o660, max_request: int = 1 << 22,
                 max_clients: int = 16, send_timeout: float = 2.0,
                 idle_timeout: float = IDLE_TIMEOUT_S, max_subscribers: int = 8) -> None:
        self.commands = commands
        self._status = status
        self.period_s = period_s
        self.idle_timeout = idle_timeout
        self.path = path
        self.mode = mode
        self.max_request = max_request
        self.max_clients = max_clients
        self.send_timeout = send_timeout
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._clients: set[socket.socket] = set()
        self._streams: set[socket.socket] = set()
        self._lock = threading.Lock()
        self.heartbeat_ns = time.monotonic_ns()
        self.requests = 0
        self.max_subscribers = max_subscribers
        self._subscribers = 0
        self._overflow: Overflow | None = None
        self.gate: GateLink | None = None   # when the gate accepts
        self._standby = threading.Event()   # the gate is down: accept here until it is back
        self._standby_thread: threading.Thread | None = None
        self.standby_accepted = 0

    # ------------------------------------------------------------------ socket

    def bind(self) -> None:
        """Create and listen on the socket (mode ``self.mode``); refuse a live one."""
        p = Path(self.path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ServerError(f"cannot create the socket directory {p.parent}: "
                              f"{exc.strerror}") from None
        if p.exists() or p.is_symlink():
            if not stat.S_ISSOCK(os.lstat(p).st_mode):
                raise ServerError(f"{p} exists and is not a socket; remove it or choose "
                                  f"another --socket")
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            probe.settimeout(0.5)
            try:
                probe.connect(str(p))
            except OSError:
                p.unlink()  # stale socket of a dead daemon
            else:
                raise ServerError(f"another rakcd is already serving {p}")
            finally:
                probe.close()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o777 & ~self.mode)
        try:
            s.bind(str(p))
        except OSError as exc:
            s.close()
            raise ServerError(f"cannot bind the control socket {p}: {exc.strerror}") from None
        finally:
            os.umask(old)
        os.chmod(p, self.mode)
        s.listen(512)  # a burst of connections must not see EAGAIN (stop among them)
        s.settimeout(0.5)
        self._sock = s

    def start(self, gate: GateLink | None = None, avoid_cpu: int | None = None) -> None:
        """Serve: through ``gate`` (a :class:`.gatelink.GateLink`, which accepts and hands
        connections to :meth:`adopt`) when given and it starts, else by accepting here."""
        self._overflow = Overflow(self._handle_line, self._send, self._too_many)
        if gate is not None:
            assert self._sock is not None
            try:
                self._sock.setblocking(False)   # the gate's accept must not block
                gate.start(self._sock, self.adopt, avoid_cpu, standby=self.standby)
                self.gate = gate
                return
            except (OSError, RuntimeError) as exc:
                log.error("cannot start the gate (%s); the service accepts connections itself, "
                          "stop waits on the service's other work", exc)
                self._sock.settimeout(0.5)
        self._thread = threading.Thread(target=self._accept_loop, name="rakcd-server",
                                        daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        if self.gate is not None:
            return self.gate.proc is not None and self.gate.proc.poll() is None
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        self._closing.set()
        if self.gate is not None:
            self.gate.close()
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        with self._lock:
            for c in list(self._clients) + list(self._streams):
                try:
                    c.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        if self._thread is not None:
            self._thread.join(2.0)
        if self._overflow is not None:
            self._overflow.close()
        try:
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                os.unlink(self.path)
        except OSError:
            pass

    def standby(self, on: bool) -> None:
        """The gate is gone (``on``) or back: meanwhile this process accepts and serves every
        connection, stop / hold / estop included (they reach the loop over the service's
        channel), so no request waits for the gate's restart."""
        if not on:
            self._standby.clear()
            return
        if self._standby.is_set() or self._closing.is_set():
            return
        self._standby.set()
        t = self._standby_thread
        if t is None or not t.is_alive():
            self._standby_thread = threading.Thread(target=self._standby_loop,
                                                    name="rakcd-standby", daemon=True)
            self._standby_thread.start()

    def _standby_loop(self) -> None:
        """Accept while the gate is down (the listener is non-blocking: the new gate may win a
        connection, which is as good)."""
        sock = self._sock
        assert sock is not None
        while self._standby.is_set() and not self._closing.is_set():
            try:
                r, _, _ = select.select([sock], [], [], 0.02)
                if not r:
                    continue
                conn, _ = sock.accept()
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                if self._closing.is_set():
                    break
                log.error("cannot accept a client: %s", exc.strerror)
                time.sleep(0.05)
                continue
            self.standby_accepted += 1
            self.adopt(conn)

    def _accept_loop(self) -> None:
        assert self._sock is not None
        while not self._closing.is_set():
            self.heartbeat_ns = time.monotonic_ns()
            try:
                conn, _ = self._sock.accept()
            except socket.timeout:
                continue
            except OSError as exc:
                if self._closing.is_set():
                    break
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    log.error("cannot accept a client: %s", exc.strerror)
                    time.sleep(0.1)
                    continue
                raise
            self.adopt(conn)

    def adopt(self, conn: socket.socket, buf: bytes = b"") -> None:
        """Serve an accepted connection (from the accept loop, or handed over by the gate
        with the ``buf`` it had read): a client thread, or the overflow over the limit."""
        if self._closing.is_set():
            conn.close()
            return
        conn.setblocking(True)
        with self._lock:
            full = len(self._clients) >= self.max_clients
            if not full:
                self._clients.add(conn)
        if full:
            if self._overflow is not None:
                self._overflow.add(conn, buf)    # stop / hold / estop still get through
            else:
                conn.close()
            return
        threading.Thread(target=self._client, args=(conn, buf), name="rakcd-client",
                         daemon=True).start()

    def _too_many(self) -> dict[str, Any]:
        return {"id": None, "ok": False, "error": {
            "code": ErrorCode.TOO_LARGE.name,
            "message": f"too many clients (max_clients = {self.max_clients}); over the limit "
                       f"only stop, hold and estop are served; connection closed"}}

    # ------------------------------------------------------------------ one client

    def _client(self, conn: socket.socket, initial: bytes = b"") -> None:
        buf = bytearray(initial)
        scan = 0                       # bytes of buf already searched for a newline
        subscribed = False
        deadline = time.monotonic() + self.idle_timeout   # for the next complete request
        try:
            while not self._closing.is_set():
                nl = buf.find(b"\n", scan)
                if nl < 0:
                    scan = len(buf)
                    if len(buf) > self.max_request:
                        self._send(conn, {"id": None, "ok": False, "error": {
                            "code": ErrorCode.TOO_LARGE.name,
                            "message": f"request longer than {self.max_request} bytes "
                                       f"(max_request_bytes); connection closed"}})
                        self._drain(conn)
                        return
                    try:
                        left = deadline - time.monotonic()
                        if left <= 0:
                            raise socket.timeout
                        conn.settimeout(left)
                        chunk = conn.recv(65536)
                    except socket.timeout:
                        self._send(conn, {"id": None, "ok": False, "error": {
                            "code": ErrorCode.BAD_REQUEST.name,
                            "message": f"no complete request within {self.idle_timeout:g} s "
                                       "(client_idle_timeout_s); connection closed"}})
                        return
                    except OSError:
                        return
                    if not chunk:
                        return
                    buf += chunk
                    continue
                line = bytes(buf[:nl])
                del buf[:nl + 1]
                scan = 0
                if len(line) > self.max_request:
                    self._send(conn, {"id": None, "ok": False, "error": {
                        "code": ErrorCode.TOO_LARGE.name,
                        "message": f"request longer than {self.max_request} bytes "
                                   f"(max_request_bytes)"}})
                    continue
                resp, stream_every = self._handle_line(line)   # an empty line too: refused
                if stream_every:
                    subscribed = self._become_subscriber(conn)
                    if not subscribed:
                        resp = {"id": resp.get("id"), "ok": False, "error": {
                            "code": ErrorCode.TOO_LARGE.name,
                            "message": f"too many subscribers (max_subscribers = "
                                       f"{self.max_subscribers})"}}
                if not self._send(conn, resp):
                    return
                if subscribed:
                    self._stream(conn, stream_every, resp.get("id"))
                    return
                deadline = time.monotonic() + self.idle_timeout
        finally:
            with self._lock:
                self._clients.discard(conn)
                if subscribed:
                    self._subscribers -= 1
                    self._streams.discard(conn)
            try:
                conn.close()
            except OSError:
                pass

    def _become_subscriber(self, conn: socket.socket) -> bool:
        """Move a connection from the client slots to the subscriber slots (False: full)."""
        with self._lock:
            if self._subscribers >= self.max_subscribers:
                return False
            self._subscribers += 1
            self._clients.discard(conn)   # its client slot is free for others
            self._streams.add(conn)
            return True

    @staticmethod
    def _drain(conn: socket.socket, limit: int = 64 << 20, quiet_s: float = 0.5) -> None:
        """Discard what the client is still sending of a refused request (up to its newline,
        ``limit`` bytes, or ``quiet_s`` of silence), so it can finish writing and read the refusal."""
        got = 0
        try:
            conn.settimeout(quiet_s)
            while got < limit:
                chunk = conn.recv(1 << 16)
                if not chunk or b"\n" in chunk:
                    return
                got += len(chunk)
        except OSError:
            return

    def _send(self, conn: socket.socket, obj: dict[str, Any]) -> bool:
        try:
            data = _dumps(obj)
        except (TypeError, ValueError) as exc:
            log.error("cannot encode a response: %s", exc)
            data = _dumps({"id": obj.get("id"), "ok": False, "error": {
                "code": ErrorCode.INTERNAL.name, "message": f"cannot encode the response: {exc}"}})
        conn.settimeout(self.send_timeout)
        try:
            conn.sendall(data)
            return True
        except (socket.timeout, OSError):
            log.warning("dropping a control client that does not read its responses")
            return False
        finally:
            try:
                conn.settimeout(None)
            except OSError:
                pass

    def _handle_line(self, line: bytes) -> tuple[dict[str, Any], int]:
        self.requests += 1
        rid: Any = None
        try:
            req = parse_request(line)
            if not valid_id(req.get("id")):
                raise RequestError(ErrorCode.BAD_REQUEST, "'id' must be null, a bool, a finite "
                                   f"number or a string of at most {MAX_ID_CHARS} characters")
            rid = req.get("id")
            cmd = req.get("cmd")
            if not isinstance(cmd, str):
                raise RequestError(ErrorCode.BAD_REQUEST, "request has no 'cmd' string")
            check_request(cmd, req)
            if cmd == "subscribe":
                every = req.get("every", 25)
                if isinstance(every, bool) or not isinstance(every, int) or not \
                        1 <= every <= 100000:
                    raise RequestError(ErrorCode.BAD_REQUEST, "subscribe 'every' must be an "
                                       "integer number of cycles between 1 and 100000")
                return {"id": rid, "ok": True, "result": {"every": every,
                                                          "period_s": self.period_s}}, every
            fn = self.commands.get(cmd)
            if fn is None:
                raise RequestError(ErrorCode.UNKNOWN_COMMAND, f"unknown command {cmd!r}; known: "
                                   f"{', '.join(sorted([*self.commands, 'subscribe']))}")
            args = {k: v for k, v in req.items() if k not in ("id", "cmd")}
            return {"id": rid, "ok": True, "result": fn(args)}, 0
        except RequestError as exc:
            return {"id": rid, "ok": False, "error": exc.as_dict()}, 0
        except Exception as exc:  # a bug: tell the client, log it, keep serving
            log.exception("request failed")
            return {"id": rid, "ok": False, "error": {"code": ErrorCode.INTERNAL.name,
                                                      "message": f"internal error: {exc}"}}, 0

    def _stream(self, conn: socket.socket, every: int, rid: Any) -> None:
        """Send a telemetry event every ``every`` cycles until the client goes away."""
        status = self._status
        interval = every * self.period_s
        conn.setblocking(False)
        next_t = time.monotonic()
        last_stats = 0.0
        loop: dict[str, Any] = {}
        while not self._closing.is_set():
            # A closed client shows up as readable with EOF.
            try:
                b = conn.recv(4096)
                if b == b"":
                    return
            except BlockingIOError:
                pass
            except OSError:
                return
            now = time.monotonic()
            if now - last_stats > 0.5:
                loop = status.loop_stats()
                last_stats = now
            ev = status.status(with_loop=False)
            ev["loop"] = loop
            ev["event"] = "telemetry"
            ev["id"] = rid
            if not self._send(conn, ev):
                return
            conn.setblocking(False)
            next_t += interval
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0
            time.sleep(delay)
