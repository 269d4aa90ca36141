"""What the gate process imports, in a fresh interpreter as the service starts it: the standard
library, rtsys and ipc (its typed messages load the standard library only), no numpy."""

from __future__ import annotations

import subprocess
import sys

#: modules the gate must never load (a lean process beside the service)
FORBIDDEN = ("numpy", "serial", "yaml", "pydantic", "scipy")


def test_the_gate_process_imports_no_numpy() -> None:
    code = ("import sys\n"
            "import rakcd.daemon.gate.process\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    assert "rakcd" in out
    assert not [m for m in FORBIDDEN if m in out], [m for m in FORBIDDEN if m in out]
