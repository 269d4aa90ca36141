"""Live view: a run's telemetry streamed to Foxglove as it is recorded (optional, off by default).

With ``live_view: 127.0.0.1:8765`` (docs/CONFIG.md) the service process starts the WebSocket
server of ``foxglove-sdk`` (the ``live-view`` extra) on that loopback address, and Foxglove
(``ws://127.0.0.1:8765``, or through an SSH tunnel from another host) shows the run live. The
channels are the MCAP file's (:mod:`.mcapfile`): ``/rakcd/setpoint``, ``/rakcd/feedback``,
``/rakcd/posture``, ``/rakcd/diagnostics``, ``/rakcd/timing`` with the same JSON schemas and
messages, the arm's frames (``/tf``, ``/robot_description``: :mod:`.frames`, Foxglove's 3D
panel) and ``/rakcd/events`` (``foxglove.Log``: the run's start, state changes, its end).

Fed by the service's pump thread, from the rows it drains out of the telemetry ring into the
run's files (:meth:`.telemetry.RunFile.append`): the real-time loop knows nothing of it. A
client that reads slowly loses messages in the SDK's per-client backlog; nothing waits for it.
Only loopback addresses are accepted (the unit has no network; the control socket is the one
way in); errors are logged once and counted, never raised.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any, Sequence

import numpy as np

from rakcd.daemon.service.telemetry import frames, mcapfile
from rakcd.daemon.config.settings import parse_live_view as parse_address

log = logging.getLogger("rakcd.telemetry")

#: outgoing messages buffered per client (about 1.5 s of a run's six channels at 2 ms)
BACKLOG = 4096
#: the robot description is sent again this often during a run (ns)
DESCRIPTION_EVERY_NS = 2_000_000_000


class LiveRun:
    """One run's channels on the live server; rows in CSV column order (as the MCAP's)."""

    def __init__(self, view: "LiveView", columns: Sequence[str], meta: dict[str, Any],
                 files: dict[str, str] | None = None) -> None:
        self.view = view
        self.start_ns = mcapfile.start_ns_of(meta)
        self._wall = list(columns).index("wall_s")
        self.specs = mcapfile.channels_for(columns, meta.get("row_names"), meta.get("row_units"))
        self.channels = [view.channel(c.topic, c.schema_name, c.schema) for c in self.specs]
        self.frames = frames.for_run(meta, columns, files)
        self._tf = None
        if self.frames is not None:
            self._tf = view.channel(frames.TF_TOPIC, "foxglove.FrameTransforms",
                                    frames.FRAME_TRANSFORMS_SCHEMA)
            self._description = view.channel(frames.DESCRIPTION_TOPIC, "std_msgs/String",
                                             frames.STRING_SCHEMA)
            self._description.log(self.frames.description(), log_time=self.start_ns)
            self.channels += [self._tf, self._description]
        self._description_ns = self.start_ns
        self.rows = 0
        self._last = self.start_ns
        self.view.event(self.start_ns, mcapfile.LEVEL_INFO,
                        mcapfile.run_events(meta, self.start_ns, 0)[0][2])

    def append(self, vals: np.ndarray) -> None:
        if not len(vals) or not self.view.ok:
            return
        try:
            finite = np.isfinite(vals).all(axis=1).tolist()
            for r, ok in zip(vals.tolist(), finite):
                t = max(self.start_ns + int(round(r[self._wall] * 1e9)), self._last)
                self._last = t
                for spec, ch in zip(self.specs, self.channels):
                    ch.log(spec.message(r, ok), log_time=t)
                tf = self.frames.message(r, t) if self.frames is not None else None
                if tf is not None:
                    self._tf.log(tf, log_time=t)
                    if t - self._description_ns >= DESCRIPTION_EVERY_NS:
                        # again for a viewer that connected after the run began (the
                        # WebSocket has no latched messages)
                        self._description.log(self.frames.description(), log_time=t)
                        self._description_ns = t
            self.rows += len(vals)
        except Exception as exc:  # noqa: BLE001 - the live view must never stop the record
            self.view.failed(exc)

    def close(self, meta: dict[str, Any] | None = None) -> None:
        if meta:
            for t, level, text in mcapfile.run_events(meta, self.start_ns, self._last)[1:]:
                self.view.event(t, level, text)
        for ch in self.channels:
            try:
                ch.close()
            except Exception:  # noqa: BLE001
                pass
        self.channels = []


class LiveView:
    """The Foxglove WebSocket server of the service process (one per daemon)."""

    def __init__(self, address: str) -> None:
        import foxglove  # the live-view extra

        self.host, self.port = parse_address(address)
        self._fg = foxglove
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name="rakcd", host=self.host, port=self.port,
                                            context=self.ctx, message_backlog_size=BACKLOG)
        self.ok = True
        self.errors = 0
        self._lock = threading.Lock()
        self._events = self.channel("/rakcd/events", "foxglove.Log", mcapfile.LOG_SCHEMA)
        log.info("live view: Foxglove WebSocket server on ws://%s:%d", self.host,
                 self.server.port)

    def channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> Any:
        fg = self._fg
        return fg.Channel(topic, schema=fg.Schema(name=schema_name, encoding="jsonschema",
                                                  data=json.dumps(schema).encode()),
                          message_encoding="json", context=self.ctx)

    def run(self, columns: Sequence[str], meta: dict[str, Any],
            files: dict[str, str] | None = None) -> LiveRun | None:
        try:
            return LiveRun(self, columns, meta, files)
        except Exception as exc:  # noqa: BLE001
            self.failed(exc)
            return None

    def event(self, t_ns: int, level: int, text: str) -> None:
        """A foxglove.Log message on /rakcd/events (a state change, a run's start or end)."""
        if not self.ok:
            return
        msg = {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
               "level": level, "message": text, "name": "rakcd", "file": "", "line": 0}
        with self._lock:
            try:
                self._events.log(json.dumps(msg).encode(), log_time=t_ns)
            except Exception as exc:  # noqa: BLE001
                self.failed(exc)

    def state_event(self, state: str, cause: str, fault: dict[str, Any] | None,
                    since_s: float | None) -> None:
        """A state change of the daemon, as the MCAP file's events channel has it."""
        text = f"state {state} ({cause})"
        if state == "FAULT" and fault:
            joint = fault.get("joint")
            text += f": {fault.get('message', '')}" + (f" (joint {joint})" if joint else "")
        level = mcapfile.LEVEL_ERROR if state == "FAULT" else (
            mcapfile.LEVEL_WARNING if state in ("HELD", "STOPPING") else mcapfile.LEVEL_INFO)
        self.event(int((since_s or 0.0) * 1e9), level, text)

    def failed(self, exc: BaseException) -> None:
        self.errors += 1
        if self.errors == 1:
            log.error("live view failed: %s (recording goes on; the live view is off)", exc)
        self.ok = False

    def stop(self) -> None:
        try:
            self.server.stop()
        except Exception:  # noqa: BLE001
            pass


def start(address: str | None) -> LiveView | None:
    """The live view for the ``live_view`` setting, or None (off, or the extra is missing:
    logged once, the daemon runs without it)."""
    if not address:
        return None
    try:
        return LiveView(address)
    except ImportError as exc:
        log.error("live_view is set but foxglove-sdk is not installed (pip install "
                  "'rakcd[live-view]'): %s; running without the live view", exc)
    except Exception as exc:  # noqa: BLE001 - a port in use must not stop the daemon
        log.error("live view on %s could not start: %s; running without it", address, exc)
    return None
