"""What the processes load for a job start on the default ``loop_backend: compiled``.

The loop runs the C kernels built at install (a shared library, mapped like numpy's); the
service's trial run of a job before sending it to the loop (``handlers/jobs.py``) runs on the
same backend. Neither loads a JIT compiler (llvmlite), whatever else is installed. Real
processes: rakcd and sim-puma on a pty.
"""

from __future__ import annotations

from pathlib import Path

from rakcd.testing.testbed import Testbed

REPO = Path(__file__).resolve().parents[2]
START = "--start-deg=-45,-20,-5,0,50,0"


def _maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def test_a_job_start_loads_the_c_kernels_and_no_compiler(tmp_path: Path) -> None:
    with Testbed(sim_args=[START], base_dir=tmp_path) as tb:
        job = tb.upload_file(REPO / "examples" / "ex1_case_a_100ms.yaml")["result"]["job_id"]
        run = tb.call("start", job_id=job)["run_id"]
        assert run
        tb.call("stop")
        tb.wait_state("IDLE", timeout=30)
        loop_maps = _maps(tb.status()["loop"]["loop_pid"])
        assert "llvmlite" not in _maps(tb.rakcd.pid)
        assert "llvmlite" not in loop_maps and "rakcd/compiled/_kernels" in loop_maps
