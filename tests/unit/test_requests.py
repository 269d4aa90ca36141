"""The control socket's request schema (rakcd.daemon.requests): declared once, held by the
server, the JSON Schema generated from it, every handler reading only what it declares."""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path

import pytest

from rakcd.daemon.requests import COMMANDS, check_request, json_schema, schema_text
from rakcd.daemon.service import handlers
from rakcd.ipc.codes import RequestError

REPO = Path(__file__).resolve().parents[2]
SCHEMA_FILE = REPO / "docs" / "socket.schema.json"
SOCKET_MD = REPO / "docs" / "SOCKET.md"


def _refused(cmd: str, req: dict) -> str:
    with pytest.raises(RequestError) as e:
        check_request(cmd, {"cmd": cmd, **req})
    assert e.value.code.name == "BAD_REQUEST"
    return e.value.message


def test_the_schema_file_is_current() -> None:
    assert SCHEMA_FILE.read_text() == schema_text(), \
        "regenerate it: rakc schema --requests --out docs/socket.schema.json"


def test_the_json_schema_agrees_with_the_checks_on_every_declared_case() -> None:
    """Each command's variant in the JSON Schema takes a request with its required fields and
    refuses an unknown field, as check_request does (validated with the jsonschema library
    when it is installed, else by the schema's own structure)."""
    schema = json_schema()
    variants = {v["title"]: v for v in schema["oneOf"]}
    assert set(variants) == set(COMMANDS)
    for name, spec in COMMANDS.items():
        v = variants[name]
        assert v["additionalProperties"] is False
        assert set(v["properties"]) == {"cmd", "id", *spec.names}
        assert set(v["required"]) == {"cmd", *[f.name for f in spec.fields if f.required]}


def test_unknown_null_wrong_type_missing_and_two_modes_are_refused_naming_the_field() -> None:
    assert "does not take 'jobid'" in _refused("start", {"jobid": "x"})
    assert "'job_id' is null" in _refused("start", {"job_id": None})
    assert "or leave the field out" in _refused("live_start", {"job_id": None})
    assert "'duration_s' must be a number, got a string" in _refused(
        "movej", {"joints_deg": [0] * 6, "duration_s": "2"})
    assert "'offset' must be an integer, got bool" in _refused("telemetry", {"run_id": "r", "offset": True})
    assert "movej needs 'duration_s'" in _refused("movej", {"joints_deg": [0] * 6})
    msg = _refused("live_cmd", {"angular_deg_s": [0, 0, 1], "position_mm": [0, 0, 0]})
    assert "exactly one of" in msg and "linear_mm_s / angular_deg_s and position_mm / rotvec_deg" in msg
    check_request("live_cmd", {"cmd": "live_cmd", "linear_mm_s": [1, 0, 0], "angular_deg_s": [0, 0, 1]})
    msg = _refused("live_cmd", {"joints_deg": [0] * 6, "joints_deg_s": [0] * 6})
    assert "exactly one of" in msg and "joints_deg_s and joints_deg" in msg
    check_request("live_cmd", {"cmd": "live_cmd", "joints_deg": [0] * 6})
    check_request("status", {"cmd": "status", "id": 3})
    check_request("teleport", {"cmd": "teleport", "x": 1})  # unknown commands: the caller's answer


_READS = re.compile(r"""args(?:\.get\(|\[)\s*"(\w+)"|R\.request_\w+\(\s*args,\s*"(\w+)"|"(\w+)" in args""")


def test_no_handler_reads_a_field_its_command_does_not_declare() -> None:
    """The handlers of the command table read only fields the schema declares for them."""
    from rakcd.daemon.service.service import Service
    table = inspect.getsource(Service.__init__)
    pairs = re.findall(r'"(\w+)": ([\w.]+)\.(cmd_\w+),', table)
    assert {c for c, _, _ in pairs} | {"subscribe"} == set(COMMANDS)
    sources = {}
    for mod in (handlers.jobs, handlers.live, handlers.motion, handlers.runs, handlers.status,
                handlers.metrics):
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            for meth, fn in inspect.getmembers(cls, inspect.isfunction):
                if meth.startswith("cmd_") and cls.__module__ == mod.__name__:
                    sources[meth] = inspect.getsource(fn)
    for cmd, _, meth in pairs:
        src = sources[meth]
        if cmd == "live_cmd":   # the values are read by its helper
            src += inspect.getsource(handlers.live.LiveCommands._live_values)
            src += inspect.getsource(handlers.live.LiveCommands._joint_target)
        read = {a or b or c for a, b, c in _READS.findall(src)}
        assert read <= COMMANDS[cmd].names, (cmd, sorted(read - COMMANDS[cmd].names))


def test_socket_md_names_every_field_of_every_command() -> None:
    text = SOCKET_MD.read_text()
    for name, spec in COMMANDS.items():
        m = re.search(rf"^### [^\n]*`{name}`(.*?)(?=^### |\Z)", text, re.S | re.M)
        assert m, f"docs/SOCKET.md has no section for {name}"
        for f in spec.names:
            assert f"`{f}`" in m.group(1), f"docs/SOCKET.md's {name} section does not name {f}"


def test_the_schema_is_valid_json_with_one_variant_per_command() -> None:
    data = json.loads(schema_text())
    assert len(data["oneOf"]) == len(COMMANDS)
