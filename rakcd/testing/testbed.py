"""A test bench in a temporary directory: sim-puma on a pty and rakcd driving it.

Used by the tests, ``rakc demo`` and ``bench/bench_loop.py``::

    from rakcd.testing.testbed import Testbed
    with Testbed(sim_args=["--start-deg=10,0,0,0,0,0"]) as tb:   # waits until rakcd is IDLE
        print(tb.request("status")["result"]["state"])      # -> IDLE
        tb.call("movej", joints_deg=[10, 0, 0, 0, 0, 0], duration_s=1.0)
        tb.wait_state("IDLE")

Everything lives in one temporary directory: the pty link (``servo``), the control socket
(``rakcd.sock``), the state directory (``state/``) and both processes' logs. Leaving the
``with`` block kills both processes (SIGTERM, then SIGKILL after a grace period) and removes
the directory (``keep=True`` keeps it). Both processes are real: the bytes cross a kernel pty.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Sequence

import yaml

from rakcd.errors import RakcdError

READY_LINE = "sim-puma: ready"


class TestbedError(RakcdError, RuntimeError):
    """A process of the bench did not come up or a request failed; the text says which."""


class RequestFailed(TestbedError):
    """rakcd answered ``ok: false``; ``code`` and ``message`` are the daemon's."""

    def __init__(self, cmd: str, error: dict[str, Any]) -> None:
        self.code = error.get("code")
        self.message = error.get("message")
        super().__init__(f"{cmd}: {self.code}: {self.message}")


def stop_process(p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int | None:
    """Signal ``p`` (if it still runs), wait up to ``timeout`` s, then SIGKILL; returns its exit code."""
    if p.poll() is None:
        try:
            p.send_signal(sig)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5.0)
    return p.returncode


def gate_pid(rakcd_pid: int) -> int | None:
    """The pid of rakcd's gate process (its child running rakcd.daemon.gate.process), or None."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == rakcd_pid and b"rakcd.daemon.gate.process" in cmd:
            return int(d.name)
    return None


def _python_env(extra: dict[str, str] | None) -> dict[str, str]:
    env = dict(os.environ)
    repo = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    # A bench must not talk to the caller's systemd unless asked (env knob).
    for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        env.pop(k, None)
    if extra:
        env.update(extra)
    return env


def _drain(stream: Any) -> None:
    try:
        while stream.read(65536):
            pass
    except (OSError, ValueError):
        pass


class JsonLinesClient:
    """A minimal blocking JSON-lines client of the control socket (one connection)."""
    def __init__(self, path: str, timeout: float = 30.0) -> None:
        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        self._sock.connect(path)
        self._file = self._sock.makefile("rb")
        self._id = 0
        self._lock = threading.Lock()

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request and return the whole response object.

        If the daemon closed this connection for idleness (client_idle_timeout_s), reconnect once.
        """
        with self._lock:
            self._id += 1
            line = (json.dumps({"id": self._id, "cmd": cmd, **args}) + "\n").encode()
            try:
                self._sock.sendall(line)
                resp = self.read()
            except TimeoutError:
                raise  # never send a request twice: the first may still be served
            except (OSError, TestbedError):
                resp = None
            if resp is None or (resp.get("id") is None and "client_idle_timeout_s" in str(resp.get("error"))):
                self._reconnect()
                self._sock.sendall(line)
                resp = self.read()
            return resp

    def _reconnect(self) -> None:
        timeout = self._sock.gettimeout()
        self.close()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        self._sock.connect(self.path)
        self._file = self._sock.makefile("rb")

    def send_raw(self, data: bytes) -> None:
        self._sock.sendall(data)

    def read(self) -> dict[str, Any]:
        raw = self._file.readline()
        if not raw:
            raise TestbedError(f"rakcd closed the connection on {self.path}")
        return json.loads(raw)

    def close(self) -> None:
        try:
            self._file.close()
        finally:
            self._sock.close()

    def __enter__(self) -> "JsonLinesClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: seconds of an unasked-for FAULT after which Testbed.wait_state gives up (a FAULT is latched)
FAULT_LATCHED_S = 2.0
#: words of a watchdog fault in rakcd's log (see Testbed.watchdog_faults)
WATCHDOG_FAULT_WORDS = ("COMM_TIMEOUT", "no FEEDBACK from the servo")
#: the watchdog fault lines of every Testbed closed in this process (tests' conftest reads it)
WATCHDOG_FAULT_LINES: list[str] = []


#: a following-error fault this soon (s) after the loop logged a late wake-up is the stall's
STALL_FOLLOWING_S = 1.0


def _stamp(line: str) -> float | None:
    try:
        return datetime.strptime(line[:23], "%Y-%m-%dT%H:%M:%S.%f").replace(tzinfo=timezone.utc).timestamp()
    except ValueError:
        return None


def watchdog_fault_lines(log_text: str) -> list[str]:
    """The lines of a rakcd log that latched a fault of a host stall: a 20 ms watchdog fault, or
    a following-error fault within STALL_FOLLOWING_S after a late wake-up the loop logged, or
    before a watchdog fault (the arm fell behind the set-points while the host held the loop,
    the pty or the servo back; a stall the servo had shows only as its COMM_TIMEOUT after it)."""
    out, stall_t = [], None
    following: list[tuple[float | None, str]] = []
    watchdog_t: list[float] = []
    for ln in log_text.splitlines():
        if "woke" in ln and "(a host stall)" in ln:
            stall_t = _stamp(ln)
        elif "FAULT" in ln and any(w in ln for w in WATCHDOG_FAULT_WORDS):
            if "FAULT:" in ln:
                out.append(ln)
            t = _stamp(ln)
            if t is not None:
                watchdog_t.append(t)
        elif "FAULT:" in ln and "following error" in ln:
            t = _stamp(ln)
            if "(a stall of the servo, the line or the host)" in ln:   # the servo said it missed periods
                out.append(ln)
            elif t is not None and stall_t is not None and 0.0 <= t - stall_t <= STALL_FOLLOWING_S:
                out.append(ln)
            else:
                following.append((t, ln))
    for t, ln in following:
        if t is not None and any(0.0 <= w - t <= STALL_FOLLOWING_S for w in watchdog_t):
            out.append(ln)
    return out


#: the benches open now (Testbeds, or another bench with watchdog_faults(), tests/e2e/test_hil_socat.py)
LIVE: "weakref.WeakSet[Testbed]" = weakref.WeakSet()


class Testbed:
    """sim-puma on a pty + rakcd on that link, in a temporary directory.

    Args:
        sim_args: extra ``sim-puma`` options (fault flags, ``--start-deg``...).
        rakcd_args: extra ``rakcd`` options (``--feedback-mode measured``, ``--no-sched-fifo``...).
        env: extra environment for both processes (e.g. NOTIFY_SOCKET for rakcd only: use
            ``rakcd_env``).
        rakcd_env: extra environment for rakcd only.
        config: settings written to a YAML file passed with ``--config``.
        wait_state: state to wait for after start (None: only wait for the socket).
        base_dir: parent of the temporary directory (default the system temp dir).
        keep: keep the directory on exit (its path is ``tb.dir``).
        timeout: seconds to wait for each process to come up.
        miss_limit: sim-puma's ``--miss-limit`` (consecutive missed 2 ms periods before the
            servo faults COMM_TIMEOUT). Default None: sim-puma's own default, the protocol's
            (10 periods = 20 ms). A test that widens it must say why at that line.
        following_error_deg: rakcd's ``--following-error-deg``. Default None: rakcd's default
            (2 deg). Ignored if rakcd_args sets it.
    """
    __test__ = False  # not a pytest test class

    def __init__(self, sim_args: Sequence[str] = (), rakcd_args: Sequence[str] = (),
                 env: dict[str, str] | None = None, rakcd_env: dict[str, str] | None = None,
                 config: dict[str, Any] | None = None, wait_state: str | None = "IDLE",
                 base_dir: str | Path | None = None, keep: bool = False,
                 timeout: float = 30.0, start_sim: bool = True,
                 miss_limit: int | None = None,
                 following_error_deg: float | None = None) -> None:
        self.sim_args = list(sim_args)
        if os.geteuid() == 0 and not any(a.startswith("--rt-priority") for a in sim_args):
            # A servo board keeps its own period whatever the PC does: run the emulator
            # SCHED_FIFO (below rakcd's loop, 50) where permitted, as one would on a bench.
            self.sim_args += ["--rt-priority=40"]
        if miss_limit is not None and not any(a.startswith("--miss-limit") for a in sim_args):
            self.sim_args += [f"--miss-limit={miss_limit}"]
        self.rakcd_args = list(rakcd_args)
        if following_error_deg is not None and not any(
                a.startswith("--following-error-deg") for a in rakcd_args):
            self.rakcd_args += [f"--following-error-deg={following_error_deg:g}"]
        cpu = os.environ.get("RAKCD_TESTBED_CPU")
        if cpu and not any(a.startswith("--cpu") for a in self.rakcd_args):
            # parallel test workers: each worker's loops on a CPU of its own (tests/conftest.py)
            self.rakcd_args += [f"--cpu={cpu}"]
        self.env = dict(env or {})
        self.rakcd_env = dict(rakcd_env or {})
        self.config = config
        self.wait_state_name = wait_state
        self.base_dir = base_dir
        self.keep = keep
        self.timeout = timeout
        self.start_sim_on_enter = start_sim
        self.dir: Path = Path()
        self.link = ""
        self.socket = ""
        self.state_dir = ""
        self.sim: subprocess.Popen | None = None
        self.rakcd: subprocess.Popen | None = None
        self._client: JsonLinesClient | None = None
        self._sim_logs: list[Path] = []
        self._sim_count = 0

    # ------------------------------------------------------------------ lifecycle

    #: prefix of the bench's temporary directory
    DIR_PREFIX = "rakcd-tb-"

    def _make_link(self) -> str:
        """The serial link rakcd opens (here the emulator's own pty link name)."""
        return str(self.dir / "servo")

    def __enter__(self) -> "Testbed":
        LIVE.add(self)
        self.dir = Path(tempfile.mkdtemp(prefix=self.DIR_PREFIX, dir=self.base_dir))
        self.socket = str(self.dir / "rakcd.sock")
        self.state_dir = str(self.dir / "state")
        try:
            self.link = self._make_link()
            if self.start_sim_on_enter:
                self.start_sim()
            self.start_rakcd()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def watchdog_faults(self) -> list[str]:
        """rakcd's log lines that latched a 20 ms watchdog fault (COMM_TIMEOUT at the servo,
        FEEDBACK_TIMEOUT here): what this VM's host stalls cause now and then."""
        try:
            text = self.rakcd_log()
        except OSError:
            return []
        return watchdog_fault_lines(text)

    def close(self) -> None:
        """Kill both processes and remove the directory (unless keep)."""
        try:
            WATCHDOG_FAULT_LINES.extend(self.watchdog_faults())
        except Exception:  # never let the record keeping break a test's cleanup
            pass
        LIVE.discard(self)
        if self._client is not None:
            try:
                self._client.close()
            except OSError:
                pass
            self._client = None
        self.stop_rakcd()
        self.kill_sim()
        if not self.keep and self.dir and self.dir.exists():
            shutil.rmtree(self.dir, ignore_errors=True)

    # ------------------------------------------------------------------ sim-puma

    def start_sim(self, extra_args: Sequence[str] | None = None) -> subprocess.Popen:
        """Start sim-puma on the link and wait for its ready line."""
        if self.sim is not None and self.sim.poll() is None:
            raise TestbedError("sim-puma is already running")
        self._sim_count += 1
        log = self.dir / f"sim-puma-{self._sim_count}.log"
        self._sim_logs.append(log)
        args = self.sim_args if extra_args is None else list(extra_args)
        cmd = [sys.executable, "-m", "sim_puma.main", "--pty", self.link, *args]
        with open(log, "wb") as errf:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errf,
                                    env=_python_env(self.env), start_new_session=True)
        self.sim = proc
        deadline = time.monotonic() + self.timeout
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        buf = b""
        while time.monotonic() < deadline:
            try:
                chunk = proc.stdout.read()
            except (BlockingIOError, OSError):
                chunk = None
            if chunk:
                buf += chunk
                if READY_LINE.encode() in buf:
                    # Keep draining its stdout so it can never block on a full pipe.
                    os.set_blocking(proc.stdout.fileno(), True)
                    threading.Thread(target=_drain, args=(proc.stdout,), daemon=True).start()
                    return proc
            if proc.poll() is not None:
                raise TestbedError(f"sim-puma exited with {proc.returncode}: "
                                   f"{log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.02)
        self.kill_sim()
        raise TestbedError(f"sim-puma printed no ready line within {self.timeout:g} s")

    def kill_sim(self, sig: int = signal.SIGKILL) -> None:
        """Kill sim-puma (SIGKILL by default: the servo vanishes)."""
        p, self.sim = self.sim, None
        if p is None:
            return
        stop_process(p, sig)
        if p.stdout is not None:
            try:
                p.stdout.close()
            except OSError:
                pass

    def sim_log(self) -> str:
        return "\n".join(p.read_text(errors="replace") for p in self._sim_logs if p.exists())

    # ------------------------------------------------------------------ rakcd

    def rakcd_command(self) -> list[str]:
        cmd = [sys.executable, "-m", "rakcd.daemon.main", "--port", self.link,
               "--socket", self.socket, "--state-dir", self.state_dir]
        if self.config is not None:

            cfg_path = self.dir / "rakcd.yaml"
            cfg_path.write_text(yaml.safe_dump(self.config))
            cmd += ["--config", str(cfg_path)]
        return cmd + self.rakcd_args

    @property
    def rakcd_log_path(self) -> Path:
        return self.dir / "rakcd.log"

    def rakcd_log(self) -> str:
        try:
            return self.rakcd_log_path.read_text(errors="replace")
        except OSError:
            return ""

    def start_rakcd(self, wait_state: str | None | bool = True) -> subprocess.Popen:
        """Start rakcd and wait for its socket (and for ``wait_state``)."""
        if wait_state is True:
            wait_state = self.wait_state_name
        env = _python_env(self.env)
        env.update(self.rakcd_env)
        with open(self.rakcd_log_path, "ab") as errf:
            self.rakcd = subprocess.Popen(self.rakcd_command(), stdout=errf, stderr=errf,
                                          env=env, start_new_session=True)
        deadline = time.monotonic() + self.timeout
        while True:
            if self.rakcd.poll() is not None:
                raise TestbedError(f"rakcd exited with {self.rakcd.returncode}:\n"
                                   f"{self.rakcd_log()[-3000:]}")
            try:
                self._client = JsonLinesClient(self.socket)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise TestbedError(f"rakcd did not listen on {self.socket} within "
                                       f"{self.timeout:g} s:\n{self.rakcd_log()[-3000:]}")
                time.sleep(0.01)
        if wait_state:
            self.wait_state(wait_state, timeout=max(1.0, deadline - time.monotonic()))
        return self.rakcd

    def stop_rakcd(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        """Signal rakcd, wait for it (SIGKILL after ``timeout``); returns its exit code."""
        if self._client is not None:
            try:
                self._client.close()
            except OSError:
                pass
            self._client = None
        p, self.rakcd = self.rakcd, None
        if p is None:
            return None
        return stop_process(p, sig, timeout)

    # ------------------------------------------------------------------ client

    @property
    def client(self) -> JsonLinesClient:
        if self._client is None:
            self._client = JsonLinesClient(self.socket)
        return self._client

    def connect(self) -> JsonLinesClient:
        """A new, separate connection (e.g. for subscribe); close it yourself."""
        return JsonLinesClient(self.socket)

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send a request; return the whole response ``{"id", "ok", "result"|"error"}``."""
        return self.client.request(cmd, **args)

    def call(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send a request; return its result or raise RequestFailed."""
        resp = self.request(cmd, **args)
        if not resp.get("ok"):
            raise RequestFailed(cmd, resp.get("error") or {})
        return resp["result"]

    def status(self) -> dict[str, Any]:
        return self.call("status")

    def wait_state(self, *states: str, timeout: float = 30.0, poll: float = 0.02) -> dict[str, Any]:
        """Poll status until its state is one of ``states``; return that status.

        A FAULT that is not asked for and lasts :data:`FAULT_LATCHED_S` is latched (only a
        reset clears it): the wait fails then, naming the fault, rather than at ``timeout``.
        """
        deadline = time.monotonic() + timeout
        st: dict[str, Any] = {}
        fault_since: float | None = None
        while (now := time.monotonic()) < deadline:
            st = self.status()
            if st["state"] in states:
                return st
            if st["state"] != "FAULT":
                fault_since = None
            elif fault_since is None:
                fault_since = now
            elif now - fault_since >= FAULT_LATCHED_S:
                raise TestbedError(f"state FAULT (cause {st.get('cause')}, fault {st.get('fault')}"
                                   f"), latched, while waiting for {'/'.join(states)}\n"
                                   f"--- rakcd log ---\n{self.rakcd_log()[-3000:]}")
            time.sleep(poll)
        raise TestbedError(f"state {st.get('state')} (cause {st.get('cause')}, fault "
                           f"{st.get('fault')}) is not {'/'.join(states)} after {timeout:g} s\n"
                           f"--- rakcd log ---\n{self.rakcd_log()[-3000:]}")

    def wait_until(self, pred: Any, timeout: float = 30.0, poll: float = 0.02,
                   what: str = "condition", stop_on_fault: bool = True) -> dict[str, Any]:
        """Poll status until ``pred(status)`` is true; return that status. A fault latched during
        the wait (not one latched before it) ends the wait at once with TestbedError, unless
        ``stop_on_fault`` is False: the condition would otherwise be waited for until the timeout."""
        deadline = time.monotonic() + timeout
        st: dict[str, Any] = {}
        faulted_before: bool | None = None
        while time.monotonic() < deadline:
            st = self.status()
            if pred(st):
                return st
            if faulted_before is None:
                faulted_before = st.get("state") == "FAULT"
            elif stop_on_fault and not faulted_before and st.get("state") == "FAULT":
                raise TestbedError(f"state FAULT (cause {st.get('cause')}, fault {st.get('fault')}), "
                                   f"latched while waiting for {what}")
            time.sleep(poll)
        raise TestbedError(f"{what} not reached after {timeout:g} s; last status state "
                           f"{st.get('state')} fault {st.get('fault')}")

    def upload_file(self, path: str | Path, name: str | None = None) -> dict[str, Any]:
        """Upload a job file (YAML or CSV by extension); returns the response."""
        p = Path(path)
        fmt = "csv" if p.suffix.lower() == ".csv" else "yaml"
        return self.request("upload", name=name or p.name, format=fmt, content=p.read_text())

    def subscribe(self, every: int = 25) -> Iterator[dict[str, Any]]:
        """Yield telemetry events on a new connection (stop iterating to close it)."""
        c = self.connect()
        try:
            first = c.request("subscribe", every=every)
            if not first.get("ok"):
                raise RequestFailed("subscribe", first.get("error") or {})
            while True:
                yield c.read()
        finally:
            c.close()
