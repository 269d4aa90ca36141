"""What one cycle of the real-time loop costs in memory and imports: 5,000 cycles of the loop
(rakcd.testing.looprig: the loop as its process builds it, a scripted servo on a real pty, a fake
clock), idle, then the paper's Case A streamed to the end, then idle again.

Asserted: no module is imported by any cycle (the job's plan included: the channel's unpickler
never imports), and every streaming cycle's peak of traced allocations stays under 16 KiB: the
channel and the serial port are read into buffers allocated once. The cycle that takes the
start command builds the run's state (its controller, arrays) once; its peak is printed, not
bounded here. ``bench/bench_loop_syscalls.py`` counts the system calls of a cycle.
"""

from __future__ import annotations

import sys
import tracemalloc
from pathlib import Path

from rakcd.ipc.codes import State
from rakcd.testing.looprig import LoopRig

REPO = Path(__file__).resolve().parents[2]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
CASE_A_START = (-0.7853981633974483, -0.3490658503988659, -0.08726646259971647, 0.0,
                0.8726646259971648, 0.0)
CYCLES = 5000
BUDGET = 16 * 1024  # bytes per cycle


def test_5000_cycles_import_nothing_and_each_streaming_cycle_allocates_under_16_kib() -> None:
    with LoopRig(q0=CASE_A_START) as rig:
        rig.until(lambda loop: loop.sup.state == State.IDLE)
        msg, fd = rig.prepare_job(CASE_A)          # the service's part, before the count
        for _ in range(50):
            rig.cycle()                            # idle streaming, warmed
        modules = set(sys.modules)
        start_at = 100
        peaks: list[tuple[int, int, str]] = []
        tracemalloc.start()
        try:
            for i in range(CYCLES):
                if i == start_at:
                    rig.send(msg, fd)
                tracemalloc.reset_peak()
                base = tracemalloc.get_traced_memory()[0]
                rig.loop_cycle()
                peaks.append((tracemalloc.get_traced_memory()[1] - base, i,
                              rig.loop.sup.state.name))
                rig.servo.serve()
        finally:
            tracemalloc.stop()
        states = [s for _, _, s in peaks]
        assert "MOVING" in states and states[-1] == "IDLE", sorted(set(states))
        assert sorted(set(sys.modules) - modules) == []
        start_peak = peaks[start_at][0]
        streaming = [p for p in peaks if p[1] != start_at]
        worst = max(streaming)
        assert worst[0] < BUDGET, worst
        moving = sum(s == "MOVING" for s in states)
        print(f"[loop footprint] {CYCLES} cycles ({moving} moving): peak per cycle "
              f"{sorted(p for p, _, _ in streaming)[len(streaming) // 2]} B median, "
              f"{worst[0]} B max (cycle {worst[1]}, {worst[2]}); the start cycle {start_peak} B; "
              f"no module imported")
