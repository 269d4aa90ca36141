"""The run file's CSV: a header of real names and an absolute time column.

Unit tests on :class:`rakcd.daemon.service.telemetry.csvfile.RunFile`: the posture columns are named by the
job's rows with their SI unit (``xd_x_m``... ``e_rx_rad``), ``time_unix_s`` is the run's start
plus ``wall_s`` (the loop's MOVING instant when it comes before the first row), pages name the
posture columns ``xd_1``... as before, and a file of an older run (``xd_1`` header, no absolute
time) reads as it did. The daemon's own file is checked in ``tests/e2e/test_replay.py`` (the run
it records).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rakcd.ipc.shm import ROW_HEAD, ROW_TAIL
from rakcd.core.columns import ABS_TIME
from rakcd.daemon.service.telemetry.csvfile import (RunFile, canonical_names, columns_for, header_names, read_header, read_telemetry)

NAMES, UNITS = ["x", "y", "z", "rx"], ["m", "m", "m", "rad"]
DIAG = [f"{w}_{i}" for w in ("xd", "x", "err_cmd") for i in (1, 2, 3, 4)] + ["k_norm"]
START_NS = 1_797_364_800_000_000_000            # 2026-12-15T20:00:00Z


def _ring(n_rows: int, n: int = 2) -> np.ndarray:
    width = len(ROW_HEAD) + 2 * n + len(ROW_TAIL) + len(DIAG) + n
    a = np.zeros((n_rows, width))
    a[:, 1] = 0.002 * np.arange(n_rows)                         # wall_s
    a[:, 2] = 500 + np.arange(n_rows)                           # cycle
    a[:, len(ROW_HEAD) + 2 * n + len(ROW_TAIL)] = 0.25          # xd_1 (the first diag column)
    return a


def test_the_header_names_the_posture_rows_and_pages_keep_their_names(tmp_path: Path) -> None:
    f = RunFile(tmp_path / "telemetry.csv", 2, DIAG, NAMES, UNITS, START_NS)
    f.append(_ring(5))
    f.close()
    head = read_header(tmp_path / "telemetry.csv")
    assert head[-1] == ABS_TIME and "xd_1" not in head
    assert head[head.index("q_ref_2") + 1:head.index("k_norm")] == [
        "xd_x_m", "xd_y_m", "xd_z_m", "xd_rx_rad", "x_x_m", "x_y_m", "x_z_m", "x_rx_rad",
        "err_cmd_x_m", "err_cmd_y_m", "err_cmd_z_m", "err_cmd_rx_rad"]
    cols, rows, total = read_telemetry(tmp_path / "telemetry.csv", 0, 10)
    assert total == 5 and cols == f.columns + [ABS_TIME] and "xd_1" in cols
    r = dict(zip(cols, rows[3]))
    assert r["xd_1"] == 0.25 and r["wall_s"] == pytest.approx(0.006)
    assert r[ABS_TIME] == pytest.approx(START_NS / 1e9 + 0.006, abs=1e-6)
    assert rows[0][cols.index("wall_s")] >= 0
    text = (tmp_path / "telemetry.csv").read_text().splitlines()
    assert text[1].split(",")[-1] == "1797364800.000000"          # microseconds, not %g


def test_the_loops_start_instant_replaces_the_records_before_the_first_row(tmp_path: Path) -> None:
    f = RunFile(tmp_path / "telemetry.csv", 2, DIAG, NAMES, UNITS, START_NS)
    f.loop_started(START_NS / 1e9 + 0.011)
    f.append(_ring(2))
    f.loop_started(START_NS / 1e9 + 5.0)             # a resume later: not a new start
    f.append(_ring(2))
    f.close()
    cols, rows, _ = read_telemetry(tmp_path / "telemetry.csv", 0, 10)
    assert rows[0][cols.index(ABS_TIME)] == pytest.approx(START_NS / 1e9 + 0.011, abs=1e-6)
    assert rows[2][cols.index(ABS_TIME)] == pytest.approx(START_NS / 1e9 + 0.011, abs=1e-6)


def test_names_round_trip_and_an_older_runs_file_reads_as_before(tmp_path: Path) -> None:
    cols, _ = columns_for(6, DIAG)
    named = header_names(cols, NAMES, UNITS)
    assert canonical_names(named) == cols and canonical_names(cols) == cols
    assert header_names(cols, ["x", "x"], ["m", "m"])[cols.index("xd_2")] == "xd_x_m_2"
    assert header_names(cols)[cols.index("err_cmd_3")] == "err_cmd_3"         # no names: as before
    old = tmp_path / "old.csv"     # an older run: xd_1 header, no q_ref, no absolute time
    old.write_text("wall_s,cycle,t,rate,q_cmd_1,q_meas_1,xd_1,x_1,e_1,compute_us\n"
                   "-4.7e-05,7,0,1,0.1,nan,0.5,0.49,0.01,12\n")
    c, rows, total = read_telemetry(old, 0, 5)
    assert total == 1 and c[6:9] == ["xd_1", "x_1", "err_cmd_1"] and rows[0][5] is None
