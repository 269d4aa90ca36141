"""Daemon configuration: the settings (:mod:`rakcd.daemon.config.settings`) read from a YAML file and
overridden by flags, validated into a :class:`Config`.

``load_config`` parses the command line (``--config FILE`` plus one flag per setting), reads the
file, applies defaults, checks every value against its setting and the settings against each
other (:func:`validate_semantics`), and raises :class:`ConfigError` naming the offending setting
and where it came from.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from rakcd.daemon.config.settings import (DEFAULT_BAUD, DEFAULT_SOCKET, DEFAULT_STATE_DIR, SETTINGS, SETTINGS_BY_NAME,
                                          ConfigError, coerce)
from rakcd.daemon.loop.ports import baud_problem
from rakcd.io.robots import load_robot


def _int_arg(text: str) -> int:
    """An integer flag: decimal, 0x.., 0o.., or a file mode written the Unix way (0660)."""
    t = text.strip()
    if len(t) > 1 and t[0] == "0" and t.isdigit():
        return int(t, 8)
    return int(t, 0)


@dataclass
class Config:
    """Validated daemon configuration (attribute per setting; see SETTINGS)."""
    port: str = "/dev/ttyUSB0"
    baud: int = DEFAULT_BAUD
    robot: str = "puma562"
    period_s: float = 0.002
    controller: dict = field(default_factory=dict)
    socket: str = DEFAULT_SOCKET
    socket_mode: int = 0o660
    state_dir: str = DEFAULT_STATE_DIR
    feedback_mode: str = "commanded"
    following_error_deg: float = 2.0
    following_error_cycles: int = 3
    absorb_stuck_joint: bool = False
    feedback_timeout_s: float = 0.1
    connect_timeout_s: float = 1.0
    reconnect_interval_s: float = 0.5
    stop_time_s: float = 0.5
    live_timeout_s: float = 0.2
    live_linear_speed_mm_s: float = 250.0
    live_angular_speed_deg_s: float = 60.0
    sched_fifo: bool = True
    fifo_priority: int = 50
    mlockall: bool = True
    cpu: int | None = None
    spin_us: float = 200.0
    service_nice: int = 10
    check_timeout_s: float = 300.0
    gate: bool = True
    gate_rt_priority: int = 10
    loop_backend: str = "compiled"
    with_velocity: bool = False
    telemetry_chunk_rows: int = 250
    max_request_bytes: int = 4 * 1024 * 1024
    max_clients: int = 16
    client_send_timeout_s: float = 2.0
    client_idle_timeout_s: float = 120.0
    max_jobs: int = 1000
    jobs_dir: str | None = None
    metrics_file: str | None = None
    live_view: str | None = None
    ros2: bool = False
    ros2_domain_id: int = 0
    ros2_namespace: str = "/servo_node"
    ros2_commands: bool = False
    ros2_rate_hz: float = 100.0
    max_subscribers: int = 8
    log_level: str = "info"
    config_file: str | None = field(default=None)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

def build_arg_parser() -> argparse.ArgumentParser:
    """The rakcd command line: --config plus one flag per setting."""
    p = argparse.ArgumentParser(
        prog="rakcd",
        description="Robust adaptive kinematic control daemon: streams joint set-points to a "
                    "servo controller every period and serves a control socket. "
                    "Settings come from --config FILE (YAML) and are overridden by flags; "
                    "see docs/CONFIG.md.",
    )
    p.add_argument("--config", metavar="FILE", help="YAML configuration file")
    p.add_argument("--check-config", action="store_true",
                   help="validate the configuration, print it as YAML and exit")
    for s in SETTINGS:
        unit = f" [{s.unit}]" if s.unit else ""
        if s.kind is bool:
            p.add_argument(s.flag, dest=s.name, action=argparse.BooleanOptionalAction,
                           default=None, help=s.help)
        elif s.kind is dict:
            p.add_argument(s.flag, dest=s.name, default=None, metavar="JSON", help=s.help)
        elif s.kind is int:
            p.add_argument(s.flag, dest=s.name, type=_int_arg, default=None,
                           metavar="N", help=s.help + unit)
        elif s.kind is float:
            p.add_argument(s.flag, dest=s.name, type=float, default=None, metavar="X",
                           help=s.help + unit)
        else:
            p.add_argument(s.flag, dest=s.name, default=None, metavar="VALUE",
                           choices=s.choices, help=s.help + unit)
    return p


#: largest config file read (bytes)
MAX_CONFIG_BYTES = 1 << 20

def load_config(argv: list[str] | None = None) -> tuple[Config, argparse.Namespace]:
    """Parse flags, read --config YAML, apply defaults, validate; raise ConfigError.

    Returns the config and the parsed namespace (for --check-config).
    """
    ns = build_arg_parser().parse_args(argv)
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    if ns.config:
        path = Path(ns.config)
        for key, value in _settings_of_file(path).items():
            values[key] = value
            sources[key] = str(path)
    for s in SETTINGS:
        v = getattr(ns, s.name)
        if v is not None:
            values[s.name] = v
            sources[s.name] = s.flag
    cfg_kwargs: dict[str, Any] = {}
    for s in SETTINGS:
        if s.name in values:
            v = coerce(s, values[s.name], sources[s.name])
            src = sources[s.name]
        else:
            v = s.default_value()
            src = "default"
        if v is not None and s.check is not None:
            problem = s.check(v)
            if problem:
                raise ConfigError(s.name, f"{problem}, got {v!r}", src)
        cfg_kwargs[s.name] = v
    cfg = Config(**cfg_kwargs, config_file=ns.config)
    validate_semantics(cfg, sources)
    return cfg, ns


def _settings_of_file(path: Path) -> dict[str, Any]:
    """The settings a config file gives (key -> value as YAML typed it); ConfigError when the file
    cannot be read, is no YAML mapping or names an unknown setting."""
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError("config", f"{path} is too large ({size} bytes > {MAX_CONFIG_BYTES}): "
                              "a config file is a few lines of settings", str(path))
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("config", f"cannot read {path}: {exc.strerror}", "--config") \
            from None
    except UnicodeDecodeError as exc:
        raise ConfigError("config", f"{path} is not UTF-8 text (byte {exc.start})", str(path)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError("config", f"{path} is not valid YAML{at}", str(path)) from None
    except RecursionError:
        raise ConfigError("config", f"{path}: YAML nested too deeply", str(path)) from None
    except (ValueError, TypeError, IndexError, OverflowError, AttributeError) as exc:
        raise ConfigError("config", f"{path} is not valid YAML: {exc}", str(path)) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("config", f"{path} must hold a mapping of settings", str(path))
    _refuse_twice(text, path)
    for key in data:
        if key not in SETTINGS_BY_NAME:
            near = [n for n in SETTINGS_BY_NAME if n.split("_")[0] == str(key).split("_")[0]]
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            raise ConfigError(str(key), f"unknown setting{hint}", str(path))
    return data


def validate_semantics(cfg: Config, sources: dict[str, str] | None = None) -> None:
    """Checks across settings: robot exists, baud vs link budget, paths usable."""
    sources = sources or {}

    try:
        robot = load_robot(cfg.robot)
    except Exception as exc:  # the robot loader's own error text names the problem
        raise ConfigError("robot", f"cannot load robot {cfg.robot!r}: {exc}",
                          sources.get("robot", "default")) from None
    n_servo = int(getattr(robot, "servo_joints", robot.n))
    problem = baud_problem(cfg.port, cfg.baud, n_servo, cfg.period_s, cfg.with_velocity)
    if problem:
        raise ConfigError("baud", problem, sources.get("baud", "default"))
    if cfg.spin_us * 1e-6 >= cfg.period_s:
        raise ConfigError("spin_us", f"must be shorter than the period "
                          f"({cfg.period_s * 1e6:g} us)", sources.get("spin_us", "default"))
    sock = Path(cfg.socket)
    if len(os.fsencode(str(sock))) > 107:
        raise ConfigError("socket", f"path is too long for a Unix socket "
                          f"({len(str(sock))} > 107 bytes)", sources.get("socket", "default"))


def _refuse_twice(text: str, path: Path) -> None:
    """A setting given twice in the file (YAML would keep the last one silently): ConfigError
    naming it and both lines."""
    root = yaml.compose(text, Loader=yaml.SafeLoader)
    seen: dict[str, int] = {}
    for key, _value in root.value if isinstance(root, yaml.MappingNode) else ():
        if not isinstance(key, yaml.ScalarNode):
            continue
        line = key.start_mark.line + 1
        if key.value in seen:
            raise ConfigError(key.value, f"given twice (lines {seen[key.value]} and {line})", str(path))
        seen[key.value] = line
