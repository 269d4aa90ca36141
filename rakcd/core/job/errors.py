"""A pydantic ValidationError of a job document -> our refusals: ``(path, message)``.

The path is the field as the job file spells it (``tasks[0].type``, ``controller.kp[2]``): a
location's names joined by dots, its indices in brackets, the tags of tagged unions dropped,
and the ``at`` of our own refusals (:func:`rakcd.core.job.fields.fail`) appended. Messages are
ours; the few pydantic error types a document can still meet are translated here.
"""

from __future__ import annotations

from typing import Any, Callable

from pydantic import ValidationError

from rakcd.errors import RakcdError
from rakcd.core.job.mapping import TAG


class JobError(RakcdError, ValueError):
    """A job file is invalid. ``str()`` gives ``source:line: path: message``."""

    def __init__(self, path: str, message: str, source: str = "<job>", line: int | None = None) -> None:
        self.path, self.message, self.source, self.line = path, message, source, line
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {path + ': ' if path else ''}{message}")


class Refusal(RakcdError):
    """A check after the schema's (one that needs the robot) refused ``path``: the parser adds
    the file and the line (JobError)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path, self.message = path, message


def path_of(loc: tuple, at: str = "") -> str:
    """``('tasks', 0, '@position', 'point')`` -> ``tasks[0].point``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not str(part).startswith(TAG):
            out += f".{part}" if out else str(part)
    if at:
        out = out + at if out or not at.startswith(".") else at[1:]
    return out


#: pydantic's type errors (our validators refuse first; kept for a field typed without one)
_WORDS = {"string_type": "a text", "bool_type": "true or false", "int_type": "a whole number",
          "float_type": "a number", "list_type": "a list"}


def _message(err: dict[str, Any]) -> tuple[str, str]:
    """(message, at) of one error."""
    kind, ctx, got = err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "rakcd":
        return str(ctx["msg"]), str(ctx.get("at", ""))
    if kind == "missing":
        return f"missing {err['loc'][-1]}", ""
    if kind == "extra_forbidden":
        return "unknown key", ""
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"must be a mapping, got {type(got).__name__}", ""
    if kind in _WORDS:
        return f"must be {_WORDS[kind]}, got {got!r}", ""
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}, got {got!r}", ""
    if kind == "string_too_long":
        return f"must be at most {ctx.get('max_length')} characters, got {len(got)}", ""
    return f"{err.get('msg', 'invalid')} (got {got!r})", ""


def refusals(exc: ValidationError, line_of: Callable[[str], int | None]) -> list[tuple[int | None, str, str]]:
    """Every error of ``exc`` as (line, path, message), the first in document order first."""
    out = []
    for i, err in enumerate(exc.errors(include_url=False)):
        msg, at = _message(err)
        loc = err["loc"]
        if err["type"] == "missing":
            loc = loc[:-1]           # "trajectory[0]: missing duration_s", as the mapping's own refusal
        path = path_of(loc, at)
        out.append((line_of(path), i, path, msg))
    out.sort(key=lambda r: (r[0] is None, r[0] or 0, r[1]))
    return [(line, path, msg) for line, _, path, msg in out]
