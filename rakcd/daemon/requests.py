"""The control socket's requests: one JSON object a line, read strictly, and every command
with its typed fields, declared once (:data:`COMMANDS`: the server holds each request to it,
docs/socket.schema.json is generated from it, docs/SOCKET.md describes it).

Shared by the service (which answers every request) and the gate (which serves stop, hold and
estop itself when a line is plainly one of them). Strict means nothing is guessed: an empty
line, a line that is not one JSON object, a key given twice in an object, an id that is not
null, a bool, a finite number or a string of at most :data:`MAX_ID_CHARS` characters (NaN,
Infinity, 1e999: answered with id null), a field the command does not take, a null, a value of
the wrong JSON type, a missing required field, two modes at once: each is refused with
BAD_REQUEST naming it. Ranges and lengths are the handlers' (they depend on the arm and name
the unit): a non-finite number in a field is refused by that field's range check.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from rakcd.ipc.codes import ErrorCode, RequestError

#: longest string id echoed back
MAX_ID_CHARS = 128

#: JSON types a request field may have, as JSON Schema names them
KINDS = ("string", "number", "integer", "boolean", "numbers", "object")


@dataclass(frozen=True)
class Field:
    """One field of a request: its JSON type (``numbers``: an array of numbers; ``object``: of
    strings by string), whether it must be given, its unit and what it is. No field takes null.
    The ranges and lengths are the handler's (they depend on the arm, and name the unit)."""

    name: str
    kind: str
    required: bool = False
    unit: str = ""
    doc: str = ""


@dataclass(frozen=True)
class CommandSpec:
    """A command's fields, and its modes: groups of which at most one may be given."""

    name: str
    doc: str
    fields: tuple[Field, ...] = ()
    exclusive: tuple[tuple[str, ...], ...] = ()

    @property
    def names(self) -> frozenset[str]:
        return frozenset(f.name for f in self.fields)


_JOB_ID = "a stored job's id (see list)"

#: every command of the control socket with its fields (docs/SOCKET.md, docs/socket.schema.json)
COMMANDS: dict[str, CommandSpec] = {c.name: c for c in (
    CommandSpec("status", "the daemon's state, the arm, the run, the loop, storage"),
    CommandSpec("upload", "check a job from the arm's joints and store it", (
        Field("name", "string", True, doc="shown in lists"),
        Field("format", "string", doc="yaml (default) or csv"),
        Field("content", "string", True, doc="the file's text"),
        Field("files", "object", doc="the files the job refers to: {reference: text}"))),
    CommandSpec("list", "the stored jobs"),
    CommandSpec("delete_job", "delete a stored job", (Field("job_id", "string", True, doc=_JOB_ID),)),
    CommandSpec("start", "run a stored job", (
        Field("job_id", "string", True, doc=_JOB_ID),
        Field("approach", "boolean", doc="first move the arm to the job's start (a joint move within "
                                         "half the joints' limits), then run it"))),
    CommandSpec("stop", "ramp the motion to rest and end it"),
    CommandSpec("hold", "ramp the motion to rest and keep it"),
    CommandSpec("resume", "go on with a held motion"),
    CommandSpec("reset", "clear a fault: the servo is reset and enabled again"),
    CommandSpec("estop", "ESTOP to the servo at once, latched"),
    CommandSpec("movej", "a joint move from the measured joints", (
        Field("joints_deg", "numbers", True, "deg", "the target, one per servo joint"),
        Field("duration_s", "number", True, "s", "the move's duration"))),
    CommandSpec("runs", "the run records"),
    CommandSpec("telemetry", "a page of a run's telemetry rows", (
        Field("run_id", "string", True, doc="a run's id (see runs)"),
        Field("offset", "integer", unit="rows", doc="first row (default 0)"),
        Field("limit", "integer", unit="rows", doc="rows at most (default 1000)"))),
    CommandSpec("reset_stats", "start the loop's statistics again"),
    CommandSpec("speed", "the speed override of jobs", (
        Field("percent", "number", True, "%", "1-100: the share of its own speed a job runs at"),)),
    CommandSpec("metrics", "the Prometheus text"),
    CommandSpec("live_start", "start live mode from the arm's joints", (
        Field("job_id", "string", doc="a stored job whose tasks and parameters live mode "
                                      "uses; left out: the default tool posture"),)),
    CommandSpec("live_cmd", "one live command: joint velocities, a twist, a pose target or a "
                            "joint-position target", (
        Field("joints_deg_s", "numbers", unit="deg/s", doc="joint velocities, one per model joint"),
        Field("linear_mm_s", "numbers", unit="mm/s", doc="the tool's linear velocity (base frame)"),
        Field("angular_deg_s", "numbers", unit="deg/s", doc="the tool's angular velocity (base frame)"),
        Field("position_mm", "numbers", unit="mm", doc="a pose target's position"),
        Field("rotvec_deg", "numbers", unit="deg", doc="a pose target's rotation vector"),
        Field("joints_deg", "numbers", unit="deg", doc="a joint-position target, one per model "
                                                       "joint, followed jerk-limited"),
        Field("frame", "string", doc="base (default) or tool: the axes of linear_mm_s and angular_deg_s")),
        exclusive=(("joints_deg_s",), ("linear_mm_s", "angular_deg_s"), ("position_mm", "rotvec_deg"),
                   ("joints_deg",))),
    CommandSpec("subscribe", "status events every so many cycles on this connection", (
        Field("every", "integer", unit="cycles", doc="cycles between events (default 25)"),)),
)}


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise RequestError(ErrorCode.BAD_REQUEST, f"key {key[:40]!r} given twice in one object")
        out[key] = value
    return out


def parse_request(line: bytes) -> dict[str, Any]:
    """The request object of one line; RequestError(BAD_REQUEST) saying what is wrong."""
    if not line.strip():
        raise RequestError(ErrorCode.BAD_REQUEST, "empty request line: send one JSON object a "
                           "line, like {\"id\": 1, \"cmd\": \"status\"}")
    try:
        req = json.loads(line, object_pairs_hook=_no_duplicates)
    except RequestError:
        raise
    except (ValueError, UnicodeDecodeError) as exc:
        raise RequestError(ErrorCode.BAD_REQUEST, f"request is not JSON: {exc}") from None
    except RecursionError:
        raise RequestError(ErrorCode.BAD_REQUEST, "request is nested too deeply") from None
    if not isinstance(req, dict):
        raise RequestError(ErrorCode.BAD_REQUEST, "a request must be a JSON object "
                           "like {\"id\": 1, \"cmd\": \"status\"}")
    return req


def valid_id(rid: Any) -> bool:
    """Whether ``rid`` can be echoed back as the request's id."""
    if rid is None or isinstance(rid, bool):
        return True
    if isinstance(rid, int):
        return abs(rid) < 2 ** 63
    if isinstance(rid, float):
        return math.isfinite(rid)
    return isinstance(rid, str) and len(rid) <= MAX_ID_CHARS


def _kind_ok(kind: str, v: Any) -> bool:
    if kind == "string":
        return isinstance(v, str)
    if kind == "boolean":
        return isinstance(v, bool)
    if kind == "integer":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "number":
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind == "numbers":
        return isinstance(v, list)   # the entries: the handler's check names the bad one
    return isinstance(v, dict)


def _kind_text(kind: str) -> str:
    return {"numbers": "a list of numbers", "object": "an object", "integer": "an integer",
            "string": "a string", "number": "a number", "boolean": "true or false"}[kind]


def check_request(cmd: str, req: dict[str, Any]) -> None:
    """Hold ``req`` to ``cmd``'s declared fields (:data:`COMMANDS`): a field it does not take,
    a null, a value of the wrong JSON type, a required field missing, two modes at once: each
    refused with BAD_REQUEST naming the field. An unknown ``cmd`` is left to the caller."""
    spec = COMMANDS.get(cmd)
    if spec is None:
        return
    byname = {f.name: f for f in spec.fields}
    given = [k for k in req if k not in ("id", "cmd")]
    for k in given:
        f = byname.get(k)
        if f is None:
            takes = ", ".join(sorted(byname)) if byname else "none besides id and cmd"
            raise RequestError(ErrorCode.BAD_REQUEST, f"{cmd} does not take {k[:40]!r} "
                               f"(its fields: {takes})")
        v = req[k]
        if v is None:
            need = _kind_text(f.kind) + (f" ({f.unit})" if f.unit else "")
            tail = "" if f.required else " or leave the field out"
            raise RequestError(ErrorCode.BAD_REQUEST, f"{cmd} '{k}' is null: give {need}{tail}")
        if not _kind_ok(f.kind, v):
            got = type(v).__name__ if not isinstance(v, str) else "a string"
            raise RequestError(ErrorCode.BAD_REQUEST, f"{cmd} '{k}' must be "
                               f"{_kind_text(f.kind)}, got {got}")
    modes = [g for g in spec.exclusive if any(k in req for k in g)]
    if len(modes) > 1:
        names = " and ".join(" / ".join(g) for g in modes)
        raise RequestError(ErrorCode.BAD_REQUEST, f"{cmd} takes exactly one of "
                           f"{', '.join(' / '.join(g) for g in spec.exclusive)}; got {names}")
    for f in spec.fields:
        if f.required and f.name not in req:
            raise RequestError(ErrorCode.BAD_REQUEST, f"{cmd} needs '{f.name}': "
                               f"{_kind_text(f.kind)}{' (' + f.unit + ')' if f.unit else ''}, "
                               f"{f.doc}")


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one request line, from :data:`COMMANDS`."""
    def prop(f: Field) -> dict[str, Any]:
        out: dict[str, Any] = ({"type": "array", "items": {"type": "number"}} if f.kind == "numbers"
                               else {"type": "object", "additionalProperties": {"type": "string"}}
                               if f.kind == "object" else {"type": f.kind})
        out["description"] = f.doc + (f" ({f.unit})" if f.unit else "")
        return out
    idtype = {"description": f"echoed in the answer: null, a bool, a finite number or a string "
                             f"of at most {MAX_ID_CHARS} characters",
              "anyOf": [{"type": "null"}, {"type": "boolean"}, {"type": "number"},
                        {"type": "string", "maxLength": MAX_ID_CHARS}]}
    variants = []
    for c in COMMANDS.values():
        props: dict[str, Any] = {"cmd": {"const": c.name}, "id": idtype}
        props.update({f.name: prop(f) for f in c.fields})
        v: dict[str, Any] = {"title": c.name, "description": c.doc, "type": "object",
                             "properties": props, "additionalProperties": False,
                             "required": ["cmd", *[f.name for f in c.fields if f.required]]}
        if c.exclusive:
            v["not"] = {"anyOf": [{"required": [a, b]} for i, ga in enumerate(c.exclusive)
                                  for gb in c.exclusive[i + 1:] for a in ga for b in gb]}
        variants.append(v)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": "https://rakcd.invalid/socket.schema.json",
            "title": "rakcd control socket request (one JSON object a line; docs/SOCKET.md)",
            "oneOf": variants}


def schema_text() -> str:
    """docs/socket.schema.json as it should read."""
    return json.dumps(json_schema(), indent=1) + "\n"
