"""rakc sweep: the points and rows (rakcd/offline/sweep.py), a small sweep in this process
and one on a local Dask cluster (threads: processes=False), the table files and the summary plot."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rakcd.cli.main import main
from rakcd.io.jobs import load_job
from rakcd.offline.sweep import SweepError, columns, job_for, parse_axis, points

EX = Path(__file__).resolve().parents[2] / "examples"
CASE_A = str(EX / "ex1_case_a_100ms.yaml")


def test_axes_grid_and_monte_carlo():
    assert parse_axis("tj_ms=20,100,never") == ("tj_ms", [20.0, 100.0, 0.0])
    assert parse_axis("perturb_deg=0:2", monte_carlo=True) == ("perturb_deg", [0.0, 2.0])
    for bad in ("gain=1,2", "kp", "kp=-1", "kp=x"):
        with pytest.raises(SweepError):
            parse_axis(bad)
    with pytest.raises(SweepError):
        parse_axis("kp=2:1", monte_carlo=True)
    grid = points({"tj_ms": [50, 100], "kp": [0, 5, 10]})
    assert len(grid) == 6 and grid[0] == {"tj_ms": 50, "kp": 0}
    mc = points({"kp": [0, 5]}, {"perturb_mm": [0.0, 1.0]}, samples=3, seed=7)
    assert len(mc) == 6 and all(0 <= p["perturb_mm"] <= 1 for p in mc)
    assert [p["seed"] for p in mc[:3]] == [7.0, 8.0, 9.0]
    assert mc == points({"kp": [0, 5]}, {"perturb_mm": [0.0, 1.0]}, samples=3, seed=7)   # reproducible


def test_job_for_sets_what_the_point_names():
    job = load_job(CASE_A)
    j, q0 = job_for(job, {"kp": 5.0, "tj_ms": 0.0})
    assert q0 is None and j.params.jacobian_period is None and j.params.kp == 5.0
    j, _ = job_for(job, {"event_mm_s": 40.0})
    assert j.params.jacobian_update == "event" and j.params.event_threshold_m_s == pytest.approx(0.04)
    _, q0 = job_for(job, {"start_offset_deg": 2.0, "seed": 1})
    np.testing.assert_allclose(np.abs(np.degrees(q0 - job.theta0)), 2.0)
    with pytest.raises(SweepError):
        job_for(job, {"tj_ms": 3.0})                # not a multiple of the 2 ms period


def _read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_sweep_in_this_process_writes_the_table_and_the_plot(tmp_path, capsys):
    out = tmp_path / "sw"
    assert main(["sweep", CASE_A, "--grid", "tj_ms=100,never", "--grid", "perturb_deg=0,2", "--grid", "seed=3",
                 "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "rakc sweep: 4/4 points" in cap.err
    rows = _read_csv(out / "sweep.csv")
    assert [(r["tj_ms"], r["perturb_deg"]) for r in rows] == [("100", "0"), ("100", "2"), ("0", "0"), ("0", "2")]
    nominal = rows[0]
    assert nominal["diverged"] == "False" and float(nominal["err_cmd_y_mm_max"]) == pytest.approx(1.233, abs=0.01)
    assert rows[1]["diverged"] == "True" and rows[1]["diverged_kind"]        # T_J 100 ms loses this 2 deg plant
    assert rows[3]["diverged"] == "True"                                     # (so does T_J never)
    assert nominal["inversions"] == "30" and rows[2]["inversions"] == "1"
    assert (out / "summary.png").stat().st_size > 10_000
    pq = pytest.importorskip("pyarrow.parquet", reason="needs the 'sweep' extra: pip install 'rakcd[sweep]'")
    t = pq.read_table(out / "sweep.parquet").to_pydict()
    assert t["tj_ms"] == [100.0, 100.0, 0.0, 0.0] and t["diverged"] == [r["diverged"] == "True" for r in rows]


def test_sweep_on_a_local_dask_cluster(tmp_path, capsys):
    """Three Monte Carlo points through dask.distributed (a LocalCluster of threads), as JSON."""
    pytest.importorskip("dask.distributed", reason="needs the 'sweep' extra: pip install 'rakcd[sweep]'")
    assert main(["sweep", CASE_A, "--mc", "start_offset_deg=0:3", "--samples", "3", "--seed", "4",
                 "--dask", "local:0", "--json"]) == 0
    cap = capsys.readouterr()
    rows = json.loads(cap.out)
    assert len(rows) == 3 and "rakc sweep: 3/3 points" in cap.err
    assert [r["seed"] for r in rows] == [4.0, 5.0, 6.0]                   # in the points' order
    assert all(not r["diverged"] and r["err_cmd_mm_max"] < 5 and r["inversions"] == 30 for r in rows)
    assert columns(rows)[:2] == ["start_offset_deg", "seed"]


def test_usage_errors(capsys):
    assert main(["sweep", CASE_A, "--grid", "nope=1"]) == 2
    assert "not an axis" in capsys.readouterr().err
    assert main(["sweep", CASE_A, "--mc", "kp=0:1"]) == 2                 # no --samples
    assert main(["sweep", str(EX / "missing.yaml"), "--grid", "kp=0"]) == 1


def test_a_geometric_grid_axis_is_drawn_on_a_log_scale() -> None:
    from rakcd.cli.sweep import log_axis
    assert log_axis([1e7, 1e8, 1e9, 1e10, 1e11]) and log_axis([1, 2, 5, 10, 20, 50]) and log_axis([1, 2, 4])
    assert log_axis([1e7, 1e11])                                          # two values a decade or more apart
    assert not log_axis([0, 2, 100])                                      # not all positive
    assert not log_axis([1, 1.5, 2.25]) and not log_axis([1, 2])         # geometric but narrow
    assert not log_axis([1, 2, 3]) and not log_axis([5, 10, 15, 20])     # arithmetic
    assert not log_axis([10, 20, 30, 40, 50, 60, 70, 80, 90, 100])        # a linear grid over a decade


def _figure(rows: list[dict], axes: list[str], monte_carlo: tuple[str, ...] = ()):
    pytest.importorskip("matplotlib")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rakcd.cli.sweep import summary_figure
    fig = summary_figure(rows, axes, monte_carlo)
    panels = [(ax.get_xlabel(), ax.get_xscale(), len(ax.images)) for ax in fig.axes if ax.get_label() != "<colorbar>"]
    plt.close(fig)
    return panels


def test_a_two_axis_grid_gets_a_heatmap_and_its_log_axis_a_log_scale() -> None:
    rows = [{"alpha": a, "tj_ms": t, "err_cmd_mm_max": 1.0 + t / 100 + (a < 1e8) * 5, "diverged": a < 1e8 and t > 50}
            for a in (1e7, 1e8, 1e9, 1e10, 1e11) for t in (0, 20, 100)]
    alpha, tj, heat = _figure(rows, ["alpha", "tj_ms"])
    assert alpha == ("alpha", "log", 0) and tj == ("tj_ms (0 = never)", "linear", 0)
    assert heat[0] == "alpha" and heat[2] == 1                            # the heatmap: one image over the grid


def test_one_axis_and_monte_carlo_axes_get_no_heatmap_and_stay_linear() -> None:
    rows = [{"alpha": a, "err_cmd_mm_max": 1.0, "diverged": False} for a in (1e7, 1e9, 1e11)]
    assert _figure(rows, ["alpha"]) == [("alpha", "log", 0)]
    rng = np.random.default_rng(0)
    drawn = [{"alpha": float(rng.uniform(1e7, 1e11)), "perturb_mm": float(rng.uniform(0, 2)),
              "err_cmd_mm_max": 1.0, "diverged": False} for _ in range(20)]
    panels = _figure(drawn, ["alpha", "perturb_mm"], monte_carlo=("alpha", "perturb_mm"))
    assert [(lbl, sc, im) for lbl, sc, im in panels] == [("alpha", "linear", 0), ("perturb_mm", "linear", 0)]
