"""One column vocabulary (rakcd/core/columns.py) for every CSV the project writes: every header
name the writers produce is in it and marked for that file, docs/TELEMETRY.md's table is the
module's, and rakc sim's columns of a job are the run telemetry's columns of the same job."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rakcd.cli.sim import telemetry_table
from rakcd.cli.telemetry import _flat
from rakcd.core.columns import FILES, RUN, SIM, SWEEP, VOCABULARY, column
from rakcd.daemon.service.telemetry.csvfile import RunFile, canonical_names, columns_for, header_names
from rakcd.daemon.service.truth import RunTruth
from rakcd.io.jobs import load_job
from rakcd.ipc.shm import diag_names, live_diag_names
from rakcd.offline.simulate import simulate
from rakcd.offline.sweep import columns, failed_row, result_row

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = ("ex1_case_a_100ms", "ex2_spiral_circle", "first_day_tool")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def vocabulary_table() -> str:
    """The vocabulary as docs/TELEMETRY.md's table (Markdown)."""
    return ("| column | meaning | unit | files |\n|---|---|---|---|\n"
            + "".join(f"| `{c.name}` | {_cell(c.meaning)} | {_cell(c.unit)} | {', '.join(c.files)} |\n"
                      for c in VOCABULARY))


def _outside(names: list[str], file: str) -> list[str]:
    """The names not in the vocabulary, or in it but not marked as carried by ``file``."""
    return [n for n in names if (c := column(n)) is None or file not in c.files]


def _run_header(job, live: bool = False) -> list[str]:
    """The header a daemon's run of ``job`` writes (servo joints = the model's), as RunFile makes it."""
    posture = job.posture()
    diag = (live_diag_names if live else diag_names)(posture.m)
    truth = RunTruth(posture, job.robot.n, len(diag))
    f = RunFile(Path("/nonexistent/telemetry.csv"), job.robot.n, diag, job.row_names, job.row_units,
                computed=truth.names)
    return f.header


def _job(name: str):
    return load_job(REPO / "examples" / f"{name}.yaml")


def test_the_doc_table_is_the_vocabulary() -> None:
    doc = (REPO / "docs" / "TELEMETRY.md").read_text()
    assert vocabulary_table() in doc, "docs/TELEMETRY.md's table differs from rakcd/core/columns.py:\n" \
        + vocabulary_table()
    assert all(f"**{k}**: {v}" in doc for k, v in FILES.items())
    assert len({c.name for c in VOCABULARY}) == len(VOCABULARY)            # one entry per name


@pytest.mark.parametrize("name", EXAMPLES)
def test_every_header_the_project_writes_is_in_the_vocabulary(name: str) -> None:
    job = _job(name)
    run = _run_header(job)
    assert not _outside(run, RUN) and not _outside(_run_header(job, live=True), RUN)
    cols, _ = columns_for(job.robot.n, diag_names(job.posture().m))       # rakc telemetry --csv, no row names
    head, _ = _flat(cols, [])
    assert not _outside(header_names(head), RUN) and not _outside(canonical_names(run), RUN)
    res = simulate(job)
    sim_head, data = telemetry_table(res)
    assert data.shape == (len(res.telemetry["t"]), len(sim_head))
    assert not _outside(sim_head, SIM)
    rows = [result_row({"kp": 5.0, "tj_ms": 100.0}, res.summary), failed_row({"kp": 0.0, "tj_ms": 3.0}, "bad")]
    assert not _outside(columns(rows), SWEEP)


@pytest.mark.parametrize("name", EXAMPLES)
def test_rakc_sims_columns_are_the_run_telemetrys_for_the_same_job(name: str) -> None:
    """The same quantity, the same name: every column of rakc sim's telemetry is a column of a
    daemon run's telemetry of that job, except the one only the offline run has (qd_cmd)."""
    job = _job(name)
    sim_head, _ = telemetry_table(simulate(job))
    only_sim = [n for n in sim_head if column(n).files == (SIM,)]
    assert {column(n).name for n in only_sim} == {"qd_cmd_<j>"}
    run = _run_header(job)
    assert [n for n in sim_head if n not in only_sim] == [n for n in run if n in sim_head]   # and in its order
    assert {"cycle", "t", "q_cmd_1", "err_cmd_x_m", "k_norm", "compute_us"} <= set(sim_head)


def test_rakc_sims_t_is_the_time_reached_as_a_runs() -> None:
    job = _job("ex1_case_a_100ms")
    head, data = telemetry_table(simulate(job))
    t, cycle = data[:, head.index("t")], data[:, head.index("cycle")]
    period = job.params.period
    assert cycle[0] == 1 and t[0] == pytest.approx(period) and t[-1] == pytest.approx(job.duration)
    assert all(math.isclose(a, c * period) for a, c in zip(t[::97], cycle[::97]))


def test_names_resolve_to_one_entry() -> None:
    assert column("q_cmd_12").name == "q_cmd_<j>" and column("err_cmd_rx_rad").name == "err_cmd_<row>"
    assert column("err_cmd_mm_max").name == "err_cmd_mm_max"             # not a posture row
    assert column("err_cmd_x_mm_max").name == "err_cmd_<row>_max" and column("xd_3").name == "xd_<row>"
    assert column("t_s") is None and column("q1_rad") is None and column("max_mm") is None
