"""Offline simulation of a job: the controller against a perfect joint follower, as fast as possible.

Pure (no files, no printing: ``rakc sim``'s command line, table and files are rakcd/cli/sim.py).
:func:`simulate` records every cycle and summarises, per posture component (in X order, mm or
deg), the maximum and mean |error|, the maximum joint speed, max ||H||, sign changes of det J, the
number of pseudoinverse updates, whether the run diverged and why (:func:`divergence_reason`:
which task row, which joint limit, or which singularity), and the real-time factor. With full
diagnostics and a posture the compiled backend runs, the whole run is one compiled call
(rakcd/compiled/whole_run.py). ``baseline=True`` runs the comparison law (fixed K = k I, exact pseudoinverse
every cycle); the job's ``jacobian_update: event`` the event-triggered update (rakcd/core/controller/trigger.py).

Robustness to model error: ``--perturb-mm L --perturb-deg A --seed N`` gives the
plant a model of its own (:func:`perturbed_robot`): every link length of the controller's DH
description (each nonzero a_i, d_i and point offset component) off by L mm and every joint offset
by A deg, each with a random sign. X then comes from the plant at the joints the controller
commands, J-hat and G-hat from the controller's model, and X_d starts at the plant's X(Theta_0)
(E(0) = 0: what is measured is how the model error disturbs tracking, not the static offset).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from rakcd.compiled.whole_run import fast_applicable, run_fast
from rakcd.core.continuity import ContinuousRows
from rakcd.core.job.parse import Job
from rakcd.core.motion.approach import start_offset
from rakcd.core.motion.runs import JobRun, RunError
from rakcd.core.robots.base import Robot
from rakcd.core.robots.dh import DHRobot
from rakcd.core.tasks import OrientationTask

#: a component whose |error| exceeds this many times the job's error limit, or a non-finite value, is "diverged"
DIVERGED_FACTOR = 1.0


@dataclass
class SimResult:
    """Per-cycle telemetry of an offline run (SI) and its summary."""

    job: Job
    label: str
    telemetry: dict[str, np.ndarray]
    summary: dict = field(default_factory=dict)


def _user_scale(units: list[str]) -> tuple[np.ndarray, list[str]]:
    scale = np.array([1e3 if u == "m" else 180.0 / math.pi for u in units])
    return scale, ["mm" if u == "m" else "deg" for u in units]


def perturbed_robot(robot: Robot, perturb_mm: float, perturb_deg: float, seed: int = 0) -> Robot:
    """A plant model of ``robot``: its DH description with every link length (each nonzero a_i, d_i
    and point offset component) off by ``perturb_mm`` mm and every joint offset by ``perturb_deg``
    deg, each with a random sign (``numpy.random.default_rng(seed)``). Zero perturbation gives the
    same kinematics as ``robot``. Raises RunError for a robot without a DH description."""
    dh = robot.dh_params()
    if dh is None:
        raise RunError(f"robot {robot.name} has no DH description: it cannot be perturbed")
    a, alpha, d, off, points, end_frame = dh
    rng = np.random.default_rng(seed)
    dl, dq = perturb_mm / 1000.0, math.radians(perturb_deg)

    def shift(v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return v + dl * rng.choice([-1.0, 1.0], size=v.shape) * (v != 0)

    a2, d2 = shift(a), shift(d)
    off2 = np.asarray(off, dtype=float) + dq * rng.choice([-1.0, 1.0], size=len(a))
    pts = {name: (frame, shift(o)) for name, (frame, o) in sorted(points.items())}
    return DHRobot(name=f"{robot.name} (plant: {perturb_mm:g} mm, {perturb_deg:g} deg, seed {seed})", a=a2,
                   alpha=np.asarray(alpha, dtype=float), d=d2, offset=off2, q_min=robot.q_min, q_max=robot.q_max,
                   qd_max=robot.qd_max, points=pts, end_frame=end_frame, servo_joints=robot.servo_joints,
                   joint_names=list(robot.joint_names))


def simulate(job: Job, theta0: np.ndarray | None = None, baseline: bool = False,
             diagnostics: str = "full", baseline_k: float | None = None, plant: Robot | None = None,
             fast: bool = True, shape: bool = True) -> SimResult:
    """Run ``job`` offline; every cycle is recorded. ``plant``: the arm's own model (see module docstring).
    ``fast``: with full diagnostics, run the whole job in one compiled call where it applies
    (:mod:`rakcd.compiled.whole_run`); False always steps the numpy reference. ``shape``: bound the
    set-points' acceleration by the robot's limits as the daemon does (False: the paper's law as
    written, :mod:`rakcd.core.motion.shaping`)."""
    if baseline:
        params = replace(job.params, baseline=True,
                         baseline_k=baseline_k if baseline_k is not None else job.params.baseline_k)
        job = replace(job, params=params)
    if diagnostics == "full" and job.params.backend == "compiled":
        job = replace(job, params=replace(job.params, backend="auto"))
    run = JobRun(job, theta0, diagnostics=diagnostics, shape=shape)
    if plant is not None:
        plant_posture = replace(job, robot=plant).posture()
        run.controller.use_plant(plant_posture)
        run.x0 = plant_posture.x(run.q)
        run.trajectory.bind(run.x0)
    steps = int(math.ceil(job.duration / run.period - 1e-9))
    if fast and plant is None and diagnostics == "full" and fast_applicable(job):
        res = _simulate_fast(job, run, steps, baseline)
        if res is not None:
            return res
    n, m = job.robot.n, run.posture.m
    tel = {
        "t": np.zeros(steps), "q": np.zeros((steps + 1, n)), "qd": np.zeros((steps, n)),
        "xd": np.zeros((steps, m)), "x": np.zeros((steps, m)), "err_cmd": np.zeros((steps, m)),
        "k_norm": np.zeros(steps), "beta": np.zeros(steps), "w": np.zeros(steps),
        "h_norm": np.zeros(steps), "det_j": np.zeros(steps), "bound": np.zeros(steps),
        "compute_us": np.zeros(steps),
    }
    tel["q"][0] = run.q
    ctrl = run.controller
    diverged_at = None
    perf = time.perf_counter
    wall0 = perf()
    for i in range(steps):
        tel["t"][i] = run.t
        c0 = perf()
        q = run.step()
        tel["compute_us"][i] = (perf() - c0) * 1e6
        d = ctrl.diag
        tel["q"][i + 1] = q
        tel["qd"][i] = (q - tel["q"][i]) / run.period
        tel["xd"][i] = run.xd
        tel["x"][i] = d.x
        tel["err_cmd"][i] = d.e
        tel["k_norm"][i], tel["beta"][i], tel["w"][i] = d.k_norm, d.beta, d.w
        tel["h_norm"][i], tel["det_j"][i], tel["bound"][i] = d.h_norm, d.det_j, d.bound
        if diverged_at is None and not (np.all(np.isfinite(q)) and np.all(np.isfinite(d.e))):
            diverged_at = run.t
            for k in tel:
                tel[k] = tel[k][: i + 2] if k == "q" else tel[k][: i + 1]
            break
    wall = perf() - wall0
    res = SimResult(job=job, label="baseline" if baseline else "adaptive", telemetry=tel)
    res.summary = summarize(job, tel, run, wall, diverged_at)
    continuous_angles(job, tel)
    res.summary["inversions"] = ctrl.inversions
    res.summary["jacobian_update"] = job.params.jacobian_update
    if plant is not None:
        res.summary["plant"] = plant.name
        res.summary["plant_offset_at_start"] = [float(v) for v in (run.x0 - ctrl.x0) * _user_scale(job.row_units)[0]]
    return res


def _simulate_fast(job: Job, run: JobRun, steps: int, baseline: bool) -> SimResult | None:
    """The whole run, full diagnostics included, in one compiled call (:mod:`rakcd.compiled.whole_run`)."""
    out = run_fast(run, steps)
    if out is None:
        return None
    tel, inversions, diverged, wall = out
    cycles = len(tel["t"])
    tel["compute_us"] = np.full(cycles, wall * 1e6 / max(cycles, 1))   # the run's mean: no per-cycle clock
    res = SimResult(job=job, label="baseline" if baseline else "adaptive", telemetry=tel)
    res.summary = summarize(job, tel, run, wall, float(tel["t"][-1]) if diverged else None)
    continuous_angles(job, tel)
    res.summary["inversions"] = inversions
    res.summary["jacobian_update"] = job.params.jacobian_update
    res.summary["path"] = "compiled whole run"
    return res


def continuous_angles(job: Job, tel: dict[str, np.ndarray]) -> None:
    """The run's ``xd`` and ``x`` with every angle row continuous (:mod:`rakcd.core.continuity`),
    in place: X_d unwrapped along the run, X on its branch (the same poses; the error unchanged)."""
    rows = ContinuousRows(job.posture())
    tel["xd"] = rows.desired(tel["xd"])
    tel["x"] = rows.actual(tel["x"], tel["xd"])


def _warnings(job: Job, run: JobRun, theta0: np.ndarray) -> list[str]:
    """What the run's trajectory found worth saying, and a first target beyond the tracking
    limit from the start pose (the daemon would refuse to start the job from there)."""
    out = list(run.trajectory.warnings) if hasattr(run, "trajectory") else []
    off = start_offset(job.posture(), job.make_trajectory(), theta0, list(job.row_units),
                       list(job.row_names), job.max_error_m, job.max_error_rad)
    if off is not None:
        out.append(f"{off.text('the start pose')}: the run starts with that error (the daemon "
                   f"refuses such a job: a start_deg and a first target that disagree)")
    return out


def _percentile(sorted_values: np.ndarray, q: float) -> float:
    """The q-th percentile of ascending values, linear between the order statistics (numpy's
    default; ``np.percentile`` and ``np.median`` import numpy.ma, 10 ms of rakc sim's start)."""
    s = sorted_values
    x = (len(s) - 1) * q / 100.0
    i = int(math.floor(x))
    j = min(i + 1, len(s) - 1)
    return float(s[i] + (s[j] - s[i]) * (x - i))


def _timing(us: np.ndarray) -> dict[str, float]:
    """Median, p99, p99.9 and max of per-cycle times (us)."""
    s = np.sort(np.asarray(us, dtype=float))
    return {"median": _percentile(s, 50), "p99": _percentile(s, 99), "p999": _percentile(s, 99.9),
            "max": float(s[-1])}


def summarize(job: Job, tel: dict[str, np.ndarray], run: JobRun, wall: float, diverged_at: float | None) -> dict:
    """The figures ``rakc sim`` prints and writes with --json (user units: mm, deg)."""
    scale, uunits = _user_scale(job.row_units)
    e = np.abs(tel["err_cmd"])
    limit = np.array([job.max_error_m if u == "m" else job.max_error_rad for u in job.row_units])
    over = np.nonzero(np.any(e > limit * DIVERGED_FACTOR, axis=1))[0]
    diverged = diverged_at is not None or over.size > 0
    t_div = float(tel["t"][over[0]]) if over.size else diverged_at
    i_div = int(over[0]) if over.size else len(tel["t"]) - 1
    reason = divergence_reason(job, tel, i_div, limit) if diverged else None
    components = []
    for r, name in enumerate(job.row_names):
        col = e[:, r] * scale[r]
        components.append({"name": name, "unit": uunits[r],
                           "max_abs_error": float(np.max(col)) if col.size else 0.0,
                           "mean_abs_error": float(np.mean(col)) if col.size else 0.0})
    det = tel["det_j"][np.isfinite(tel["det_j"])]
    sign = np.sign(det[det != 0])
    changes = int(np.sum(sign[1:] != sign[:-1])) if sign.size > 1 else 0
    cu = tel["compute_us"]
    cycles = int(len(tel["t"]))
    sim_time = cycles * run.period
    x0 = run.x0 * scale
    h = tel["h_norm"][np.isfinite(tel["h_norm"])]
    b = tel["bound"]
    fin = np.isfinite(b) & (b > 0)
    enorm = np.linalg.norm(tel["err_cmd"], axis=1)
    bound = {"cycles_with_guarantee_pct": float(100 * fin.mean()) if cycles else 0.0,
             "within_bound_pct": float(100 * np.mean(enorm[fin] <= b[fin])) if fin.any() else None,
             "median_bound": _percentile(np.sort(b[fin]), 50) if fin.any() else None}
    return {
        "job": job.name,
        "robot": job.robot_name,
        "components": components,
        # a diverged run's speeds mean nothing (they grow without bound): None
        "max_joint_speed_deg_s": (None if diverged else float(np.degrees(np.nanmax(np.abs(tel["qd"]))))
                                  if tel["qd"].size else 0.0),
        "max_joint_speed_per_joint_deg_s": ([None] * tel["qd"].shape[1] if diverged else
                                            [float(v) for v in np.degrees(np.max(np.abs(tel["qd"]), axis=0))])
                                           if tel["qd"].size else [],
        "max_accel_ratio": _accel_ratio(job, tel["q"], run.period),
        "model_accel_limits": bool(np.isfinite(np.asarray(job.robot.qdd_max, float)).any()),
        "max_h_norm": float(np.max(h)) if h.size else None,
        "max_k_norm": float(np.nanmax(tel["k_norm"])) if cycles else None,
        "det_j_sign_changes": changes if det.size else None,
        "error_bound": bound,
        "diverged": bool(diverged),
        "diverged_at_s": t_div,
        "diverged_reason": reason,
        "cycles": cycles,
        "compute_us": _timing(cu) if cycles else {},
        "wall_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else math.inf,
        "initial_posture": [{"name": n, "unit": u, "value": float(v)} for n, u, v in zip(job.row_names, uunits, x0)],
        "final_joints_deg": [float(v) for v in np.degrees(tel["q"][-1])],
        "warnings": _warnings(job, run, tel["q"][0]),
    }


#: a rotation within this angle (rad) of 180 deg is where the equivalent-axis vector wraps (eqs 55-57)
WRAP_MARGIN = math.radians(2.0)
#: cycles before the divergence searched for its cause
CAUSE_WINDOW = 50
#: "near a singularity": the manipulability w below this share of w0 (eq 38) or of its value at the start
SINGULAR_SHARE = 0.1


def _accel_ratio(job: Job, q: np.ndarray, period: float) -> float | None:
    """The largest set-point acceleration (second difference over the period) over its joint's
    limit (1.0: at the limit; None when the robot declares no limits)."""
    qdd = np.asarray(job.robot.qdd_max, float)
    if len(q) < 3 or not np.isfinite(qdd).any():
        return None
    with np.errstate(invalid="ignore"):
        r = np.abs(np.diff(q, 2, axis=0)) / (qdd * period * period)
    return float(np.nanmax(r))


def divergence_reason(job: Job, tel: dict[str, np.ndarray], i: int, limit: np.ndarray) -> dict:
    """Why a run diverged at cycle ``i`` (the first with a component beyond ``limit``, SI, or the
    last recorded one): ``kind`` is ``representation`` (the paper's equivalent-axis rows reached a
    rotation of 180 deg, where they wrap and L(phi) is singular), ``joint_limit`` (a joint left
    its range first), ``singularity`` (w fell below a tenth of w0 or of its start, or det J through zero
    in the cycles before), or ``task_row`` (the row's target out of reach or too fast); ``row``
    names the first row beyond its limit, ``text`` says it all in one sentence (user units)."""
    scale, uunits = _user_scale(job.row_units)
    e = np.abs(tel["err_cmd"][i]) if len(tel["err_cmd"]) else np.zeros(len(limit))
    bad = np.nonzero(~np.isfinite(e) | (e > limit))[0]
    r = int(bad[0]) if bad.size else int(np.argmax(np.nan_to_num(e / limit, nan=np.inf)))
    row, t = job.row_names[r], float(tel["t"][i]) if len(tel["t"]) else 0.0
    val = f"{e[r] * scale[r]:.1f} {uunits[r]}" if np.isfinite(e[r]) else "a non-finite value"
    head = f"row {row} reached {val} (limit {limit[r] * scale[r]:g} {uunits[r]}) at t = {t:.3f} s"
    lo = max(0, i - CAUSE_WINDOW)
    post = job.posture()
    for task, sl in zip(post.tasks, post.slices):
        if isinstance(task, OrientationTask):
            ang = np.linalg.norm(tel["x"][lo: i + 1, sl], axis=1)
            k = np.nonzero(np.isfinite(ang) & (ang >= math.pi - WRAP_MARGIN))[0]
            if k.size:
                names = ", ".join(job.row_names[sl])
                return {"kind": "representation", "row": row, "t_s": t,
                        "text": f"{head}: the orientation rows ({names}) use the paper's equivalent-axis vector, "
                                f"which wraps at a 180 deg rotation (|phi| = {math.degrees(ang[k[0]]):.1f} deg at "
                                f"t = {tel['t'][lo + k[0]]:.3f} s) where its Jacobian L(phi) is singular; "
                                f"use representation: rotation_vector"}
    q = tel["q"][1: i + 2]
    robot = job.robot
    out = np.nonzero((q < robot.q_min) | (q > robot.q_max))
    if out[0].size:
        c, j = int(out[0][0]), int(out[1][0])
        lim = robot.q_min[j] if q[c, j] < robot.q_min[j] else robot.q_max[j]
        return {"kind": "joint_limit", "row": row, "joint": j + 1, "t_s": t,
                "text": f"{head}, after joint {j + 1} passed its limit {math.degrees(lim):g} deg at "
                        f"t = {tel['t'][c]:.3f} s"}
    w, det = tel["w"][lo: i + 1], tel["det_j"][lo: i + 1]
    w_low = SINGULAR_SHARE * min(job.params.w0, float(tel["w"][0]) if len(tel["w"]) else math.inf)
    near = np.nonzero(np.isfinite(w) & (w < w_low))[0]
    if near.size:
        k = int(near[0])
        return {"kind": "singularity", "row": row, "t_s": t,
                "text": f"{head}, near a singularity: the manipulability w fell to {w[k]:.4g} "
                        f"(below {w_low:.4g}, a tenth of w0 or of its start) at t = {tel['t'][lo + k]:.3f} s"}
    sgn = np.sign(det[np.isfinite(det) & (det != 0)])
    if sgn.size > 1 and np.any(sgn[1:] != sgn[:-1]):
        return {"kind": "singularity", "row": row, "t_s": t,
                "text": f"{head}, near a singularity: det J changed sign in the {CAUSE_WINDOW} cycles before"}
    return {"kind": "task_row", "row": row, "t_s": t,
            "text": f"{head}: its target is out of reach or moves too fast"}
