"""The column vocabulary of every CSV rakcd writes: one name for one quantity, with its meaning
and unit, whichever file carries it.

The files (:data:`FILES`): a run's telemetry (``STATE_DIR/runs/<run_id>/telemetry.csv`` and what
``rakc telemetry --csv`` writes of it), ``rakc sim``'s telemetry (``--telemetry FILE.csv``,
``--out DIR``) and ``rakc sweep``'s table (``sweep.csv``). Their writers build their headers from
the names here, docs/TELEMETRY.md is the same table for readers, and tests/unit/test_columns.py
holds the doc, the module and every header the project writes to each other.

Name forms (:attr:`Column.name`): a plain name (``t``); ``<base>_<j>`` one per joint, j = 1..N
(:func:`numbered`); ``<kind>_<row>`` one per posture row, ``<row>`` the job's row name and its
unit (:func:`row_keys`: ``x_m``, ``rx_rad``; in the sweep's table the user's ``x_mm``,
``rx_deg``), or the row's index 1..m where no row names are known (telemetry pages, a run file
without them).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

#: the files that carry columns of the vocabulary: key -> what the file is
FILES: dict[str, str] = {
    "run": "a run's telemetry: STATE_DIR/runs/RUN/telemetry.csv, and rakc telemetry RUN --csv",
    "sim": "rakc sim --telemetry FILE.csv, and --out DIR (DIR/JOB/telemetry.csv)",
    "sweep": "rakc sweep --out DIR (DIR/sweep.csv), and its table on stdout",
}


@dataclass(frozen=True)
class Column:
    """One quantity: its column name (a plain name or a form with ``<j>`` / ``<row>``), what it
    is, its unit, and which of :data:`FILES` carry it."""

    name: str
    meaning: str
    unit: str
    files: tuple[str, ...]

    def pattern(self) -> re.Pattern[str]:
        """The names this column takes in a header: ``<j>`` a joint number, ``<row>`` a row key."""
        text = re.escape(self.name).replace("<j>", r"\d+").replace("<row>", _ROW)
        return re.compile(text)


#: a row key in a name: the row's index, or its name and unit (a repeated key numbered)
_ROW = r"(?:\d+|[A-Za-z0-9_]+?_(?:m|rad|mm|deg)(?:_\d+)?)"


RUN, SIM, SWEEP = "run", "sim", "sweep"

WALL = "wall_s"
CYCLE = "cycle"
T = "t"
RATE = "rate"
#: the per-joint quantities' bases: ``q_cmd_1..N`` ...
Q_CMD, QD_CMD, Q_MEAS, Q_REF, FOLLOW_ERR = "q_cmd", "qd_cmd", "q_meas", "q_ref", "follow_err"
#: the posture quantities' kinds: ``xd_<row>`` ...
XD, X, ERR_CMD, ERR_MEAS = "xd", "x", "err_cmd", "err_meas"
POSTURE_KINDS = (XD, X, ERR_CMD, ERR_MEAS)
#: the controller's per-cycle figures, in the order the files carry them
DIAGNOSTICS = ("k_norm", "beta", "w", "h_norm", "det_j", "bound")
COMPUTE = "compute_us"
#: the loop's timing columns of a run, in the order the file carries them
TIMING = (COMPUTE, "lateness_us", "rtt_us")
#: the columns a live run's rows add after the diagnostics
LIVE = ("live_status", "live_scale", "live_seq")
#: the absolute time of a run's row, after every other column
ABS_TIME = "time_unix_s"

_WALL = Column(WALL, "wall-clock time since the run started: in a run's telemetry at this cycle "
               "(0 in the first row); in the sweep's table at the run's end, the time the "
               "offline run took", "s", (RUN, SWEEP))

_PER_CYCLE: tuple[Column, ...] = (
    _WALL,
    Column(CYCLE, "the control cycle: the loop's counter in a run's telemetry; offline the run's "
           "cycles so far (1 in the first row)", "count", (RUN, SIM)),
    Column(T, "trajectory time reached after this cycle; it advances by rate x period per cycle",
           "s", (RUN, SIM)),
    Column(RATE, "time scale: 1 running, ramps to 0 on stop and hold", "1", (RUN,)),
    Column(f"{Q_CMD}_<j>", "joint set-point sent this cycle (Theta_i+1; servo joints for a run, "
           "the model's offline)", "rad", (RUN, SIM)),
    Column(f"{QD_CMD}_<j>", "the set-point's rate: (q_cmd - the previous q_cmd) / period", "rad/s",
           (SIM,)),
    Column(f"{Q_MEAS}_<j>", "latest measured joint (the latest FEEDBACK)", "rad", (RUN,)),
    Column(f"{Q_REF}_<j>", "job runs: the set-point the latest FEEDBACK answered (nan when none "
           "matched); rakc replay feeds it back", "rad", (RUN,)),
    Column(f"{FOLLOW_ERR}_<j>", "job runs: the joint following error q_ref - q_meas (nan when no "
           "FEEDBACK matched)", "rad", (RUN,)),
    Column(f"{XD}_<row>", "desired posture X_d of a task row", "m or rad (the row's, in its name)",
           (RUN, SIM)),
    Column(f"{X}_<row>", "the controller's posture X = f(Theta) of a task row", "m or rad",
           (RUN, SIM)),
    Column(f"{ERR_CMD}_<row>", "the controller's error X_d - X (from the set-points with "
           "commanded feedback)", "m or rad", (RUN, SIM)),
    Column(f"{ERR_MEAS}_<row>", "the arm's error: the row by forward kinematics of q_meas, "
           "compared with X_d", "m or rad", (RUN,)),
    Column("k_norm", "||K||, the adaptive gain (eqs 31-32)", "1/s", (RUN, SIM)),
    Column("beta", "damping factor of the pseudoinverse (eqs 37-38)", "1", (RUN, SIM)),
    Column("w", "manipulability sqrt(det J J^T) (eq 38)", "units of J", (RUN, SIM)),
    Column("h_norm", "||H|| (eq 10)", "1", (RUN, SIM)),
    Column("det_j", "det J (square J only; nan otherwise)", "units of J", (RUN, SIM)),
    Column("bound", "error bound q/k of eqs 20/30", "units of E (m, rad)", (RUN, SIM)),
    Column(COMPUTE, "the controller step's time (rakc sim's compiled whole run: the run's mean)",
           "us", (RUN, SIM)),
    Column("lateness_us", "this cycle's wake-up after its deadline", "us", (RUN,)),
    Column("rtt_us", "the latest SETPOINT sent to its FEEDBACK received", "us", (RUN,)),
    Column("live_status", "live runs: why the velocity is what it is (LiveStatus, docs/SOCKET.md)",
           "code", (RUN,)),
    Column("live_scale", "live runs: the speed scale applied this cycle", "1", (RUN,)),
    Column("live_seq", "live runs: the sequence number of the command followed", "count", (RUN,)),
    Column(ABS_TIME, "absolute time: the run's start + wall_s", "s since the Unix epoch (UTC)",
           (RUN,)),
)

#: the axes of a sweep (the point's parameters), in the table's order
SWEEP_AXES: tuple[Column, ...] = (
    Column("kp", "K_P diagonal", "1/s", (SWEEP,)),
    Column("k0", "K_0 diagonal", "1/s", (SWEEP,)),
    Column("alpha", "integral adaptation coefficient of eq 13", "1", (SWEEP,)),
    Column("sigma", "leakage of eq 13", "1/s", (SWEEP,)),
    Column("gamma", "null-space weight of eq 7", "1", (SWEEP,)),
    Column("tj_ms", "T_J (0 = never, the periodic update)", "ms", (SWEEP,)),
    Column("event_mm_s", "event trigger threshold of length rows (sets jacobian_update: event, "
           "T_J never)", "mm/s", (SWEEP,)),
    Column("event_deg_s", "event trigger threshold of angle rows (sets jacobian_update: event, "
           "T_J never)", "deg/s", (SWEEP,)),
    Column("start_offset_deg", "every start joint off by this much, random sign (the point's "
           "seed)", "deg", (SWEEP,)),
    Column("perturb_mm", "plant model: every link length off by this much (random sign)", "mm",
           (SWEEP,)),
    Column("perturb_deg", "plant model: every joint offset off by this much (random sign)", "deg",
           (SWEEP,)),
    Column("seed", "seed of the start offsets' and the perturbation's signs", "1", (SWEEP,)),
)

#: a sweep's result columns, after the point's axes (then one per posture row)
SWEEP_RESULTS: tuple[Column, ...] = (
    Column("err_cmd_mm_max", "the length rows' largest |err_cmd| over the run (as a run record's)",
           "mm", (SWEEP,)),
    Column("err_cmd_mm_max_row", "the row it is of", "name", (SWEEP,)),
    Column("err_cmd_deg_max", "the angle rows' largest |err_cmd| over the run", "deg", (SWEEP,)),
    Column("err_cmd_deg_max_row", "the row it is of", "name", (SWEEP,)),
    Column("err_cmd_mm_mean", "the largest of the length rows' mean |err_cmd|", "mm", (SWEEP,)),
    Column("inversions", "pseudoinverse updates in the run", "count", (SWEEP,)),
    Column("max_h_norm", "the largest ||H|| (as rakc sim's summary.json)", "1", (SWEEP,)),
    Column("max_joint_speed_deg_s", "the largest |qd_cmd| of any joint (nan: diverged)", "deg/s",
           (SWEEP,)),
    Column("diverged", "whether the run diverged (or its point could not run)", "bool", (SWEEP,)),
    Column("diverged_kind", "why: the divergence's kind, or 'error: ...' for a point that "
           "could not run", "text", (SWEEP,)),
    Column("diverged_at_s", "trajectory time of the divergence (nan: tracked)", "s", (SWEEP,)),
    _WALL,
    Column(f"{ERR_CMD}_<row>_max", "a row's largest |err_cmd| over the run, the row keyed with "
           "the user's unit (err_cmd_x_mm_max, err_cmd_rx_deg_max)", "mm or deg", (SWEEP,)),
)

#: every column of the vocabulary, each once
VOCABULARY: tuple[Column, ...] = _PER_CYCLE + SWEEP_AXES + tuple(
    c for c in SWEEP_RESULTS if c not in _PER_CYCLE)


def column(name: str) -> Column | None:
    """The vocabulary's entry for a header name (``q_cmd_3``, ``err_cmd_rx_rad``), or None."""
    exact = [c for c in VOCABULARY if c.name == name]
    if exact:
        return exact[0]
    return next((c for c in VOCABULARY if c.pattern().fullmatch(name)), None)


def describe(name: str) -> str:
    """``meaning, unit`` of a column of the vocabulary (KeyError for one it does not have)."""
    c = column(name)
    if c is None:
        raise KeyError(name)
    return f"{c.meaning}, {c.unit}"


def numbered(base: str, n: int) -> list[str]:
    """``<base>_1 .. <base>_n``: one column per joint (or per posture row by index)."""
    return [f"{base}_{j + 1}" for j in range(n)]


def row_keys(row_names: Sequence[str], row_units: Sequence[str]) -> list[str]:
    """Each posture row's key in a column name: the row's name (anything but letters and digits
    as ``_``) and its unit, ``x_m``, ``rx_rad``; a repeated key gets the row's number appended."""
    keys: list[str] = []
    for r, name in enumerate(row_names):
        key = re.sub(r"[^A-Za-z0-9]", "_", name) or "row"
        unit = row_units[r] if r < len(row_units) else ""
        key = f"{key}_{unit}" if unit else key
        keys.append(key if key not in keys else f"{key}_{r + 1}")
    return keys


def posture_names(kind: str, keys: Sequence[str]) -> list[str]:
    """``<kind>_<row>`` for each row key (:func:`row_keys`)."""
    return [f"{kind}_{k}" for k in keys]
