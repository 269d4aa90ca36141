"""The Python client of the rakcd control socket (docs/SOCKET.md), for programs and for `rakc`.

Unix stream socket, JSON lines: one request object per line, one response per line. Every
failure becomes one of three exceptions with a sentence a user can act on:
`DaemonUnreachable` (rakc exit 3), `RequestRefused` (exit 4, carries the daemon's code and
reason) and `BadReply` (the daemon said something this client does not understand; the older
name `ProtocolError` is an alias). All three are `ClientError`s, below `rakcd.errors.RakcdError`.

A program drives the arm like this::

    from rakcd.client import Client

    with Client("/run/rakcd/arm1/rakcd.sock") as c:      # or Client.default()
        print(c.status()["state"])                       # IDLE
        job = c.upload("line.yaml")                      # checked offline by the daemon
        c.start(job["job_id"]); c.wait_idle()            # MOTION_DONE
        c.live_start()                                   # live (servo) mode
        for _ in range(300):                             # 3 s at 100 Hz
            c.live(linear_mm_s=[20, 0, 0])               # a tool twist (base frame)
            time.sleep(0.01)
        c.stop(); c.wait_idle()

`live()` takes one of: ``joints_deg_s=[...]`` (joint velocities), ``linear_mm_s=[...]`` and/or
``angular_deg_s=[...]`` (a tool twist in the base frame), ``position_mm=[...]`` +
``rotvec_deg=[...]`` (a pose target) or ``joints_deg=[...]`` (a joint-position target, followed
jerk-limited). If no new command arrives within the daemon's
``live_timeout_s`` the arm decelerates to rest (status ``COMMAND_TIMEOUT``); keep sending at a
steady rate (up to the loop's, 500 Hz) to keep it moving. ``live(..., wait=False)`` does not wait
for the answer (answers are read as they come; the last one is in :attr:`Client.last_live`).
"""
from __future__ import annotations

import errno
import glob
import json
import os
import select
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from rakcd.errors import RakcdError

#: The socket the daemon listens on when started by hand without --socket (contract default).
DEFAULT_SOCKET = "/run/rakcd/rakcd.sock"
#: Where rakcd@NAME.service puts its socket (RuntimeDirectory=rakcd/%i).
INSTANCE_SOCKET = "/run/rakcd/{name}/rakcd.sock"
#: Environment variables that choose the daemon (the first set wins).
ENV_SOCKET = "RAKCD_SOCKET"
ENV_INSTANCE = "RAKCD_INSTANCE"

#: Longest response line accepted (bytes); telemetry pages are well below this.
MAX_LINE = 64 * 1024 * 1024


class ClientError(RakcdError):
    """Base of every error the client raises; str() is a complete sentence for the user."""


class DaemonUnreachable(ClientError):
    """No daemon answers at the socket (missing, refused, permission, timeout, hung up)."""


class BadReply(ClientError):
    """The daemon's answer is not a JSON-lines response the CLI understands."""


#: the older name of BadReply (kept for callers; unrelated to protocol.ProtocolError, the wire's)
ProtocolError = BadReply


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
        self._unanswered = 0  # live commands sent with wait=False whose answers are unread
        self.last_live: dict[str, Any] | None = None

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
            raise BadReply(f"rakcd sent an over-long or truncated answer to '{cmd}'")
        try:
            obj = json.loads(raw)
        except ValueError:
            raise BadReply(
                f"rakcd sent a line that is not JSON in answer to '{cmd}': {raw[:80]!r}") from None
        if not isinstance(obj, dict):
            raise BadReply(f"rakcd sent a non-object answer to '{cmd}': {raw[:80]!r}")
        return obj

    @staticmethod
    def _check(cmd: str, obj: dict[str, Any]) -> dict[str, Any]:
        if obj.get("ok") is True:
            res = obj.get("result", {})
            if res is None:
                res = {}
            if not isinstance(res, dict):
                raise BadReply(f"rakcd's result for '{cmd}' is not an object")
            return res
        if obj.get("ok") is False:
            err = obj.get("error") or {}
            if not isinstance(err, dict):
                err = {"message": str(err)}
            details = {k: v for k, v in err.items() if k not in ("code", "message")}
            raise RequestRefused(cmd, str(err.get("code", "UNKNOWN")),
                                 str(err.get("message", "(no reason given)")), details)
        raise BadReply(f"rakcd's answer to '{cmd}' has no ok field")

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request and return its `result`; raise RequestRefused on ok=false."""
        if self._unanswered:  # answers of live(wait=False) come first on this connection
            self._drain_live(block=True)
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

    # -- the commands, for programs -----------------------------------------------------------
    @classmethod
    def default(cls, timeout: float = 10.0) -> "Client":
        """A client of the daemon :func:`resolve_socket` picks ($RAKCD_SOCKET, ...)."""
        return cls(resolve_socket(), timeout=timeout)

    def status(self) -> dict[str, Any]:
        """The daemon's ``status`` (state, joints, run, live status, loop figures)."""
        return self.request("status")

    def upload(self, path: str | os.PathLike[str] | None = None, *, name: str | None = None,
               content: str | None = None, fmt: str | None = None) -> dict[str, Any]:
        """Upload a job file (or its text as ``content`` with a ``name``); returns job_id,
        duration and the offline check's summary. The files it refers to are sent with it."""
        files = None
        if content is None:
            if path is None:
                raise ValueError("upload needs a path or content")
            # the job package (YAML, the robot models) is loaded when a job file is uploaded, not by
            # `import rakcd.client`: rakc's every command imports this module
            from rakcd.core.job.refs import referenced_files

            p = os.fspath(path)
            with open(p, encoding="utf-8") as fh:
                content = fh.read()
            name = name or os.path.basename(p)
            base = os.path.dirname(os.path.abspath(p))
            refs = [] if p.endswith(".csv") else referenced_files(content)
            files = {}
            for ref in refs:
                with open(os.path.join(base, ref), encoding="utf-8") as fh:
                    files[ref] = fh.read()
        fmt = fmt or ("csv" if (name or "").endswith(".csv") else "yaml")
        args: dict[str, Any] = {"name": name or "job.yaml", "format": fmt, "content": content}
        if files:
            args["files"] = files
        return self.request("upload", **args)

    def start(self, job_id: str) -> dict[str, Any]:
        """Start a stored job (returns its run_id)."""
        return self.request("start", job_id=job_id)

    def stop(self) -> dict[str, Any]:
        """Stop the motion (ramped over stop_time_s); ends a live session too."""
        return self.request("stop")

    def hold(self) -> dict[str, Any]:
        return self.request("hold")

    def resume(self) -> dict[str, Any]:
        return self.request("resume")

    def estop(self) -> dict[str, Any]:
        return self.request("estop")

    def reset(self) -> dict[str, Any]:
        return self.request("reset")

    def wait_state(self, *states: str, timeout: float = 30.0, poll: float = 0.02) -> dict[str, Any]:
        """Poll ``status`` until its state is one of ``states``; returns that status.
        Raises TimeoutError naming the last state."""
        end = time.monotonic() + timeout
        while True:
            st = self.status()
            if st.get("state") in states:
                return st
            if time.monotonic() > end:
                raise TimeoutError(f"state {st.get('state')} ({st.get('cause')}) after "
                                   f"{timeout:g} s, waiting for {', '.join(states)}")
            time.sleep(poll)

    def wait_idle(self, timeout: float = 60.0) -> dict[str, Any]:
        """Wait for the current motion to end (IDLE, or FAULT); returns the status."""
        return self.wait_state("IDLE", "FAULT", timeout=timeout)

    def live_start(self, job_id: str | None = None) -> dict[str, Any]:
        """Start live mode from where the arm is: the tool's position and orientation are
        tracked (with a stored job's tasks, criterion and controller when ``job_id`` is
        given). Returns run_id and live_timeout_s."""
        return self.request("live_start", **({"job_id": job_id} if job_id else {}))

    def live(self, wait: bool = True, **target: Any) -> dict[str, Any] | None:
        """Send one live target (see the module docstring for the keywords).

        ``wait``: read its answer (seq, live status of the last cycle) and return it; with
        ``wait=False`` return at once with the newest answer read so far (or None): answers
        are read as they arrive, so a fast stream never waits for a round trip."""
        if wait:
            res = self.request("live_cmd", **target)
            self.last_live = res
            return res
        self._send("live_cmd", target)
        self._unanswered += 1
        self._drain_live(block=False)
        return self.last_live

    def _drain_live(self, block: bool) -> None:
        """Read the answers of earlier ``live(wait=False)`` commands (all of them if block; else
        those already here). A refusal among them (the session ended: a fault, a stop) is
        raised after the others are read, so the connection stays in step."""
        refused: RequestRefused | None = None
        while self._unanswered:
            if not block:
                assert self._sock is not None
                r, _, _ = select.select([self._sock], [], [], 0)
                if not r:  # (an answer already in our buffer is read on a later call)
                    break
            obj = self._read_obj("live_cmd", self.timeout)
            if "event" in obj and "ok" not in obj:
                continue
            self._unanswered -= 1
            try:
                self.last_live = self._check("live_cmd", obj)
            except RequestRefused as exc:
                refused = refused or exc
        if refused is not None:
            raise refused

    def flush_live(self) -> dict[str, Any] | None:
        """Wait for the answers of every command sent with ``wait=False``; the last one."""
        self._drain_live(block=True)
        return self.last_live
