"""Regenerate ``protocol/vectors/vectors.json`` from the message list below.

Run: ``.venv/bin/python protocol/vectors/make_vectors.py`` (``--check`` exits 1 if the file is stale).
The test suite checks the file against an independent reference encoder written from
PROTOCOL.md, and that this script reproduces it byte for byte.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from protocol import (
    MAX_DETAIL_BYTES,
    PROTOCOL_VERSION,
    Enable,
    Estop,
    Fault,
    FaultCode,
    Feedback,
    Heartbeat,
    Hello,
    HelloAck,
    Hold,
    Message,
    MsgType,
    Reset,
    Setpoint,
    Status,
    cobs_encode,
    crc16,
    encode_frame,
    encode_raw,
)

OUT = Path(__file__).with_name("vectors.json")
# Fields holding joint values, and their fixed-point names in the JSON.
FIXED_FIELDS = {"q": "q_urad", "qd": "qd_urad_s", "q_min": "q_min_urad", "q_max": "q_max_urad", "qd_max": "qd_max_urad_s"}

_PUMA_MIN_DEG = (-160.0, -223.0, -48.0, -110.0, -100.0, -266.0)
_PUMA_MAX_DEG = (160.0, 43.0, 236.0, 170.0, 100.0, 266.0)
_PUMA_QD_DEG = (180.0, 180.0, 180.0, 300.0, 300.0, 300.0)


def _urad(values_deg: tuple[float, ...]) -> tuple[float, ...]:
    """Degrees -> rad, rounded to whole microradians (so the vector is exact)."""
    return tuple(round(math.radians(v) * 1e6) / 1e6 for v in values_deg)


def _nonzero_fault() -> Fault:
    """The largest FAULT whose raw frame has no zero byte: one 254-byte COBS block (0xFF)."""
    detail = "".join(chr(0x21 + (i % 94)) for i in range(MAX_DETAIL_BYTES))
    for k in range(1000):
        m = Fault(seq=0x01020304 + k, stamp_us=0x05060708, code=FaultCode.STEP_TOO_LARGE, joint=1, detail=detail)
        if 0 not in encode_raw(m):
            return m
    raise RuntimeError("no zero-free seq found")  # pragma: no cover


def messages() -> list[tuple[str, Message]]:
    """The (name, message) pairs of the vector file."""
    puma = dict(n_joints=6, q_min=_urad(_PUMA_MIN_DEG), q_max=_urad(_PUMA_MAX_DEG), qd_max=_urad(_PUMA_QD_DEG))
    return [
        ("hello", Hello(seq=1, stamp_us=1000, n_joints=6, period_us=2000, identity="rakcd 0.1")),
        ("hello_future_version", Hello(seq=1, stamp_us=1000, version=2, n_joints=6, period_us=2000, identity="rakcd 9")),
        ("hello_ack_accepted_puma", HelloAck(seq=1, stamp_us=2000, accepted=True, error=FaultCode.NONE, period_us=2000,
                                             miss_limit=10, identity="sim-puma 0.1", **puma)),
        ("hello_ack_refused_period", HelloAck(seq=2, stamp_us=4000, accepted=False, error=FaultCode.PERIOD_MISMATCH,
                                              period_us=2000, miss_limit=10, identity="sim-puma 0.1", **puma)),
        ("hello_ack_16_joints_utf8_identity", HelloAck(
            seq=0xFFFFFFFF, stamp_us=0xFFFFFFFF, accepted=True, n_joints=16, period_us=1000,
            q_min=tuple(-3.0 - i * 1e-6 for i in range(16)), q_max=tuple(3.0 + i * 1e-6 for i in range(16)),
            qd_max=(6.283185,) * 16, miss_limit=20, identity="servo \u00b5C \u2013 16 axes")),
        ("setpoint_all_zeros", Setpoint(seq=0, stamp_us=0, cycle=0, q=(0.0,) * 6)),
        ("setpoint_example", Setpoint(seq=2, stamp_us=3000, cycle=1, q=(0.5, -0.25))),
        ("setpoint_6_joints", Setpoint(seq=1001, stamp_us=2_002_000, cycle=1000,
                                       q=(0.1, -0.785398, 3.141593, -1.570796, 0.000001, -0.000001))),
        ("setpoint_with_velocity", Setpoint(seq=77, stamp_us=154_000, cycle=76, q=(0.1, 0.2, 0.3, -0.4, -0.5, -0.6),
                                            qd=(1.0, -1.0, 0.0, 3.14159, -3.14159, 0.000001))),
        ("setpoint_wrapped_counters", Setpoint(seq=0xFFFFFFFF, stamp_us=0xFFFFFFFE, cycle=0xFFFFFFFF,
                                               q=(-2147.483648, 2147.483647))),
        ("feedback_enabled", Feedback(seq=500, stamp_us=1_000_123, applied_cycle=499,
                                      q=(0.1, -0.785398, 3.141593, -1.570796, 0.0, 0.0),
                                      status=int(Status.CONFIGURED | Status.ENABLED | Status.IN_MOTION),
                                      fault=FaultCode.NONE, bad_frames=3, missed=1, fault_joint=-1)),
        ("feedback_faulted_step", Feedback(seq=501, stamp_us=1_002_130, applied_cycle=499, q=(0.0,) * 6,
                                           status=int(Status.CONFIGURED | Status.FAULTED | Status.BRAKING),
                                           fault=FaultCode.STEP_TOO_LARGE, bad_frames=70000, missed=0x12345678,
                                           fault_joint=2)),
        ("enable", Enable(seq=3, stamp_us=6000)),
        ("hold", Hold(seq=4, stamp_us=8000)),
        ("estop", Estop(seq=5, stamp_us=10000)),
        ("reset", Reset(seq=6, stamp_us=12000)),
        ("heartbeat", Heartbeat(seq=1, stamp_us=1000)),
        ("fault_comm_timeout", Fault(seq=9, stamp_us=21000, code=FaultCode.COMM_TIMEOUT, joint=-1,
                                     detail="10 consecutive periods without a set-point")),
        ("fault_max_size", Fault(seq=0, stamp_us=0, code=FaultCode.INTERNAL, joint=-1, detail="z" * MAX_DETAIL_BYTES)),
        ("fault_254_nonzero_bytes", _nonzero_fault()),
    ]


def fields_json(msg: Message) -> dict[str, Any]:
    """Message fields as JSON: joint values as integer LSBs under their ``*_urad`` names."""
    out: dict[str, Any] = {}
    for name in (f.name for f in dataclasses.fields(msg)):
        v = getattr(msg, name)
        if name in FIXED_FIELDS:
            out[FIXED_FIELDS[name]] = None if v is None else [round(x * 1e6) for x in v]
        elif isinstance(v, bool):
            out[name] = v
        else:
            out[name] = int(v) if isinstance(v, int) else v
    return out


def _framed(body: bytes) -> str:
    return (cobs_encode(body + crc16(body).to_bytes(2, "big")) + b"\x00").hex()


def invalid() -> list[dict[str, str]]:
    """Frames a receiver must drop, with the Decoder.stats key that counts each."""
    hb = encode_frame(Heartbeat(seq=1, stamp_us=1000))
    flipped = bytearray(hb)
    flipped[7] ^= 0x10  # a data byte (stamp_us), not a COBS code byte
    sp = encode_raw(Setpoint(seq=2, stamp_us=3000, cycle=1, q=(0.5, -0.25)))
    bad_flags = bytearray(sp[:-2])
    bad_flags[15] = 0x02
    nonzero = encode_raw(_nonzero_fault())
    return [
        {"name": "crc_error_one_bit", "wire_hex": bytes(flipped).hex(), "expect": "bad_crc"},
        {"name": "cobs_block_past_delimiter", "wire_hex": "0901020300", "expect": "bad_cobs"},
        {"name": "shorter_than_header", "wire_hex": "030102" + "00", "expect": "bad_length"},
        {"name": "heartbeat_with_payload", "wire_hex": _framed(bytes([1, 10]) + bytes(8) + b"\x01"), "expect": "bad_length"},
        {"name": "setpoint_missing_joint", "wire_hex": _framed(sp[:-6]), "expect": "bad_length"},
        {"name": "setpoint_reserved_flag", "wire_hex": _framed(bytes(bad_flags)), "expect": "bad_field"},
        {"name": "unknown_type_11", "wire_hex": _framed(bytes([1, 11]) + bytes(8)), "expect": "unknown_type"},
        {"name": "heartbeat_version_2", "wire_hex": _framed(bytes([2, 10]) + bytes(8)), "expect": "bad_version"},
        {"name": "no_delimiter_within_256_bytes", "wire_hex": ("01" * 300) + "00", "expect": "oversize"},
        {"name": "non_canonical_trailing_01_block", "wire_hex": (b"\xff" + nonzero + b"\x01\x00").hex(),
         "expect": "oversize"},
    ]


def build() -> dict[str, Any]:
    """The whole vector document."""
    vecs = []
    for name, m in messages():
        vecs.append({"name": name, "type": MsgType(m.TYPE).name, "fields": fields_json(m),
                     "raw_hex": encode_raw(m).hex(), "wire_hex": encode_frame(m).hex()})
    return {
        "protocol_version": PROTOCOL_VERSION,
        "angle_lsb_rad": 1e-6,
        "crc": {"name": "CRC-16/IBM-3740", "poly": "1021", "init": "ffff", "check": "29b1", "byte_order": "big"},
        "notes": "Fields *_urad are angles in microradians, *_urad_s speeds in microradians per second. "
                 "raw_hex = header|payload|crc; wire_hex = COBS(raw) + 00. See PROTOCOL.md section 10.",
        "vectors": vecs,
        "invalid": invalid(),
    }


def render() -> str:
    """The JSON text written to vectors.json."""
    return json.dumps(build(), indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if vectors.json differs from what would be written")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        same = OUT.exists() and OUT.read_text(encoding="utf-8") == text
        print(f"{OUT}: {'up to date' if same else 'STALE'}")
        return 0 if same else 1
    OUT.write_text(text, encoding="utf-8")
    print(f"wrote {OUT} ({len(build()['vectors'])} vectors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
