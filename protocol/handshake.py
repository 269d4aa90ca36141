"""The controller's side of the handshake (PROTOCOL.md 6.2): how to report a refusal."""

from __future__ import annotations

from .messages import FaultCode, Hello, HelloAck


def describe_refusal(hello: Hello, ack: HelloAck) -> str:
    """The controller's report of a refused HELLO, with both sides' values (PROTOCOL.md 6.2),
    e.g. ``servo refused HELLO: PERIOD_MISMATCH (asked 1000 us, servo runs 2000 us)``."""
    try:
        name = FaultCode(ack.error).name
    except ValueError:
        name = f"code {ack.error}"
    if ack.error == FaultCode.VERSION_MISMATCH:
        why = f"controller speaks version {hello.version}, servo speaks {ack.version}"
    elif ack.error == FaultCode.JOINT_COUNT_MISMATCH:
        why = f"controller has {hello.n_joints} joints, servo has {ack.n_joints}"
    elif ack.error == FaultCode.PERIOD_MISMATCH:
        why = f"asked {hello.period_us} us, servo runs {ack.period_us} us"
    else:
        why = f"servo {ack.identity!r}"
    return f"servo refused HELLO: {name} ({why})"
