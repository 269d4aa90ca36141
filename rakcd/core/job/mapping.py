"""The mappings of a job file: unknown keys refused in our words, and the unions of mappings
told apart by their ``type`` key (tasks, trajectory segments), for :mod:`rakcd.core.job.schema`."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Tag, model_validator

from rakcd.core.job.fields import fail

#: tags of the tagged unions: a location element starting with this is not a field (errors drop it)
TAG = "@"


class JobMapping(BaseModel):
    """A mapping of the job file: unknown keys refused naming the first (sorted) and the allowed."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            raise fail(f"must be a mapping, got {type(data).__name__}")
        allowed = set(cls.model_fields)
        unknown = sorted(str(k) for k in data if k not in allowed)
        if unknown:
            raise fail(f"unknown key (allowed: {', '.join(sorted(allowed))})", f".{unknown[0]}")
        return data


def tagged(*members: type[JobMapping]) -> Any:
    """A union of mappings told apart by their ``type`` key (checked before: see typed)."""
    def tag(v: Any) -> str:
        return TAG + str(v.get("type") if isinstance(v, dict) else getattr(v, "type", ""))
    union: Any = None
    for m in members:
        member = Annotated[m, Tag(TAG + m.model_fields["type"].annotation.__args__[0])]
        union = member if union is None else union | member
    return Annotated[union, Discriminator(tag)]


def typed(kinds: tuple[str, ...], missing: str, at_type: bool, unknown: str) -> BeforeValidator:
    """Each entry a mapping with a known ``type`` (refused in our words before the union)."""
    def check(v: Any) -> Any:
        if not isinstance(v, dict) or "type" not in v:
            raise fail(missing, ".type" if at_type else "")
        if not isinstance(v["type"], str) or v["type"] not in kinds:
            raise fail(unknown.format(got=repr(v["type"])), ".type")
        return v
    return BeforeValidator(check)
