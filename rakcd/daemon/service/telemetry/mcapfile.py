"""A run's telemetry as MCAP (``runs/RUN/telemetry.mcap``), the file robotics tools open as is.

MCAP (https://mcap.dev) is the container Foxglove and PlotJuggler read. Every channel here is
``json`` messages with a ``jsonschema`` schema, so neither tool needs a plugin or a message
definition. One channel per kind of data, one message per control cycle on each:

========================  ==================  ===================================================
topic                     schema              fields (SI units, named in the field and schema)
========================  ==================  ===================================================
``/rakcd/setpoint``       ``rakcd.SetPoint``  ``cycle``, ``t_s`` (trajectory time), ``rate``,
                                              ``q_cmd_rad`` {``j1``..``jN``}
``/rakcd/feedback``       ``rakcd.Feedback``  ``cycle``, ``q_meas_rad`` {``j1``..``jN``} (null:
                                              no FEEDBACK that cycle); a job run's
                                              ``follow_err_rad`` {``j1``..``jN``}: the set-point
                                              that FEEDBACK answered minus ``q_meas_rad``
``/rakcd/posture``        ``rakcd.Posture``   ``cycle``, ``xd`` (desired), ``x`` (the
                                              controller's), ``err_cmd`` (the controller's
                                              error), ``err_meas`` (from the measured joints):
                                              each {``<row>_<unit>``} from the run record's
                                              ``row_names``/``row_units``; angle rows
                                              continuous along the run
``/rakcd/diagnostics``    ``rakcd.Diagnostics`` ``cycle``, ``k_norm``, ``beta``, ``w``, ``h_norm``,
                                              ``det_j``, ``bound`` (null when not computed)
``/rakcd/timing``         ``rakcd.LoopTiming``  ``cycle``, ``compute_us``, ``lateness_us``,
                                              ``rtt_us``
``/tf``                   ``foxglove.FrameTransforms`` every link of the arm from the measured
                                              joints, and ``/robot_description`` (its URDF,
                                              once): Foxglove's 3D panel (:mod:`.frames`)
``/rakcd/events``         ``foxglove.Log``    the run's start; the daemon's state changes while it
                                              streams (HELD, STOPPING, a FAULT with its message);
                                              its end: outcome, fault detail, rows lost (from the
                                              run record)
========================  ==================  ===================================================

(``/rakcd/posture`` and ``/rakcd/diagnostics`` only for job runs: a ``movej`` has neither.)

Time: every message's ``log_time`` and ``publish_time`` are nanoseconds since the Unix epoch,
the run's start plus the row's ``wall_s`` (the loop's monotonic clock since that start). The
start is the wall-clock time of the loop's MOVING event (taken in the cycle the run starts,
after the loop has handled the command: late by that handling, not measured here); the first
rows wait for it (at most :data:`AWAIT_ROWS`), and without it the record's ``started_unix_ns``
is used (taken by the service before it hands the run to the loop: 6-13 ms early, once 244 ms,
measured on this VM). The metadata record ``rakcd.time`` says which. A file exported by
``rakc telemetry RUN --mcap`` starts at the record's ``started`` (whole seconds: the ``runs``
answer carries nothing finer).

The writer keeps zstd chunks of at most :data:`CHUNK_BYTES`; a SIGKILLed service leaves a file
without its summary and footer: ``mcap.stream_reader.StreamReader`` (or ``mcap recover``)
still reads every complete chunk, the seeking reader refuses it. Errors are logged once and
counted, never raised: the CSV stays the record of the run.
"""

from __future__ import annotations

import calendar
import importlib
import json
import logging
import operator
import os
import re
import threading
import time
from pathlib import Path
from typing import Any, BinaryIO, Sequence

import numpy as np

from rakcd.core.columns import DIAGNOSTICS, TIMING, describe
from rakcd.daemon.service.telemetry import frames

log = logging.getLogger("rakcd.telemetry")

MCAP_NAME = "telemetry.mcap"
CHUNK_BYTES = 256 * 1024  # ~1 s of a 6-joint job run at 2 ms
PROFILE = ""              # no ROS profile: plain JSON channels
#: the diagnostics' and the timing columns' descriptions in the channels' schemas
DIAG_UNITS = {k: describe(k) for k in DIAGNOSTICS}
TIMING_UNITS = {k: describe(k) for k in TIMING}
LOG_SCHEMA = {  # Foxglove's foxglove.Log, so its Log panel shows the events
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                       "nsec": {"type": "integer", "minimum": 0}}},
        "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}}}
LEVEL_INFO, LEVEL_WARNING, LEVEL_ERROR = 2, 3, 4
AWAIT_ROWS = 500          # rows held for the start instant at most (1 s at 2 ms)
START_CAUSES = ("JOB_STARTED", "MOVEJ_STARTED")

_missing_logged = False


_NONFINITE = re.compile(r":-?(?:nan|inf)\b")


def _key(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"


class Channel:
    """One topic: its schema and how a CSV-ordered row becomes its JSON message text."""

    def __init__(self, topic: str, schema_name: str, schema: dict[str, Any], template: str,
                 cols: list[int]) -> None:
        self.topic, self.schema_name, self.schema = topic, schema_name, schema
        self.template, self.cols = template, cols
        self._pick = operator.itemgetter(*cols)
        self.id = 0

    def message(self, row: Sequence[float], finite: bool = True) -> bytes:
        """The JSON text of one row (floats; ``finite`` False when some are NaN or inf)."""
        vals = self._pick(row)
        text = self.template % (vals if isinstance(vals, tuple) else (vals,))
        if not finite:  # %g gives nan/inf: JSON's null (every value follows a ':')
            text = _NONFINITE.sub(":null", text)
        return text.encode()


def _num(desc: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": desc}


def _object(title: str, fields: list[tuple[str, Any]], desc: str = "") -> dict[str, Any]:
    s: dict[str, Any] = {"type": "object", "properties": dict(fields)}
    if title:
        s["title"] = title
    if desc:
        s["description"] = desc
    return s


def _builder(title: str, desc: str, parts: list[tuple[str, Any]]
             ) -> tuple[dict[str, Any], str, list[int]]:
    """parts: (key, column) for a number or (key, [(subkey, column, description)]) for an object."""
    props: list[tuple[str, Any]] = []
    tmpl: list[str] = []
    cols: list[int] = []
    for key, what in parts:
        if isinstance(what, list):
            props.append((key, _object("", [(k, _num(d)) for k, _, d in what])))
            tmpl.append(f'"{key}":{{' + ",".join(f'"{k}":%.10g' for k, _, _ in what) + "}")
            cols += [c for _, c, _ in what]
        else:
            c, d = what
            props.append((key, {"type": "integer", "description": d} if key == "cycle"
                          else _num(d)))
            tmpl.append(f'"{key}":%d' if key == "cycle" else f'"{key}":%.10g')
            cols.append(c)
    return _object(title, props, desc), "{" + ",".join(tmpl) + "}", cols


def channels_for(columns: Sequence[str], row_names: Sequence[str] | None = None,
                 row_units: Sequence[str] | None = None) -> list[Channel]:
    """The channels of a run from its telemetry columns (:func:`.telemetry.columns_for`)."""
    ix = {c: i for i, c in enumerate(columns)}
    cyc = ("cycle", (ix["cycle"], "control cycle of the loop"))
    joints = sorted((int(c[6:]), i) for c, i in ix.items() if re.fullmatch(r"q_cmd_\d+", c))
    out = []
    sch, tm, cols = _builder("rakcd.SetPoint", "joint set-point sent to the servo this cycle", [
        cyc, ("t_s", (ix["t"], "trajectory time reached, s")),
        ("rate", (ix["rate"], "trajectory rate (1 running, 0 held)")),
        ("q_cmd_rad", [(f"j{j}", i, f"joint {j}, rad") for j, i in joints])])
    out.append(Channel("/rakcd/setpoint", "rakcd.SetPoint", sch, tm, cols))
    meas = [(f"j{j}", ix[f"q_meas_{j}"], f"joint {j}, rad") for j, _ in joints
            if f"q_meas_{j}" in ix]
    parts_fb: list[tuple[str, Any]] = [cyc, ("q_meas_rad", meas)]
    follow = [(f"j{j}", ix[f"follow_err_{j}"], f"joint {j}: set-point answered - measured, rad")
              for j, _ in joints if f"follow_err_{j}" in ix]
    if follow:
        parts_fb.append(("follow_err_rad", follow))
    sch, tm, cols = _builder("rakcd.Feedback", "joints the servo measured (the latest FEEDBACK; "
                             "null when none arrived) and the joint following error", parts_fb)
    out.append(Channel("/rakcd/feedback", "rakcd.Feedback", sch, tm, cols))
    m = sum(1 for c in columns if re.fullmatch(r"xd_\d+", c))
    if m:
        names = list(row_names or [])
        units = list(row_units or [])
        keys: list[str] = []
        for r in range(m):
            base = _key(names[r]) if r < len(names) else f"row{r + 1}"
            unit = units[r] if r < len(units) else ""
            k = f"{base}_{_key(unit)}" if unit else base
            keys.append(k if k not in keys else f"{k}_{r + 1}")
        desc = [f"{names[r] if r < len(names) else f'row {r + 1}'}, "
                f"{units[r] if r < len(units) else 'SI'}" for r in range(m)]
        parts: list[tuple[str, Any]] = [cyc]
        for what in ("xd", "x", "err_cmd", "err_meas"):
            if f"{what}_1" in ix:
                parts.append((what, [(keys[r], ix[f"{what}_{r + 1}"], desc[r]) for r in range(m)]))
        sch, tm, cols = _builder("rakcd.Posture", "posture rows: desired xd, the controller's "
                                 "x = f(theta) and its error err_cmd = xd - x (eq 33), the arm's "
                                 "error err_meas from the measured joints", parts)
        out.append(Channel("/rakcd/posture", "rakcd.Posture", sch, tm, cols))
    diag = [(k, (ix[k], d)) for k, d in DIAG_UNITS.items() if k in ix]
    if diag:
        sch, tm, cols = _builder("rakcd.Diagnostics", "controller diagnostics (null when not "
                                 "computed at this run's diagnostics level)", [cyc] + diag)
        out.append(Channel("/rakcd/diagnostics", "rakcd.Diagnostics", sch, tm, cols))
    timing = [(k, (ix[k], d)) for k, d in TIMING_UNITS.items() if k in ix]
    sch, tm, cols = _builder("rakcd.LoopTiming", "the real-time loop's timing this cycle",
                             [cyc] + timing)
    out.append(Channel("/rakcd/timing", "rakcd.LoopTiming", sch, tm, cols))
    return out


def run_events(meta: dict[str, Any], start_ns: int, end_ns: int) -> list[tuple[int, int, str]]:
    """(time ns, foxglove level, message) of a run record: its start, its end and any fault."""
    rid = meta.get("run_id", "?")
    what = f"job {meta.get('name')} ({meta.get('job_id')})" if meta.get("kind") == "job" \
        else str(meta.get("name") or meta.get("kind") or "")
    text = f"run {rid} started: {what}, robot {meta.get('robot')}"
    if meta.get("period_s"):
        text += f", period {float(meta['period_s']) * 1000:g} ms"
    ev = [(start_ns, LEVEL_INFO, text)]
    outcome = meta.get("outcome")
    if outcome is None or outcome == "running":
        return ev
    level = {"completed": LEVEL_INFO, "stopped": LEVEL_WARNING}.get(str(outcome), LEVEL_ERROR)
    text = f"run {rid} ended: {outcome}, {meta.get('cycles')} cycles"
    if meta.get("err_cmd_mm_max") is not None:
        text += f", max position error {meta['err_cmd_mm_max']} mm (controller's)"
    if meta.get("err_meas_mm_max") is not None:
        text += f", {meta['err_meas_mm_max']} mm (measured)"
    if meta.get("detail"):
        text += f"; {meta['detail']}"
    ev.append((end_ns, level, text))
    if meta.get("rows_lost"):
        ev.append((end_ns, LEVEL_ERROR, f"{meta['rows_lost']} telemetry rows lost"))
    if meta.get("telemetry_error"):
        ev.append((end_ns, LEVEL_ERROR, f"telemetry write error: {meta['telemetry_error']}"))
    return ev


def start_ns_of(meta: dict[str, Any]) -> int:
    """The run's start, ns since the epoch: ``started_unix_ns`` or else ``started`` (seconds)."""
    ns = meta.get("started_unix_ns")
    if isinstance(ns, int) and ns > 0:
        return ns
    try:
        return calendar.timegm(time.strptime(str(meta.get("started")),
                                             "%Y-%m-%dT%H:%M:%SZ")) * 1_000_000_000
    except ValueError:
        return 0


class McapRun:
    """One run's MCAP file. Rows arrive in CSV column order (:meth:`append`); the run record
    closes it (:meth:`close`). Never raises: errors are logged once and counted."""

    def __init__(self, path: Path, columns: Sequence[str], meta: dict[str, Any],
                 await_start: bool = False, files: dict[str, str] | None = None) -> None:
        """``await_start``: hold the first rows (at most :data:`AWAIT_ROWS`) until the loop's
        MOVING event gives the run's start instant (:meth:`state_event`), else use the
        record's ``started_unix_ns``."""
        self.path = Path(path)
        self.columns = list(columns)
        self.meta = dict(meta)
        self.start_ns = start_ns_of(meta)
        self.channels = channels_for(columns, meta.get("row_names"), meta.get("row_units"))
        self._wall = self.columns.index("wall_s")
        self._cycle = self.columns.index("cycle")
        self._writer: Any = None
        self._f: BinaryIO | None = None
        self._log_ch = 0
        self.rows = 0
        self.errors = 0
        self.last_error = ""  # the OS's words for the first failure
        self.last_ns = self.start_ns
        self._seq = 0
        self._event_ns = self.start_ns  # the latest event (the end is logged after it)
        self._lock = threading.Lock()  # rows come from the pump, state events from the pump
        # and from the service's other threads (a loop that died)
        self._held: list[np.ndarray] | None = [] if await_start else None
        self.start_source = "record"
        self.frames = frames.for_run(self.meta, self.columns, files)
        self._tf_ch = 0

    def _open(self) -> None:
        from mcap.writer import CompressionType, Writer  # the mcap extra

        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        self._f = os.fdopen(os.open(self.path, flags, 0o640), "wb")
        w = Writer(self._f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="rakcd")
        for ch in self.channels:
            sid = w.register_schema(ch.schema_name, "jsonschema", json.dumps(ch.schema).encode())
            ch.id = w.register_channel(ch.topic, "json", sid)
        sid = w.register_schema("foxglove.Log", "jsonschema", json.dumps(LOG_SCHEMA).encode())
        self._log_ch = w.register_channel("/rakcd/events", "json", sid)
        if self.frames is not None:
            sid = w.register_schema("foxglove.FrameTransforms", "jsonschema",
                                    json.dumps(frames.FRAME_TRANSFORMS_SCHEMA).encode())
            self._tf_ch = w.register_channel(frames.TF_TOPIC, "json", sid)
            sid = w.register_schema("std_msgs/String", "jsonschema",
                                    json.dumps(frames.STRING_SCHEMA).encode())
            ch = w.register_channel(frames.DESCRIPTION_TOPIC, "json", sid)
            w.add_message(ch, self.start_ns, self.frames.description(), self.start_ns)
        w.add_metadata("rakcd.core.motion.runs", {k: json.dumps(v) if not isinstance(v, str) else v
                                     for k, v in self.meta.items()})
        w.add_metadata("rakcd.time", {"start_unix_ns": str(self.start_ns),
                                      "start_source": self.start_source})
        self._writer = w

    def ensure_open(self) -> None:
        """Create the file (channels, schemas, the run's metadata and start event) if not yet."""
        if self._writer is None:
            self._open()
            self._log(self.start_ns, *run_events(self.meta, self.start_ns, 0)[0][1:])

    def _failed(self, exc: BaseException, n: int) -> None:
        self.errors += n
        self.last_error = getattr(exc, "strerror", None) or str(exc)
        if self.errors == n:
            log.error("MCAP telemetry %s failed: %s (the CSV goes on)", self.path, exc)

    def append(self, vals: np.ndarray) -> None:
        """Rows (CSV column order, SI) -> one message per channel per row."""
        if not len(vals) or self.errors:
            return
        with self._lock:
            if self._held is not None:
                self._held.append(vals)
                if sum(len(a) for a in self._held) < AWAIT_ROWS:
                    return
                self._release()          # no MOVING event in time: the record's start
            else:
                self._append(vals)

    def _release(self) -> None:
        held, self._held = self._held or [], None
        for a in held:
            self._append(a)

    def _append(self, vals: np.ndarray) -> None:
        try:
            self.ensure_open()
            w = self._writer
            wall = self._wall
            finite = np.isfinite(vals).all(axis=1).tolist()
            for r, ok in zip(vals.tolist(), finite):
                t = max(self.start_ns + int(round(r[wall] * 1e9)), self.last_ns)
                self.last_ns = t
                self._seq += 1
                for ch in self.channels:
                    w.add_message(ch.id, t, ch.message(r, ok), t, self._seq)
                tf = self.frames.message(r, t) if self.frames is not None else None
                if tf is not None:
                    w.add_message(self._tf_ch, t, tf, t, self._seq)
            self.rows += len(vals)
        except Exception as exc:  # noqa: BLE001 - telemetry must never stop the run
            self._failed(exc, len(vals))

    def state_event(self, state: str, cause: str, fault: dict[str, Any] | None,
                    since_s: float | None) -> None:
        """A state change of the daemon during the run (its time ``since_s``, s since the
        epoch, from the loop's event) on the events channel: ERROR for FAULT, with its message."""
        if self.errors:
            return
        text = f"state {state} ({cause})"
        if state == "FAULT" and fault:
            joint = fault.get("joint")
            text += f": {fault.get('message', '')}" + (f" (joint {joint})" if joint else "")
        level = LEVEL_ERROR if state == "FAULT" else (
            LEVEL_WARNING if state in ("HELD", "STOPPING") else LEVEL_INFO)
        t = int((since_s or 0.0) * 1e9)
        with self._lock:
            if self._held is not None and state == "MOVING" and cause in START_CAUSES \
                    and t > 0:
                self.start_ns = self.last_ns = self._event_ns = t   # the loop's start instant
                self.start_source = "loop MOVING event"
                self._release()
            t = max(t, self.start_ns)
            try:
                self.ensure_open()
                self._log(t, level, text)
                self._event_ns = max(self._event_ns, t)
            except Exception as exc:  # noqa: BLE001
                self._failed(exc, 1)

    def _log(self, t_ns: int, level: int, text: str) -> None:
        msg = {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
               "level": level, "message": text, "name": "rakcd", "file": "", "line": 0}
        self._writer.add_message(self._log_ch, t_ns, json.dumps(msg).encode(), t_ns)

    def close(self, meta: dict[str, Any] | None = None) -> None:
        """Write the end of the run (from its final record ``meta``), the summary; close."""
        with self._lock:
            if self._held is not None:
                self._release()
            self._close(meta)

    def _close(self, meta: dict[str, Any] | None) -> None:
        if self._writer is None:
            return
        try:
            if meta is not None and not self.errors:
                for t, level, text in run_events(dict(self.meta, **meta), self.start_ns,
                                                 self.last_ns)[1:]:
                    self._log(max(t, self.last_ns, self._event_ns), level, text)
            self._writer.finish()
        except Exception as exc:  # noqa: BLE001
            self._failed(exc, 1)
        finally:
            self._writer = None
            if self._f is not None:
                try:
                    self._f.close()
                except OSError:
                    pass
                self._f = None


def for_run(path: Path, columns: Sequence[str], meta: dict[str, Any],
            files: dict[str, str] | None = None) -> McapRun | None:
    """An :class:`McapRun` beside a run's CSV (``files``: those stored with its job, for the
    robot's frames), or None (logged once) without the mcap package."""
    global _missing_logged
    try:
        importlib.import_module("mcap.writer")
    except ImportError as exc:
        if not _missing_logged:
            _missing_logged = True
            log.warning("runs are recorded as CSV only, no telemetry.mcap: the mcap package is "
                        "not installed (%s; pip install 'rakcd[mcap]')", exc)
        return None
    return McapRun(path, columns, meta, await_start=True, files=files)


def export(path: Path, columns: Sequence[str], rows: Sequence[Sequence[Any]],
           meta: dict[str, Any]) -> int:
    """Write rows (CSV column order; None for a missing value) of a recorded run as MCAP at
    ``path`` (replaced). Returns the number of rows written; raises OSError or ImportError."""
    importlib.import_module("mcap.writer")  # an ImportError names the missing extra

    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    tmp.unlink(missing_ok=True)
    out = McapRun(tmp, columns, meta)
    out.ensure_open()
    page = 4096
    for k in range(0, len(rows), page):
        a = np.asarray([[np.nan if v is None else v for v in r] for r in rows[k:k + page]],
                       dtype=float)
        out.append(a)
    out.close(meta)
    if out.errors:
        tmp.unlink(missing_ok=True)
        raise OSError(f"cannot write {path}: see the log")
    os.replace(tmp, path)
    return out.rows
