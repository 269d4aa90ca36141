"""The supervisor as a pure object: a fake clock and a scripted servo (no process, no pty).

Each test drives :class:`rakcd.daemon.loop.supervisor.supervisor.Supervisor` period by period: the frames it
returns are what the loop would write, the FEEDBACKs fed back are what a servo would answer.
Times are integers in ns on a fake clock; nothing sleeps.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import protocol as P
from rakcd.daemon.config.load import Config
from rakcd.daemon.service.looplink import loop_settings
from rakcd.ipc.codes import Cause, Phase, RequestError, State
from rakcd.ipc.messages import JointAbsorbed, RunFinished, StateChanged
from rakcd.daemon.loop.supervisor.closing import CLOSE_TIMEOUT_S
from rakcd.daemon.loop.supervisor.supervisor import Run, Supervisor
from rakcd.core.controller.frozen import FrozenJointController
from rakcd.core.robots.descriptions import load_robot
from rakcd.core.motion.runs import JobRun, JointMove
from rakcd.io.jobs import load_job

T = 2_000_000  # ns
N = 6
Q0 = (0.1, -0.2, 0.3, 0.0, 0.5, 0.0)


class Bench:
    """A supervisor and a scripted servo on a fake clock."""

    def __init__(self, **cfg_over) -> None:
        cfg = loop_settings(Config(**cfg_over))
        self.robot = load_robot("puma562")
        self.sup = Supervisor(cfg, self.robot, N)
        self.now = 0
        self.q = list(Q0)  # the servo's joints
        self.applied = 0
        self.status = 0
        self.sent: list[P.Message] = []
        self.answer = True  # the servo answers each frame with FEEDBACK
        self.forge_cycle: int | None = None
        self.lag = 0  # answer the set-point this many periods old
        self.hello_answered = True
        self.stuck: int | None = None  # a joint that does not follow
        self.missed = 0   # the servo's missed-period counter (FEEDBACK.missed)

    def step(self) -> P.Message | None:
        """One period: the servo's answers to the last frame arrive, then the supervisor's cycle."""
        self.now += T
        frame, _ = self.sup.cycle(self.now, 0.0)
        if frame is not None:
            frame = self.sup.stamp(frame, self.now)
            self.sent.append(frame)
            self._servo(frame)
        if self.sup.estop_pending:
            self.sup.estop_pending = False
            self.sent.append(P.Estop())
        return frame

    def _servo(self, f: P.Message) -> None:
        if isinstance(f, P.Hello):
            if not self.hello_answered:
                return
            lim = dict(q_min=tuple(self.robot.q_min), q_max=tuple(self.robot.q_max),
                       qd_max=tuple(self.robot.qd_max))
            self.sup.on_message(P.HelloAck(accepted=True, n_joints=N, period_us=2000,
                                           miss_limit=10, identity="script", **lim), self.now)
            return
        if isinstance(f, P.Enable):
            self.status = int(P.Status.ENABLED)
        if isinstance(f, P.Reset):                 # PROTOCOL.md: RESET clears and disables
            self.status = 0
        if isinstance(f, P.Hold) and self.status & P.Status.ENABLED:
            self.status |= int(P.Status.HOLDING)
        if isinstance(f, P.Setpoint):
            self.status &= ~int(P.Status.HOLDING)
            q = list(f.q)
            if self.stuck is not None:
                q[self.stuck] = self.q[self.stuck]
            self.q, self.applied = q, f.cycle
        if self.answer:
            c = self.applied if self.forge_cycle is None else self.forge_cycle
            if self.lag:
                c = max(0, self.applied - self.lag)
            self.sup.on_message(P.Feedback(applied_cycle=c, q=tuple(self.q), status=self.status,
                                           missed=self.missed), self.now + T // 4)

    def to_idle(self) -> None:
        self.sup.link_opened(self.now)
        self._servo(P.Hello())
        for _ in range(10):
            self.step()
            if self.sup.state == State.IDLE:
                return
        raise AssertionError(f"not IDLE: {self.sup.state.name}")

    def movej(self, dq: float = 0.2, duration: float = 1.0) -> None:
        q_to = np.asarray(self.q) + np.array([dq, 0, 0, 0, 0, 0])
        run = Run(serial=1, run_id="r1", kind="movej",
                  motion=JointMove(np.asarray(self.q), q_to, duration), n_model=N)
        self.sup.install_run(run, Cause.MOVEJ_STARTED, tuple(self.q), self.now)


def test_handshake_enables_and_holds_with_one_frame_per_period() -> None:
    b = Bench()
    b.to_idle()
    kinds = [type(f).__name__ for f in b.sent]
    assert kinds[:2] == ["Heartbeat", "Enable"], kinds  # JOINTS, then ENABLE in place of a frame
    for _ in range(5):
        assert isinstance(b.step(), P.Setpoint)  # holding: the measured joints
    assert b.sent[-1].q == pytest.approx(Q0)
    assert len(b.sent) == 3 + 5  # exactly one frame per period
    assert isinstance(b.sup.events[-1], StateChanged) and b.sup.events[-1].state == State.IDLE


def test_hello_is_repeated_every_100_ms_and_nothing_between() -> None:
    b = Bench()
    b.hello_answered = False
    b.sup.link_opened(b.now)
    frames = [b.step() for _ in range(120)]  # 240 ms
    hellos = [i for i, f in enumerate(frames) if isinstance(f, P.Hello)]
    assert [f for f in frames if f is not None and not isinstance(f, P.Hello)] == []
    assert hellos == [49, 99]  # every 50 periods (100 ms)


def test_silent_servo_holds_within_the_miss_limit_plus_one_periods() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    for _ in range(50):
        b.step()
    b.answer = False  # the link goes quiet
    for k in range(1, 30):
        f = b.step()
        if isinstance(f, P.Hold):
            break
    assert isinstance(f, P.Hold) and k <= 10 + 1, k
    assert all(isinstance(b.step(), P.Heartbeat) for _ in range(20))  # R31: HOLD, then HEARTBEATs
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.FEEDBACK_TIMEOUT
    assert "no FEEDBACK" in b.sup.fault["message"] and "miss limit" in b.sup.fault["message"]
    finished = [e for e in b.sup.events if isinstance(e, RunFinished)]
    assert finished and finished[0].outcome == "fault"
    b.answer = True  # the servo speaks again: the fault stays latched until a reset
    for _ in range(100):
        b.step()
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.FEEDBACK_TIMEOUT


def test_a_forged_future_cycle_faults_and_holds_never_completes() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    for _ in range(20):
        b.step()
    b.forge_cycle = b.applied + 10_000_000  # the servo now reports a cycle we never sent
    frames = [b.step() for _ in range(5)]
    assert b.sup.cause == Cause.FEEDBACK_STALE, b.sup.fault
    assert "never sent" in b.sup.fault["message"]
    assert any(isinstance(f, P.Hold) for f in frames)
    assert [e.outcome for e in b.sup.events if isinstance(e, RunFinished)] == ["fault"]


def test_a_lagging_servo_faults_naming_the_age() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    for _ in range(60):
        b.step()
    b.lag = 25  # FEEDBACK answers set-points 25 periods old (a throttled link)
    for _ in range(5):
        b.step()
    assert b.sup.cause == Cause.FEEDBACK_STALE
    assert "25 periods behind" in b.sup.fault["message"]


def test_a_servo_fault_holds_in_the_same_period() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    for _ in range(10):
        b.step()
    b.sup.on_message(P.Fault(code=P.FaultCode.STEP_TOO_LARGE, joint=0, detail="x"), b.now)
    assert isinstance(b.step(), P.Hold)
    assert b.sup.cause == Cause.SERVO_FAULT and b.sup.fault["joint"] == 1


def test_estop_goes_out_at_once_and_latches() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    b.step()
    n = len(b.sent)
    b.sup.estop()
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.ESTOP
    b.step()
    assert isinstance(b.sent[-1], P.Estop) and len(b.sent) == n + 2  # the period's frame + ESTOP
    with pytest.raises(RequestError):
        Bench().sup.estop()  # no link: refused, says why


def test_stop_ramps_the_rate_to_rest_then_idle() -> None:
    b = Bench()
    b.to_idle()
    b.movej(dq=0.5, duration=2.0)
    for _ in range(100):
        b.step()
    b.sup.stop()
    assert b.sup.state == State.STOPPING
    rates, steps, last = [], [], list(b.q)
    for _ in range(400):
        f = b.step()
        rates.append(b.sup.current_rate())
        steps.append(abs(f.q[0] - last[0]))
        last = list(f.q)
        if b.sup.state == State.IDLE:
            break
    assert b.sup.state == State.IDLE and b.sup.cause == Cause.STOPPED
    assert len(rates) == pytest.approx(250, abs=2)  # stop_time_s = 0.5 s
    assert steps[-1] < 1e-6 and all(a >= b - 1e-9 for a, b in zip(steps[100:], steps[101:]))
    assert [e.outcome for e in b.sup.events if isinstance(e, RunFinished)] == ["stopped"]


def test_following_error_names_the_joint() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    stuck = b.q[0]
    b.stuck = 0  # joint 1 does not follow
    for _ in range(400):
        b.step()
        if b.sup.state == State.FAULT:
            break
    assert b.sup.cause == Cause.FOLLOWING_ERROR and b.sup.fault["joint"] == 1
    assert math.degrees(abs(b.sent[-2].q[0] - stuck)) > 2.0
    msg = b.sup.fault["message"]  # the default limit, 2 deg, named with the joint
    assert msg.startswith("following error on joint 1: ") and "deg > 2 deg" in msg, msg
    assert "missed" not in msg                           # the servo missed nothing: not a stall


def test_a_following_error_after_the_servo_missed_periods_says_so() -> None:
    """The servo's FEEDBACK counts the periods it missed (its watchdog, PROTOCOL.md 6.4): a
    following error soon after new ones names them, a stall of the servo, the line or the host."""
    b = Bench()
    b.to_idle()
    b.movej()
    stuck = b.q[0]
    b.stuck = 0
    for _ in range(400):
        b.step()
        if not b.missed and math.degrees(abs(b.sent[-1].q[0] - stuck)) > 1.8:
            b.missed = 7                                  # the servo stalled: 7 periods missed
        if b.sup.state == State.FAULT:
            break
    msg = b.sup.fault["message"]
    assert b.sup.cause == Cause.FOLLOWING_ERROR
    assert "the servo had just missed 7 periods (a stall of the servo, the line or the host)" in msg, msg


def test_the_link_lost_mid_run_latches_and_reconnect_keeps_it() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    b.step()
    b.sup.link_lost("EIO")
    assert b.sup.state == State.FAULT and b.sup.phase == Phase.DOWN
    b.sup.link_opened(b.now)
    b._servo(P.Hello())
    for _ in range(5):
        b.step()
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.RECONNECTED  # until reset
    assert not any(isinstance(f, P.Setpoint) for f in b.sent[-5:])


def test_completed_only_once_the_arm_has_arrived() -> None:
    b = Bench()
    b.to_idle()
    b.stuck = 0  # joint 1 lags 0.57 deg behind (below the following-error limit)
    b.movej(dq=0.01, duration=0.1)
    for _ in range(60):  # the motion's 50 set-points and 20 ms more
        b.step()
    assert b.sup.state == State.MOVING and b.sup.run is not None  # not completed: not there
    b.stuck = None  # it arrives
    for _ in range(3):
        b.step()
    assert b.sup.state == State.IDLE and b.sup.cause == Cause.MOTION_DONE
    ends = [e for e in b.sup.events if isinstance(e, RunFinished)]
    assert ends[0].outcome == "completed" and ends[0].cycles == 50  # rows: the motion's


def test_an_arm_that_never_arrives_faults_naming_the_joint() -> None:
    b = Bench()
    b.to_idle()
    b.stuck = 0
    b.movej(dq=0.01, duration=0.1)
    for _ in range(50 + 520):  # the motion, then more than the 1 s settling time
        b.step()
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.NOT_ARRIVED
    assert b.sup.fault["joint"] == 1 and "0.57 deg" in b.sup.fault["message"]
    assert [e.outcome for e in b.sup.events if isinstance(e, RunFinished)] == ["fault"]


class _Cruise:
    """A motion that ends at speed (like the paper's Example 2): +v rad per period on joint 1."""

    def __init__(self, q0, v: float, steps: int) -> None:
        self.q, self.v, self.n, self.k, self.t = np.asarray(q0, float), v, steps, 0, 0.0

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def step(self, *_a, **_k):
        self.k += 1
        self.t = self.k * 0.002
        self.q = self.q + np.array([self.v, 0, 0, 0, 0, 0])
        return self.q


def test_a_motion_ending_at_speed_brakes_within_the_acceleration_limit() -> None:
    b = Bench()
    b.to_idle()
    v = math.radians(32.5) * 0.002  # 32.5 deg/s, rad per period
    run = Run(serial=1, run_id="r1", kind="job", motion=_Cruise(b.q, v, 100), n_model=N)
    b.sup.install_run(run, Cause.JOB_STARTED, tuple(b.q), b.now)
    for _ in range(160):
        b.step()
        if b.sup.state == State.IDLE:
            break
    sp = [f.q[0] for f in b.sent if isinstance(f, P.Setpoint)]
    steps = [b2 - a for a, b2 in zip(sp, sp[1:])]
    dv = [abs(y - x) for x, y in zip(steps, steps[1:])]
    a_max = b.robot.qdd_max[0]
    assert max(dv) <= a_max * 0.002 ** 2 + 1e-12  # never faster than the joint can brake
    assert steps[-1] == pytest.approx(0.0, abs=1e-12)  # at rest
    overshoot = sp[-1] - (Q0[0] + 100 * v)
    assert 0 < overshoot <= (math.radians(32.5) ** 2) / (2 * 0.8 * a_max) + 1e-6  # v^2 / 2a
    assert b.sup.state == State.IDLE and b.sup.cause == Cause.MOTION_DONE
    assert [e.outcome for e in b.sup.events if isinstance(e, RunFinished)] == ["completed"]


# ----------------------------------------------------------------------------- the requests
# (the supervisor's API) on the fake clock: what the daemon tests check through rakcd + sim-puma, here
# period by period


def _outcomes(b: Bench) -> list[str]:
    return [e.outcome for e in b.sup.events if isinstance(e, RunFinished)]


def test_hold_ramps_to_rest_resume_goes_on_and_the_motion_completes() -> None:
    b = Bench()
    b.to_idle()
    b.movej(dq=0.2, duration=1.0)
    for _ in range(100):
        b.step()
    assert b.sup.hold() == {"state": "HELD"} and b.sup.hold() == {"state": "HELD"}  # idempotent
    for _ in range(300):                      # stop_time_s (0.5 s) and more
        b.step()
    held = [f.q[0] for f in b.sent[-20:]]
    assert b.sup.state == State.HELD and b.sup.current_rate() == 0.0
    assert max(held) - min(held) < 1e-12      # at rest, not drifting
    assert Q0[0] < held[-1] < Q0[0] + 0.2     # part of the way
    assert b.sup.resume() == {"state": "MOVING"}
    for _ in range(1000):
        b.step()
        if b.sup.state == State.IDLE:
            break
    assert b.sup.cause == Cause.MOTION_DONE and _outcomes(b) == ["completed"]
    assert b.sent[-1].q[0] == pytest.approx(Q0[0] + 0.2, abs=1e-9)


def test_hold_resume_and_reset_are_refused_in_the_wrong_state_saying_why() -> None:
    b = Bench()
    b.to_idle()
    for call, words in ((b.sup.hold, "nothing is moving"), (b.sup.resume, "only a held run"),
                        (lambda: b.sup.reset(b.now), "nothing to reset")):
        with pytest.raises(RequestError) as exc:
            call()
        assert exc.value.code.name == "BAD_STATE" and words in str(exc.value)
    assert b.sup.stop() == {"state": "IDLE"}  # stop when idle: nothing to do, not an error
    b.movej()
    b.step()
    with pytest.raises(RequestError) as exc:  # a second run while one moves
        b.movej()
    assert exc.value.code.name == "BAD_STATE" and "MOVING" in str(exc.value)


def test_a_run_prepared_for_other_joints_is_refused() -> None:
    b = Bench()
    b.to_idle()
    q_then = tuple(b.q)                        # the joints the job was compiled from ...
    b.q[1] += math.radians(1.0)                # ... and the arm 1 deg away when it is installed
    b.sup.on_message(P.Feedback(applied_cycle=b.applied, q=tuple(b.q), status=b.status), b.now)
    b.step()
    run = Run(serial=1, run_id="r1", kind="movej",
              motion=JointMove(np.asarray(q_then), np.asarray(q_then) + 0.1, 1.0), n_model=N)
    with pytest.raises(RequestError) as exc:
        b.sup.install_run(run, Cause.MOVEJ_STARTED, q_then, b.now)
    assert "moved while the run was being prepared" in str(exc.value)
    assert b.sup.state == State.IDLE and b.sup.run is None


def test_stop_while_held_at_rest_ends_the_run_at_once() -> None:
    b = Bench()
    b.to_idle()
    b.movej(dq=0.2, duration=1.0)
    for _ in range(50):
        b.step()
    b.sup.hold()
    for _ in range(300):
        b.step()
    n = len(b.sent)
    assert b.sup.stop() == {"state": "IDLE"}
    assert b.sup.cause == Cause.STOPPED and _outcomes(b) == ["stopped"] and len(b.sent) == n


def test_reset_waits_for_the_link_then_handshakes_without_moving_the_arm() -> None:
    b = Bench()
    b.to_idle()
    b.movej()
    b.step()
    b.sup.link_lost("EIO")
    with pytest.raises(RequestError) as exc:
        b.sup.reset(b.now)
    assert exc.value.code.name == "NOT_CONNECTED" and "waiting to reconnect" in str(exc.value)
    b.sup.link_opened(b.now)
    b._servo(P.Hello())
    for _ in range(5):
        b.step()
    assert b.sup.state == State.FAULT                      # latched until the reset
    q_fault = tuple(b.q)
    assert b.sup.reset(b.now) == {"state": "CONNECTING"}
    kinds = []
    for _ in range(20):
        f = b.step()
        kinds.append(type(f).__name__ if f is not None else None)
        if b.sup.state == State.IDLE:
            break
    assert b.sup.state == State.IDLE and b.sup.cause == Cause.RESET, b.sup.cause  # FAULT -> IDLE
    assert kinds[0] == "Reset", kinds
    assert tuple(b.q) == pytest.approx(q_fault)            # the arm holds where it stopped
    assert b.sup.run is None and _outcomes(b) == ["fault"]


def _goodbye(b: Bench, periods: int = 50) -> list[str | None]:
    """Close the session and run the periods of its goodbye: the frames sent, one a period."""
    b.sup.close_session(b.now)
    kinds = []
    for _ in range(periods):
        f = b.step()
        kinds.append(type(f).__name__ if f is not None else None)
        if b.sup.session_closed:
            break
    return kinds


def test_shutdown_mid_run_ramps_down_then_holds_and_disables_the_servo() -> None:
    """PROTOCOL.md 6.6: after the stop ramp, HOLD; RESET once the servo holds at rest; nothing
    once a FEEDBACK shows it disabled (a disabled servo runs no watchdog: no COMM_TIMEOUT)."""
    b = Bench()
    b.to_idle()
    b.movej(dq=0.5, duration=2.0)
    for _ in range(100):
        b.step()
    b.sup.begin_shutdown()
    assert b.sup.state == State.STOPPING and b.sup.cause == Cause.SHUTDOWN
    for _ in range(400):
        b.step()
        if b.sup.run is None and not b.sup.braking:
            break
    assert b.sup.run is None and _outcomes(b) == ["stopped"]
    kinds = _goodbye(b)
    assert kinds == ["Hold", "Reset", None], kinds
    assert b.sup.session_closed and b.status == 0           # disabled, no fault
    assert b.step() is None                                 # and nothing more is sent


def test_goodbye_after_a_fault_of_ours_resets_the_held_servo() -> None:
    """The servo was held by our own fault (still ENABLED): the goodbye RESETs it."""
    b = Bench()
    b.to_idle()
    b.sup.latch_fault(Cause.CONTROLLER_ERROR, "test")
    b.step()
    assert b.sent[-1].__class__ is P.Hold and b.status & P.Status.ENABLED
    assert _goodbye(b) == ["Reset", None]


def test_goodbye_waits_while_the_servo_is_in_motion_and_gives_up_after_its_timeout() -> None:
    b = Bench()
    b.to_idle()
    b.status |= int(P.Status.IN_MOTION)   # a servo that never comes to rest
    kinds = _goodbye(b, periods=1000)
    assert kinds[0] == "Hold" and set(kinds[1:-1]) == {"Heartbeat"}, kinds
    assert kinds[-1] is None and b.sup.session_closed
    assert len(kinds) == pytest.approx(CLOSE_TIMEOUT_S / 0.002, abs=3)


def test_no_goodbye_for_a_servo_that_is_not_enabled() -> None:
    b = Bench()
    b.sup.link_opened(b.now)
    b._servo(P.Hello())
    b.step()                                                # JOINTS: not enabled yet
    b.status = int(P.Status.FAULTED)
    assert _goodbye(b) == [None]


def test_feedback_gaps_within_the_miss_limit_ride_through_and_the_run_completes() -> None:
    """Dropped FEEDBACKs (every 7th, and two bursts of 8 periods, 16 ms, under the servo's miss
    limit of 10): no fault, the motion completes, the misses are counted (a burst of 12 faults:
    test_silent_servo_holds_within_the_miss_limit_plus_one_periods)."""
    b = Bench()
    b.to_idle()
    b.movej(dq=0.2, duration=1.0)
    for k in range(600):
        b.answer = not (k % 7 == 3 or 200 <= k < 208 or 400 <= k < 408)
        b.step()
        if b.sup.state != State.MOVING:
            break
    b.answer = True
    for _ in range(20):
        b.step()
    assert b.sup.state == State.IDLE and b.sup.cause == Cause.MOTION_DONE, b.sup.fault
    assert _outcomes(b) == ["completed"] and b.sup.missed_feedback >= 80


# ----------------------------------------------------------------------------- a stuck joint
# (the policy, tests/unit/test_stuck_joint.py) through the supervisor's following-error check


def test_a_stuck_joint_faults_or_is_absorbed_as_the_policy_says() -> None:
    """Example 1 Case A with joint 4 stuck at its start angle: FOLLOWING_ERROR on joint 4 by
    default; with absorb_stuck_joint the joint is absorbed (one event), no fault, and the run
    completes with the absorption in its record."""
    job = load_job(Path(__file__).resolve().parents[2] / "examples" / "ex1_case_a_100ms.yaml")
    for policy in (False, True):
        b = Bench(absorb_stuck_joint=policy)
        motion = JobRun(job)
        b.q = [*motion.q.tolist(), 0.0]
        b.to_idle()
        b.stuck = 3
        run = Run(serial=1, run_id="r1", kind="job", motion=motion, n_model=len(motion.q),
                  err_rows=(0, 1, 2))
        b.sup.install_run(run, Cause.JOB_STARTED, tuple(b.q), b.now)
        for _ in range(2000):
            b.step()
            if b.sup.state != State.MOVING:
                break
        absorbed = [e for e in b.sup.events if isinstance(e, JointAbsorbed)]
        if not policy:
            assert b.sup.cause == Cause.FOLLOWING_ERROR and b.sup.fault["joint"] == 4
            assert absorbed == [] and _outcomes(b) == ["fault"]
            continue
        assert b.sup.state == State.IDLE and b.sup.cause == Cause.MOTION_DONE, b.sup.fault
        assert [e.joint for e in absorbed] == [4]
        assert isinstance(motion.controller, FrozenJointController)
        end = [e for e in b.sup.events if isinstance(e, RunFinished)]
        assert end[0].outcome == "completed" and "joint 4 stuck at" in end[0].detail


class _FailingCruise:
    """A motion at a constant joint-1 speed that fails (a non-finite set-point) at ``fail_at``."""

    def __init__(self, q0: tuple[float, ...], speed: float, fail_at: int, ramp: int = 100) -> None:
        self.q = np.array(q0, dtype=float)
        self.speed, self.fail_at, self.ramp = speed, fail_at, ramp
        self.k, self.t, self.done = 0, 0.0, False
        self.qd = np.zeros(len(q0))

    def step(self, q_measured=None, rate=1.0, q_reference=None) -> np.ndarray:
        self.k += 1
        self.t += T / 1e9
        v = self.speed * min(1.0, self.k / self.ramp)     # up to speed within the limits
        self.q = self.q.copy()
        self.q[0] += v * T / 1e9
        if self.k == self.fail_at:
            bad = self.q.copy()
            bad[0] = math.nan
            return bad
        return self.q


@pytest.mark.parametrize("fault", ["setpoint", "controller"])
def test_a_fault_of_the_own_stream_at_speed_is_a_controlled_stop(fault: str) -> None:
    """SETPOINT_INVALID (a non-finite set-point) or CONTROLLER_ERROR at 1 rad/s: FAULT at once,
    the set-points brake joint 1 to rest within its acceleration bound (checked each step),
    then HOLD; the arm passes the fault's point by v^2 / (2 a_tail), not more."""
    b = Bench()
    b.to_idle()
    speed = 1.0
    motion = _FailingCruise(tuple(b.q), speed, fail_at=200)
    if fault == "controller":
        step = motion.step
        def failing(*a, **k):
            if motion.k + 1 == motion.fail_at:
                raise RuntimeError("boom")
            return step(*a, **k)
        motion.step = failing
    run = Run(serial=1, run_id="r1", kind="job", motion=motion, n_model=N)
    b.sup.install_run(run, Cause.JOB_STARTED, tuple(b.q), b.now)
    n0 = len(b.sent)
    for _ in range(400):
        b.step()
    frames = b.sent[n0:]
    cause = Cause.SETPOINT_INVALID if fault == "setpoint" else Cause.CONTROLLER_ERROR
    assert b.sup.state == State.FAULT and b.sup.cause == cause
    kinds = [type(f).__name__ for f in frames]
    k_hold = kinds.index("Hold")
    assert set(kinds[:k_hold]) == {"Setpoint"}, "a set-point every period until HOLD"
    assert all(k != "Setpoint" for k in kinds[k_hold:]), "nothing streamed after HOLD"
    q1 = [f.q[0] for f in frames[:k_hold]]
    d2 = np.abs(np.diff(q1, 2)) / (T / 1e9) ** 2
    a = b.robot.qdd_max[0]
    assert d2.max() <= a * (1 + 1e-9)
    v = np.diff(q1) / (T / 1e9)
    assert v[-1] == pytest.approx(0.0, abs=a * T / 1e9) and np.all(np.diff(v[150:]) <= 1e-12)
    k_fault = motion.fail_at - 1
    past = q1[-1] - q1[k_fault - 1]
    assert 0 < past <= speed ** 2 / (2 * 0.8 * a) + 2 * speed * T / 1e9
    assert (k_hold - k_fault) * T / 1e9 == pytest.approx(speed / (0.8 * a), abs=0.01)


def test_a_servo_fault_at_speed_leaves_braking_to_the_servo() -> None:
    """The servo reports a fault while the arm moves: HOLD at once (the servo brakes)."""
    b = Bench()
    b.to_idle()
    motion = _FailingCruise(tuple(b.q), 1.0, fail_at=10 ** 9)
    run = Run(serial=1, run_id="r1", kind="job", motion=motion, n_model=N)
    b.sup.install_run(run, Cause.JOB_STARTED, tuple(b.q), b.now)
    for _ in range(200):
        b.step()
    n0 = len(b.sent)
    b.sup.on_message(P.Fault(code=P.FaultCode.JOINT_LIMIT, joint=0, detail="test"), b.now)
    for _ in range(5):
        b.step()
    kinds = [type(f).__name__ for f in b.sent[n0:]]
    assert b.sup.state == State.FAULT and b.sup.cause == Cause.SERVO_FAULT
    assert "Setpoint" not in kinds[1:]


def test_the_speed_override_ramps_a_job_to_it_and_leaves_a_movej_alone() -> None:
    """speed 50 %: a running job's rate ramps to 0.5 over stop_time_s and its trajectory time
    advances at half the wall rate; a movej keeps its own speed; out of range is refused."""
    b = Bench()
    b.to_idle()
    b.movej(dq=0.2, duration=1.0)
    b.sup.set_speed(0.5)
    b.step()
    assert b.sup.current_rate() == 1.0                 # a movej keeps its own speed
    with pytest.raises(RequestError, match=r"speed must be in \(0, 1\]"):
        b.sup.set_speed(1.5)
    for _ in range(1000):
        b.step()
        if b.sup.state == State.IDLE and b.sup.run is None:
            break
    job = load_job(Path(__file__).resolve().parents[2] / "examples" / "ex1_case_a_100ms.yaml")
    motion = JobRun(job, theta0=np.asarray(b.q[:5]))
    b.sup.install_run(Run(serial=2, run_id="r2", kind="job", motion=motion, n_model=5),
                      Cause.JOB_STARTED, tuple(b.q), b.now)
    assert b.sup.current_rate() == 0.5                 # a job starts at the override
    t0 = motion.t
    for _ in range(100):
        b.step()
    assert motion.t - t0 == pytest.approx(100 * 0.002 * 0.5, rel=1e-6)   # half the wall time
    b.sup.set_speed(1.0)                               # back up: ramps over stop_time_s
    for _ in range(300):
        b.step()
    assert b.sup.current_rate() == 1.0
