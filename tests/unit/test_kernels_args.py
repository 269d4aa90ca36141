"""The C kernels (rakcd.compiled._kernels) check what they are given: a wrong dtype, shape, layout
or index raises ValueError naming the argument, before any work and without a crash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rakcd.compiled import _kernels as K
from rakcd.compiled.backend import make_plan
from rakcd.compiled.codes import UPDATE_MANIPULABILITY
from rakcd.core.lie import EPS, SERIES_BELOW
from rakcd.core.motion.runs import JobRun
from rakcd.io.jobs import load_job

EX = Path(__file__).resolve().parents[2] / "examples"


def test_the_kernels_constants_are_the_cores() -> None:
    from rakcd.compiled import codes
    assert K.EPS == EPS and K.SERIES_BELOW == SERIES_BELOW
    names = [n for n in dir(codes) if n.startswith(("TASK_", "CRIT_", "UPDATE_"))]
    assert len(names) == 10 and all(getattr(K, n) == getattr(codes, n) for n in names)


@pytest.fixture(scope="module")
def case_a():
    """Example 1 Case A's plan and a controller's arrays, the arguments of one good call each."""
    c = JobRun(load_job(EX / "ex1_case_a_100ms.yaml"), diagnostics="basic").controller
    pl = make_plan(c.posture, c.criterion)
    assert pl is not None
    return c, pl


def _chain(pl, mode: bool = True) -> list:
    out = [pl.a, pl.ca, pl.sa, pl.d, pl.off, pl.nf, pl.Rs, pl.os, pl.ttype, pl.tframe, pl.toff, pl.trow,
           pl.tjoint]
    return out + ([pl.tmode, pl.end_frame] if mode else [pl.end_frame])


def _cycle_args(c, pl) -> list:
    m, n = c.m, c.n
    return ([c.theta, c.theta, np.zeros(m), np.zeros(m), True, False, 1.0] + _chain(pl, mode=False)
            + [c.k_i.copy(), c.kp, np.zeros(m), c.c1, c.c2, np.zeros((n, m)), np.zeros((m, n)), pl.ctype,
               pl.cvec1, pl.cvec2, 0.0, np.zeros(n), 0.002, np.zeros(m), np.zeros(m), np.zeros((m, m)), np.zeros(n),
               np.zeros(n), np.zeros(n)])


def _update_args(c, pl) -> list:
    return ([c.theta] + _chain(pl) + [UPDATE_MANIPULABILITY, 0.007, 0.015, np.zeros((c.m, c.n)),
                                      np.zeros((c.n, c.m))])


def test_good_calls_run(case_a) -> None:
    c, pl = case_a
    args = _cycle_args(c, pl)
    assert K.cycle(*args) == pytest.approx(np.linalg.norm(c.kp + c.k_i))
    np.testing.assert_allclose(args[34], c.posture.x(c.theta), atol=1e-12)    # x = X(theta)
    w, beta, ok = K.update(*_update_args(c, pl))
    assert ok and w > 0 and beta >= 0


# (index in cycle's argument list, name in the message, a bad value)
CYCLE_BAD = [
    (1, "theta", np.zeros(5, np.float32)),               # dtype
    (1, "theta", [0.0] * 5),                             # not a buffer
    (0, "q_x", np.zeros(6)),                             # length against theta's
    (2, "xd", np.zeros((4, 1))),                         # dimensions
    (21, "k_i", np.asfortranarray(np.arange(16.0).reshape(4, 4))),   # layout: Fortran order
    (22, "kp", np.zeros((4, 5))),
    (26, "g", np.zeros((4, 5))),                         # G-hat is n x m
    (15, "ttype", np.zeros(2)),                          # float codes where int64 is due
    (18, "trow", np.array([0, 4], np.int64)),            # a task's rows past m
    (34, "x", np.zeros(4)[::2]),                         # not contiguous
    (13, "Rs", np.zeros((5, 3, 3))),                     # nf + 1 frames
    (4, "first", np.array([1, 2])),                      # no truth value
    (6, "baseline_k", "1.0"),
    (12, "nf", 5.0),                                     # an integer argument
    (12, "nf", 9),                                       # more frames than joints
    (20, "end_frame", 7),
]


@pytest.mark.parametrize("index, name, bad", CYCLE_BAD, ids=[f"{n}-{i}" for i, (_, n, _b) in enumerate(CYCLE_BAD)])
def test_a_bad_cycle_argument_is_a_value_error_naming_it(case_a, index: int, name: str, bad) -> None:
    c, pl = case_a
    args = _cycle_args(c, pl)
    k_i = args[21]
    before = k_i.copy()
    args[index] = bad
    with pytest.raises(ValueError, match=f"cycle: .*'{name}'"):
        K.cycle(*args)
    np.testing.assert_array_equal(k_i, before)                 # nothing written


def test_outputs_must_be_writable(case_a) -> None:
    c, pl = case_a
    args = _cycle_args(c, pl)
    ro = np.zeros(c.n)
    ro.flags.writeable = False
    args[39] = ro
    with pytest.raises(ValueError, match="'theta_next' must be a C-contiguous writable float64 .*read-only"):
        K.cycle(*args)


def test_a_transposed_matrix_is_named_not_c_contiguous(case_a) -> None:
    c, pl = case_a
    args = _cycle_args(c, pl)
    args[26] = np.zeros((c.m, c.n)).T                     # G-hat as numpy's solve(...).T gives it
    with pytest.raises(ValueError, match="'g' must be a C-contiguous float64 .*not C-contiguous"):
        K.cycle(*args)


def test_an_unknown_task_kind_or_joint_is_refused(case_a) -> None:
    c, pl = case_a
    args = _update_args(c, pl)
    args[9] = np.array([0, 7], np.int64)
    with pytest.raises(ValueError, match="unknown kind 7"):
        K.update(*args)
    args = _update_args(c, pl)
    args[9], args[13] = np.array([0, 3], np.int64), np.array([0, 5], np.int64)   # joint 6 of 5
    with pytest.raises(ValueError, match="joint 5 of 'tjoint'"):
        K.update(*args)


def test_the_wrong_number_of_arguments_is_a_type_error(case_a) -> None:
    c, pl = case_a
    with pytest.raises(TypeError, match="takes 40 positional arguments, got 39"):
        K.cycle(*_cycle_args(c, pl)[:-1])


@pytest.mark.parametrize("call, match", [
    (lambda: K.gram(np.zeros((3, 2)), np.zeros((2, 2))), "gram: argument 'out' must have shape \\(3, 3\\)"),
    (lambda: K.gram(np.zeros((3, 2), np.int64), np.zeros((3, 3))), "gram: argument 'a' must be float64"),
    (lambda: K.det_small(np.zeros((2, 3))), "det_small: argument 'jac' must be square"),
    (lambda: K.eig_extremes_sym(np.zeros((3, 3)), np.eye(2), np.zeros((3, 3))), "argument 'v' must have shape"),
    (lambda: K.observe(np.zeros(2), np.zeros(2), np.zeros(3), np.zeros(3), np.zeros((2, 4)), np.ones(2)),
     "observe: argument 'q' must have shape \\(4,\\)"),
    (lambda: K.diagnose_cycle(np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 3)), np.zeros((2, 2)),
                              np.zeros((2, 2)), np.zeros(3), np.zeros(2), 1e9, 1.0, np.zeros((3, 3, 3)),
                              np.zeros((3, 2, 2)), np.zeros((2, 3))), "argument 'vs' must have shape \\(3, 2, 2\\)"),
])
def test_the_small_kernels_check_their_arguments(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


def test_run_periodic_checks_its_outputs_against_the_steps(case_a) -> None:
    from rakcd.compiled.codes import UPDATE_NONE
    c, pl = case_a
    m, n, steps = c.m, c.n, 10
    inf = np.full(n, np.inf)
    xd = np.tile(c.posture.x(c.theta), (steps, 1))       # hold the start posture
    args = ([c.theta, xd, np.zeros((steps, m)), 50, True] + _chain(pl)
            + [UPDATE_NONE, 0.007, 0.015, c.kp, c.k0, c.c1, c.c2, pl.ctype, pl.cvec1, pl.cvec2, 1.0, 0.002, 1e9,
               False, 200.0, inf, -inf, inf, inf, np.zeros((steps, n)), np.zeros((steps, m)),
               np.zeros((steps, m)), np.zeros((steps, 4)), np.zeros((steps, 2))])
    with pytest.raises(ValueError, match="'q_out' must have shape \\(11, 5\\), got \\(10, 5\\)"):
        K.run_periodic(*args)
    args[39] = np.zeros((steps + 1, n))
    done, updates, status = K.run_periodic(*args)
    assert (done, updates, status) == (steps, 1, 0)
    assert np.array_equal(args[39][0], c.theta) and np.isfinite(args[39]).all()


def _stepper_args(c, pl) -> list:
    n, m = c.n, c.m
    return (_chain(pl, mode=False) + [False, 0.0, c.k_i, c.kp, c.c1, c.c2, c.g_hat, c.j_hat, pl.ctype, pl.cvec1,
                                      pl.cvec2, 0.002, c.theta.copy(), np.zeros(n), np.zeros(n), np.zeros(n),
                                      np.zeros(m), np.zeros(m), np.zeros(m), np.zeros((m, m)), np.zeros(n),
                                      np.zeros(m), np.zeros(m), np.zeros(n), np.zeros(n), 0.04, np.zeros(n),
                                      True, c.theta.copy(), np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf),
                                      np.full(n, np.inf), np.zeros((4, 2 * m))])


def test_the_bound_cycle_checks_what_it_binds_and_each_step(case_a) -> None:
    """``stepper`` checks every array it binds (named, as the other kernels do); ``Stepper.step``
    its measured joints and the sample row it is told to take."""
    c, pl = case_a
    args = _stepper_args(c, pl)
    s = K.stepper(*args)
    k_norm, limited, ratio = s.step(None, None, True, 0.0, 3)
    assert np.isfinite(k_norm) and limited in (True, False) and ratio == 0.0
    bad = list(args)
    bad[35] = np.zeros(c.m + 1)                                   # xd of the wrong length
    with pytest.raises(ValueError, match="'xd' must have shape"):
        K.stepper(*bad)
    bad = list(args)
    bad[47] = np.zeros((4, c.m))                                  # samples without dX_d
    with pytest.raises(ValueError, match="'samples' must have shape"):
        K.stepper(*bad)
    with pytest.raises(ValueError, match="row 4 of 4 bound samples"):
        s.step(None, None, False, 0.0, 4)
    with pytest.raises(ValueError, match="'q_meas' must have shape"):
        s.step(np.zeros(c.n + 1), None, False, 0.0, -1)
    with pytest.raises(ValueError, match="'q_meas' must be a C-contiguous"):
        s.step(np.zeros((c.n, 2))[:, 0], None, False, 0.0, -1)
    with pytest.raises(TypeError, match="takes 48 positional arguments"):
        K.stepper(*args[:-1])
