"""The loop's runner of a live session.

The service (:mod:`rakcd.daemon.service.handlers.live`) builds a
:class:`~rakcd.ipc.messages.LivePlan` at ``live_start``: the posture (the tool's position and
rotation-vector orientation), the null-space criterion and controller parameters of a job (the
default posture of the arm, or a stored job's), the start joints and the
:class:`rakcd.core.motion.live.LiveLimits`; it travels in a :class:`~rakcd.ipc.messages.LiveStart`
message. Every ``live_cmd`` the service takes from a client becomes a
:class:`~rakcd.ipc.messages.LiveCmd` of plain numbers (mode, SI values, the time it was
received, a sequence number): the loop never parses client data.

:class:`LiveRun` is a :class:`rakcd.core.motion.runs.SteppedRun`: each cycle it asks the live core
(:mod:`rakcd.core.motion.live`) for this cycle's velocity and integrates it into X_d / dX_d, then steps the
adaptive controller (eq 34) as a job run does. A twist or a pose target moves the desired tool
pose (p_d += v T, R_d = exp(w T) R_d); a joint jog moves desired joints q_d and X_d = f(q_d),
dX_d = J(q_d) qd_d; a joint-position target sets q_d to the live core's trajectory toward it
(its positions, not their integral) and X_d, dX_d alike. The rotation rows' feedforward is dphi_d = J_l(phi_d)^-1 omega_d, which the
rotation-vector task turns back into omega_d (:mod:`rakcd.core.tasks.rotation_vector`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from rakcd.core.controller.adaptive import AdaptiveController
from rakcd.core.motion.live import JOINT_MODES, LiveCommand, LiveCore, LiveStatus, Mode
from rakcd.core.criteria.manipulability import manipulability
from rakcd.core.lie import rotation_error, rotation_vector, rotvec_rate_times, rotvec_to_matrix
from rakcd.core.motion.runs import SteppedRun
from rakcd.ipc.messages import LivePlan

#: cycles between two manipulability look-aheads (two Jacobians each)
LOOKAHEAD_CYCLES = 10
#: joint-space step (rad) of the look-ahead along the commanded direction
LOOKAHEAD_RAD = 0.02


#: 1/s: how fast the joints a tool pose leaves free follow a joint jog (null space, eq 7)
JOG_PULL_GAIN = 10.0


class JogPull:
    """The live runner's null-space criterion on a redundant arm without a criterion of its own:
    while jogging joints, Psi = -k |q_d - q|^2 / 2 and Z = k (q_d - q) (eq 7's r_o), so the
    joints the tracked tool pose leaves free follow the jogged joints q_d; else Z = 0."""

    name = "jog_pull"
    every_cycle = True

    def __init__(self, gain: float = JOG_PULL_GAIN) -> None:
        self.gain = gain
        self.q_d: np.ndarray | None = None

    def bind(self, robot: Any, q0: np.ndarray) -> None:
        """Nothing to fix."""

    def value(self, q: np.ndarray) -> float:
        if self.q_d is None:
            return 0.0
        e = self.q_d - q
        return -0.5 * self.gain * float(e @ e)

    def gradient(self, q: np.ndarray, out: np.ndarray) -> None:
        if self.q_d is None:
            out[:] = 0.0
        else:
            np.subtract(self.q_d, q, out=out)
            out *= self.gain


class LiveRun(SteppedRun):
    """The loop's runner of a :class:`LivePlan` (the interface of :class:`rakcd.core.motion.runs.JobRun`).

    Never ``done``: it ends by ``stop`` (the daemon's stop ramp), ``estop`` or a fault.
    """

    def __init__(self, plan: LivePlan, measured_filter_s: float = 0.05,
                 clock: Any = time.monotonic_ns) -> None:
        self.plan = plan
        self.clock = clock  # ns, the clock the service stamps commands with (tests: a fake)
        self.period = T = plan.period
        self.duration = math.inf
        self.posture = plan.posture
        self.robot = plan.posture.robot
        self.m = m = plan.m
        n = self.robot.n
        criterion = plan.criterion
        self.pull: JogPull | None = None
        if n > plan.m and type(criterion).__name__ == "NoCriterion":
            criterion = self.pull = JogPull()  # a joint jog moves the free joints too
        self.controller = AdaptiveController(plan.posture, plan.params, plan.theta0, criterion)
        self.core = LiveCore(plan.limits, T, n)
        x0 = self.controller.x0
        self.p_d = np.array(x0[:3], dtype=float)
        self.R_d = rotvec_to_matrix(np.asarray(x0[3:6], dtype=float))
        self.q_d = np.array(plan.theta0, dtype=float)
        self.xd = np.array(x0, dtype=float)
        self.xd_dot = np.zeros(m)
        self.t = 0.0
        self.q = np.array(plan.theta0, dtype=float)
        self.qd = np.zeros(n)
        self.cycles = 0
        self._bound_acceleration(self.robot, self.q)
        self._t_anchor = 0.0
        self._k = 0
        self._t_step = 0.0
        self._dev: np.ndarray | None = None
        self._dev_gain = T / (measured_filter_s + T) if measured_filter_s > 0 else 1.0
        self.target: tuple[np.ndarray, np.ndarray] | None = None  # pose target (p, R)
        self.status = LiveStatus.WAITING_FOR_COMMAND
        self.scale = 0.0
        self.seq = 0
        self.dropped = 0
        self._rx_pending = 0  # receive time of a command whose first set-point is not out yet
        self._w = self._w_ahead = math.nan
        self._mode = Mode.NONE

    done = False

    def close(self) -> None:
        """Nothing to release (no samples file)."""

    # ---------------------------------------------------------------- commands

    def command(self, mode: int, values: tuple[float, ...], rx_ns: int, seq: int,
                tool_frame: bool = False) -> None:
        """The newest live command (SI; see :class:`rakcd.core.motion.live.Mode`); ``tool_frame``:
        a twist along the tool's axes."""
        mode = Mode(mode)
        if mode == Mode.POSE:
            self.target = (np.asarray(values[:3], float), rotvec_to_matrix(np.asarray(values[3:6], float)))
        self.core.command(LiveCommand(mode, tuple(values), rx_ns, seq, tool_frame))

    def take_latency_start(self) -> int:
        """The receive time (ns) of the command this cycle's set-point is the first to follow
        (0: none); the loop measures command -> wire from it once the frame is written."""
        rx, self._rx_pending = self._rx_pending, 0
        return rx

    def status_fields(self) -> tuple[float, float, float, float]:
        """(status, mode, scale, seq) for the status block (:data:`rakcd.ipc.shm.NO_LIVE_FIELDS` without a live run)."""
        return (float(int(self.status)), float(int(self.core.mode)), float(self.scale), float(self.seq))

    # ---------------------------------------------------------------- one cycle

    def step(self, q_measured: np.ndarray | None = None, rate: float = 1.0,
             q_reference: np.ndarray | None = None) -> np.ndarray:
        """One cycle: the live velocity, X_d / dX_d from it, one controller step (rad)."""
        ctl, core, T = self.controller, self.core, self.period
        core.begin_cycle()                      # a mode switch due this cycle, before jmap and q
        if core.mode != self._mode and core.mode != Mode.NONE:  # a new mode starts at rest
            self._mode = core.mode
            self.q_d = self.q.copy()
        joint = core.mode in JOINT_MODES
        jmap = None if joint else (ctl.g_hat if ctl.i > 0 else None)
        pose_err = None
        if self.target is not None and core.cmd is not None and core.cmd.mode == Mode.POSE:
            pose_err = np.concatenate([self.target[0] - self.p_d,
                                       rotation_error(self.target[1], self.R_d)])
        if self.cycles % LOOKAHEAD_CYCLES == 0:
            self._look_ahead(jmap, pose_err)
        out = core.step(self.clock(), self.q_d if joint else self.q, jmap, self._w,
                        self._w_ahead, pose_err, rate, self.R_d)
        self.status, self.scale, self.seq = out.status, out.scale, out.cmd_seq
        if out.fresh and core.cmd is not None:
            self._rx_pending = core.cmd.received_ns
        v = out.v
        if out.mode in JOINT_MODES:
            self.q_d = out.q if out.q is not None else self.q_d + v * T
            kin = self.robot.kinematics(self.q_d)
            x = self.posture.value(kin)
            # dX_d = J(q_d) qd_d; the controller's J-hat (at most T_J old) stands in for
            # J(q_d) once it has one (one Jacobian a cycle less: the feedforward's small
            # error is the feedback's, as with G-hat itself)
            jac = ctl.j_hat if ctl.i > 0 else self.posture.jacobian(kin)
            vel = jac @ v
            self.p_d = x[:3].copy()
            self.R_d = kin.rotation.copy()
        elif out.mode != Mode.NONE:
            self.p_d = self.p_d + v[:3] * T
            wx, wy, wz = v[3:6].tolist()
            if wx or wy or wz:
                self.R_d = rotvec_to_matrix((wx * T, wy * T, wz * T)) @ self.R_d
            vel = v
        else:
            vel = np.zeros(6)
        if self.pull is not None:
            self.pull.q_d = self.q_d if out.mode in JOINT_MODES else None
        phi = rotation_vector(self.R_d)
        self.xd[:3], self.xd[3:6] = self.p_d, phi
        self.xd_dot[:3] = vel[:3]
        self.xd_dot[3:6] = rotvec_rate_times(phi, vel[3:6])
        return self._advance(q_measured, q_reference, rate)

    def _look_ahead(self, jmap: np.ndarray | None, pose_err: np.ndarray | None) -> None:
        """Manipulability now and a little along the commanded joint direction."""
        core = self.core
        if core.cmd is None or core.mode == Mode.JOINT_POSITION:  # joint rules only
            self._w = self._w_ahead = math.nan
            return
        u = core.target(core.cmd, pose_err, self.R_d) if core.mode == core.cmd.mode else None
        q = self.q_d if core.mode == Mode.JOINT else self.q
        if u is None or not np.any(u):
            self._w = self._w_ahead = math.nan
            return
        qdir = u[:len(q)] if core.mode == Mode.JOINT else (jmap @ u if jmap is not None else None)
        norm = float(np.linalg.norm(qdir)) if qdir is not None else 0.0
        if norm == 0.0:
            self._w = self._w_ahead = math.nan
            return
        self._w = manipulability(self.posture.jac(q))
        self._w_ahead = manipulability(self.posture.jac(q + (LOOKAHEAD_RAD / norm) * qdir))

    def write_diag(self, out: np.ndarray) -> int:
        """A job run's diagnostics, then the live status, scale and command sequence number (the
        columns of :func:`rakcd.ipc.shm.live_diag_names`)."""
        k = super().write_diag(out)
        out[k:k + 3] = (int(self.status), self.scale, self.seq)
        return k + 3


