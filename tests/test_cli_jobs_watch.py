"""`rakc jobs rm ID` (the `delete_job` socket command) and `rakc watch`'s error line (issue 15),
through the real path: rakcd + sim-puma on a pty (rakcd.testbed), `rakc` as a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from rakcd.testbed import Testbed

REPO = Path(__file__).resolve().parents[1]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
CASE_A_START = "--start-deg=-45,-20,-5,0,50,0"


def rakc(tb: Testbed, *argv: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "RAKCD_SOCKET"}
    r = subprocess.run([str(Path(sys.executable).parent / "rakc"), "--socket", tb.socket, *argv],
                       capture_output=True, text=True, timeout=timeout, env=env)
    assert "Traceback" not in r.stderr, r.stderr
    return r


def test_jobs_rm_deletes_a_job_keeps_its_runs_and_refuses_a_running_one(tmp_path: Path) -> None:
    with Testbed(sim_args=[CASE_A_START], base_dir=tmp_path) as tb:
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        run_id = tb.call("start", job_id=job_id)["run_id"]
        tb.wait_state("MOVING", timeout=10)
        busy = rakc(tb, "jobs", "rm", job_id)
        assert busy.returncode == 4 and "BAD_STATE" in busy.stderr and run_id in busy.stderr
        assert [j["job_id"] for j in tb.call("list")["jobs"]] == [job_id]
        tb.wait_state("IDLE", "FAULT", timeout=60)
        deadline = time.monotonic() + 10
        while tb.call("runs")["runs"][-1]["outcome"] == "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        r = rakc(tb, "jobs", "rm", job_id)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == f"deleted {job_id} (ex1_case_a_100ms.yaml)"
        assert tb.call("list")["jobs"] == []
        again = rakc(tb, "jobs", "delete", job_id)
        assert again.returncode == 4 and "NOT_FOUND" in again.stderr
        start = tb.request("start", job_id=job_id)
        assert not start["ok"] and start["error"]["code"] == "NOT_FOUND"
        assert not list((Path(tb.state_dir) / "jobs").iterdir())   # nothing left behind
        # the run keeps its record and telemetry
        runs = {x["run_id"]: x for x in tb.call("runs")["runs"]}
        assert runs[run_id]["outcome"] == "completed" and runs[run_id]["job_id"] == job_id
        assert tb.call("telemetry", run_id=run_id, offset=0, limit=1)["total"] == 1500
        # bad ids: refused, the state directory untouched
        for bad in ("..", "../runs", "x/y", ""):
            res = tb.request("delete_job", job_id=bad)
            assert not res["ok"] and res["error"]["code"] == "NOT_FOUND", (bad, res)
        assert (Path(tb.state_dir) / "runs" / run_id / "meta.json").exists()
        # a restart does not bring it back
        assert tb.stop_rakcd() == 0
        tb.start_rakcd()
        assert tb.call("list")["jobs"] == []
