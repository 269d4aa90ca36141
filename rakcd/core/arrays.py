"""Arrays the core hands out as values: float copies that cannot be written through."""

from __future__ import annotations

import numpy as np


def read_only(values: object) -> np.ndarray:
    """A float64 copy of ``values`` with its write flag cleared (a frozen dataclass's field, a
    path's knots): whoever holds it cannot change what its owner computed from."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a
