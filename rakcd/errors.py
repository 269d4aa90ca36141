"""The root of rakcd's exceptions: every error rakcd raises on purpose is a :class:`RakcdError`."""

from __future__ import annotations


class RakcdError(Exception):
    """Base of every exception rakcd raises on purpose (catch this to catch them all)."""
