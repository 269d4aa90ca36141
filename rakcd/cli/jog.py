"""`rakc jog`: move the arm's joints or its tool with the keyboard, in the daemon's live mode.

The terminal is put in cbreak mode (keys arrive one by one, Ctrl-C still interrupts). Each key
of a pair moves one joint (or one tool axis) one way while it is held, as a **deadman**: a
terminal sends no key-up, only the key again at its repeat rate (after a first delay, typically
250-660 ms), so the first press moves for ``--repeat-delay`` seconds, and once repeats arrive
the jog stops :data:`REPEAT_GAP_S` after the last one (the daemon then decelerates within the
joint acceleration limits). ``--latch`` keeps a press going for ``--hold`` seconds, renewed by
each repeat. Commands are streamed at 100 Hz (zero velocity when no key is held), so the
daemon's command timeout halts the arm if rakc dies. The status line (cut to the terminal's
width) shows the mode and frame, the jog, the speed, the daemon's live status (NO_WARNING,
JOINT_BOUND, ...) and the joints. Tool-mode jogs move along the base's axes, or the tool's
(``f`` toggles, ``--frame``).

Keys::

    q/a w/s e/d r/f t/g y/h u/j   joint 1..7 +/-   (tool mode: x y z rx ry rz +/-)
    m  joint <-> tool mode        space  stop the jog
    +/-  speed x2 / x0.5          x (or Ctrl-C)  stop live mode and quit
    o  tool mode: base <-> tool frame

:mod:`rakcd.cli.teach` reuses :class:`Jog` and adds a key that records a waypoint.
"""
from __future__ import annotations

import argparse
import os
import select
import shutil
import sys
import termios
import time
import tty
from typing import Any, Callable, TextIO

from rakcd.cli.common import ExitCode, _client
from rakcd.client import Client

POS_KEYS = "qwertyu"
NEG_KEYS = "asdfghj"
TOOL_AXES = ("x", "y", "z", "rx", "ry", "rz")
RATE_HZ = 100.0
STATUS_EVERY = 10  # ticks between two status requests (10 Hz)
#: once the key repeats, the jog stops this long after its last repeat (s): above the slowest
#: common repeat interval (about 30 Hz; 15 Hz terminals still renew within it)
REPEAT_GAP_S = 0.07


class Jog:
    """The state of a keyboard jog: mode, the key held, speeds; pure (no terminal, no socket).

    Deadman (the default): a press moves for ``repeat_delay_s`` (the terminal's wait before it
    repeats a held key); a repeat of the same key within that time means the key is held, and
    from then on the jog stops REPEAT_GAP_S after the last repeat. ``latch``: each press keeps
    the jog going for ``hold_s``."""

    def __init__(self, n: int, speed_deg_s: float = 10.0, speed_mm_s: float = 20.0,
                 hold_s: float = 0.6, tool: bool = False, latch: bool = False,
                 repeat_delay_s: float = 0.6, frame: str = "base") -> None:
        self.n = n
        self.speed_deg_s = speed_deg_s
        self.speed_mm_s = speed_mm_s
        self.hold_s = hold_s
        self.tool = tool
        self.latch = latch
        self.repeat_delay_s = repeat_delay_s
        self.frame = frame
        self.axis: int | None = None
        self.sign = 0
        self.last_key = 0.0
        self.repeating = False   # the held key has repeated at least once

    def key(self, ch: str, now: float) -> str | None:
        """Take one key; returns "quit", "stop", "mode" or another action name, or None."""
        if ch in POS_KEYS or ch in NEG_KEYS:
            i = POS_KEYS.index(ch) if ch in POS_KEYS else NEG_KEYS.index(ch)
            limit = len(TOOL_AXES) if self.tool else self.n
            if i < limit:
                sign = 1 if ch in POS_KEYS else -1
                same = (self.axis, self.sign) == (i, sign) and self.active(now)
                self.repeating = same
                self.axis, self.sign, self.last_key = i, sign, now
            return "jog"
        if ch == " ":
            self.axis, self.sign = None, 0
            return "stop"
        if ch == "m":
            self.axis, self.sign, self.tool = None, 0, not self.tool
            return "mode"
        if ch == "o":
            self.axis, self.sign = None, 0
            self.frame = "tool" if self.frame == "base" else "base"
            return "frame"
        if ch == "+":
            self.speed_deg_s, self.speed_mm_s = self.speed_deg_s * 2, self.speed_mm_s * 2
            return "speed"
        if ch == "-":
            self.speed_deg_s, self.speed_mm_s = self.speed_deg_s / 2, self.speed_mm_s / 2
            return "speed"
        if ch in ("x", "\x1b", "\x04"):
            return "quit"
        return None

    def active(self, now: float) -> bool:
        """A key is held (deadman) or its press still counts (latch) at ``now``."""
        if self.axis is None:
            return False
        if self.latch:
            window = self.hold_s
        else:
            window = REPEAT_GAP_S if self.repeating else self.repeat_delay_s
        return now - self.last_key <= window

    def command(self, now: float) -> dict[str, Any]:
        """The live_cmd arguments of this tick (zero velocity when no key is held)."""
        on = self.active(now)
        if self.tool:
            lin, ang = [0.0] * 3, [0.0] * 3
            if on and self.axis is not None:
                if self.axis < 3:
                    lin[self.axis] = self.sign * self.speed_mm_s
                else:
                    ang[self.axis - 3] = self.sign * self.speed_deg_s
            return {"linear_mm_s": lin, "angular_deg_s": ang, "frame": self.frame}
        v = [0.0] * self.n
        if on and self.axis is not None:
            v[self.axis] = self.sign * self.speed_deg_s
        return {"joints_deg_s": v}

    def label(self, now: float) -> str:
        if not self.active(now) or self.axis is None:
            return "-"
        name = TOOL_AXES[self.axis] if self.tool else f"j{self.axis + 1}"
        return f"{name}{'+' if self.sign > 0 else '-'}"

    def status_line(self, st: dict[str, Any], now: float, extra: str = "") -> str:
        live = ((st.get("run") or {}).get("live") or {}).get("status") or st.get("state")
        joints = " ".join(f"{x:.1f}" for x in (st.get("joints_deg") or []))
        speed = (f"{self.speed_mm_s:g} mm/s {self.speed_deg_s:g} deg/s" if self.tool
                 else f"{self.speed_deg_s:g} deg/s")
        mode = f"tool ({self.frame} frame)" if self.tool else "joint"
        line = f"jog {mode} | {self.label(now)} | {speed} | {live} | {joints} deg"
        return line + (f" | {extra}" if extra else "")


def fit(line: str, width: int | None = None) -> str:
    """``line`` cut to the terminal's width (one column left free, so it never wraps), with "..."
    where it was cut; ``width`` for tests, else the terminal's (80 when unknown)."""
    w = width if width is not None else shutil.get_terminal_size((80, 24)).columns
    w = max(w - 1, 4)
    return line if len(line) <= w else line[:w - 3] + "..."


def run_jog(args: argparse.Namespace, on_key: Callable[[str, Client, dict], str | None] | None = None,
            out: TextIO | None = None) -> int:
    """The jog loop on the terminal; ``on_key(ch, client, status)`` sees keys Jog does not use
    (teach records with it) and returns a note for the status line."""
    out = out or sys.stdout
    fd = sys.stdin.fileno()
    with _client(args) as c:
        st = c.status()
        n = len(st.get("joints_deg") or [])
        jog = Jog(n, args.speed_deg_s, args.speed_mm_s, args.hold, args.tool, latch=args.latch,
                  repeat_delay_s=args.repeat_delay, frame=args.frame)
        res = c.live_start()
        out.write(f"live mode (run {res.get('run_id')}): q/a w/s e/d r/f t/g y/h u/j jog, "
                  f"m mode, o frame, space stop, +/- speed, x quit\n")
        out.flush()
        saved = termios.tcgetattr(fd) if os.isatty(fd) else None
        if saved is not None:
            tty.setcbreak(fd)
        note = ""
        try:
            t0 = time.monotonic()
            k = 0
            while True:
                k += 1
                tick = t0 + k / RATE_HZ
                quit_ = False
                while True:
                    wait = tick - time.monotonic()
                    r, _, _ = select.select([fd], [], [], max(0.0, wait))
                    if not r:
                        break
                    data = os.read(fd, 64)
                    if not data:
                        quit_ = True
                        break
                    now = time.monotonic()
                    for ch in data.decode(errors="replace"):
                        action = jog.key(ch, now)
                        if action == "quit":
                            quit_ = True
                        elif action is None and on_key is not None:
                            note = on_key(ch, c, st) or note
                if quit_:
                    break
                now = time.monotonic()
                c.live(wait=False, **jog.command(now))
                if k % STATUS_EVERY == 0:
                    st = c.status()
                    if st.get("state") != "MOVING":
                        out.write(f"\r\x1b[K{fit(jog.status_line(st, now, note))}\n")
                        out.write(f"live mode ended: state {st.get('state')} "
                                  f"({st.get('cause')})\n")
                        return ExitCode.FAULT if st.get("state") == "FAULT" else ExitCode.OK
                    out.write(f"\r\x1b[K{fit(jog.status_line(st, now, note))}")
                    out.flush()
        except KeyboardInterrupt:
            pass
        finally:
            if saved is not None:
                termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        c.flush_live()
        c.stop()
        st = c.wait_idle(timeout=10.0)
        out.write(f"\r\x1b[K{fit(jog.status_line(st, time.monotonic(), note))}\n"
                  f"stopped: state {st.get('state')} ({st.get('cause')})\n")
        out.flush()
    return ExitCode.FAULT if st.get("state") == "FAULT" else ExitCode.OK


def cmd_jog(args: argparse.Namespace) -> int:
    return run_jog(args)


