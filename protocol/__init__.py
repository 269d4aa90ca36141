"""The rakcd wire protocol: controller <-> joint-level servo over a serial line.

Normative spec: ``protocol/PROTOCOL.md``. Test vectors: ``protocol/vectors/vectors.json``.
This package imports nothing from ``rakcd`` or ``sim_puma``.

Quick use::

    from protocol import Setpoint, encode_frame, Decoder
    wire = encode_frame(Setpoint(seq=1, stamp_us=0, cycle=1, q=(0.0,) * 6))
    msgs = Decoder().feed(wire)          # -> [Setpoint(...)]
"""

from .errors import ProtocolError
from .budget import (
    DEFAULT_BITS_PER_BYTE,
    DEFAULT_MARGIN,
    STANDARD_BAUDS,
    BudgetError,
    format_link_budget,
    frame_size,
    link_budget_rows,
    min_baud,
    next_standard_baud,
    raw_size,
)
from .framing import (
    CRC_INIT,
    DELIMITER,
    MAX_ENCODED,
    MAX_WIRE_FRAME,
    STAT_KEYS,
    CobsError,
    Decoder,
    FrameError,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_frame,
    decode_raw,
    encode_frame,
)
from .limits import (
    ACCEL_WINDOW_S,
    QUANT_ALLOWANCE_RAD,
    STEP_MARGIN,
    check_setpoint,
    cycles_elapsed,
    max_speed_change,
    max_step,
    step_cycles,
)
from .messages import (
    ACCEL_LSB_RAD_S2,
    ANGLE_LSB_RAD,
    HEADER_SIZE,
    MAX_DETAIL_BYTES,
    MAX_IDENTITY_BYTES,
    MAX_JOINTS,
    MAX_RAW_FRAME,
    MESSAGE_CLASSES,
    PROTOCOL_VERSION,
    AnyMessage,
    EncodeError,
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
    encode_raw,
    max_identity_bytes,
)

from .handshake import describe_refusal

DEFAULT_MISS_LIMIT = 10  # consecutive missed periods before COMM_TIMEOUT (10 x 2 ms = 20 ms)
DEFAULT_PERIOD_US = 2000

__all__ = [
    "ACCEL_WINDOW_S", "ACCEL_LSB_RAD_S2", "max_speed_change", "max_identity_bytes", "describe_refusal",
    "ANGLE_LSB_RAD", "CRC_INIT", "DEFAULT_BITS_PER_BYTE", "DEFAULT_MARGIN", "DEFAULT_MISS_LIMIT",
    "DEFAULT_PERIOD_US", "DELIMITER", "HEADER_SIZE", "MAX_DETAIL_BYTES", "MAX_ENCODED", "MAX_IDENTITY_BYTES",
    "MAX_JOINTS", "MAX_RAW_FRAME", "MAX_WIRE_FRAME", "MESSAGE_CLASSES", "PROTOCOL_VERSION", "QUANT_ALLOWANCE_RAD",
    "STANDARD_BAUDS", "STAT_KEYS", "STEP_MARGIN", "AnyMessage", "BudgetError", "CobsError", "Decoder",
    "EncodeError", "Enable", "Estop", "Fault", "FaultCode", "Feedback", "FrameError", "Heartbeat", "Hello",
    "HelloAck", "Hold", "Message", "MsgType", "ProtocolError", "Reset", "Setpoint", "Status", "check_setpoint", "cobs_decode",
    "cobs_encode", "crc16", "cycles_elapsed", "decode_frame", "decode_raw", "encode_frame", "encode_raw", "format_link_budget",
    "frame_size", "link_budget_rows", "max_step", "min_baud", "next_standard_baud", "raw_size", "step_cycles",
]
