"""The real-time loop's cycle driven in this process, on a fake clock, against a scripted servo
on a real pty: for the tests and benches that look inside a cycle (what it allocates, what it
imports, which system calls it makes) without the deadline's sleeps.

:class:`LoopRig` builds the loop exactly as its process does (:class:`~rakcd.daemon.loop.loop.Loop`
with its channel to a service end held here, the shared block, the link opened on a pty's
slave), and :meth:`LoopRig.cycle` runs one period: the loop's cycle in its order (commands,
FEEDBACK, the supervisor, the frame written, the telemetry row, the status block, the events),
then :class:`FakeServo` answers every frame on the pty's master as a conforming servo would
(HELLO_ACK, FEEDBACK; a SETPOINT followed exactly). :meth:`LoopRig.start_job` compiles a job
file as the service does and sends it over the channel.
"""

from __future__ import annotations

import os
import termios
import tty
from pathlib import Path
from typing import Any

import numpy as np

import protocol as P
from rakcd.daemon.config.load import Config
from rakcd.daemon.loop.loop import Loop
from rakcd.daemon.loop.process import preload
from rakcd.daemon.service.looplink import loop_settings
from rakcd.io.jobs import load_job
from rakcd.io.robots import load_robot
from rakcd.ipc.channel import Channel, pair
from rakcd.ipc.messages import StartJob
from rakcd.ipc.samples import compile_job
from rakcd.ipc.shm import SharedBlock
from rakcd.rtsys.notify import Notifier


class FakeServo:
    """A conforming servo of ``robot``'s joints on the pty master ``fd``: follows each accepted
    SETPOINT exactly, answers every frame (6.4)."""

    def __init__(self, fd: int, robot: Any, q0: tuple[float, ...]) -> None:
        self.fd = fd
        self.robot = robot
        self.n = int(robot.servo_joints)
        self.q = tuple(float(x) for x in q0)
        self.applied = 0
        self.status = 0
        self.seq = 0
        self.decoder = P.Decoder()
        self.frames = 0

    def serve(self) -> None:
        """Answer whatever the loop wrote since the last call."""
        try:
            data = os.read(self.fd, 1 << 16)
        except BlockingIOError:
            return
        for msg in self.decoder.feed(data):
            self.frames += 1
            self._answer(msg)

    def _answer(self, msg: P.Message) -> None:
        self.seq += 1
        r = self.robot
        if isinstance(msg, P.Hello):
            out: P.Message = P.HelloAck(
                seq=self.seq, accepted=True, n_joints=self.n, period_us=msg.period_us,
                q_min=tuple(r.q_min), q_max=tuple(r.q_max), qd_max=tuple(r.qd_max),
                miss_limit=10, identity="fake servo", qdd_max=tuple(r.qdd_max))
            self.status = int(P.Status.CONFIGURED)
        else:
            if isinstance(msg, P.Enable):
                self.status = int(P.Status.CONFIGURED | P.Status.ENABLED)
            elif isinstance(msg, P.Reset):
                self.status = int(P.Status.CONFIGURED)
            elif isinstance(msg, P.Hold) and self.status & P.Status.ENABLED:
                self.status |= int(P.Status.HOLDING)
            elif isinstance(msg, P.Setpoint) and self.status & P.Status.ENABLED:
                self.q, self.applied = msg.q, msg.cycle
                self.status &= ~int(P.Status.HOLDING)
            out = P.Feedback(seq=self.seq, applied_cycle=self.applied, q=self.q,
                             status=self.status)
        os.write(self.fd, P.encode_frame(out))


class LoopRig:
    """One loop on a pty and a fake clock (``config``: daemon settings, e.g. ``loop_backend``)."""

    def __init__(self, robot: str = "puma562", q0: tuple[float, ...] | None = None,
                 **config: Any) -> None:
        self.master, slave = os.openpty()
        for fd in (self.master, slave):
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[3] &= ~termios.ECHO
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self._slave = slave
        port = os.ttyname(slave)
        self.cfg = loop_settings(Config(port=port, robot=robot, **config))
        self.robot = load_robot(robot)
        self.n = int(self.robot.servo_joints)
        preload(self.cfg.loop_backend)          # what the loop process loads before it runs
        svc, loop_end = pair()
        self.service = Channel(svc, blocking=True)
        self.shm = SharedBlock.create(self.n)
        self.loop = Loop(self.cfg, self.robot, self.n, Channel(loop_end, blocking=False),
                         self.shm, Notifier({}), None)
        self.servo = FakeServo(self.master, self.robot, q0 if q0 is not None else (0.0,) * self.n)
        self.now = 1_000_000_000
        self.period_ns = self.loop.period_ns

    def cycle(self) -> None:
        """One period of the loop on the fake clock, then the servo's answers."""
        self.loop_cycle()
        self.servo.serve()

    def loop_cycle(self) -> None:
        """The loop's part of one period on the fake clock (what the real-time thread does)."""
        self.now += self.period_ns
        loop = self.loop
        loop._cycle(self.now, 0.0)
        loop._publish(self.now)
        loop._send_events()

    def until(self, pred: Any, most: int = 2000) -> int:
        """Cycles until ``pred(loop)``; returns how many (AssertionError after ``most``)."""
        for k in range(most):
            if pred(self.loop):
                return k
            self.cycle()
        raise AssertionError(f"not reached in {most} cycles: state {self.loop.sup.state.name}")

    def prepare_job(self, path: str | Path) -> tuple[StartJob, int]:
        """The service's part: the job file ``path`` compiled from the servo's joints, as the
        StartJob message and its samples' memfd (:meth:`send` them)."""
        job = load_job(str(path))
        n = int(job.robot.n)
        theta0 = np.asarray(self.servo.q[:n], dtype=float)
        plan, fd = compile_job(job, theta0, self.cfg.period_s)
        return StartJob(id=1, plan=plan, serial=1, run_id="rig", theta0=tuple(self.servo.q)), fd

    def send(self, msg: Any, fd: int | None = None) -> None:
        """A message to the loop, as the service sends it (it is taken at the next cycle)."""
        try:
            self.service.send(msg, fds=[fd] if fd is not None else None)
        finally:
            if fd is not None:
                os.close(fd)

    def start_job(self, path: str | Path) -> None:
        """Compile the job file ``path`` and send it to the loop."""
        self.send(*self.prepare_job(path))

    def close(self) -> None:
        self.loop.link.close()
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.service.close()
        self.loop.chan.close()

    def __enter__(self) -> "LoopRig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
