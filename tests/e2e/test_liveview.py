"""Live view: a run streamed to Foxglove over the foxglove-sdk WebSocket server.

Real path: rakcd started with ``--live-view 127.0.0.1:PORT`` and sim-puma on a pty; a client
speaking Foxglove's WebSocket protocol (``foxglove.sdk.v1``, with the ``websockets``
package) connects to 127.0.0.1, subscribes to every channel it is advertised, and receives the
MCAP file's channels while a Case A run goes: set-points, feedback, posture, diagnostics,
timing, and the events. The setting (loopback addresses only, off by default):
tests/unit/test_liveview_setting.py.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
TOPICS = {"/rakcd/setpoint", "/rakcd/feedback", "/rakcd/posture", "/rakcd/diagnostics",
          "/rakcd/timing", "/rakcd/events"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Client(threading.Thread):
    """Subscribes to every advertised channel; counts messages per topic, keeps the last."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.counts: dict[str, int] = {}
        self.last: dict[str, Any] = {}
        self.schemas: dict[str, str] = {}
        self.connected = threading.Event()
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1"]) as ws:
                self.connected.set()
                subs: dict[int, str] = {}
                pending: list[dict[str, Any]] = []
                while not self.stop.is_set():
                    try:
                        msg = ws.recv(timeout=0.05)
                    except TimeoutError:
                        # subscribe once a burst of advertisements is over, as a viewer does
                        # (foxglove-sdk 0.30.3 lost, 1 run in 3, a subscription sent while it
                        # was still advertising the run's next channels)
                        if pending:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": pending}))
                            pending = []
                        continue
                    if isinstance(msg, str):
                        doc = json.loads(msg)
                        if doc.get("op") == "advertise":
                            for ch in doc["channels"]:
                                sid = len(subs) + 1
                                subs[sid] = ch["topic"]
                                self.schemas[ch["topic"]] = ch.get("schemaName", "")
                                pending.append({"id": sid, "channelId": ch["id"]})
                    elif msg[0] == 0x01:                     # message data
                        sub, _t = struct.unpack_from("<IQ", msg, 1)
                        topic = subs.get(sub, "?")
                        self.counts[topic] = self.counts.get(topic, 0) + 1
                        self.last[topic] = json.loads(msg[13:])
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc


def test_a_websocket_client_on_loopback_receives_the_channels_while_a_run_goes(
        tmp_path: Path) -> None:
    pytest.importorskip("foxglove", reason="needs the 'live-view' extra: pip install 'rakcd[live-view]'")
    pytest.importorskip("websockets", reason="needs the test extra (a WebSocket client for the live view)")
    from rakcd.testing.testbed import Testbed

    port = _free_port()
    with Testbed(sim_args=["--start-deg=-45,-20,-5,0,50,0"], base_dir=tmp_path, timeout=90,
                 rakcd_args=["--live-view", f"127.0.0.1:{port}"]) as tb:
        assert f"live view: Foxglove WebSocket server on ws://127.0.0.1:{port}" in tb.rakcd_log()
        client = _Client(f"ws://127.0.0.1:{port}")
        client.start()
        assert client.connected.wait(20), client.error
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        if tb.status()["state"] == "FAULT":
            # this shared VM's host stalls now and then trip the servo's 20 ms watchdog (README,
            # known limits; the defaults stay): the stream is what is tested here
            tb.call("reset")
            tb.wait_state("IDLE", timeout=30)
        tb.call("start", job_id=job_id)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                TOPICS - {"/rakcd/events"} <= set(client.counts)
                and min(client.counts.values()) >= 50):
            time.sleep(0.1)
        tb.wait_state("IDLE", "FAULT", timeout=60)
        time.sleep(0.5)
        client.stop.set()
        client.join(5)
    assert client.error is None, client.error
    assert TOPICS <= set(client.counts), client.counts
    assert client.schemas["/rakcd/setpoint"] == "rakcd.SetPoint"
    assert client.schemas["/rakcd/events"] == "foxglove.Log"
    # the arm for Foxglove's 3D panel: its frames every row, its URDF once
    assert client.schemas["/tf"] == "foxglove.FrameTransforms" and client.counts["/tf"] >= 50
    assert client.schemas["/robot_description"] == "std_msgs/String"
    assert client.counts.get("/robot_description", 0) >= 1    # sent again for a late viewer
    assert "<robot" in client.last["/robot_description"]["data"]
    assert min(client.counts[t] for t in TOPICS - {"/rakcd/events"}) >= 50, client.counts
    sp = client.last["/rakcd/setpoint"]
    assert set(sp["q_cmd_rad"]) == {f"j{j}" for j in range(1, 7)} and sp["cycle"] > 0
    assert set(client.last["/rakcd/posture"]["err_cmd"]) == {"x_m", "y_m", "z_m", "h_m"}
