"""``rakc sim``'s fast path: the whole run, full diagnostics included, in one compiled call.

The controller's cycle is sequential, so the run is one C loop (``run_periodic`` of
:mod:`rakcd.compiled._kernels`) over the same kernels the loop's cycle calls (``cycle``,
``update``, ``jacobian``), with the full diagnostics of every cycle — ||H|| = ||I - J G-hat||_2
(eq 10), det J, lambda_max(K) and the bound q/k of eqs 20/30 — computed in the same loop from small
symmetric eigenvalue problems (cyclic Jacobi, warm-started from the previous cycle's eigenvectors:
consecutive matrices differ little, so one or two sweeps converge). (Batched numpy SVDs and
eigenvalues over the whole run were tried first: 1.5 us per small matrix, 7 ms of a Case A run,
more than the run itself.)

Applies to the periodic schedule with X from Theta_i (the paper's scheme) on a posture the
compiled backend runs (:func:`rakcd.compiled.backend.make_plan`); anything else (baseline, event
trigger, a plant model, rotation-vector rows, the extension not built) returns None and ``rakc sim``
steps the numpy reference as before. The two agree to 1e-9 relative (tests/unit/test_core_simulate.py).
"""

from __future__ import annotations

import time

import numpy as np

from rakcd.compiled import backend
from rakcd.compiled.codes import UPDATE_MANIPULABILITY, UPDATE_NONE


def fast_applicable(job) -> bool:
    """Whether :func:`run_fast` can run ``job`` (before building anything costly)."""
    p = job.params
    return (not p.baseline and p.jacobian_update == "periodic" and p.damping in ("manipulability", "none")
            and p.backend != "numpy")


def run_fast(run, steps: int) -> tuple[dict[str, np.ndarray], int, bool, float] | None:
    """Run ``steps`` cycles of ``run`` (a fresh :class:`rakcd.core.motion.runs.JobRun`) compiled; returns the
    telemetry (the arrays :func:`rakcd.offline.simulate.simulate` records, SI), the number of pseudoinverse
    updates, whether the run stopped on a non-finite value, and the run's wall time (s: X_d for
    the whole run, the compiled loop and its diagnostics); None when the fast path does not apply
    (the caller then steps the numpy reference)."""
    plan = backend.make_plan(run.posture, run.controller.criterion)
    if plan is None:
        return None
    t0 = time.perf_counter()
    out = _run(run, plan, steps)
    return None if out is None else (*out, time.perf_counter() - t0)


def _run(run, plan, steps: int) -> tuple[dict[str, np.ndarray], int, bool] | None:
    run_periodic = backend.kernels().run_periodic
    p = run.controller.p
    ctrl = run.controller
    period = run.period
    ts = run.grid_times(steps)     # the grid JobRun evaluates, block by block
    n, m = run.posture.robot.n, run.posture.m
    if steps:
        xd, xdd = run.trajectory.evaluate_many(ts)
        xd, xdd = np.ascontiguousarray(xd, dtype=float), np.ascontiguousarray(xdd, dtype=float)
    else:
        xd, xdd = np.zeros((0, m)), np.zeros((0, m))
    q = np.zeros((steps + 1, n))
    x, e = np.zeros((steps, m)), np.zeros((steps, m))
    diag, wb = np.zeros((steps, 4)), np.zeros((steps, 2))
    damping = UPDATE_MANIPULABILITY if p.damping == "manipulability" else UPDATE_NONE
    if run.shaper is None:
        accel_bound, q_lo, q_hi, brake = (np.full(n, np.inf), np.full(n, -np.inf), np.full(n, np.inf),
                                          np.full(n, np.inf))
    else:
        accel_bound = np.ascontiguousarray(run.shaper.bound, dtype=float)
        q_lo, q_hi, brake = (np.ascontiguousarray(a, dtype=float) for a in run.shaper.curve())
    done, updates, status = run_periodic(
        np.array(run.q, dtype=float), xd, xdd, p.nu if p.nu is not None else 0, p.delay, plan.a, plan.ca, plan.sa,
        plan.d, plan.off, plan.nf, plan.Rs, plan.os, plan.ttype, plan.tframe, plan.toff, plan.trow, plan.tjoint,
        plan.tmode, plan.end_frame, damping, p.beta0, p.w0, ctrl.kp, ctrl.k0, ctrl.c1, ctrl.c2, plan.ctype,
        plan.cvec1, plan.cvec2, float(p.gamma), period, float(p.alpha), bool(p.baseline), float(p.baseline_k),
        accel_bound, q_lo, q_hi, brake, q, x, e, diag, wb)
    if status == 2:
        return None                                   # a singular update: numpy says how
    s = slice(0, done)
    tel = {"t": ts[s].copy(), "q": q[: done + 1], "qd": np.diff(q[: done + 1], axis=0) / period,
           "xd": xd[s], "x": x[s], "err_cmd": e[s], "h_norm": diag[s, 0], "det_j": diag[s, 1], "k_norm": diag[s, 2],
           "bound": diag[s, 3], "w": wb[s, 0], "beta": wb[s, 1]}
    return tel, int(updates), status == 1
