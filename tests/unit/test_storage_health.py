"""The state directory's health as ``status`` shows it (rakcd.daemon.service.storage), on a fake
clock."""

from __future__ import annotations

from pathlib import Path

from rakcd.daemon.service.storage import StorageHealth


class Clock:
    def __init__(self) -> None:
        self.t = 1.8e9

    def __call__(self) -> float:
        return self.t


def test_ok_until_a_write_fails_then_degraded_with_the_error_and_since(tmp_path: Path) -> None:
    clock = Clock()
    h = StorageHealth(tmp_path, clock)
    v = h.view()
    assert v["state"] == "ok" and v["failing"] == [] and v["rows_lost"] == 0 and v["free_mb"] > 0
    assert h.warnings() == []
    h.lost_rows(40, "No space left on device")
    clock.t += 5
    h.lost_rows(60, "No space left on device")
    v = h.view()
    assert v["state"] == "degraded" and v["rows_lost"] == 100
    assert v["failing"] == [{"what": "telemetry", "error": "No space left on device",
                             "since": "2027-01-15T08:00:00Z"}]       # the first failure's time
    (w,) = h.warnings()
    assert w["code"] == "STORAGE_DEGRADED" and "100 telemetry rows lost" in w["message"]


def test_a_write_of_the_same_kind_recovers_it_and_the_rows_lost_stay_counted(tmp_path: Path) -> None:
    h = StorageHealth(tmp_path, Clock())
    h.lost_rows(10, "No space left on device")
    h.failed("upload", "No space left on device")
    h.wrote("telemetry")
    assert [f["what"] for f in h.view()["failing"]] == ["upload"]    # still degraded: uploads
    h.wrote("upload")
    v = h.view()
    assert v["state"] == "ok" and v["rows_lost"] == 10 and h.warnings() == []
