"""`rakc schema`: print (or write) the JSON Schema of job files, for editors and other tools;
with ``--requests``, that of the control socket's request lines.

The schemas are generated from their declarations (:mod:`rakcd.core.job.schema`,
:data:`rakcd.daemon.requests.COMMANDS`); the repository ships them as docs/job.schema.json and
docs/socket.schema.json (tests/unit/test_job_schema.py, tests/unit/test_requests.py keep them equal).
An editor with the YAML language server completes and checks a job file that starts with
``# yaml-language-server: $schema=PATH/job.schema.json`` (docs/JOBS.md).
"""
from __future__ import annotations

import argparse
import json
import sys

from rakcd.cli.common import ExitCode, LocalError
from rakcd.core.job.schema import json_schema
from rakcd.daemon.requests import schema_text as requests_schema_text


def schema_text() -> str:
    """The JSON Schema of a job file, as docs/job.schema.json holds it (2-space indent, newline)."""
    return json.dumps(json_schema(), indent=2) + "\n"


def cmd_schema(args: argparse.Namespace) -> int:
    text = requests_schema_text() if args.requests else schema_text()
    if args.out:
        try:
            with open(args.out, "w", encoding="utf-8") as f:
                f.write(text)
        except OSError as exc:
            raise LocalError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    else:
        sys.stdout.write(text)
        sys.stdout.flush()
    return ExitCode.OK


