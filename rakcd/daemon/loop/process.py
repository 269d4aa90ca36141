"""The real-time process: its entry (argv, the start message, real-time set-up), then the loop.

Started by the service process (:mod:`rakcd.daemon.service.service`) as ``python -m
rakcd.daemon.loop.process`` with two inherited descriptors (three with the gate): the command
channel (:mod:`rakcd.ipc.channel`) and the shared memory (:mod:`rakcd.ipc.shm`). Its first
message, :class:`~rakcd.ipc.messages.Init`, carries the loop's settings and the robot model.
The loop itself is :class:`~.loop.Loop`.

Imports: the standard library, numpy, pyserial, :mod:`protocol`, the controller core and the
modules of this package that are pure (no YAML, no scipy, no JSON of client data), all at the
top, so they are loaded before memory is locked with ``mlockall(MCL_CURRENT | MCL_FUTURE |
MCL_ONFAULT)`` (:func:`preload` then warms numpy's linear algebra and the compiled path). The
only other thread is started for a pyserial URL port (``socket://``): its connect can block for
seconds, so it runs at normal priority off the loop and ends at once.

If this process dies, the servo's watchdog brakes the arm after its miss limit and the service
reports it.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # 6x6 matrices: BLAS threads only add latency

import argparse  # noqa: E402
import gc  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402

import numpy as np  # noqa: E402

from rakcd.compiled import backend as fastpath  # noqa: E402
from rakcd.daemon.loop.loop import Loop  # noqa: E402
from rakcd.ipc.channel import Channel, ChannelClosed  # noqa: E402
from rakcd.ipc.messages import Init, Log, LoopUp  # noqa: E402
from rakcd.ipc.shm import SharedBlock  # noqa: E402
from rakcd.rtsys.notify import Notifier  # noqa: E402
from rakcd.rtsys.sched import set_nice, setup_loop_thread  # noqa: E402

log = logging.getLogger("rakcd")


class ChannelLogHandler(logging.Handler):
    """Log records go to the service process as :class:`~rakcd.ipc.messages.Log` messages (never
    to a file here)."""

    def __init__(self, channel: Channel) -> None:
        super().__init__()
        self.channel = channel

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            if record.exc_info:
                text += "\n" + "".join(traceback.format_exception(*record.exc_info)).rstrip()
            if not self.channel.closed:
                self.channel.send(Log(level=record.levelno, name=record.name, text=text))
                if not self.channel.backlog:
                    return
                # queued: the service is not reading (stuck, or killed and not yet noticed):
                # say it on stderr too, so that it is not lost with the queue
        except Exception:
            pass
        try:  # no service: straight to stderr, best effort
            os.write(2, f"rakcd-loop: {logging.getLevelName(record.levelno)} "
                        f"{record.getMessage()}\n".encode(errors="replace"))
        except OSError:
            pass


def preload(backend: str) -> str:
    """Warm what runs need (numpy's linear algebra, the compiled kernels) before memory is locked;
    returns the controller path, for the log."""
    a = np.eye(6) + 0.01 * np.ones((6, 6))
    np.linalg.solve(a, np.ones(6))
    np.linalg.pinv(a[:4])
    np.linalg.svd(a)
    np.linalg.det(a)
    np.linalg.eigvalsh(a)
    if backend != "compiled":
        return "controller: numpy reference path (loop_backend numpy)"
    if fastpath.available():            # imports the C extension: mapped before memory is locked
        return "controller: compiled fast path (C kernels)"
    return f"controller: numpy reference path ({fastpath.unavailable()})"


def main(argv: list[str] | None = None) -> int:
    """Entry of the real-time process (started by the service, never by hand)."""
    ap = argparse.ArgumentParser(prog="rakcd-loop")
    ap.add_argument("--channel-fd", type=int, required=True)
    ap.add_argument("--shm-fd", type=int, required=True)
    ap.add_argument("--gate-fd", type=int, default=None)
    ns = ap.parse_args(argv)
    chan = Channel(socket.socket(fileno=ns.channel_fd), blocking=True)
    chan.sock.settimeout(30.0)
    try:
        got = chan.recv()
    except (ChannelClosed, OSError) as exc:
        print(f"rakcd-loop: no start message from the service: {exc}", file=sys.stderr)
        return 2
    init = got[0] if got else None
    if not isinstance(init, Init):
        print(f"rakcd-loop: the service's first message is {type(init).__name__}, not Init",
              file=sys.stderr)
        return 2
    chan.sock.settimeout(None)
    chan.sock.setblocking(False)
    chan.blocking = False
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(ChannelLogHandler(chan))
    root.setLevel(init.log_level)
    cfg = init.settings
    if init.nice is not None:  # the service runs niced (service_nice); the loop does not
        try:
            set_nice(init.nice)
        except OSError as exc:
            log.warning("cannot restore the loop's nice value %d: %s", init.nice, exc)
    shm = SharedBlock(ns.shm_fd, init.n_servo)
    shm.prefault()
    path = preload(cfg.loop_backend)
    log.info("%s", path)
    gate = (Channel(socket.socket(fileno=ns.gate_fd), blocking=False)
            if ns.gate_fd is not None else None)
    loop = Loop(cfg, init.robot, init.n_servo, chan, shm, Notifier(init.notify_env), gate)

    def on_signal(signum: int, _frame: object) -> None:
        loop.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # the full collection before SCHED_FIFO: at FIFO it would hold its
    # CPU from everything else there, a pty's kernel thread included
    gc.collect()
    rt = setup_loop_thread(cfg.sched_fifo, cfg.fifo_priority, cfg.mlockall, cfg.cpu)
    loop.link.loop_cpu = rt.cpu
    chan.send(LoopUp(pid=os.getpid(), rt=rt.as_dict(), controller_path=path))
    gc.freeze()
    gc.disable()
    try:
        return loop.run()
    except Exception:
        log.exception("control loop crashed")
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
