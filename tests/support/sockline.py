"""One request line on a raw socket and its answer line (the strict-request tests)."""

from __future__ import annotations

import json
import socket
import time
from typing import Any


def ask_line(sock: socket.socket, data: bytes, timeout: float = 5.0, only: bool = False) -> dict[str, Any]:
    """Send ``data`` and a newline, read one answer line within ``timeout`` s; ``only``: assert
    that no second line came with it."""
    sock.sendall(data + b"\n")
    sock.settimeout(timeout)
    buf = b""
    t0 = time.monotonic()
    while b"\n" not in buf:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed without an answer to {data[:80]!r}"
        buf += chunk
    assert time.monotonic() - t0 < timeout, f"no answer within {timeout} s to {data[:80]!r}"
    first, rest = buf.split(b"\n", 1)
    if only:
        assert rest == b"", f"more than one answer line to {data[:80]!r}: {rest[:120]!r}"
    return json.loads(first)
