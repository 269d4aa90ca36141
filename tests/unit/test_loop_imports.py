"""What the daemon's real-time process imports, in a fresh interpreter as the service starts it
(the default compiled backend: the C kernels): the loop's modules, numpy, pyserial and the
protocol, and none of the service's (nor a JIT compiler). The process itself through a daemon:
tests/e2e/test_two_process.py."""

from __future__ import annotations

import subprocess
import sys

#: modules the real-time process must never load (a lean loop)
FORBIDDEN = ("yaml", "scipy", "numba", "llvmlite", "matplotlib", "json", "multiprocessing",
             "concurrent", "subprocess", "yourdfpy", "pinocchio", "http", "email")


def test_the_real_time_process_imports_only_what_the_loop_needs() -> None:
    code = ("import sys\n"
            "import rakcd.daemon.loop.process as L\n"
            "L.preload('compiled')\n"
            "import rakcd.daemon.loop.runners.plan, rakcd.core.motion.runs\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert "numpy" in out and "serial" in out and "protocol" in out
    assert not [m for m in FORBIDDEN if m in out], [m for m in FORBIDDEN if m in out]
