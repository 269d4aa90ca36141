"""Fault injection decisions for the emulator (pure: seeded RNG, times passed in).

Each injection draws from its own ``random.Random`` stream derived from ``--seed``, so turning
one injection on does not change the decisions of another, and a run is reproducible.

- ``drop_rx``: fraction of incoming *frames* discarded whole after decoding (as if lost on
  the wire: not processed, not answered, not recorded).
- ``corrupt_rx`` / ``corrupt_tx``: probability per *byte* that one random bit of it flips,
  before the decoder (rx) or after the encoder (tx).
- ``latency_s``: every frame sent is held back this long (s).
- ``stall_at`` / ``stall_for``: from ``stall_at`` s after ready, the endpoint stops reading
  and answering for ``stall_for`` s (the servo model and its watchdog keep running).
- ``exit_after``: the process exits this many seconds after ready.
- ``stuck_joint`` / ``stuck_at``: joint (0-based here) freezes at ``stuck_at`` s after ready.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from sim_puma.errors import SimPumaError


class FaultConfigError(SimPumaError, ValueError):
    """A fault-injection option is out of range; the message names the flag."""


@dataclass(frozen=True)
class FaultConfig:
    """Fault-injection settings (fractions in [0, 1], times in s, joint 0-based)."""

    drop_rx: float = 0.0
    corrupt_rx: float = 0.0
    corrupt_tx: float = 0.0
    latency_s: float = 0.0
    stall_at: float | None = None
    stall_for: float = 0.0
    exit_after: float | None = None
    stuck_joint: int | None = None
    stuck_at: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for flag, v in (("--drop-rx", self.drop_rx), ("--corrupt-rx", self.corrupt_rx),
                        ("--corrupt-tx", self.corrupt_tx)):
            if not 0.0 <= v <= 1.0:
                raise FaultConfigError(f"{flag}: {v} is not a fraction in [0, 1]")
        if not 0.0 <= self.latency_s <= 10.0:
            raise FaultConfigError(f"--latency-ms: {self.latency_s * 1e3:g} must be in [0, 10000]")
        if self.stall_at is not None and (self.stall_at < 0 or self.stall_for <= 0):
            raise FaultConfigError("--stall-at/--stall-for: need stall-at >= 0 and stall-for > 0")
        if self.stall_at is None and self.stall_for:
            raise FaultConfigError("--stall-for: needs --stall-at")
        if self.exit_after is not None and self.exit_after < 0:
            raise FaultConfigError("--exit-after: must be >= 0")
        if self.stuck_at < 0:
            raise FaultConfigError("--stuck-at: must be >= 0")


class FaultInjector:
    """Makes the injection decisions of a :class:`FaultConfig`.

    Args:
        cfg: the settings.
        t_ready: time (s, monotonic) of the ready line; stall/exit/stuck times count from it.
    """

    def __init__(self, cfg: FaultConfig, t_ready: float) -> None:
        self.cfg = cfg
        self.t_ready = t_ready
        self._rng_drop = random.Random(f"{cfg.seed}/drop-rx")
        self._rng_crx = random.Random(f"{cfg.seed}/corrupt-rx")
        self._rng_ctx = random.Random(f"{cfg.seed}/corrupt-tx")
        self.dropped = 0
        self.corrupted_rx = 0
        self.corrupted_tx = 0

    def drop(self) -> bool:
        """Whether to discard the frame just decoded."""
        if self.cfg.drop_rx <= 0.0:
            return False
        hit = self._rng_drop.random() < self.cfg.drop_rx
        self.dropped += hit
        return hit

    def corrupt_in(self, data: bytes) -> bytes:
        """Bytes as the decoder should see them (bit flips at ``corrupt_rx`` per byte)."""
        if self.cfg.corrupt_rx <= 0.0:
            return data
        out, n = _flip(data, self.cfg.corrupt_rx, self._rng_crx)
        self.corrupted_rx += n
        return out

    def corrupt_out(self, data: bytes) -> bytes:
        """Bytes as they should go on the wire (bit flips at ``corrupt_tx`` per byte)."""
        if self.cfg.corrupt_tx <= 0.0:
            return data
        out, n = _flip(data, self.cfg.corrupt_tx, self._rng_ctx)
        self.corrupted_tx += n
        return out

    def stall_window(self) -> tuple[float, float] | None:
        """(start, end) of the stall in absolute time (s), or None."""
        if self.cfg.stall_at is None:
            return None
        start = self.t_ready + self.cfg.stall_at
        return start, start + self.cfg.stall_for

    def stalled(self, now: float) -> bool:
        """True while the endpoint must neither read nor answer."""
        w = self.stall_window()
        return w is not None and w[0] <= now < w[1]

    def exit_time(self) -> float | None:
        """Absolute time (s) at which the process must exit, or None."""
        return None if self.cfg.exit_after is None else self.t_ready + self.cfg.exit_after

    def stuck_time(self) -> float | None:
        """Absolute time (s) at which the stuck joint freezes, or None."""
        return None if self.cfg.stuck_joint is None else self.t_ready + self.cfg.stuck_at


def _flip(data: bytes, frac: float, rng: random.Random) -> tuple[bytes, int]:
    """Flip one random bit in each byte with probability ``frac``; returns (bytes, flips)."""
    buf = bytearray(data)
    n = 0
    for i in range(len(buf)):
        if rng.random() < frac:
            buf[i] ^= 1 << rng.randrange(8)
            n += 1
    return bytes(buf), n
