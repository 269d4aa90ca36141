"""A small client for the rakcd control socket (docs/INTERFACES.md section 4).

Unix stream socket, JSON lines: one request object per line, one response per line. The client
turns every failure into one of three exceptions with a sentence a user can act on:
`DaemonUnreachable` (exit 3), `RequestRefused` (exit 4, carries the daemon's code and reason)
and `ProtocolError` (the daemon said something the CLI does not understand, exit 1).
"""
from __future__ import annotations

import errno
import glob
import json
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

#: The socket the daemon listens on when started by hand without --socket (contract default).
DEFAULT_SOCKET = "/run/rakcd/rakcd.sock"
#: Where rakcd@NAME.service puts its socket (RuntimeDirectory=rakcd/%i).
INSTANCE_SOCKET = "/run/rakcd/{name}/rakcd.sock"
#: Environment variables that choose the daemon (the first set wins).
ENV_SOCKET = "RAKCD_SOCKET"
ENV_INSTANCE = "RAKCD_INSTANCE"

#: Longest response line accepted (bytes); telemetry pages are well below this.
MAX_LINE = 64 * 1024 * 1024


class ClientError(Exception):
    """Base of every error the client raises; str() is a complete sentence for the user."""


class DaemonUnreachable(ClientError):
    """No daemon answers at the socket (missing, refused, permission, timeout, hung up)."""


class ProtocolError(ClientError):
    """The daemon's answer is not a JSON-lines response the CLI understands."""


@dataclass
class RequestRefused(ClientError):
    """The daemon answered ok=false: `code` is its error code, `message` its reason.

    `details` holds any further fields of the error object (e.g. `line`, `field`, `t_fail`).
    """

    cmd: str
    code: str
    message: str
    details: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        return f"{self.cmd} refused ({self.code}): {self.message}"


def resolve_socket(socket_arg: str | None = None, instance: str | None = None,
                   environ: dict[str, str] | None = None,
                   run_dir: str = "/run/rakcd") -> str:
    """Pick the socket path: --socket, -i NAME, $RAKCD_SOCKET, $RAKCD_INSTANCE, then default.

    Command-line options beat environment variables; a path beats an instance name.

    The default is `/run/rakcd/rakcd.sock` if it exists; otherwise, when exactly one service
    instance socket `/run/rakcd/NAME/rakcd.sock` exists, that one (one arm is the usual case);
    otherwise `/run/rakcd/rakcd.sock` (the error then names it).
    """
    env = os.environ if environ is None else environ
    if socket_arg:
        return socket_arg
    if instance:
        return os.path.join(run_dir, instance, "rakcd.sock")
    if env.get(ENV_SOCKET):
        return env[ENV_SOCKET]
    if env.get(ENV_INSTANCE):
        return os.path.join(run_dir, env[ENV_INSTANCE], "rakcd.sock")
    default = os.path.join(run_dir, "rakcd.sock")
    if os.path.exists(default):
        return default
    found = sorted(glob.glob(os.path.join(glob.escape(run_dir), "*", "rakcd.sock")))
    if len(found) == 1:
        return found[0]
    return default


def running_instances(run_dir: str = "/run/rakcd") -> list[str]:
    """Names of service instances whose socket exists under `run_dir`."""
    return sorted(os.path.basename(os.path.dirname(p))
                  for p in glob.glob(os.path.join(glob.escape(run_dir), "*", "rakcd.sock")))


def _unreachable_hint(path: str) -> str:
    names = running_instances()
    if names and os.path.dirname(os.path.dirname(path)) != "/run/rakcd":
        return (f"start it with systemctl start rakcd@NAME or pass --socket "
                f"(running instances: {', '.join(names)}; choose one with -i NAME)")
    if names:
        return f"running instances: {', '.join(names)}; choose one with -i NAME or pass --socket"
    return "start it with systemctl start rakcd@NAME or pass --socket"


class Client:
    """One connection to rakcd. Use as a context manager; `request()` per command.

    `timeout` (s) bounds connecting and each wait for a response line.
    """

    def __init__(self, path: str, timeout: float = 10.0) -> None:
        self.path = path
        self.timeout = timeout
        self._sock: socket.socket | None = None
        self._file: Any = None
        self._next_id = 1

    # -- connection -------------------------------------------------------------------------
    def connect(self) -> "Client":
        """Connect to the socket; raise DaemonUnreachable with a what-to-do sentence."""
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(self.timeout)
        try:
            s.connect(self.path)
        except FileNotFoundError:
            s.close()
            raise DaemonUnreachable(
                f"rakcd is not running at {self.path}: {_unreachable_hint(self.path)}") from None
        except ConnectionRefusedError:
            s.close()
            raise DaemonUnreachable(
                f"rakcd is not running at {self.path} (the socket file is left over, nobody "
                f"listens): {_unreachable_hint(self.path)}") from None
        except PermissionError:
            s.close()
            raise DaemonUnreachable(
                f"permission denied on {self.path}: join the daemon's group "
                f"(sudo usermod -aG rakcd $USER, then log in again) or run rakc as that user"
            ) from None
        except socket.timeout:
            s.close()
            raise DaemonUnreachable(
                f"rakcd at {self.path} did not accept the connection within {self.timeout:g} s: "
                f"it may be hung; check journalctl -u 'rakcd@*'") from None
        except OSError as exc:
            s.close()
            if exc.errno in (errno.ENOTSOCK, errno.ECONNREFUSED, errno.ENOTDIR):
                raise DaemonUnreachable(
                    f"{self.path} is not a rakcd socket ({exc.strerror}): pass the right "
                    f"--socket") from None
            raise DaemonUnreachable(f"cannot connect to rakcd at {self.path}: {exc.strerror}") from None
        self._sock = s
        self._file = s.makefile("rb")
        return self

    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None

    def __enter__(self) -> "Client":
        return self.connect() if self._sock is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- requests ---------------------------------------------------------------------------
    def _send(self, cmd: str, args: dict[str, Any]) -> int:
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        rid = self._next_id
        self._next_id += 1
        line = json.dumps({"id": rid, "cmd": cmd, **args}, separators=(",", ":")) + "\n"
        try:
            self._sock.sendall(line.encode())
        except socket.timeout:
            raise DaemonUnreachable(
                f"rakcd at {self.path} stopped reading requests ({self.timeout:g} s): it may be "
                f"hung; check journalctl -u 'rakcd@*'") from None
        except OSError as exc:
            raise DaemonUnreachable(
                f"rakcd at {self.path} closed the connection ({exc.strerror}): it may have "
                f"stopped; check rakc status") from None
        return rid

    def _read_obj(self, cmd: str, timeout: float | None) -> dict[str, Any]:
        assert self._sock is not None
        self._sock.settimeout(timeout)
        try:
            raw = self._file.readline(MAX_LINE)
        except socket.timeout:
            raise DaemonUnreachable(
                f"rakcd at {self.path} did not answer '{cmd}' within {timeout:g} s: it may be "
                f"overloaded or hung; check journalctl -u 'rakcd@*'") from None
        except OSError as exc:
            raise DaemonUnreachable(
                f"lost the connection to rakcd at {self.path} ({exc.strerror})") from None
        if not raw:
            raise DaemonUnreachable(
                f"rakcd at {self.path} closed the connection during '{cmd}': it may have "
                f"stopped; check rakc status")
        if not raw.endswith(b"\n"):
            raise ProtocolError(f"rakcd sent an over-long or truncated answer to '{cmd}'")
        try:
            obj = json.loads(raw)
        except ValueError:
            raise ProtocolError(
                f"rakcd sent a line that is not JSON in answer to '{cmd}': {raw[:80]!r}") from None
        if not isinstance(obj, dict):
            raise ProtocolError(f"rakcd sent a non-object answer to '{cmd}': {raw[:80]!r}")
        return obj

    @staticmethod
    def _check(cmd: str, obj: dict[str, Any]) -> dict[str, Any]:
        if obj.get("ok") is True:
            res = obj.get("result", {})
            if res is None:
                res = {}
            if not isinstance(res, dict):
                raise ProtocolError(f"rakcd's result for '{cmd}' is not an object")
            return res
        if obj.get("ok") is False:
            err = obj.get("error") or {}
            if not isinstance(err, dict):
                err = {"message": str(err)}
            details = {k: v for k, v in err.items() if k not in ("code", "message")}
            raise RequestRefused(cmd, str(err.get("code", "UNKNOWN")),
                                 str(err.get("message", "(no reason given)")), details)
        raise ProtocolError(f"rakcd's answer to '{cmd}' has no ok field")

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request and return its `result`; raise RequestRefused on ok=false."""
        rid = self._send(cmd, args)
        while True:
            obj = self._read_obj(cmd, self.timeout)
            if "event" in obj and "ok" not in obj:
                continue                      # a stray stream event: not our answer
            if obj.get("id", rid) != rid:
                continue
            return self._check(cmd, obj)

    def subscribe(self, every: int = 25, idle_timeout: float = 30.0) -> Iterator[dict[str, Any]]:
        """Yield telemetry events (`{"event": "telemetry", ...}`) until the caller stops.

        `every`: cycles between events. An acknowledgement line (ok=true) is skipped; ok=false
        raises RequestRefused. `idle_timeout` (s) bounds the wait for each event.
        """
        rid = self._send("subscribe", {"every": int(every)})
        while True:
            obj = self._read_obj("subscribe", idle_timeout)
            if "event" in obj:
                yield obj
                continue
            if obj.get("id", rid) == rid:
                self._check("subscribe", obj)     # raises on ok=false; an ack otherwise
