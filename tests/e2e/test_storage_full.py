"""A full disk under the state directory, through the real processes: rakcd's state directory on
a 2 MB tmpfs of its own (a private mount namespace: ``unshare -m``), nearly full at the start.

The motion goes on (the disk never stops it); ``status`` says what is lost: ``storage`` degraded
with the OS error, what failed and since when, the rows lost, the warning STORAGE_DEGRADED;
Prometheus has it; an upload is refused STORAGE and leaves nothing behind in ``jobs/``.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from rakcd.testing.testbed import Testbed

REPO = Path(__file__).resolve().parents[2]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
FILLER_KB = 1850  # of 2048: what is left takes the daemon's own files and a little telemetry


def _can_mount_tmpfs(tmp: Path) -> str:
    """'' when this process may mount a tmpfs in a mount namespace of its own, else why not."""
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is not installed"
    d = tmp / "probe"
    d.mkdir()
    r = subprocess.run(["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o size=64k probe {d}"],
                       capture_output=True, text=True)
    return "" if r.returncode == 0 else f"cannot mount a tmpfs here: {r.stderr.strip()}"


class FullDiskTestbed(Testbed):
    """rakcd with its state directory on a 2 MB tmpfs, FILLER_KB of it taken at the start."""

    def rakcd_command(self) -> list[str]:
        script = ('mkdir -p "$0" && mount -t tmpfs -o size=2m rakcd-full "$0" && '
                  f'dd if=/dev/zero of="$0/.filler" bs=1k count={FILLER_KB} 2>/dev/null && exec "$@"')
        return ["unshare", "-m", "--propagation", "private", "sh", "-c", script, self.state_dir,
                *super().rakcd_command()]

    def in_daemon_ns(self, *cmd: str) -> str:
        """``cmd`` run in rakcd's mount namespace (where its tmpfs is)."""
        assert self.rakcd is not None
        return subprocess.run(["nsenter", "-t", str(self.rakcd.pid), "-m", *cmd],
                              capture_output=True, text=True, check=True).stdout


@pytest.mark.smoke("the state directory full mid-run: status, metrics and a refused upload say so")
def test_a_full_state_directory_is_shown_in_status_and_a_refused_upload_leaves_nothing(
        tmp_path: Path) -> None:
    why = _can_mount_tmpfs(tmp_path)
    if why:
        pytest.skip(why)
    with FullDiskTestbed(base_dir=tmp_path) as tb:
        assert tb.status()["storage"]["state"] == "ok"
        run_id = tb.call("movej", joints_deg=[20, -10, 30, 0, 20, 0], duration_s=4.0)["run_id"]
        st = tb.wait_until(lambda s: "telemetry" in {f["what"] for f in s["storage"]["failing"]},
                           timeout=20, what="telemetry failing")   # (the MCAP may fail first)
        assert st["state"] == "MOVING", st["state"]                 # the motion goes on
        failing = {f["what"]: f for f in st["storage"]["failing"]}
        assert "telemetry" in failing and "No space left" in failing["telemetry"]["error"]
        assert failing["telemetry"]["since"].endswith("Z")
        assert [w["code"] for w in st["warnings"]] == ["STORAGE_DEGRADED"]
        st = tb.wait_state("IDLE", timeout=20)
        assert st["cause"] == "MOTION_DONE" and st["fault"] is None
        assert st["storage"]["state"] == "degraded" and st["storage"]["rows_lost"] > 0
        metrics = tb.call("metrics")["text"]
        assert "rakcd_storage_degraded 1.0" in metrics
        lost = [ln for ln in metrics.splitlines() if ln.startswith("rakcd_telemetry_rows_lost_total")]
        assert lost and float(lost[0].split()[-1]) == st["storage"]["rows_lost"]
        before = tb.in_daemon_ns("ls", "-A", f"{tb.state_dir}/jobs")
        r = tb.upload_file(CASE_A)
        assert r["ok"] is False and r["error"]["code"] == "STORAGE", r
        assert tb.in_daemon_ns("ls", "-A", f"{tb.state_dir}/jobs") == before  # nothing left
        runs = {x["run_id"]: x for x in tb.call("runs")["runs"]}
        assert runs[run_id]["outcome"] == "completed"
        print(f"[storage] 2 MB tmpfs: motion completed, {st['storage']['rows_lost']} rows lost, "
              f"status degraded ({failing['telemetry']['error']}), upload refused STORAGE")
