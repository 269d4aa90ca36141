"""The root of the protocol package's exceptions.

Every error this package raises on purpose is a :class:`ProtocolError`; the specific ones keep
their older bases too (``ValueError`` for a bad argument or bad bytes), so a caller that catches
``ValueError`` still catches them:

- ``EncodeError`` (messages): a message cannot be encoded;
- ``CobsError``, ``FrameError`` (framing): bytes that are no valid frame; ``FrameError.kind`` is
  the Decoder's stats key;
- ``PayloadError`` (decoding): a payload that does not match its type's layout;
- ``BudgetError`` (budget): bad arguments to a link-budget function.
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Base of every exception the protocol package raises on purpose."""
