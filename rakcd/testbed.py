"""Moved to :mod:`rakcd.testing.testbed` (issue 17: a bench that spawns processes is kept out of
the daemon's import set). This alias stays only until ``rakc demo`` imports the new name; it is
the very same module object, so its fault records (WATCHDOG_FAULT_LINES, LIVE) are shared.
"""

import sys

from rakcd.testing import testbed as _testbed

sys.modules[__name__] = _testbed
