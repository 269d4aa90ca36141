"""Moved to :mod:`rakcd.testing.testbed` (issue 17: a bench that spawns processes is kept out of
the daemon's import set); nothing of this tree imports this name any more. The alias goes once
the layers' lists stop naming it (pyproject.toml's import-linter contract, tests/test_layers.py,
tests/test_errors.py). It is the very same module object, so its fault records
(WATCHDOG_FAULT_LINES, LIVE) are shared.
"""

import sys

from rakcd.testing import testbed as _testbed

sys.modules[__name__] = _testbed
