"""The state directory: uploaded jobs and run records, written atomically, survive restarts.

Layout (docs/SOCKET.md, "Files in the state directory")::

    STATE_DIR/jobs/<job_id>/content.yaml|content.csv   the uploaded text, verbatim
    STATE_DIR/jobs/<job_id>/meta.json                  written last: its presence marks the job
    STATE_DIR/runs/<run_id>/meta.json                  run record, rewritten atomically at the end
    STATE_DIR/runs/<run_id>/telemetry.csv              one row per cycle, appended in chunks

Every file is written to a temporary name in the same directory, fsync'ed, then renamed.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import re
import tempfile
import threading
from pathlib import Path
from typing import Any

log = logging.getLogger("rakcd.store")

_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class StoreError(Exception):
    """The state directory cannot be used (names the path and the reason)."""


def utc_now() -> str:
    """ISO 8601 UTC timestamp, second resolution, e.g. 2026-12-14T18:07:00Z."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename + dir fsync)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def valid_id(s: Any) -> bool:
    return isinstance(s, str) and bool(_ID_RE.match(s)) and s not in (".", "..")


class Store:
    """Jobs and runs in the state directory. Thread-safe (one lock)."""

    def __init__(self, state_dir: str | Path) -> None:
        self.root = Path(state_dir)
        self.jobs_dir = self.root / "jobs"
        self.runs_dir = self.root / "runs"
        self._lock = threading.Lock()
        self._run_counter = 0
        try:
            self.jobs_dir.mkdir(parents=True, exist_ok=True)
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            probe = self.root / ".rakcd-write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise StoreError(f"state directory {self.root} is not usable: {exc.strerror or exc}") \
                from None
        self._mark_interrupted_runs()

    # ------------------------------------------------------------------ jobs

    @staticmethod
    def job_id_for(name: str, fmt: str, content: str) -> str:
        """Content-addressed id: the same upload gives the same id."""
        h = hashlib.sha256(f"{fmt}\0{name}\0{content}".encode()).hexdigest()
        return "j" + h[:11]

    def save_job(self, name: str, fmt: str, content: str, meta: dict[str, Any]) -> dict[str, Any]:
        """Store an accepted job (content first, then meta.json); returns the meta."""
        job_id = self.job_id_for(name, fmt, content)
        d = self.jobs_dir / job_id
        ext = "csv" if fmt == "csv" else "yaml"
        full = {"job_id": job_id, "name": name, "format": fmt, "uploaded": utc_now(),
                "sha256": hashlib.sha256(content.encode()).hexdigest(), **meta}
        with self._lock:
            atomic_write(d / f"content.{ext}", content.encode())
            atomic_write(d / "meta.json", json.dumps(full, indent=1).encode())
        return full

    def list_jobs(self) -> list[dict[str, Any]]:
        out = []
        with self._lock:
            for d in sorted(self.jobs_dir.iterdir()) if self.jobs_dir.exists() else []:
                m = d / "meta.json"
                if d.name.startswith(".") or not m.is_file():
                    continue
                try:
                    out.append(json.loads(m.read_text()))
                except (OSError, ValueError) as exc:
                    log.warning("skipping unreadable job record %s: %s", m, exc)
        out.sort(key=lambda j: (j.get("uploaded", ""), j.get("job_id", "")))
        return out

    def load_job(self, job_id: str) -> tuple[dict[str, Any], str] | None:
        """(meta, content) of a stored job, or None when there is no such job."""
        if not valid_id(job_id):
            return None
        d = self.jobs_dir / job_id
        try:
            meta = json.loads((d / "meta.json").read_text())
            ext = "csv" if meta.get("format") == "csv" else "yaml"
            content = (d / f"content.{ext}").read_text()
        except (OSError, ValueError):
            return None
        return meta, content

    def count_jobs(self) -> int:
        return len(self.list_jobs())

    # ------------------------------------------------------------------ runs

    def new_run_id(self) -> str:
        with self._lock:
            self._run_counter += 1
            stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
            base = f"r{stamp}-{self._run_counter:03d}"
            while (self.runs_dir / base).exists():
                self._run_counter += 1
                base = f"r{stamp}-{self._run_counter:03d}"
            (self.runs_dir / base).mkdir(parents=True)
            return base

    def run_dir(self, run_id: str) -> Path:
        return self.runs_dir / run_id

    def write_run_meta(self, run_id: str, meta: dict[str, Any]) -> None:
        atomic_write(self.runs_dir / run_id / "meta.json", json.dumps(meta, indent=1).encode())

    def read_run_meta(self, run_id: str) -> dict[str, Any] | None:
        if not valid_id(run_id):
            return None
        try:
            return json.loads((self.runs_dir / run_id / "meta.json").read_text())
        except (OSError, ValueError):
            return None

    def list_runs(self) -> list[dict[str, Any]]:
        out = []
        for d in sorted(self.runs_dir.iterdir()) if self.runs_dir.exists() else []:
            m = self.read_run_meta(d.name)
            if m is not None:
                out.append(m)
        return out

    def _mark_interrupted_runs(self) -> None:
        """Runs left 'running' by a killed daemon become 'interrupted' (rows on disk count)."""
        for d in self.runs_dir.iterdir():
            meta = self.read_run_meta(d.name)
            if meta is None or meta.get("outcome") != "running":
                continue
            rows = count_rows(d / "telemetry.csv")
            meta.update(outcome="interrupted", cycles=rows, ended=None)
            try:
                self.write_run_meta(d.name, meta)
                log.warning("run %s was interrupted (daemon killed); %d rows kept", d.name, rows)
            except OSError as exc:
                log.warning("cannot update run record %s: %s", d.name, exc)


def count_rows(path: Path) -> int:
    """Complete data rows of a telemetry CSV (header and a torn last line excluded)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return 0
    if not data:
        return 0
    lines = data.count(b"\n")
    return max(0, lines - 1)
