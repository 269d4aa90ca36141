"""The daemon's settings, declared once: one :class:`Setting` per key (name, type, unit, default,
check, help), and the validation of one value against its setting.

Every setting has a name (the YAML key), a type, a unit where it has one, a default and a
command-line flag (the name with dashes). :func:`coerce` checks a value's type (raising
:class:`ConfigError` naming the setting and where the value came from); a setting's ``check``
its range. docs/CONFIG.md is the user-facing description of the same table
(:func:`settings_table_markdown` prints it; a test keeps them in sync). Reading a config file
and the flags is :mod:`rakcd.daemon.config.load`'s work.

Units are SI (s, rad) except where the name says otherwise (``following_error_deg``).
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from rakcd.core.job.parse import CONTROLLER_KEYS
from rakcd.errors import RakcdError

DEFAULT_BAUD = 460800
DEFAULT_SOCKET = "/run/rakcd/rakcd.sock"
DEFAULT_STATE_DIR = "/var/lib/rakcd"
FEEDBACK_MODES = ("commanded", "measured")
LOG_LEVELS = ("debug", "info", "warning", "error")


class ConfigError(RakcdError):
    """A setting is missing, of the wrong type or out of range.

    ``setting`` names the key; ``source`` says where the bad value came from
    (the config file path, ``--flag`` or ``default``).
    """

    def __init__(self, setting: str, message: str, source: str = "") -> None:
        self.setting = setting
        self.source = source
        where = f" (from {source})" if source else ""
        super().__init__(f"config setting '{setting}'{where}: {message}")


def _first_env_dir(var: str) -> str | None:
    """systemd passes RUNTIME_DIRECTORY/STATE_DIRECTORY as colon-separated absolute paths."""
    value = os.environ.get(var, "")
    first = value.split(":")[0].strip()
    return first or None


def default_socket_path() -> str:
    """$RUNTIME_DIRECTORY/rakcd.sock when systemd gives one, else /run/rakcd/rakcd.sock."""
    d = _first_env_dir("RUNTIME_DIRECTORY")
    return str(Path(d) / "rakcd.sock") if d else DEFAULT_SOCKET


def default_state_dir() -> str:
    """$STATE_DIRECTORY when systemd gives one, else /var/lib/rakcd."""
    return _first_env_dir("STATE_DIRECTORY") or DEFAULT_STATE_DIR


@dataclass(frozen=True)
class Setting:
    """One configuration setting: name, type, default, unit and help text."""
    name: str
    kind: type  # int, float, str, bool, list (of ints)
    default: Any  # a value or a zero-argument callable giving one
    help: str
    unit: str = ""
    check: Callable[[Any], str | None] | None = None  # returns an error text or None
    choices: tuple[str, ...] | None = None
    nullable: bool = False

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def default_value(self) -> Any:
        return self.default() if callable(self.default) else self.default


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _nonneg(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _range(lo: float, hi: float) -> Callable[[Any], str | None]:
    def check(v: float) -> str | None:
        return None if lo <= v <= hi else f"must be between {lo} and {hi}"

    return check


def _period(v: float) -> str | None:
    if not 0.0005 <= v <= 0.1:
        return "must be between 0.0005 and 0.1 s"
    return None


def _mode(v: int) -> str | None:
    if not 0 <= v <= 0o777:
        return "must be a file mode between 0 and 0o777"
    if v & 0o007:
        return (f"{v:#o} lets every local user command the arm: give access through the "
                "socket's group (0660 or stricter)")
    return None


LIVE_VIEW_PORT = 8765


def parse_live_view(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST``, port 8765; ``[::1]:PORT``) -> (host, port), or ValueError
    naming the problem. HOST must be a loopback address or ``localhost``."""
    s = str(text).strip()
    if s.startswith("["):
        host, _, rest = s[1:].partition("]")
        port_s = rest[1:] if rest.startswith(":") else ""
    elif s.count(":") == 1:
        host, port_s = s.split(":")
    else:
        host, port_s = s, ""
    if not host:
        raise ValueError("needs a host, e.g. 127.0.0.1:8765")
    if host != "localhost":
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"{host!r} is not an IP address: give a loopback address "
                             f"(127.0.0.1 or ::1)") from None
        if not ip.is_loopback:
            raise ValueError(f"{host} is not a loopback address: the live view listens on "
                             f"this host only (127.0.0.1 or ::1; use an SSH tunnel from elsewhere)")
    try:
        port = int(port_s) if port_s else LIVE_VIEW_PORT
    except ValueError:
        raise ValueError(f"port {port_s!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"port {port} is not between 1 and 65535")
    return ("127.0.0.1" if host == "localhost" else host), port


def _live_view(v: str | None) -> str | None:
    """The ``live_view`` setting's check (None: off)."""
    if v is None or v == "":
        return None
    try:
        parse_live_view(v)
    except ValueError as exc:
        return str(exc)
    return None


#: DDS domain ids a ROS 2 participant may use (the RTPS port mapping's range)
ROS2_DOMAIN_MAX = 232
_ROS_NAME = re.compile(r"/|(/[A-Za-z][A-Za-z0-9_]*)+")


def default_ros2_domain() -> int:
    """ROS_DOMAIN_ID when set (as ROS 2 itself reads it), else 0."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        return int(text, 10)
    except ValueError:
        raise ConfigError("ros2_domain_id", f"ROS_DOMAIN_ID={text!r} is not an integer",
                          "environment") from None


def _ros2_namespace(v: str) -> str | None:
    if not _ROS_NAME.fullmatch(v):
        return ("must be an absolute ROS name: / or /NAME[/NAME...] (letters, digits, _; each "
                "part starting with a letter), e.g. /servo_node")
    return None


def _prom_file(v: str | None) -> str | None:
    if v is not None and not v.endswith(".prom"):
        return "must end in .prom (node-exporter's textfile collector reads only *.prom files)"
    return None


SETTINGS: tuple[Setting, ...] = (
    Setting("port", str, "/dev/ttyUSB0",
            "serial port of the servo controller: a device path (tty, pty) or a pyserial URL "
            "such as socket://host:port"),
    Setting("baud", int, DEFAULT_BAUD,
            "UART baud rate; refused when the protocol's link budget says it cannot carry the "
            "set-point stream (ptys and URLs excepted)", unit="bit/s", check=_positive),
    Setting("robot", str, "puma562",
            "robot model the servo drives (a rakcd.core.robots name, a DH .yaml or FILE.urdf[:BASE:TIP] path); its "
            "servo_joints must match the servo's joint count"),
    Setting("period_s", float, 0.002, "control period", unit="s", check=_period),
    Setting("controller", dict, dict,
            "controller defaults: job `controller:` keys (docs/JOBS.md) used when an uploaded "
            "job (or CSV of samples) does not set them; flag: a JSON object"),
    Setting("socket", str, default_socket_path,
            "control socket path (default $RUNTIME_DIRECTORY/rakcd.sock or /run/rakcd/rakcd.sock)"),
    Setting("socket_mode", int, 0o660, "file mode of the control socket", check=_mode),
    Setting("state_dir", str, default_state_dir,
            "state directory: uploaded jobs and run telemetry (default $STATE_DIRECTORY or "
            "/var/lib/rakcd)"),
    Setting("feedback_mode", str, "commanded",
            "commanded: X from the controller's own joint solution (the paper's scheme); "
            "measured: X from servo feedback", choices=FEEDBACK_MODES),
    Setting("following_error_deg", float, 2.0,
            "fault when |commanded - measured| of any joint exceeds this", unit="deg",
            check=_positive),
    Setting("following_error_cycles", int, 3,
            "consecutive cycles over the following-error threshold before the fault",
            check=_positive),
    Setting("absorb_stuck_joint", bool, False,
            "a joint that the following error finds stuck (it does not move) is absorbed with a "
            "frozen-joint task at its measured angle, and a job run tracks on with the other "
            "joints, where the arm stays redundant enough; off: the FOLLOWING_ERROR fault"),
    Setting("feedback_timeout_s", float, 0.1,
            "fault when no FEEDBACK arrived for this long (and for at least this many of our "
            "own periods, so a stall of this host is not blamed on the servo)", unit="s",
            check=_positive),
    Setting("connect_timeout_s", float, 1.0,
            "time allowed for HELLO_ACK / first FEEDBACK / ENABLE acknowledgement at connect",
            unit="s", check=_positive),
    Setting("reconnect_interval_s", float, 0.5,
            "time between attempts to open a missing or vanished port", unit="s",
            check=_positive),
    Setting("stop_time_s", float, 0.5,
            "time over which stop/hold ramp the trajectory rate to 0 (and resume back to 1)",
            unit="s", check=_positive),
    Setting("live_timeout_s", float, 0.2,
            "live mode: no new live_cmd for this long halts the arm smoothly (decelerating "
            "within the joint acceleration limits); status COMMAND_TIMEOUT",
            unit="s", check=_range(0.01, 10.0)),
    Setting("live_linear_speed_mm_s", float, 250.0,
            "live mode: the tool's largest linear speed (twist and pose targets)",
            unit="mm/s", check=_range(1.0, 2000.0)),
    Setting("live_angular_speed_deg_s", float, 60.0,
            "live mode: the tool's largest angular speed (twist and pose targets)",
            unit="deg/s", check=_range(1.0, 720.0)),
    Setting("sched_fifo", bool, True,
            "run the loop thread under SCHED_FIFO when permitted (a log line says when not)"),
    Setting("fifo_priority", int, 50, "SCHED_FIFO priority of the loop thread",
            check=_range(1, 99)),
    Setting("mlockall", bool, True, "lock the real-time process's memory (mlockall, MCL_ONFAULT) when permitted"),
    Setting("cpu", int, None,
            "CPU the loop thread is pinned to (default: the last CPU the process may use; "
            "-1 disables pinning)", nullable=True, check=_range(-1, 4095)),
    Setting("spin_us", float, 200.0,
            "sleep until this long before each deadline, then spin", unit="us",
            check=_range(0, 2000)),
    Setting("service_nice", int, 10,
            "nice increment of the service process (socket, uploads, checks, telemetry files) "
            "over the real-time process: its work yields the CPU to the kernel's serial and pty "
            "work and to the servo", check=_range(0, 19)),
    Setting("check_timeout_s", float, 300.0,
            "an upload's offline check that runs longer is stopped, its checker process "
            "killed and replaced, and the upload refused", unit="s", check=_range(1.0, 3600.0)),
    Setting("gate", bool, True,
            "a lean process (the gate) owns the socket's listener and serves stop, hold and "
            "estop without the service's interpreter (docs/ARCHITECTURE.md); false: the "
            "service accepts connections itself"),
    Setting("gate_rt_priority", int, 10,
            "SCHED_FIFO priority of the gate when permitted (below the servo's and the "
            "loop's); 0: normal scheduling", check=_range(0, 99)),
    Setting("loop_backend", str, "compiled",
            "implementation of the controller cycle in the real-time process: compiled (the C "
            "kernels built at install; numpy where they were not built), or numpy (the reference)",
            choices=("numpy", "compiled")),
    Setting("with_velocity", bool, False, "send joint velocity feed-forward in SETPOINT"),
    Setting("telemetry_chunk_rows", int, 250,
            "telemetry rows per chunk written to disk (a SIGKILL loses at most one chunk)",
            check=_positive),
    Setting("max_request_bytes", int, 4 * 1024 * 1024,
            "largest accepted request line on the control socket", unit="bytes",
            check=_positive),
    Setting("max_clients", int, 16, "simultaneous control-socket clients", check=_positive),
    Setting("client_send_timeout_s", float, 2.0,
            "a client that does not read its responses for this long is disconnected",
            unit="s", check=_positive),
    Setting("client_idle_timeout_s", float, 120.0,
            "a client that sends no request for this long is disconnected (subscriptions excepted), "
            "so idle connections cannot hold every max_clients slot", unit="s", check=_positive),
    Setting("max_jobs", int, 1000, "uploaded jobs kept in the state directory",
            check=_positive),
    Setting("jobs_dir", str, None,
            "directory a job's `file:` and `robot:` references may be read from on the daemon's "
            "host (regular files only); default none: only files sent with the upload are used",
            nullable=True),
    Setting("metrics_file", str, None,
            "Prometheus textfile (`*.prom`, for node-exporter's textfile collector) the service "
            "rewrites every second (atomic rename); default none: metrics only through the "
            "`metrics` socket command", nullable=True, check=_prom_file),
    Setting("live_view", str, None,
            "HOST:PORT of a Foxglove WebSocket server streaming each run's telemetry live "
            "(the MCAP file's channels; the `live-view` extra, foxglove-sdk); HOST must be a "
            "loopback address (127.0.0.1, ::1); default none: off", nullable=True,
            check=_live_view),
    Setting("ros2", bool, False,
            "a ROS 2 bridge in the service process (the `ros2` extra, cyclonedds; docs/ROS2.md): "
            "joint states, tf, the robot description, live status and diagnostics as DDS topics "
            "a ROS 2 machine on rmw_cyclonedds_cpp reads; off by default"),
    Setting("ros2_domain_id", int, default_ros2_domain,
            "DDS domain of the ROS 2 bridge (default: $ROS_DOMAIN_ID, else 0)",
            check=_range(0, ROS2_DOMAIN_MAX)),
    Setting("ros2_namespace", str, "/servo_node",
            "namespace of the bridge's servo topics (status, joint_commands, delta_twist_cmds, "
            "delta_joint_cmds, joint_trajectory): MoveIt Servo's node name by default, so its "
            "teleop tools publish where the bridge listens", check=_ros2_namespace),
    Setting("ros2_commands", bool, False,
            "the ROS 2 bridge subscribes to twist, joint-jog and trajectory commands that move "
            "the arm (live mode and jobs, the socket's checks and limits); off: it only publishes"),
    Setting("ros2_rate_hz", float, 100.0,
            "rate of the bridge's joint_states, joint_commands, tf and status messages "
            "(diagnostics once a second)", unit="Hz", check=_range(1.0, 500.0)),
    Setting("max_subscribers", int, 8,
            "simultaneous `subscribe` streams, counted apart from max_clients", check=_positive),
    Setting("log_level", str, "info", "stderr log level", choices=LOG_LEVELS),
)

SETTINGS_BY_NAME = {s.name: s for s in SETTINGS}

def coerce(s: Setting, value: Any, source: str) -> Any:
    """Check the type of one value (YAML gives native types; flags already parsed)."""
    if value is None:
        if s.nullable:
            return None
        raise ConfigError(s.name, "must not be empty", source)
    if s.kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(s.name, f"must be true or false, got {value!r}", source)
    if s.kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, str):
                try:
                    return int(value, 0)
                except ValueError:
                    pass
            raise ConfigError(s.name, f"must be an integer, got {value!r}", source)
        return value
    if s.kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(s.name, f"must be a number, got {value!r}", source)
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(s.name, f"must be finite, got {value!r}", source)
        return value
    if s.kind is dict:
        if isinstance(value, str):

            try:
                value = json.loads(value)
            except ValueError:
                raise ConfigError(s.name, f"must be a JSON object, got {value!r}", source) \
                    from None
        if not isinstance(value, dict):
            raise ConfigError(s.name, f"must be a mapping, got {value!r}", source)

        for k in value:
            if k not in CONTROLLER_KEYS:
                raise ConfigError(s.name, f"unknown controller key {k!r} (known: "
                                  f"{', '.join(sorted(CONTROLLER_KEYS))})", source)
        return dict(value)
    if s.kind is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(s.name, f"must be a non-empty string, got {value!r}", source)
        if s.choices and value not in s.choices:
            raise ConfigError(s.name, f"must be one of {', '.join(s.choices)}, got {value!r}",
                              source)
        return value
    raise ConfigError(s.name, "unsupported setting type", source)  # pragma: no cover


def settings_table_markdown() -> str:
    """docs/CONFIG.md's table, generated from SETTINGS (kept in sync by a test)."""
    lines = ["| setting | flag | type | unit | default | meaning |",
             "|---|---|---|---|---|---|"]
    for s in SETTINGS:
        d = s.default
        if d is dict:
            d = "{}"
        elif callable(d):
            d = "(see meaning)"
        elif s.name == "socket_mode":
            d = oct(d).replace("0o", "0")
        kind = ("mapping" if s.kind is dict else s.kind.__name__) + (
            " or null" if s.nullable else "")
        if s.choices:
            kind = " \\| ".join(s.choices)
        flag = s.flag if s.kind is not bool else f"{s.flag} / --no-{s.flag[2:]}"
        lines.append(f"| `{s.name}` | `{flag}` | {kind} | {s.unit or '-'} | `{d}` | {s.help} |")
    return "\n".join(lines)
