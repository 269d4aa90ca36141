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
# Acceleration limits travel in 0.01 rad/s^2 (centiradians per second squared).
ACCEL_FIELDS = {"qdd_max": "qdd_max_crad_s2"}

_PUMA_MIN_DEG = (-160.0, -223.0, -48.0, -110.0, -100.0, -266.0)
_PUMA_MAX_DEG = (160.0, 43.0, 236.0, 170.0, 100.0, 266.0)
_PUMA_QD_DEG = (180.0, 180.0, 180.0, 300.0, 300.0, 300.0)
_PUMA_QDD_DEG = (1000.0, 1000.0, 1000.0, 2000.0, 2000.0, 2000.0)


def _urad(values_deg: tuple[float, ...]) -> tuple[float, ...]:
    """Degrees -> rad, rounded to whole microradians (so the vector is exact)."""
    return tuple(round(math.radians(v) * 1e6) / 1e6 for v in values_deg)


def _crad(values_deg: tuple[float, ...]) -> tuple[float, ...]:
    """Degrees/s^2 -> rad/s^2, rounded to whole 0.01 rad/s^2 (the HELLO_ACK resolution)."""
    return tuple(round(math.radians(v) * 100) / 100 for v in values_deg)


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
    puma = dict(n_joints=6, q_min=_urad(_PUMA_MIN_DEG), q_max=_urad(_PUMA_MAX_DEG), qd_max=_urad(_PUMA_QD_DEG),
                qdd_max=_crad(_PUMA_QDD_DEG))
    return [
        ("hello", Hello(seq=1, stamp_us=1000, n_joints=6, period_us=2000, identity="rakcd 0.1")),
        ("hello_future_version", Hello(seq=1, stamp_us=1000, version=3, n_joints=6, period_us=2000, identity="rakcd 9")),
        ("hello_old_version_1", Hello(seq=1, stamp_us=1000, version=1, n_joints=6, period_us=2000, identity="rakcd 0.1")),
        ("hello_ack_accepted_puma", HelloAck(seq=1, stamp_us=2000, accepted=True, error=FaultCode.NONE, period_us=2000,
                                             miss_limit=10, identity="sim-puma 0.1", **puma)),
        ("hello_ack_refused_period", HelloAck(seq=2, stamp_us=4000, accepted=False, error=FaultCode.PERIOD_MISMATCH,
                                              period_us=2000, miss_limit=10, identity="sim-puma 0.1", **puma)),
        ("hello_ack_16_joints_utf8_identity", HelloAck(
            seq=0xFFFFFFFF, stamp_us=0xFFFFFFFF, accepted=True, n_joints=16, period_us=1000,
            q_min=tuple(-3.0 - i * 1e-6 for i in range(16)), q_max=tuple(3.0 + i * 1e-6 for i in range(16)),
            qd_max=(6.283185,) * 16, miss_limit=20, identity="\u00b5C\u201316", qdd_max=(655.35,) + (0.01,) * 15)),
        ("hello_ack_refused_no_joints", HelloAck(seq=3, stamp_us=6000, accepted=False, error=FaultCode.JOINT_COUNT_MISMATCH,
                                                 n_joints=0, period_us=2000, miss_limit=10, identity="unconfigured")),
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
        if name in ACCEL_FIELDS:
            out[ACCEL_FIELDS[name]] = [round(x * 100) for x in v]
        elif name in FIXED_FIELDS:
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
    v = PROTOCOL_VERSION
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
        {"name": "heartbeat_with_payload", "wire_hex": _framed(bytes([v, 10]) + bytes(8) + b"\x01"), "expect": "bad_length"},
        {"name": "setpoint_missing_joint", "wire_hex": _framed(sp[:-6]), "expect": "bad_length"},
        {"name": "setpoint_reserved_flag", "wire_hex": _framed(bytes(bad_flags)), "expect": "bad_field"},
        {"name": "unknown_type_11", "wire_hex": _framed(bytes([v, 11]) + bytes(8)), "expect": "unknown_type"},
        {"name": "heartbeat_version_1", "wire_hex": _framed(bytes([v - 1, 10]) + bytes(8)), "expect": "bad_version"},
        {"name": "heartbeat_version_3", "wire_hex": _framed(bytes([v + 1, 10]) + bytes(8)), "expect": "bad_version"},
        *_field_domains(),
        {"name": "no_delimiter_within_256_bytes", "wire_hex": ("01" * 300) + "00", "expect": "oversize"},
        {"name": "non_canonical_trailing_01_block", "wire_hex": (b"\xff" + nonzero + b"\x01\x00").hex(),
         "expect": "oversize"},
    ]


def _ack_raw(**kw: Any) -> bytearray:
    """Raw frame (CRC stripped) of a 2-joint HELLO_ACK of this version, for field edits."""
    base = dict(seq=7, stamp_us=7000, accepted=True, error=FaultCode.NONE, n_joints=2, period_us=2000,
                q_min=(-1.0, -2.0), q_max=(1.0, 2.0), qd_max=(3.0, 3.0), qdd_max=(17.45, 34.91), identity="ack")
    base.update(kw)
    return bytearray(encode_raw(HelloAck(**base))[:-2])


def _field_domains() -> list[dict[str, str]]:
    """Frames whose lengths are right but a field is outside its domain (PROTOCOL.md 2, rule 6)."""
    hello = bytearray(encode_raw(Hello(seq=8, stamp_us=8000, n_joints=6, period_us=2000, identity="ctl"))[:-2])
    bool2 = _ack_raw()
    bool2[10] = 2  # accepted = 2
    acc_err = _ack_raw()
    acc_err[11] = FaultCode.PERIOD_MISMATCH  # accepted = 1 with an error code
    acc_n0 = bytearray(encode_raw(HelloAck(seq=7, stamp_us=7000, accepted=False, error=FaultCode.INTERNAL,
                                           n_joints=0, period_us=2000, identity="ack"))[:-2])
    acc_n0[10], acc_n0[11] = 1, 0  # accepted with no joints
    qdd0 = _ack_raw()
    qdd0[-2:] = b"\x00\x00"  # qdd_max[1] = 0
    bad_utf8 = hello[:-3] + b"\xc3\x28\xff"  # same length, invalid UTF-8
    long_id = bytearray(hello[:15]) + bytes([33]) + b"i" * 33
    n0 = bytearray(hello)
    n0[10] = 0
    p0 = bytearray(hello)
    p0[11:15] = bytes(4)
    fb = bytearray(encode_raw(Feedback(seq=9, stamp_us=9000, applied_cycle=1, q=(0.0, 0.0), status=0x41))[:-2])
    fb[17] = 0xFE  # fault_joint = -2
    fb2 = bytearray(fb)
    fb2[17] = 2  # fault_joint = 2 of 2 joints (0-based: 0 or 1)
    # A relation (fault_joint < n, n = 0 only when refused) is checked in rule 6d, after the
    # length (6c): with both wrong, the kind is the length's.
    fb_rel_long = bytearray(fb2) + b"\x00"
    acc_n0_long = bytearray(acc_n0) + b"\x00"
    return [
        {"name": "hello_ack_bool_2", "wire_hex": _framed(bytes(bool2)), "expect": "bad_field"},
        {"name": "hello_ack_accepted_with_error_code", "wire_hex": _framed(bytes(acc_err)), "expect": "bad_field"},
        {"name": "hello_ack_accepted_with_no_joints", "wire_hex": _framed(bytes(acc_n0)), "expect": "bad_field"},
        {"name": "hello_ack_qdd_max_zero", "wire_hex": _framed(bytes(qdd0)), "expect": "bad_field"},
        {"name": "hello_identity_invalid_utf8", "wire_hex": _framed(bytes(bad_utf8)), "expect": "bad_field"},
        {"name": "hello_identity_33_bytes", "wire_hex": _framed(bytes(long_id)), "expect": "bad_field"},
        {"name": "hello_no_joints", "wire_hex": _framed(bytes(n0)), "expect": "bad_field"},
        {"name": "hello_period_0", "wire_hex": _framed(bytes(p0)), "expect": "bad_field"},
        {"name": "feedback_fault_joint_minus_2", "wire_hex": _framed(bytes(fb)), "expect": "bad_field"},
        {"name": "feedback_fault_joint_beyond_n", "wire_hex": _framed(bytes(fb2)), "expect": "bad_field"},
        {"name": "feedback_fault_joint_beyond_n_and_one_byte_long", "wire_hex": _framed(bytes(fb_rel_long)),
         "expect": "bad_length"},
        {"name": "hello_ack_accepted_with_no_joints_and_one_byte_long", "wire_hex": _framed(bytes(acc_n0_long)),
         "expect": "bad_length"},
    ]


def decode_only() -> list[dict[str, Any]]:
    """Valid frames that decode to ``fields`` but are not what an encoder of this version
    writes: handshakes of other versions, whose bytes after the identity are ignored (9)."""
    out = []
    h3 = encode_raw(Hello(seq=1, stamp_us=1000, version=3, n_joints=6, period_us=2000, identity="rakcd 9"))[:-2]
    out.append(("hello_future_version_appended_bytes", h3 + b"\x01\x02\x03\x04",
                Hello(seq=1, stamp_us=1000, version=3, n_joints=6, period_us=2000, identity="rakcd 9")))
    v1 = HelloAck(seq=2, stamp_us=4000, accepted=False, error=FaultCode.VERSION_MISMATCH, n_joints=6, period_us=2000,
                  q_min=_urad(_PUMA_MIN_DEG), q_max=_urad(_PUMA_MAX_DEG), qd_max=_urad(_PUMA_QD_DEG), miss_limit=10,
                  identity="sim-puma 0.1", version=1)
    out.append(("hello_ack_version_1_refusal", encode_raw(v1)[:-2], v1))
    v3 = dataclasses.replace(v1, version=3, identity="servo v3")
    out.append(("hello_ack_future_version_appended_bytes", encode_raw(v3)[:-2] + b"\xaa" * 12, v3))
    return [{"name": n, "type": MsgType(m.TYPE).name, "fields": fields_json(m), "wire_hex": _framed(body)}
            for n, body, m in out]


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
        "notes": "Fields *_urad are angles in microradians, *_urad_s speeds in microradians per second, "
                 "*_crad_s2 accelerations in 0.01 rad/s^2. raw_hex = header|payload|crc; wire_hex = COBS(raw) + 00. "
                 "decode_only: frames that decode to fields (bytes after a handshake identity of another version "
                 "ignored) but are not what this version encodes. See PROTOCOL.md section 10.",
        "vectors": vecs,
        "decode_only": decode_only(),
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
