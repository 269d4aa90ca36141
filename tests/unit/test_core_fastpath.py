"""The compiled cycle (the C kernels of rakcd.compiled._kernels, through rakcd.compiled.backend)
computes the same set-points as the reference numpy step."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.job.parse import parse_job
from rakcd.io.jobs import load_job
from rakcd.core.motion.runs import JobRun

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.full_only(
    "Example 2's longer whole run; make test keeps Case A and Case B (both T_J)")) if n == "ex2_spiral_circle.yaml" else n
    for n in sorted(p.name for p in EX.glob("ex*.yaml"))])
def test_fast_path_equals_reference_over_whole_runs(name):
    job = load_job(EX / name)
    fast, ref = JobRun(job, diagnostics="basic"), JobRun(job, diagnostics="full")
    assert fast.controller._plan is not None and ref.controller._plan is None
    rng = np.random.default_rng(0)
    worst = 0.0
    while not fast.done:
        # measured-mode feedback now and then, with servo-like lag
        qm = None if fast.cycles % 3 else fast.q + rng.normal(scale=1e-5, size=fast.q.shape)
        a, b = fast.step(qm), ref.step(qm)
        worst = max(worst, float(np.max(np.abs(a - b))))
        np.testing.assert_allclose(fast.controller.diag.e, ref.controller.diag.e, atol=1e-9)
    assert worst < 1e-9


def test_fast_path_with_time_scaling_and_baseline():
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    from dataclasses import replace
    for j in (job, replace(job, params=replace(job.params, baseline=True))):
        fast, ref = JobRun(j, diagnostics="off"), JobRun(j, diagnostics="full")
        for i in range(600):
            rate = 1.0 if i < 200 else max(0.0, 1.0 - (i - 200) / 100)
            np.testing.assert_allclose(fast.step(rate=rate), ref.step(rate=rate), atol=1e-9)


def test_minimal_motion_and_dh_robot_use_the_fast_path():
    text = """
robot: iiwa14
start_deg: [10, 30, 0, -60, 0, 45, 0]
tasks: [{type: position, point: flange}, {type: orientation, representation: equivalent_axis}]
criterion: {type: minimal_motion, gamma: 0.5}
controller: {alpha: 1.0e+8, sigma: 1.0}
trajectory: [{type: cycloidal, rows: [x, y, z], by: [50, -30, 20], duration_s: 1}]
"""
    job = parse_job(text)
    fast, ref = JobRun(job, diagnostics="off"), JobRun(job, diagnostics="full")
    assert fast.controller._plan is not None
    while not fast.done:
        np.testing.assert_allclose(fast.step(), ref.step(), atol=1e-9)
    assert np.max(np.abs(ref.controller.e_prev)) < 1e-3


def test_the_compiled_path_is_the_c_extension_built_at_install():
    """The install built the extension: the default backend runs it, nothing compiled at run time."""
    from rakcd.compiled import _kernels, backend
    assert backend.available() and backend.unavailable() == ""
    assert backend.kernels() is _kernels and _kernels.__file__.endswith(".so")
    assert "numba" not in sys.modules and "llvmlite" not in sys.modules


def test_a_missing_extension_falls_back_to_the_reference_path_and_says_why():
    code = r'''
import sys
sys.modules["rakcd.compiled._kernels"] = None        # as if the install had no C compiler
from rakcd.compiled import backend
from rakcd.io.jobs import load_job
from rakcd.core.motion.runs import JobRun
run = JobRun(load_job(sys.argv[1]), diagnostics="basic")
for _ in range(100):
    run.step()
print(backend.available(), run.controller._plan is None, repr(backend.unavailable()))
'''
    out = subprocess.run([sys.executable, "-c", code, str(EX / "ex1_case_a_100ms.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    have, fallback, why = out.stdout.split(maxsplit=2)
    assert have == "False" and fallback == "True" and "not built" in why and "C compiler" in why


def test_denied_executable_memory_keeps_the_compiled_path():
    """Under systemd's MemoryDenyWriteExecute (here: prctl PR_SET_MDWE) the C kernels still run: they
    are loaded like any shared library, no memory is made executable at run time."""
    code = r'''
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:          # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
    print("NO_MDWE"); sys.exit(0)
from rakcd.compiled import backend
from rakcd.io.jobs import load_job
from rakcd.core.motion.runs import JobRun
run = JobRun(load_job(sys.argv[1]), diagnostics="basic")
for _ in range(100):
    run.step()
print(backend.available(), run.controller._plan is not None)
'''
    out = subprocess.run([sys.executable, "-c", code, str(EX / "ex1_case_a_100ms.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    if out.stdout.strip() == "NO_MDWE":
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3)")
    assert out.stdout.split() == ["True", "True"]


def _update_pair(job, q, damping="manipulability"):
    """G-hat, J-hat, w, beta at q from the compiled update and from the numpy update of the same job."""
    from dataclasses import replace
    j = replace(job, params=replace(job.params, damping=damping))
    fast, ref = JobRun(j, diagnostics="basic").controller, JobRun(j, diagnostics="full").controller
    out = []
    for c in (fast, ref):
        c.theta = np.array(q, dtype=float)
        c.i = 0
        c._update_inverse(None)
        out.append((c.j_hat, c.g_hat, c.w, c.beta))
    return out


@pytest.mark.parametrize("name", sorted(p.name for p in EX.glob("ex*.yaml")))
@pytest.mark.parametrize("damping", ["manipulability", "none", "singular_value"])
def test_compiled_update_equals_the_numpy_update(name, damping):
    """fastpath.update (Jacobian from the DH frames, Cholesky) = Posture Jacobian + numpy solve,
    at random joints and near the wrist singularity (theta5 = 0, where beta of eq 38 is active)."""
    job = load_job(EX / name)
    rng = np.random.default_rng(1)
    poses = [job.theta0 + rng.normal(scale=0.4, size=job.theta0.shape) for _ in range(5)]
    sing = job.theta0.copy()
    sing[4] = 1e-4
    for q in poses + [sing]:
        (jf, gf, wf, bf), (jr, gr, wr, br) = _update_pair(job, q, damping)
        np.testing.assert_allclose(jf, jr, atol=1e-12)
        np.testing.assert_allclose(gf, gr, rtol=1e-9, atol=1e-9)
        assert wf == pytest.approx(wr, rel=1e-9, abs=1e-15) and bf == pytest.approx(br, rel=1e-9, abs=1e-15)


def test_compiled_update_geometric_orientation_jacobian():
    text = (EX / "ex2_spiral_circle.yaml").read_text().replace(
        "{type: orientation, representation: equivalent_axis}",
        "{type: orientation, representation: equivalent_axis, jacobian: geometric}")
    job = parse_job(text)
    assert job.posture().tasks[1].mode == "geometric"
    (jf, gf, _, _), (jr, gr, _, _) = _update_pair(job, job.theta0 + 0.3)
    np.testing.assert_allclose(jf, jr, atol=1e-12)
    np.testing.assert_allclose(gf, gr, atol=1e-9)


def test_update_cycles_stay_compiled():
    """No numpy Jacobian or solve on an update cycle of the compiled backend: the update is one kernel call."""
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    run = JobRun(job, diagnostics="basic")
    c = run.controller
    calls = []
    c.posture.jacobian = lambda *a, **k: calls.append("posture.jacobian")
    c._inverse = lambda *a, **k: calls.append("numpy inverse")
    for _ in range(120):
        run.step()
    assert calls == [] and c.inversions == 3        # cycles 0, 50 and 100


@pytest.mark.parametrize("mode, damping", [("periodic", "manipulability"), ("event", "manipulability"),
                                           ("periodic", "singular_value"), ("event", "singular_value")])
def test_explicit_backends_agree(mode, damping):
    """backend: numpy and backend: compiled give the same set-points, inversion for inversion (with
    singular-value damping the compiled run takes numpy's inverse of the kernel's J every update)."""
    from dataclasses import replace
    base = load_job(EX / "ex1_case_a_100ms.yaml")
    p = replace(base.params, jacobian_update=mode, damping=damping)
    a = JobRun(replace(base, params=replace(p, backend="numpy")))
    b = JobRun(replace(base, params=replace(p, backend="compiled")))
    assert a.controller._plan is None and b.controller._plan is not None
    while not a.done:
        np.testing.assert_allclose(a.step(), b.step(), atol=1e-9)
    assert a.controller.inversions == b.controller.inversions


def test_backend_compiled_refuses_full_diagnostics():
    from dataclasses import replace
    from rakcd.core.controller.params import ControllerError
    base = load_job(EX / "ex1_case_a_100ms.yaml")
    with pytest.raises(ControllerError, match="full diagnostics"):
        JobRun(replace(base, params=replace(base.params, backend="compiled")), diagnostics="full")


@pytest.mark.parametrize("mode", ["periodic", "event"])
def test_the_bound_cycle_equals_the_compiled_step_bit_for_bit(mode):
    """A run's cycle bound as one kernel call (AdaptiveController.bind_cycle) gives the set-points,
    rates, E, the shaper's counts and the deviation filter of the step-by-step compiled path (the
    controller's kernel, then the shaper's), exactly: measured mode with a reference (the filter
    starts on the first deviation), without one, and none; time scaling; steps the shaper limits."""
    from dataclasses import replace
    base = load_job(EX / "ex1_case_a_100ms.yaml")
    job = replace(base, params=replace(base.params, jacobian_update=mode))
    bound, plain = JobRun(job, diagnostics="basic"), JobRun(job, diagnostics="basic")
    plain._unbound = True
    rng = np.random.default_rng(1)
    i = 0
    while not plain.done:
        rate = 1.0 if i < 400 else max(0.2, 1.0 - (i - 400) / 200)
        q_ref = plain.q.copy()
        q_meas = q_ref + rng.normal(scale=2e-5, size=q_ref.shape)
        args = [(q_meas, q_ref), (q_meas, None), (None, None)][0 if i % 7 else 1 + (i // 7) % 2]
        a, b = bound.step(args[0], rate, args[1]), plain.step(args[0], rate, args[1])
        assert np.array_equal(a, b) and np.array_equal(bound.qd, plain.qd), i
        assert np.array_equal(bound.controller.diag.e, plain.controller.diag.e), i
        assert bound.controller.diag.k_norm == plain.controller.diag.k_norm, i
        i += 1
    assert bound._cycle is not None and plain._cycle is None and plain.controller.compiled
    assert bound.shaper.limited == plain.shaper.limited > 0
    assert np.array_equal(bound._dev, plain._dev)
    assert bound.controller.inversions == plain.controller.inversions
    from rakcd.core.controller.params import ControllerError
    with pytest.raises(ControllerError, match="bound to a run"):
        bound.controller.step(bound.xd, bound.xd_dot)
