"""Reading a run's telemetry.mcap back: every message per topic, each channel's schema, the counts."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader

DATA_TOPICS = {"/rakcd/setpoint", "/rakcd/feedback", "/rakcd/posture", "/rakcd/diagnostics",
               "/rakcd/timing"}
#: the arm's frames for Foxglove's 3D panel (rakcd/daemon/service/telemetry/frames.py)
FRAME_TOPICS = {"/tf", "/robot_description"}


def read_mcap(path: Path) -> tuple[dict[str, list[tuple[int, dict]]], dict[str, dict], dict]:
    """{topic: [(log_time, message)]}, {topic: schema as a dict}, and the summary's counts."""
    msgs: dict[str, list[tuple[int, dict]]] = {}
    schemas: dict[str, dict] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            schemas[channel.topic] = json.loads(schema.data)
            assert message.publish_time == message.log_time
            msgs.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return msgs, schemas, counts
