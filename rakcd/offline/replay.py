"""Replay of a recorded daemon run through the pure core: are the set-points the same, bit for bit?

A shell beside the state directory's other readers (``store``, ``telemetry``): it reads the
files the service wrote and runs the loop's own runner over them (``rakc replay RUN``); it may
run while the daemon holds the state directory (it takes no lock and writes nothing).

A job run of the daemon is fully determined by what it started from and what it was fed each
cycle. :func:`replay_run` takes them from the state directory and runs them again:

- the job, stored self-contained at upload (``jobs/JOB/``, its digest checked as at ``start``),
  parsed with the daemon settings recorded in the run record (``replay``: ``robot`` and
  ``controller`` defaults, ``period_s``, ``loop_backend``, ``feedback_mode``) and compiled as the
  service compiles it (:func:`build_run`: trajectory bound to X(theta0), samples on the period
  grid in a memfd, :class:`rakcd.daemon.loop.runners.plan.PlanRun` over them, the loop's own runner);
- the start joints ``theta0_rad`` (the servo's measured joints at ``start``, from the record);
- per cycle, from the telemetry's float64 rows (``telemetry.f64``, exact): the rate (1, or a
  hold/stop/resume ramp's value: the commands' effect on the motion) and, in measured-feedback
  mode, the measured joints ``q_meas_*`` and the set-point that FEEDBACK answered ``q_ref_*``.

Each cycle's replayed set-point is compared with the recorded ``q_cmd_*`` with ``==`` on the
float64 values. A run recorded before ``q_ref_*`` existed replays in commanded mode only (its
measured-mode rows cannot be fed back); one without ``telemetry.f64`` is compared with the
CSV's 10 significant digits (said in the result: not a bit-for-bit check).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rakcd.core.job.errors import JobError
from rakcd.core.motion.runs import JobRun, RunError
from rakcd.daemon.loop.runners.plan import PlanRun
from rakcd.daemon.service.checker import parse
from rakcd.daemon.service.jobfiles import StoredFiles
from rakcd.daemon.service.store import Store, StoreError
from rakcd.daemon.service.telemetry.csvfile import BINARY_NAME, read_header
from rakcd.errors import RakcdError
from rakcd.ipc.samples import compile_job

#: relative tolerance when only the CSV (10 significant digits) is there to compare with
CSV_RTOL = 5e-10


class ReplayError(RakcdError):
    """The run cannot be replayed (no record, job deleted, data missing); the text says why."""


@dataclass
class Recording:
    """What one recorded run was fed, per cycle (rows in cycle order; joints in rad)."""

    cycle: np.ndarray            # the loop's cycle count of each row
    rate: np.ndarray             # the trajectory rate passed to the step
    q_cmd: np.ndarray            # recorded set-points (rows x servo joints)
    q_meas: np.ndarray           # measured joints (nan: none)
    q_ref: np.ndarray | None     # the set-point each FEEDBACK answered (None: not recorded)
    exact: bool                  # True when read from telemetry.f64 (bit-for-bit compare)


@dataclass
class ReplayResult:
    """Outcome of a replay; ``first`` is None when every set-point is identical."""

    run_id: str
    cycles: int
    identical: bool
    exact: bool
    feedback_mode: str
    first: dict[str, Any] | None = None
    differing: int = 0
    max_diff_rad: float = 0.0
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "cycles": self.cycles, "identical": self.identical,
                "exact": self.exact, "feedback_mode": self.feedback_mode, "first": self.first,
                "differing_cycles": self.differing, "max_diff_rad": self.max_diff_rad,
                "notes": list(self.notes)}


def _cols(columns: list[str], prefix: str, n: int) -> list[int] | None:
    try:
        return [columns.index(f"{prefix}{j + 1}") for j in range(n)]
    except ValueError:
        return None


def load_recording(run_dir: Path, n_joints: int) -> Recording:
    """The per-cycle inputs and set-points of a run from its telemetry files."""
    csv = Path(run_dir) / "telemetry.csv"
    columns = read_header(csv)
    if not columns:
        raise ReplayError(f"{csv} is missing or has no header")
    width = len(columns)
    binp = csv.with_name(BINARY_NAME)
    exact = binp.exists()
    if exact:
        raw = np.fromfile(binp, dtype="<f8")
        a = raw[: (raw.size // width) * width].reshape(-1, width)
    else:
        a = np.genfromtxt(csv, delimiter=",", skip_header=1, invalid_raise=False, ndmin=2)
    c_cmd, c_meas = _cols(columns, "q_cmd_", n_joints), _cols(columns, "q_meas_", n_joints)
    if c_cmd is None or c_meas is None or "rate" not in columns:
        raise ReplayError(f"{csv}: no q_cmd/q_meas/rate columns for {n_joints} joints")
    c_ref = _cols(columns, "q_ref_", n_joints)
    return Recording(cycle=a[:, columns.index("cycle")], rate=a[:, columns.index("rate")],
                     q_cmd=a[:, c_cmd], q_meas=a[:, c_meas],
                     q_ref=a[:, c_ref] if c_ref is not None else None, exact=exact)


def build_run(job: Any, theta0: np.ndarray, period: float, loop_backend: str = "numpy") -> Any:
    """The job as the loop runs it (:func:`rakcd.ipc.samples.compile_job`, as the daemon's start
    does, then :class:`~rakcd.daemon.loop.runners.plan.PlanRun`): same samples, same runner, same
    controller backend."""
    params = job.params
    if loop_backend == "numpy":
        params = replace(params, backend="numpy")  # as the daemon's start compiles it for that loop
    JobRun(job, theta0=theta0, period=period)        # refuses what the daemon's start refused
    plan, fd = compile_job(job, theta0, period, params)
    try:
        return PlanRun(plan, fd)
    except BaseException:
        os.close(fd)
        raise


def replay(run: Any, rec: Recording, measured: bool, n_model: int) -> tuple[int, dict | None, int, float]:
    """Step ``run`` once per recorded row; returns (cycles, first difference, differing
    cycles, max |difference| rad). Pure: no clock, no I/O besides the run's sample reads."""
    first: dict[str, Any] | None = None
    differing, worst = 0, 0.0
    have_ref = rec.q_ref is not None
    rows = len(rec.rate)
    for i in range(rows):
        q_fb = q_ref = None
        if measured and have_ref:
            qm, qr = rec.q_meas[i, :n_model], rec.q_ref[i, :n_model]  # type: ignore[index]
            if np.all(np.isfinite(qm)) and np.all(np.isfinite(qr)):
                q_fb, q_ref = qm, qr
        q = run.step(q_fb, float(rec.rate[i]), q_ref)[:n_model]
        want = rec.q_cmd[i, :n_model]
        same = np.array_equal(q, want) if rec.exact else np.allclose(q, want, rtol=CSV_RTOL, atol=0)
        if same:
            continue
        d = np.abs(q - want)
        differing += 1
        worst = max(worst, float(np.nanmax(d)) if np.any(np.isfinite(d)) else math.inf)
        if first is None:
            j = int(np.nanargmax(d)) if np.any(np.isfinite(d)) else 0
            first = {"row": i, "cycle": int(rec.cycle[i]), "joint": j + 1,
                     "recorded_rad": float(want[j]), "replayed_rad": float(q[j]),
                     "diff_rad": float(q[j] - want[j]), "max_abs_diff_rad": float(np.nanmax(d))}
    return rows, first, differing, worst


class _StateReader:
    """Read-only access to a state directory (no lock: the daemon may hold it)."""

    def __init__(self, root: Path) -> None:
        self._store = Store(root, writer=False)

    def run_meta(self, run_id: str) -> dict[str, Any] | None:
        return self._store.read_run_meta(run_id)

    def job(self, job_id: str) -> tuple[dict[str, Any], str, dict[str, str]] | None:
        return self._store.load_job(job_id)

    def run_ids(self) -> list[str]:
        d = self._store.runs_dir
        return sorted(p.name for p in d.iterdir() if (p / "meta.json").is_file()) if d.is_dir() else []


def resolve_run(state_dir: Path, run: str) -> str:
    """A run id from ``RUN`` (an id, or ``last``: the newest job run)."""
    reader = _StateReader(Path(state_dir))
    if run != "last":
        return run
    for rid in reversed(reader.run_ids()):
        meta = reader.run_meta(rid) or {}
        if meta.get("kind") == "job":
            return rid
    raise ReplayError(f"no job run in {state_dir}/runs")


def replay_run(state_dir: str | Path, run_id: str) -> ReplayResult:
    """Replay run ``run_id`` of the daemon whose state directory is ``state_dir``."""
    root = Path(state_dir)
    reader = _StateReader(root)
    run_id = resolve_run(root, run_id)
    meta = reader.run_meta(run_id)
    if meta is None:
        raise ReplayError(f"no run {run_id!r} in {root}/runs")
    if meta.get("kind") != "job":
        raise ReplayError(f"run {run_id} is a {meta.get('kind')}: only job runs go through the "
                          f"controller (a joint move is open loop)")
    rp = meta.get("replay")
    if not isinstance(rp, dict):
        raise ReplayError(f"run {run_id} was recorded before its record kept the start joints "
                          f"(no 'replay' entry in its meta.json); it cannot be replayed")
    try:
        found = reader.job(str(meta.get("job_id")))
    except StoreError as exc:
        raise ReplayError(str(exc)) from None
    if found is None:
        raise ReplayError(f"job {meta.get('job_id')} of run {run_id} is no longer stored "
                          f"(deleted?); it cannot be replayed")
    jmeta, content, files = found
    try:
        job = parse(jmeta["name"], jmeta.get("format", "yaml"), content, rp.get("robot", "puma562"),
                    rp.get("controller") or {}, StoredFiles(files))
    except JobError as exc:
        raise ReplayError(f"job {meta.get('job_id')} no longer parses: {exc}") from None
    n = int(job.robot.n)
    theta = np.asarray(rp["theta0_rad"], dtype=float)
    mode = str(rp.get("feedback_mode", meta.get("feedback_mode", "commanded")))
    rec = load_recording(root / "runs" / run_id, len(theta))
    notes: list[str] = []
    if not rec.exact:
        notes.append("telemetry.f64 missing: compared with the CSV's 10 significant digits, "
                     "not bit for bit")
    if mode == "measured" and rec.q_ref is None:
        raise ReplayError(f"run {run_id} ran in measured-feedback mode but its telemetry has no "
                          f"q_ref columns (recorded before they existed): it cannot be fed back")
    try:
        run = build_run(job, theta[:n], float(rp.get("period_s", meta.get("period_s", 0.002))),
                        str(rp.get("loop_backend", "numpy")))
    except (RunError, ValueError) as exc:
        raise ReplayError(f"the job cannot be built from the recorded start: {exc}") from None
    try:
        cycles, first, differing, worst = replay(run, rec, mode == "measured", n)
    finally:
        run.close()
    if meta.get("rows_lost"):
        notes.append(f"{meta['rows_lost']} rows were lost while recording: the replay is fed "
                     f"only the rows on disk and differs after the first gap")
    return ReplayResult(run_id=run_id, cycles=cycles, identical=first is None, exact=rec.exact,
                        feedback_mode=mode, first=first, differing=differing, max_diff_rad=worst,
                        notes=notes)


def describe(res: ReplayResult) -> list[str]:
    """The lines ``rakc replay`` prints (angles in deg and rad)."""
    how = "bit for bit" if res.exact else "to 10 significant digits (CSV)"
    out = [f"run {res.run_id}: {res.cycles} cycles replayed ({res.feedback_mode} feedback)"]
    if res.identical:
        out.append(f"set-points identical {how}")
    else:
        f = res.first or {}
        out.append(f"set-points differ: first at row {f.get('row')} (cycle {f.get('cycle')}), "
                   f"joint {f.get('joint')}: recorded {f.get('recorded_rad'):.12g} rad, "
                   f"replayed {f.get('replayed_rad'):.12g} rad, "
                   f"diff {f.get('diff_rad'):.3g} rad ({math.degrees(f.get('diff_rad', 0.0)):.3g} deg)")
        out.append(f"{res.differing} of {res.cycles} cycles differ; max |diff| "
                   f"{res.max_diff_rad:.3g} rad ({math.degrees(res.max_diff_rad):.3g} deg)")
    out.extend(f"note: {n}" for n in res.notes)
    return out


def result_json(res: ReplayResult) -> str:
    return json.dumps(res.as_dict())
