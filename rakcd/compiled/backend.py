"""Compiled fast path of one controller cycle (the C kernels, built at install), for the common posture stacks.

The reference implementation is :meth:`AdaptiveController.step` (plain numpy). The C extension
:mod:`rakcd.compiled._kernels` (rakcd/compiled/_kernels.c, compiled by ``pip install``) fuses the
per-cycle work of that method — forward kinematics, X, E, the K_I update of eq 32, Omega of eq
34/39 and the trapezoid of eq 33 — into one call, for robots that have a DH description and tasks
of the four built-in types, with criteria ``none``, ``joint_limits`` or ``minimal_motion``.
Anything else (and an install that did not build the extension) uses the reference path. Its
``update`` is the pseudoinverse update of the same stacks (J-hat of eq 5 from the DH frames, w,
beta of eq 38, G-hat of eq 37 by Cholesky), so an update cycle stays compiled too.

Both paths compute the same equations; tests hold them to agree within 1e-9 over whole runs.
The machine code is the extension's, loaded like any shared library: no compile at run time, no
executable memory made (it runs under MemoryDenyWriteExecute).
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from rakcd.compiled.codes import (CRIT_JOINT_LIMITS, CRIT_MINIMAL_MOTION, CRIT_NONE, TASK_HEIGHT, TASK_JOINT,
                                  TASK_ORIENTATION, TASK_POSITION)
from rakcd.core.criteria import JointLimitAvoidance, MinimalMotion, NoCriterion
from rakcd.core.tasks import ElbowHeightTask, JointTask, OrientationTask, PositionTask

_STATE: dict[str, str] = {}


def unavailable() -> str:
    """Why the compiled path is off here, or "" when it can run: the C extension
    :mod:`rakcd.compiled._kernels` was not built (an install without a C compiler, or a source
    tree never installed). Decided once, on first use."""
    if "reason" not in _STATE:
        try:
            from rakcd.compiled import _kernels  # noqa: F401  # built by pip install (setup.py)
            reason = ""
        except ImportError as exc:
            reason = (f"the C extension rakcd.compiled._kernels is not built ({exc}); "
                      "reinstall with a C compiler: pip install -e . (make installs gcc)")
        _STATE["reason"] = reason
    return _STATE["reason"]


def available() -> bool:
    """True when the compiled path can run here (see :func:`unavailable`)."""
    return unavailable() == ""


def kernels() -> ModuleType:
    """The compiled kernels (:mod:`rakcd.compiled._kernels`): only call it when :func:`available`."""
    from rakcd.compiled import _kernels

    return _kernels


class Plan:
    """Constant arrays describing one posture stack for the kernels of :mod:`rakcd.compiled._kernels`
    (DH a, cos alpha, sin alpha, d, offsets in m and rad; frame scratch; the tasks as integer codes)."""

    def __init__(self, dh, tasks: list, row_starts: list[int], criterion, n: int, m: int) -> None:
        a, alpha, d, off, points, end_frame = dh
        self.a, self.d, self.off = (np.ascontiguousarray(v, dtype=np.float64) for v in (a, d, off))
        self.ca, self.sa = np.cos(alpha), np.sin(alpha)
        self.nf = len(a)
        self.Rs = np.zeros((self.nf + 1, 3, 3))
        self.os = np.zeros((self.nf + 1, 3))
        k = len(tasks)
        self.ttype = np.zeros(k, np.int64)
        self.tframe = np.zeros(k, np.int64)
        self.toff = np.zeros((k, 3))
        self.trow = np.array(row_starts, np.int64)
        self.tjoint = np.zeros(k, np.int64)
        self.tmode = np.zeros(k, np.int64)      # orientation Jacobian: 0 exact (L(phi) J_w), 1 geometric
        self.end_frame = int(end_frame)
        for i, t in enumerate(tasks):
            if isinstance(t, JointTask):
                self.ttype[i], self.tjoint[i] = TASK_JOINT, t.joint - 1
            elif isinstance(t, OrientationTask):
                self.ttype[i] = TASK_ORIENTATION
                self.tmode[i] = 0 if t.mode == "exact" else 1
            else:
                frame, offset = points[t.point]
                self.ttype[i] = TASK_POSITION if isinstance(t, PositionTask) else TASK_HEIGHT
                self.tframe[i], self.toff[i] = frame, offset
        self.cvec1, self.cvec2 = np.zeros(n), np.ones(n)
        if isinstance(criterion, JointLimitAvoidance):
            self.ctype = CRIT_JOINT_LIMITS
            self.cvec1, self.cvec2 = np.array(criterion.center, float), np.array(criterion.span, float)
        elif isinstance(criterion, MinimalMotion):
            self.ctype = CRIT_MINIMAL_MOTION
            self.cvec1 = np.array(criterion.q0, float)
        else:
            self.ctype = CRIT_NONE
        self.k = np.zeros((m, m))
        self.x = np.zeros(m)


def make_plan(posture, criterion) -> Plan | None:
    """A Plan for this posture and criterion, or None when the fast path does not apply (the
    extension is not built, the robot has no DH description, a task or criterion it does not run)."""
    if not available():
        return None
    if type(criterion) not in (JointLimitAvoidance, MinimalMotion, NoCriterion):
        return None
    dh = getattr(posture.robot, "dh_params", lambda: None)()
    if dh is None:
        return None
    points = dh[4]
    starts, i = [], 0
    for t in posture.tasks:
        if type(t) not in (PositionTask, OrientationTask, ElbowHeightTask, JointTask):
            return None
        if isinstance(t, (PositionTask, ElbowHeightTask)) and t.point not in points:
            return None
        starts.append(i)
        i += t.rows
    return Plan(dh, posture.tasks, starts, criterion, posture.robot.n, posture.m)
