"""The paper's five runs offline, held to the issue's bounds; the baseline; the upload check."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.job.parse import parse_job
from rakcd.io.jobs import load_job
from rakcd.core.motion.check import check_job
from rakcd.core.motion.runs import JobRun, JointMove
from rakcd.cli.sim import sim_main
from rakcd.offline.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
EX = ROOT / "examples"

# (file, {component: max |error| bound}, extra checks)
BOUNDS = [
    ("ex1_case_a_100ms.yaml", {"x": 1.3, "y": 1.3, "z": 1.3, "h": 1.1}),
    ("ex1_case_a_never.yaml", {"x": 1.4, "y": 1.4, "z": 1.4, "h": 0.4}),
    ("ex1_case_b_100ms.yaml", {"x": 0.9, "y": 0.9, "z": 0.9, "theta4": 0.6}),
    ("ex1_case_b_never.yaml", {"x": 1.05, "y": 1.05, "z": 1.05, "theta4": 0.6}),
    ("ex2_spiral_circle.yaml", {"x": 4.5, "y": 4.5, "z": 4.5, "rx": 0.7, "ry": 0.7, "rz": 0.7}),
]


@pytest.mark.parametrize("name, bounds", BOUNDS)
def test_paper_runs_within_bounds(name, bounds, capsys):
    assert sim_main([str(EX / name), "--json"]) == 0
    (s,) = json.loads(capsys.readouterr().out)
    assert not s["diverged"]
    comps = {c["name"]: c for c in s["components"]}
    for comp, bound in bounds.items():
        assert comps[comp]["max_abs_error"] <= bound, (comp, comps[comp])
    assert s["cycles"] == round(load_job(EX / name).duration / 0.002)
    if name.startswith("ex2"):
        assert s["max_joint_speed_deg_s"] <= 135
        assert s["det_j_sign_changes"] >= 2
    if name == "ex1_case_a_never.yaml":
        assert s["max_h_norm"] > 1.0    # beyond the proof's conservative limit, as in the paper (2.8)


def test_rakc_sim_through_the_console_script(tmp_path):
    pytest.importorskip("matplotlib", reason="--out draws the figures: the 'plots' extra (pip install 'rakcd[plots]')")
    exe = Path(sys.executable).with_name("rakc")
    if not exe.exists():
        pytest.fail("the rakc console script is not installed in this venv (pip install -e .)")
    # the console script, its table and files are what is tested; the compiled whole run equals
    # the numpy one in test_compiled_whole_run_equals_the_numpy_reference
    p = subprocess.run([str(exe), "sim", str(EX / "ex1_case_a_100ms.yaml"), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "x (mm)" in p.stdout and "real-time factor" in p.stdout
    d = tmp_path / "out" / "ex1_case_a_100ms"
    assert str(d / "summary.json") in p.stdout
    s = json.loads((d / "summary.json").read_text())
    assert [c["name"] for c in s["components"]] == ["x", "y", "z", "h"]
    assert s["initial_posture"][0]["value"] == pytest.approx(342.17, abs=0.01)
    lines = (d / "telemetry.csv").read_text().splitlines()
    head = lines[0].split(",")                     # the run telemetry's names (rakcd.core.columns)
    assert len(lines) == 1500 + 1 and head[:3] == ["cycle", "t", "q_cmd_1"] and "err_cmd_x_m" in head
    last = dict(zip(head, lines[-1].split(",")))
    assert last["cycle"] == "1500" and float(last["t"]) == pytest.approx(3.0)   # t reached, as a run's
    assert {"errors.png", "joints.png", "joint_speeds.png", "norms.png", "trace.png"} <= {f.name for f in d.iterdir()}


def test_rakc_sim_several_jobs_one_table_and_exit_codes(tmp_path, capsys):
    """Several jobs: one table, a row per run; --json a list; a diverged run exits 5 naming its
    cause (the iiwa14 tool-down job with the paper's orientation rows); a bad file exits 1.
    In process (rakcd.cli.main.main, what the console script calls; the script itself is run
    by the test above)."""
    from rakcd.cli.main import main

    def rakc(*args: str) -> tuple[int, str, str]:
        code = main(["sim", *args])
        out = capsys.readouterr()
        return code, out.out, out.err

    jobs = [str(EX / "ex1_case_a_100ms.yaml"), str(EX / "ex1_case_b_100ms.yaml")]
    code, out, err = rakc(*jobs, "--baseline")
    assert code == 0, err
    rows = [ln for ln in out.splitlines() if ln.startswith("ex1_case_")]
    assert len(rows) == 4 and "adaptive" in rows[0] and "baseline" in rows[1]
    assert "max|e| mm (row)" in out.splitlines()[0]
    code, out, err = rakc(*jobs, "--json")
    assert code == 0 and [s["file"] for s in json.loads(out)] == jobs
    with np.errstate(all="ignore"):
        code, out, err = rakc(str(EX / "iiwa14_tool_down_paper.yaml"), jobs[0])
    assert code == 5, err
    assert "iiwa14_tool_down_paper [adaptive] diverged at t = " in out
    assert "equivalent-axis vector, which wraps at a 180 deg rotation" in out
    assert "use representation: rotation_vector" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    code, out, err = rakc(str(bad))
    assert code == 1 and "bad.yaml" in err and "Traceback" not in err
    code, out, err = rakc(str(tmp_path / "missing.yaml"))
    assert code == 1 and "missing.yaml" in err
    code, out, err = rakc()
    assert code == 2


def test_divergence_reasons_name_the_row_the_limit_and_the_singularity():
    """divergence_reason on the kinds it tells apart: the paper's orientation at 180 deg, a joint
    past its limit, a singularity, a target out of reach (a task row)."""
    job = load_job(EX / "iiwa14_tool_down_paper.yaml")
    with np.errstate(all="ignore"):
        s = simulate(job).summary
    assert s["diverged"] and s["diverged_reason"]["kind"] == "representation"
    assert s["diverged_reason"]["row"] in ("rx", "ry", "rz")
    far = parse_job((EX / "ex1_case_a_100ms.yaml").read_text().replace("to: [500, 500, 500]", "to: [3000, 500, 500]"))
    r = simulate(far).summary["diverged_reason"]
    assert r["kind"] in ("task_row", "joint_limit", "singularity") and r["row"] in ("x", "y", "z", "h")
    assert "limit 25 mm" in r["text"]
    from rakcd.offline.simulate import divergence_reason
    case_a = load_job(EX / "ex1_case_a_100ms.yaml")
    tel = {k: v.copy() for k, v in simulate(case_a).telemetry.items()}
    limit = np.array([case_a.max_error_m] * 4)
    tel["err_cmd"][200, 3] = 0.04                                  # row h 40 mm beyond its 25 mm limit
    r = divergence_reason(case_a, tel, 200, limit)
    assert r["kind"] == "task_row" and r["row"] == "h" and "40.0 mm (limit 25 mm) at t = 0.400 s" in r["text"]
    tel["w"][190] = 0.001                                    # the arm near a singularity just before
    r = divergence_reason(case_a, tel, 200, limit)
    assert r["kind"] == "singularity" and "w fell to 0.001" in r["text"]
    tel["q"][181, 2] = case_a.robot.q_max[2] + 0.01          # joint 3 past its limit at cycle 180
    r = divergence_reason(case_a, tel, 200, limit)
    assert r["kind"] == "joint_limit" and r["joint"] == 3 and "t = 0.360 s" in r["text"]


def test_baseline_runs_beside_the_adaptive_law():
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    a = simulate(job)
    b = simulate(job, baseline=True)
    assert b.label == "baseline" and not b.summary["diverged"]
    # the baseline inverts J every cycle: its mismatch is zero, the adaptive one's is not
    assert b.summary["max_h_norm"] < 1e-6 < a.summary["max_h_norm"]


def test_deterministic_bit_for_bit():
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    r1, r2 = JobRun(job), JobRun(job)
    for _ in range(300):
        assert np.array_equal(r1.step(), r2.step())


def test_rate_scaling_pauses_and_resumes():
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    run = JobRun(job)
    for _ in range(200):
        run.step()
    t = run.t
    q_last = None
    for _ in range(300):
        q_last = run.step(rate=0.0)
    assert run.t == t
    q_more = run.step(rate=0.0)
    assert np.max(np.abs(q_more - q_last)) < 1e-6     # at rest while paused
    while not run.done:
        run.step()
    assert np.max(np.abs(run.controller.e_prev)) < 2e-3


CHECK_JOB = """\
name: check
robot: puma562_extra_link
start_deg: [-45, -20, -5, 0, 50]
tasks: [{type: position, point: tip}, {type: elbow_height}]
criterion: {type: joint_limits}
trajectory:
  - {type: cycloidal, rows: [x, y, z], to: %s, duration_s: %s}
"""


def test_check_accepts_the_paper_run():
    assert check_job(load_job(EX / "ex1_case_a_100ms.yaml")).ok


def test_check_rejects_unreachable_with_time():
    res = check_job(parse_job(CHECK_JOB % ("[1500, 0, 500]", 2)))
    assert not res.ok and res.t_fail is not None and 0 < res.t_fail < 3
    assert "out of reach" in res.reason or "limit" in res.reason


def test_check_rejects_too_fast_with_time():
    """500 mm in 0.3 s: the set-points' acceleration bound holds the joints back, the tracking
    error passes the job's limit first (unbounded, a joint would pass its speed limit)."""
    res = check_job(parse_job(CHECK_JOB % ("[500, 500, 500]", 0.3)))
    assert not res.ok and "too fast" in res.reason and "at t =" in res.reason


def test_check_uses_the_servo_limits():
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    tight = np.radians([180, 180, 180, 300, 300, 300]) * 0.3
    res = check_job(job, qd_max=tight)
    assert not res.ok and "above its limit" in res.reason


def test_joint_move_cycloidal():
    m = JointMove(np.zeros(2), np.array([1.0, -0.5]), 1.0)
    qs = [m.step() for _ in range(500)]
    assert m.done
    np.testing.assert_allclose(qs[-1], [1.0, -0.5])
    speed = np.max(np.abs(np.diff(np.array(qs), axis=0)), axis=0) / 0.002
    np.testing.assert_allclose(speed, JointMove.peak_speed(np.zeros(2), [1.0, -0.5], 1.0), rtol=1e-3)
    with pytest.raises(ValueError):
        JointMove(np.zeros(2), np.ones(3), 1.0)


def test_error_bound_eq30_holds_where_its_premise_does():
    s = simulate(load_job(EX / "ex1_case_a_100ms.yaml")).summary["error_bound"]
    assert s["cycles_with_guarantee_pct"] > 10
    assert s["within_bound_pct"] == 100.0


@pytest.mark.parametrize("name", ["ex1_case_a_100ms.yaml", "ex1_case_a_never.yaml"])
def test_measured_mode_with_late_feedback_needs_the_reference(name):
    """Feedback two cycles old: with q_reference the run tracks as in commanded mode; without it, it diverges."""
    job = load_job(EX / name)

    def run(use_ref):
        r = JobRun(job, measured_filter_s=0.0)
        sent = [r.q.copy()]
        worst = 0.0
        while not r.done:
            old = sent[max(0, len(sent) - 3)]
            q = r.step(old.copy(), q_reference=old if use_ref else None)
            sent.append(q.copy())
            worst = max(worst, float(np.max(np.abs(r.controller.e_prev))))
            if not np.isfinite(worst) or worst > 0.05:
                return worst
        return worst

    assert run(True) < 1.5e-3
    assert run(False) > 0.05


def test_measured_mode_through_the_emulated_servo_dynamics():
    """sim-puma's joint servo model (50 Hz, acceleration limits) in the loop, feedback 2 cycles late:
    with the low-passed deviation the run tracks as in commanded mode; with the raw deviation the
    error passes 100 mm (the acceleration bound keeps each step small, so it does not blow up)."""
    from sim_puma.config import ServoConfig
    from sim_puma.model import ServoModel

    job = load_job(EX / "ex1_case_a_100ms.yaml")

    def run(tau):
        m = ServoModel(ServoConfig(start=tuple(job.theta0) + (0.0,)))
        m.track_from_here()
        r = JobRun(job, measured_filter_s=tau)
        sent, meas, t, prev, worst = [r.q.copy()], [np.array(m.measured()[:5])], 0.0, None, 0.0
        while not r.done:
            k = len(sent) - 1
            q = r.step(meas[max(0, k - 2)], q_reference=sent[max(0, k - 2)])
            if not np.all(np.isfinite(q)) or np.max(np.abs(q - sent[-1])) > 0.05:
                return math.inf
            qq = list(q) + [0.0]
            m.reference.extrapolated(qq, [(a - b) / 0.002 for a, b in zip(qq, prev or qq)], 0.002, t)
            prev = qq
            for _ in range(2):
                t += 0.001
                m.step(t)
            sent.append(q.copy())
            meas.append(np.array(m.measured()[:5]))
            worst = max(worst, float(np.max(np.abs(r.controller.e_prev))))
        return worst

    assert run(0.05) < 1.5e-3
    assert run(0.0) > 0.1


def test_measured_mode_sees_a_stuck_joint_and_compensates():
    """A joint stuck from t = 0.5 s: the measured deviation enters X, the other joints take over."""
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    r = JobRun(job)
    sent = [r.q.copy()]
    stuck = None
    arm = r.q.copy()
    while not r.done:
        ref = sent[-1]
        q = r.step(arm.copy(), q_reference=ref)
        sent.append(q.copy())
        arm = q.copy()
        if r.t >= 0.5:
            stuck = arm[3] if stuck is None else stuck
            arm[3] = stuck                      # joint 4 does not move any more
    final_tip_error = np.abs(r.controller.e_prev[:3]).max()
    assert final_tip_error < 2e-3               # the redundant arm still reaches the goal


# -- robustness to model error -------------------------------------------------------

def _max_err_mm(res):
    return np.array([c["max_abs_error"] for c in res.summary["components"]])


def test_unperturbed_plant_is_the_controllers_model():
    """A plant with zero perturbation (the DH form of the closed-form PUMA) reproduces the nominal run."""
    from rakcd.offline.simulate import perturbed_robot
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    plant = perturbed_robot(job.robot, 0.0, 0.0, seed=3)
    rng = np.random.default_rng(0)
    post, ppost = job.posture(), __import__("dataclasses").replace(job, robot=plant).posture()
    for _ in range(10):
        q = rng.uniform(job.robot.q_min, job.robot.q_max)
        np.testing.assert_allclose(ppost.x(q), post.x(q), atol=1e-12)
    a, b = simulate(job), simulate(job, plant=plant)
    np.testing.assert_allclose(_max_err_mm(b), _max_err_mm(a), atol=1e-6)


def test_a_plant_with_basic_diagnostics_runs_on_the_reference_path():
    """With a plant and the compiled backend's diagnostics (basic), the controller steps on the
    numpy reference (X from the plant), not the compiled cycle, and gives the full-diagnostics
    run's set-points."""
    from rakcd.offline.simulate import perturbed_robot
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    plant = perturbed_robot(job.robot, 1.0, 0.5, seed=1)
    basic, full = simulate(job, plant=plant, diagnostics="basic"), simulate(job, plant=plant)
    np.testing.assert_allclose(basic.telemetry["q"], full.telemetry["q"], atol=1e-12)


@pytest.mark.parametrize("name", ["ex1_case_a_100ms.yaml", pytest.param("ex2_spiral_circle.yaml", marks=pytest.mark.full_only(
    "Example 2's longer run; make test keeps Case A's perturbed plant"))])
def test_perturbed_plant_differs_and_stays_bounded(name):
    """1 mm on every link length and 0.5 deg on every joint offset: X comes from the plant, the
    Jacobian from the controller's model. The run differs from the nominal one, does not diverge,
    and its error stays within 2x the nominal maximum (and within the issue's bounds + 1 mm)."""
    from rakcd.offline.simulate import perturbed_robot
    job = load_job(EX / name)
    nominal = simulate(job)
    plant = perturbed_robot(job.robot, 1.0, 0.5, seed=1)
    p = simulate(job, plant=plant)
    assert p.summary["plant_offset_at_start"] and max(abs(v) for v in p.summary["plant_offset_at_start"]) > 1.0
    assert not p.summary["diverged"]
    en, ep = _max_err_mm(nominal), _max_err_mm(p)
    assert np.max(np.abs(ep - en)) > 0.01                      # the model error shows
    assert np.all(ep <= 2.0 * en + 0.05)
    bounds = dict(BOUNDS)[name]
    comps = {c["name"]: c["max_abs_error"] for c in p.summary["components"]}
    assert all(comps[k] <= v + 1.0 for k, v in bounds.items())
    # the plant's X follows X_d: the final posture is the target, within the run's error
    assert np.all(np.abs(p.telemetry["err_cmd"][-1]) * 1e3 < 2.0)


def test_rakc_sim_perturb_and_event_options(capsys):
    """rakc sim's options (in process, through rakcd.cli.main.main): a perturbed plant, the event
    trigger, the figures in the JSON, a bad tolerance a usage error."""
    from rakcd.cli.main import main

    args = ["sim", str(EX / "ex1_case_a_100ms.yaml"), "--perturb-mm", "0.5", "--perturb-deg", "0.2",
            "--seed", "2", "--jacobian-update", "event", "--event-threshold-mm-s", "40"]
    code = main(args)
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "pseudoinverse updates" in out.out and "plant" in out.out
    assert main(args + ["--json"]) == 0
    (s,) = json.loads(capsys.readouterr().out)
    assert s["plant"].endswith("(plant: 0.5 mm, 0.2 deg, seed 2)") and s["jacobian_update"] == "event"
    assert 0 < s["inversions"] < 100 and not s["diverged"]
    code = main(["sim", str(EX / "ex1_case_a_100ms.yaml"), "--perturb-mm", "-1"])
    assert code == 2 and "tolerances" in capsys.readouterr().err


def test_inversions_in_the_summary():
    s = simulate(load_job(EX / "ex1_case_a_100ms.yaml")).summary
    assert s["inversions"] == 30 and s["jacobian_update"] == "periodic"
    s = simulate(load_job(EX / "ex1_case_a_never.yaml")).summary
    assert s["inversions"] == 1


def test_event_trigger_keeps_a_plant_bounded_that_periodic_updates_lose():
    """Case A on a plant with 2 deg joint-offset errors (seed 3), the paper's law as written (set-points
    not acceleration-bounded): with T_J = 100 ms ||H|| against the plant passes 1 and the run
    diverges; the event trigger sees the unpredicted motion, updates far more often (a model-error
    alarm) and the run stays within the issue's Case A bounds + 1 mm. It does so with steps up to
    16x a joint's acceleration limit: bounded, the same run diverges at 0.93 s (the next test)."""
    from dataclasses import replace
    from rakcd.offline.simulate import perturbed_robot
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    plant = perturbed_robot(job.robot, 0.0, 2.0, seed=3)
    with np.errstate(all="ignore"):                  # it diverges: overflow on the way is expected
        periodic = simulate(job, plant=plant, shape=False).summary
    assert periodic["diverged"] and periodic["max_h_norm"] > 1.0
    ev = simulate(replace(job, params=replace(job.params, jacobian_update="event", jacobian_period=None)),
                  plant=plant, shape=False).summary
    assert not ev["diverged"]
    assert max(c["max_abs_error"] for c in ev["components"]) <= 1.3 + 1.0
    assert ev["inversions"] > 5 * simulate(replace(job, params=replace(job.params, jacobian_update="event",
                                                                        jacobian_period=None))).summary["inversions"]


def test_the_event_trigger_does_not_save_that_plant_with_followable_set_points():
    """The same run with the set-points' acceleration bounded (the daemon's stream): the model
    error is no longer hidden by steps the arm could not follow, and the run diverges."""
    from dataclasses import replace
    from rakcd.offline.simulate import perturbed_robot
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    plant = perturbed_robot(job.robot, 0.0, 2.0, seed=3)
    with np.errstate(all="ignore"):
        ev = simulate(replace(job, params=replace(job.params, jacobian_update="event", jacobian_period=None)),
                      plant=plant).summary
    assert ev["diverged"] and ev["diverged_at_s"] < 2.0


# -- rakc sim's compiled whole run ----------------------------------------------------

@pytest.mark.parametrize("name", ["ex1_case_a_100ms.yaml", "ex1_case_b_100ms.yaml", "ex1_case_a_never.yaml"])
def test_compiled_whole_run_equals_the_numpy_reference(name):
    """The whole run compiled with its full diagnostics = the numpy controller's, cycle by cycle."""
    job = load_job(EX / name)
    a, b = simulate(job), simulate(job, fast=False)
    assert a.summary.get("path") == "compiled whole run" and "path" not in b.summary
    ta, tb = a.telemetry, b.telemetry
    for k in ("t", "q", "qd", "xd", "x", "err_cmd"):
        np.testing.assert_allclose(ta[k], tb[k], rtol=0, atol=1e-9, err_msg=k)
    for k in ("h_norm", "k_norm", "bound", "det_j"):
        fin = np.isfinite(tb[k])
        assert np.array_equal(np.isfinite(ta[k]), fin), k
        np.testing.assert_allclose(ta[k][fin], tb[k][fin], rtol=1e-9, atol=1e-12, err_msg=k)
    assert a.summary["inversions"] == b.summary["inversions"]
    assert a.summary["error_bound"]["cycles_with_guarantee_pct"] == b.summary["error_bound"]["cycles_with_guarantee_pct"]


def test_jacobi_extremes_match_numpy():
    """The warm-started Jacobi eigenvalue kernel of the diagnostics against numpy, m = 1..7."""
    from rakcd.compiled._kernels import det_small, eig_extremes_sym
    rng = np.random.default_rng(1)
    for m in range(1, 8):
        v, b = np.eye(m), np.empty((m, m))
        for _ in range(20):
            x = rng.normal(size=(m, m))
            a = x @ x.T
            lo, hi = eig_extremes_sym(a.copy(), v, b)
            ev = np.linalg.eigvalsh(a)
            assert abs(lo - ev[0]) <= 1e-12 * ev[-1] and abs(hi - ev[-1]) <= 1e-12 * ev[-1]
            assert det_small(x) == pytest.approx(np.linalg.det(x), rel=1e-10)
        np.testing.assert_allclose(v.T @ v, np.eye(m), atol=1e-12)
