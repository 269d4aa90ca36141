"""The loop's deadline arithmetic (PROTOCOL.md R13): no burst after an overrun, and two frames
never less than half a period apart."""

from __future__ import annotations

import pytest

from rakcd.daemon.loop.loop import next_deadline

P = 2_000_000  # ns


@pytest.mark.parametrize("t_end, want, skipped", [
    (100_000, 2 * P, 0),                 # on time
    (P + P // 2, 2 * P, 0),              # ended exactly half a period before the next deadline
    (P + P // 2 + 1, 3 * P, 1),          # later: the next deadline is skipped
    (2 * P, 3 * P, 1),                   # ended at the next deadline
    (5 * P + 10, 6 * P, 4),              # a stall: skip to the first deadline half a period on
])
def test_next_deadline_keeps_frames_half_a_period_apart(t_end: int, want: int, skipped: int) -> None:
    got, missed = next_deadline(P, t_end, P)
    assert (got, missed) == (want, skipped)
    assert got - t_end >= P // 2


def test_every_cycle_end_gives_a_deadline_half_a_period_on_and_no_more_than_needed() -> None:
    for t_end in range(P, 12 * P, 37_001):
        got, missed = next_deadline(P, t_end, P)
        assert got - t_end >= P // 2                       # the next frame half a period on
        assert got - P - t_end < P // 2 or missed == 0     # one period earlier would be too close
        assert got == 2 * P + missed * P
