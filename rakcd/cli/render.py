"""Text for humans: status blocks, the `rakc watch` frame, tables and progress bars.

Pure functions of the daemon's JSON (docs/INTERFACES.md section 4); every field is read
defensively so an older or newer daemon still renders. Angles are shown in degrees, lengths
in mm, times in s and loop timings in microseconds, each labelled.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

#: States (name by code) as in the contract; used when only a code is sent.
STATE_NAMES = {0: "DISCONNECTED", 1: "CONNECTING", 2: "IDLE", 3: "MOVING",
               4: "STOPPING", 5: "FAULT", 6: "HELD"}
#: ANSI colour per state for terminals.
_STATE_COLOUR = {"IDLE": "32", "MOVING": "36", "STOPPING": "33", "HELD": "33",
                 "FAULT": "1;31", "DISCONNECTED": "31", "CONNECTING": "33"}


def state_name(st: dict[str, Any]) -> str:
    """The state's name from a status/event object ('?' if absent)."""
    name = st.get("state")
    if isinstance(name, str) and name:
        return name
    code = st.get("state_code")
    return STATE_NAMES.get(code, "?") if isinstance(code, int) else "?"


def colour(text: str, code: str, enabled: bool) -> str:
    """Wrap `text` in an ANSI SGR sequence when `enabled`."""
    return f"\x1b[{code}m{text}\x1b[0m" if enabled else text


def progress_bar(frac: float | None, width: int = 30) -> str:
    """`[#########.........]` for a fraction in [0, 1] (clamped; None -> empty bar)."""
    if frac is None or not math.isfinite(frac):
        frac = 0.0
    frac = min(1.0, max(0.0, frac))
    full = int(round(frac * width))
    return "[" + "#" * full + "." * (width - full) + "]"


def _num(v: Any, fmt: str = ".1f", unit: str = "") -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    return f"{v:{fmt}}{unit}"


def fmt_us(v: Any) -> str:
    """Microseconds as 'N us', or 'N.N ms' from 1000 us up; '-' if missing."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    return f"{v / 1000:.2f} ms" if v >= 1000 else f"{v:.0f} us"


def fmt_deg(values: Any) -> str:
    """A joint vector in degrees, fixed width."""
    if not isinstance(values, Sequence) or isinstance(values, str):
        return "-"
    return " ".join(f"{_num(v, '8.2f')}" for v in values) + "  deg"


def run_lines(run: dict[str, Any] | None, width: int = 28) -> list[str]:
    """The running trajectory in lines of at most 68 characters (80 with the 12-column label):
    id and name; time, progress bar and rate; the position error now and its maximum so far,
    the controller's (``err_cmd``, from the set-points) and the arm's (``err_meas``, from the
    measured joints); the largest joint following error so far."""
    if not run:
        return ["no run"]
    prog = run.get("progress")
    if not isinstance(prog, (int, float)):
        t, d = run.get("t"), run.get("duration")
        prog = (t / d) if isinstance(t, (int, float)) and isinstance(d, (int, float)) and d > 0 else None
    pct = _num(100 * prog, ".0f", "%") if isinstance(prog, (int, float)) else "-"
    if run.get("kind") == "live":   # no end: the time it has been running, no progress bar
        timing = f"live for {_num(run.get('t'), '.2f')} s  rate {_num(run.get('rate'), '.2f')}"
    else:
        timing = (f"t {_num(run.get('t'), '.2f')}/{_num(run.get('duration'), '.2f')} s  "
                  f"{progress_bar(prog, width)} {pct:>4}  rate {_num(run.get('rate'), '.2f')}")
    return [f"{run.get('run_id', '?')}  {run.get('name', '')}"[:68], timing,
            ] + (["now -  (a joint move has no posture rows)"] if run.get("kind") == "movej" else [
            f"commanded now {_num(run.get('err_cmd_mm'), '.3f', ' mm')}  "
            f"max {_num(run.get('err_cmd_mm_max'), '.3f', ' mm')}{_deg_max(run, 'cmd')}",
            f"measured  now {_num(run.get('err_meas_mm'), '.3f', ' mm')}  "
            f"max {_num(run.get('err_meas_mm_max'), '.3f', ' mm')}{_deg_max(run, 'meas')}",
            f"following max {_worst_joint(run.get('follow_err_deg_max'))}"])


def _deg_max(run: dict[str, Any], kind: str) -> str:
    """``, 0.012 deg`` (the angle rows' largest error) when the run has angle rows, else ''."""
    v = run.get(f"err_{kind}_deg_max")
    return f", {_num(v, '.3f', ' deg')}" if isinstance(v, (int, float)) else ""


def _worst_joint(values: Any) -> str:
    """The largest of per-joint values (deg) and its joint, or '-'."""
    if not isinstance(values, Sequence) or isinstance(values, str):
        return "-"
    known = [(v, j + 1) for j, v in enumerate(values) if isinstance(v, (int, float))]
    if not known:
        return "-"
    v, j = max(known)
    return f"{v:.3f} deg (joint {j})"


def run_line(run: dict[str, Any] | None, width: int = 28) -> str:
    """:func:`run_lines` on one line."""
    return "  ".join(run_lines(run, width))


def loop_lines(loop: dict[str, Any] | None) -> list[str]:
    """Loop statistics, one kind per line (each under 68 characters): cycles and overruns,
    wake-up lateness, compute, round trip, link counters."""
    if not loop:
        return ["-"]
    late = loop.get("lateness_us") or {}
    comp = loop.get("compute_us") or {}
    rtt = loop.get("rtt_us") or {}
    return [f"cycles {loop.get('cycles', '-')}  overruns >0.5 ms "
            f"{loop.get('overruns_over_0_5ms', '-')} >1 ms {loop.get('overruns_over_1ms', '-')}",
            f"lateness median {fmt_us(late.get('median'))} p99 {fmt_us(late.get('p99'))} "
            f"p99.9 {fmt_us(late.get('p999'))} max {fmt_us(late.get('max'))}",
            f"compute median {fmt_us(comp.get('median'))} p99 {fmt_us(comp.get('p99'))}",
            f"round trip median {fmt_us(rtt.get('median'))} p99 {fmt_us(rtt.get('p99'))}",
            f"frames sent {loop.get('frames_sent', '-')}  bad frames {loop.get('bad_frames', '-')}  "
            f"missed feedback {loop.get('missed_feedback', '-')}"]


def fault_text(fault: Any) -> str:
    """`CODE (joint N): message` for a fault object, '' for none."""
    if not fault:
        return ""
    if not isinstance(fault, dict):
        return str(fault)
    j = fault.get("joint")
    joint = f" (joint {j})" if isinstance(j, int) and j >= 0 else ""
    msg = fault.get("message") or ""
    return f"{fault.get('code', '?')}{joint}{': ' + msg if msg else ''}"


def status_lines(st: dict[str, Any], tty: bool = False) -> list[str]:
    """The `rakc status` block."""
    name = state_name(st)
    cause = st.get("cause")
    lines = [f"state:      {colour(name, _STATE_COLOUR.get(name, '0'), tty)}"
             + (f"  (cause: {cause})" if cause else "")]
    f = fault_text(st.get("fault"))
    if f:
        lines.append(f"fault:      {colour(f, '31', tty)}")
    link = st.get("link") or {}
    if link:
        conn = "connected" if link.get("connected") else "not connected"
        ident = link.get("servo_identity")
        lines.append(f"link:       {link.get('port', '-')}  {conn}"
                     + (f"  servo: {ident}" if ident else ""))
    lines.append(f"joints:     {fmt_deg(st.get('joints_deg'))}")
    lines.append(f"commanded:  {fmt_deg(st.get('commanded_deg'))}")
    speed = st.get("speed_pct")
    if isinstance(speed, (int, float)) and speed < 100.0:
        lines.append(f"speed:      {speed:g} % (the jobs' speed override: rakc speed)")
    rl = run_lines(st.get("run"))
    lines.append(f"run:        {rl[0]}")
    lines += [f"{'error:' if k == 1 else '':<12}{x}" for k, x in enumerate(rl[1:])]
    ll = loop_lines(st.get("loop"))
    lines.append(f"loop:       {ll[0]}")
    lines += [f"            {x}" for x in ll[1:]]
    return lines


def watch_frame(ev: dict[str, Any], tty: bool, columns: int = 120) -> list[str]:
    """The lines of one `rakc watch` redraw, each cut to `columns` so none wraps."""
    out = []
    for line in status_lines(ev, tty):
        if "\x1b[" not in line and len(line) > columns:
            line = line[: max(1, columns - 1)] + "~"
        out.append(line)
    return out


def watch_plain(ev: dict[str, Any]) -> str:
    """One plain `key=value` line per event for pipes and logs (no ANSI)."""
    run = ev.get("run") or {}
    loop = ev.get("loop") or {}
    late = loop.get("lateness_us") or {}
    parts = [time.strftime("%H:%M:%S"), f"state={state_name(ev)}"]
    if run:
        prog = run.get("progress") if run.get("kind") != "live" else None   # live: no end
        parts += [f"run={run.get('run_id', '?')}", f"t_s={_num(run.get('t'), '.3f')}",
                  f"progress_pct={_num(100 * prog, '.1f') if isinstance(prog, (int, float)) else '-'}",
                  f"err_cmd_mm={_num(run.get('err_cmd_mm'), '.3f')}",
                  f"err_cmd_max_mm={_num(run.get('err_cmd_mm_max'), '.3f')}",
                  f"err_meas_mm={_num(run.get('err_meas_mm'), '.3f')}",
                  f"err_meas_max_mm={_num(run.get('err_meas_mm_max'), '.3f')}",
                  f"rate={_num(run.get('rate'), '.2f')}"]
    parts += [f"cycles={loop.get('cycles', '-')}",
              f"late_p99_us={_num(late.get('p99'), '.0f')}",
              f"late_max_us={_num(late.get('max'), '.0f')}",
              f"overruns_1ms={loop.get('overruns_over_1ms', '-')}",
              f"bad_frames={loop.get('bad_frames', '-')}"]
    f = fault_text(ev.get("fault"))
    if f:
        parts.append(f"fault={f!r}")
    return " ".join(parts)


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """A left-aligned plain-text table (two spaces between columns)."""
    cells = [[str(h) for h in headers]] + [["-" if c is None else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells]
