"""The typed messages between the daemon's processes (rakcd/ipc/messages.py), in process.

Every message kind crosses the real channel pair (:func:`rakcd.ipc.channel.pair`) and arrives as
itself, with its descriptors; each receiver dispatches on the message's class and refuses, never
crashes on, what it does not know: the loop's commands (UNKNOWN_COMMAND, descriptors closed), the
gate's channel in the loop (only stop, hold, estop), the service's pump (logged).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import logging
import math
import os
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.motion.live import LiveLimits, Mode
from rakcd.core.motion.runs import JobRun
from rakcd.daemon.config.load import Config
from rakcd.daemon.loop.commands import Commands
from rakcd.daemon.loop.gatecmds import GateChannel
from rakcd.daemon.loop.linkio import LinkSide
from rakcd.daemon.loop.stats import LoopStats
from rakcd.daemon.loop.supervisor.supervisor import Supervisor
from rakcd.daemon.service.checker import parse
from rakcd.daemon.service.checkerpool import CheckerPool
from rakcd.daemon.service.handlers.live import DEFAULT_LIVE_JOB
from rakcd.daemon.service.looplink import LoopLink, loop_settings
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.storage import StorageHealth
from rakcd.daemon.service.store import Store
from rakcd.io.jobs import load_job
from rakcd.io.robots import load_robot
from rakcd.ipc import messages as M
from rakcd.ipc.channel import Channel, pair
from rakcd.ipc.codes import PRIORITY_COMMANDS, Cause, ErrorCode, RequestError, State
from rakcd.ipc.samples import samples_needed, write_samples
from rakcd.ipc.shm import HIST_NAMES, hist_bins
from rakcd.rtsys.notify import Notifier

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
Q0 = (0.1, -0.2, 0.3, 0.0, 0.5, 0.0)
ABSTRACT = (M.Message, M.Request)


def _job_plan() -> M.JobPlan:
    job = load_job(EXAMPLES / "ex1_case_a_100ms.yaml")
    posture = job.posture()
    return M.JobPlan(name=job.name, posture=posture, criterion=job.make_criterion(),
                     params=job.params, theta0=np.asarray(job.theta0, float),
                     duration=float(job.duration), period=job.params.period, m=posture.m,
                     n_samples=samples_needed(float(job.duration), job.params.period),
                     row_names=tuple(job.row_names), row_units=tuple(job.row_units))


def _live_plan() -> M.LivePlan:
    job = parse("live", "yaml", DEFAULT_LIVE_JOB, "puma562", None)
    r = job.robot
    limits = LiveLimits(q_min=r.q_min, q_max=r.q_max, qd_max=r.qd_max, qdd_max=r.qdd_max,
                        timeout_s=0.2, angular_speed=math.radians(60.0))
    return M.LivePlan(name=job.name, posture=job.posture(), criterion=job.make_criterion(),
                      params=job.params, theta0=np.asarray(Q0), period=0.002, limits=limits,
                      row_names=tuple(job.row_names), row_units=tuple(job.row_units))


def _examples() -> list[M.Message]:
    """One of each message kind, as the daemon sends it."""
    fault = {"code": "ESTOP", "cause": "ESTOP", "message": "emergency stop requested",
             "joint": None, "servo_code": None, "time": "2024-01-01T00:00:00Z"}
    limits = {"q_min": [-3.0] * 6, "q_max": [3.0] * 6, "qd_max": [1.0] * 6, "qdd_max": None}
    return [
        M.Init(settings=loop_settings(Config()), robot=load_robot("puma562"), n_servo=6,
               notify_env={"NOTIFY_SOCKET": "/run/x"}, log_level=logging.INFO, nice=None),
        M.StartJob(id=1, plan=_job_plan(), serial=3, run_id="r3", theta0=Q0),
        M.MoveJ(id=2, serial=4, run_id="r4", theta0=Q0, q_to=(0.0,) * 6, duration=1.5),
        M.LiveStart(id=3, plan=_live_plan(), serial=5, run_id="r5", theta0=Q0),
        M.LiveCmd(serial=5, mode=int(Mode.TWIST), values=(0.01, 0, 0, 0, 0, 0.1), rx_ns=123, seq=7),
        M.Stop(id=4), M.Hold(id=5), M.Resume(id=6), M.Reset(id=7), M.Estop(id=8),
        M.ResetStats(id=9), M.Shutdown(id=10), M.SetSpeed(id=11, speed=0.5),
        M.Reply(id=4, ok=True, result={"state": "STOPPING"}),
        M.LoopUp(pid=42, rt={"fifo": True, "cpu": 1}, controller_path="controller: numpy"),
        M.Log(level=logging.WARNING, name="rakcd", text="link lost: EIO"),
        M.StateChanged(state=State.FAULT, cause=Cause.ESTOP, fault=fault, since=1.7e9),
        M.ServoLinked(identity="sim-puma", limits=limits, miss_limit=10),
        M.RunFinished(serial=3, run_id="r3", outcome="completed", cause="MOTION_DONE",
                      detail=None, cycles=500, t_reached=1.0, error_mm_max=0.0123),
        M.JointAbsorbed(run_id="r3", joint=4, angle_deg=12.5, t_s=0.8, text="joint 4 stuck"),
        M.GateUp(pid=43, rt="SCHED_FIFO 10"),
        M.GateStats(served=3, handed=1),
        M.HandOver(buf=b'{"cmd": "status"}\n'),
        M.LoopChannel(),
    ]


#: the message kinds that carry a descriptor
WITH_FD = (M.StartJob, M.HandOver, M.LoopChannel)


def _same(a: object, b: object) -> None:
    """Equal field by field (a plan's objects: by their class and numbers)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, (M.JobPlan, M.LivePlan)):
            _same(x, y)
        elif isinstance(x, np.ndarray):
            assert np.array_equal(x, y), f.name
        elif f.name in ("posture", "criterion", "params", "limits", "robot"):
            assert type(x) is type(y), f.name
        else:
            assert x == y, f.name


def test_every_message_kind_has_an_example() -> None:
    kinds = {obj for obj in vars(M).values()
             if isinstance(obj, type) and issubclass(obj, M.Message) and obj not in ABSTRACT}
    assert kinds == {type(m) for m in _examples()}


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_each_message_crosses_the_channel_pair_as_itself(msg: M.Message) -> None:
    a, b = pair()
    sender, receiver = Channel(a, blocking=True), Channel(b, blocking=False)
    fds = []
    if isinstance(msg, WITH_FD):
        fds = [os.memfd_create("t")]
        os.write(fds[0], b"samples")
    try:
        assert sender.send(msg, fds)
        (got, got_fds), = receiver.poll()
        _same(msg, got)
        assert len(got_fds) == len(fds)
        for fd in got_fds:
            assert os.pread(fd, 7, 0) == b"samples"
            os.close(fd)
    finally:
        for fd in fds:
            os.close(fd)
        sender.close()
        receiver.close()


def test_messages_are_frozen() -> None:
    stop = M.Stop(id=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(stop, "id", 2)
    assert dataclasses.replace(stop, id=2) == M.Stop(id=2)


def test_the_gate_asks_for_exactly_the_priority_commands() -> None:
    assert tuple(M.PRIORITY_REQUESTS) == PRIORITY_COMMANDS
    assert all(issubclass(k, M.Request) for k in M.PRIORITY_REQUESTS.values())


def test_loop_settings_take_each_setting_of_its_name() -> None:
    """Every field of :class:`LoopSettings` is the config's setting of that name (distinct values,
    so no two are swapped)."""
    cfg = Config(port="/dev/ttyS3", baud=1_000_000, period_s=0.004, spin_us=150.0,
                 connect_timeout_s=1.5, reconnect_interval_s=0.7, feedback_timeout_s=0.12,
                 following_error_deg=2.5, following_error_cycles=4, absorb_stuck_joint=True,
                 stop_time_s=0.6, feedback_mode="measured", with_velocity=True,
                 loop_backend="compiled", sched_fifo=False, fifo_priority=40, mlockall=False, cpu=1)
    s = loop_settings(cfg)
    for f in dataclasses.fields(M.LoopSettings):
        assert getattr(s, f.name) == getattr(cfg, f.name), f.name


def test_a_refusal_reply_raises_the_request_error_it_was() -> None:
    r = M.Reply.refusal(3, RequestError(ErrorCode.BAD_STATE, "cannot hold: state is IDLE"))
    with pytest.raises(RequestError) as e:
        r.value()
    assert e.value.code == ErrorCode.BAD_STATE and e.value.message == "cannot hold: state is IDLE"
    assert M.Reply(id=3, ok=True, result={"run_id": "x"}).value() == {"run_id": "x"}


# ------------------------------------------------------------------------------ the loop's side


def _commands() -> tuple[Commands, Supervisor]:
    cfg = loop_settings(Config())
    sup = Supervisor(cfg, load_robot("puma562"), 6)
    stats = LoopStats(np.zeros((len(HIST_NAMES), hist_bins()), np.int64))
    return Commands(sup, LinkSide(cfg, sup, 6), stats, lambda: None, cfg.period_s, 6), sup


def _closed(fd: int) -> bool:
    try:
        os.fstat(fd)
    except OSError:
        return True
    return False


def test_the_loop_refuses_an_unknown_message_and_closes_its_descriptors() -> None:
    commands, _ = _commands()
    fd = os.memfd_create("t")
    reply = commands.answer(M.GateStats(served=1, handed=0), [fd], 0)
    assert isinstance(reply, M.Reply) and not reply.ok and reply.id is None
    assert reply.error["code"] == "UNKNOWN_COMMAND" and "GateStats" in reply.error["message"]
    assert _closed(fd)
    reply = commands.answer({"op": "stop", "id": 5}, [], 0)  # not a message at all
    assert reply.error["code"] == "UNKNOWN_COMMAND"


def test_a_refused_run_closes_its_samples_descriptor() -> None:
    commands, _ = _commands()
    plan = _job_plan()
    fd = os.memfd_create("samples")
    write_samples(fd, _trajectory(), plan.n_samples, plan.period, plan.m)
    reply = commands.answer(M.StartJob(id=7, plan=plan, serial=1, run_id="r1", theta0=Q0), [fd], 0)
    assert reply == M.Reply(id=7, ok=False, error=reply.error)
    assert reply.error["code"] == "NOT_CONNECTED" and "no joint feedback" in reply.error["message"]
    assert _closed(fd)


def _trajectory():
    job = load_job(EXAMPLES / "ex1_case_a_100ms.yaml")
    traj = job.make_trajectory()
    traj.bind(JobRun(job, theta0=job.theta0, period=job.params.period).x0)
    return traj


def test_requests_are_answered_by_class_and_live_commands_not_at_all() -> None:
    commands, sup = _commands()
    assert commands.answer(M.Stop(id=1), [], 0) == M.Reply(id=1, ok=True, result={"state": "DISCONNECTED"})
    reply = commands.answer(M.Hold(id=2), [], 0)
    assert reply.error == {"code": "BAD_STATE", "message": "cannot hold: state is DISCONNECTED "
                                                           "(nothing is moving)"}
    assert commands.answer(M.ResetStats(id=3), [], 0) == M.Reply(id=3, ok=True, result={"reset": True})
    live = M.LiveCmd(serial=9, mode=int(Mode.JOINT), values=(0.1,) * 6, rx_ns=1, seq=1)
    assert commands.answer(live, [], 0) is None and commands.live_dropped == 1  # no live run


class _FakeChannel:
    """The gate's end as the loop sees it: what arrived, what was sent back."""

    def __init__(self, got: list[tuple[object, list[int]]]) -> None:
        self.got, self.sent = got, []

    def flush(self) -> None:
        pass

    def poll(self, most: int) -> list[tuple[object, list[int]]]:
        got, self.got = self.got[:most], self.got[most:]
        return got

    def send(self, msg: object) -> bool:
        self.sent.append(msg)
        return True


def test_the_gate_channel_serves_stop_hold_estop_and_refuses_the_rest() -> None:
    fd = os.memfd_create("t")
    chan = _FakeChannel([(M.Stop(id=1), []), (M.ResetStats(id=2), [fd]), (M.Estop(id=3), [])])
    asked = []
    GateChannel(chan).serve(0, lambda m, fds, now: asked.append(m) or M.Reply(id=m.id, ok=True))
    assert asked == [M.Stop(id=1), M.Estop(id=3)]
    assert [r.id for r in chan.sent] == [1, 2, 3] and [r.ok for r in chan.sent] == [True, False, True]
    assert chan.sent[1].error["code"] == "UNKNOWN_COMMAND" and _closed(fd)


# ------------------------------------------------------------------------------ the service's pump


def test_the_pump_dispatches_on_the_event_class(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = Config(state_dir=str(tmp_path / "state"))
    view = LoopView(Notifier({}))
    store = Store(cfg.state_dir)
    link = LoopLink(cfg, load_robot("puma562"), 6, view,
                    Runs(cfg, "puma562", 6, store, StorageHealth(tmp_path)),
                    CheckerPool(1.0), None, None)
    try:
        link._on_message(M.StateChanged(state=State.IDLE, cause=Cause.CONNECTED, fault=None,
                                        since=1.7e9), [])
        assert (view.state, view.cause, view.since) == (State.IDLE, Cause.CONNECTED, 1.7e9)
        link._on_message(M.ServoLinked(identity="sim", limits={"q_min": [0.0]}, miss_limit=10), [])
        assert (view.servo_identity, view.servo_miss_limit) == ("sim", 10)
        link._on_message(M.LoopUp(pid=42, rt={"cpu": 1}, controller_path="x"), [])
        assert link.up is not None and link.cpu == 1
        fut: cf.Future[M.Reply] = cf.Future()
        link._waiting[5] = fut
        link._on_message(M.Reply(id=5, ok=True, result={"state": "IDLE"}), [])
        assert fut.result(0).value() == {"state": "IDLE"}
        fd = os.memfd_create("t")
        with caplog.at_level(logging.INFO, logger="rakcd"):
            link._on_message(M.Log(level=logging.WARNING, name="rakcd", text="from the loop"), [])
            link._on_message(M.Stop(id=1), [fd])  # not an event: logged, its descriptor closed
        assert ("rakcd", logging.WARNING, "from the loop") in caplog.record_tuples
        assert any("unknown message Stop" in r.getMessage() for r in caplog.records)
        assert _closed(fd)
    finally:
        store.close()
