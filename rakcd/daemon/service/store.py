"""The state directory: uploaded jobs and run records, written atomically, survive restarts.

Layout (docs/SOCKET.md, "Files in the state directory")::

    STATE_DIR/.lock                                    held (lockf) by the daemon using the dir
    STATE_DIR/jobs/<job_id>/content.yaml|content.csv   the uploaded text, verbatim
    STATE_DIR/jobs/<job_id>/files.json                 the files it refers to, as checked
    STATE_DIR/jobs/<job_id>/meta.json                  written last: its presence marks the job
    STATE_DIR/runs/<run_id>/meta.json                  run record, rewritten atomically at the end
    STATE_DIR/runs/<run_id>/telemetry.csv              one row per cycle, appended in chunks

Every file is written to a temporary name in the same directory (``mkstemp``: O_EXCL, never
through a symlink), fsync'ed, made 0640, then renamed over the target (a symlink there is
replaced, not followed); directories are made 0750 by ``mkdir`` and must be real directories.
One daemon per state directory: :class:`Store` takes an exclusive POSIX lock on ``.lock`` and
refuses (``StoreError`` naming the holder's pid) when another process holds it.

A job is deleted (:meth:`Store.delete_job`) by renaming its directory to a hidden name in one
``rename(2)`` (listing, loading and a restarted daemon skip names starting with a dot, so the
job is gone at once and whole), then removing it; a removal interrupted by a crash leaves only
a hidden directory, which the next delete or a person may remove. The runs of the job keep
their records and telemetry (a run record names its job id).

Disk full: a run record is written padded to :data:`RECORD_BYTES` when the run starts; when the
atomic rewrite at the end fails (ENOSPC), the record is overwritten in place within the blocks
it already has, so the record stays true (outcome, cycles, rows lost) on a full disk.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import json
import logging
import os
import re
import shutil
import stat
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable

from rakcd.errors import RakcdError
from rakcd.daemon.service.jobfiles import bundle_digest

log = logging.getLogger("rakcd.store")

_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

#: bytes reserved for a run record (written padded with spaces; JSON ignores them)
RECORD_BYTES = 8192
FILE_MODE = 0o640
DIR_MODE = 0o750
_NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC


class StoreError(RakcdError):
    """The state directory cannot be used (names the path and the reason)."""


class NoSuchJob(RakcdError, LookupError):
    """No stored job has this id."""


class JobRunning(RakcdError):
    """The job cannot be deleted: a run of it streams (``run_id``)."""

    def __init__(self, job_id: str, run_id: str) -> None:
        super().__init__(f"job {job_id} is running (run {run_id})")
        self.run_id = run_id


def real_dir(path: Path, heal: bool = True) -> None:
    """Make sure ``path`` is a directory and not a symlink (create it 0750 if missing). Another
    thing there is replaced (``heal``) or refused with OSError."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        os.mkdir(path, DIR_MODE)
        return
    if not stat.S_ISDIR(st.st_mode) and not heal:
        raise OSError(errno.ENOTDIR, f"{path} is not a directory (a symlink or a file)")
    if not stat.S_ISDIR(st.st_mode):      # a planted symlink or file: replaced, not followed
        log.warning("%s is not a directory (a symlink or a file): replaced by one", path)
        os.unlink(path)
        os.mkdir(path, DIR_MODE)


def utc_now() -> str:
    """ISO 8601 UTC timestamp, second resolution, e.g. 2026-12-14T18:07:00Z."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename + dir fsync), 0640."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)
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

    def __init__(self, state_dir: str | Path, writer: bool = True) -> None:
        """``writer``: take the directory's lock, create what is missing and mark the runs an
        earlier daemon left running as interrupted (the daemon); False only reads (``rakc replay``
        beside a running daemon, which holds the lock)."""
        self.root = Path(state_dir)
        self.jobs_dir = self.root / "jobs"
        self.runs_dir = self.root / "runs"
        self._lock = threading.Lock()
        self._run_counter = 0
        self._lock_fd: int | None = None
        if not writer:
            return
        try:
            self.root.mkdir(parents=True, exist_ok=True, mode=DIR_MODE)
            self._take_lock()
            real_dir(self.jobs_dir, heal=False)
            real_dir(self.runs_dir, heal=False)
            probe = self.root / ".rakcd-write-test"
            try:
                os.unlink(probe)
            except FileNotFoundError:
                pass
            os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, FILE_MODE))
            os.unlink(probe)
        except OSError as exc:
            self.close()
            raise StoreError(f"state directory {self.root} is not usable: {exc.strerror or exc}") \
                from None
        self._mark_interrupted_runs()

    def _take_lock(self) -> None:
        """Exclusive lock on STATE_DIR/.lock, or StoreError naming the process that holds it."""
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT | _NOFOLLOW, FILE_MODE)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EACCES, errno.EAGAIN):
                os.close(fd)
                raise
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            except OSError:
                holder = "unknown"
            os.close(fd)
            raise StoreError(f"state directory {self.root} is in use by another rakcd "
                             f"(pid {holder}); one daemon per state directory") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def close(self) -> None:
        """Release the state directory's lock."""
        if self._lock_fd is not None:
            try:
                os.close(self._lock_fd)
            except OSError:
                pass
            self._lock_fd = None

    # ------------------------------------------------------------------ jobs

    @staticmethod
    def job_id_for(name: str, fmt: str, content: str, files: dict[str, str] | None = None) -> str:
        """Content-addressed id: the same upload (text and referenced files) gives the same id."""
        if files:
            return "j" + bundle_digest(fmt, name, content, files)[:11]
        h = hashlib.sha256(f"{fmt}\0{name}\0{content}".encode()).hexdigest()
        return "j" + h[:11]

    def save_job(self, name: str, fmt: str, content: str, meta: dict[str, Any],
                 files: dict[str, str] | None = None) -> dict[str, Any]:
        """Store an accepted job self-contained: its text, the files it refers to (as checked),
        then meta.json with the bundle's SHA-256; returns the meta."""
        files = dict(files or {})
        job_id = self.job_id_for(name, fmt, content, files)
        d = self.jobs_dir / job_id
        ext = "csv" if fmt == "csv" else "yaml"
        full = {"job_id": job_id, "name": name, "format": fmt, "uploaded": utc_now(),
                "sha256": hashlib.sha256(content.encode()).hexdigest(),
                "bundle_sha256": bundle_digest(fmt, name, content, files),
                "files": sorted(files), **meta}
        with self._lock:
            new = not os.path.lexists(d)
            try:
                real_dir(d)
                atomic_write(d / f"content.{ext}", content.encode())
                if files:
                    atomic_write(d / "files.json", json.dumps(files, ensure_ascii=False).encode())
                atomic_write(d / "meta.json", json.dumps(full, indent=1).encode())
            except OSError:
                if new:  # a failed upload leaves nothing behind (a full disk, say)
                    shutil.rmtree(d, ignore_errors=True)
                raise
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

    def load_job(self, job_id: str) -> tuple[dict[str, Any], str, dict[str, str]] | None:
        """(meta, content, files) of a stored job, or None when there is no such job.

        Raises StoreError when the stored bytes no longer match the digest taken at upload.
        """
        if not valid_id(job_id):
            return None
        d = self.jobs_dir / job_id
        try:
            meta = json.loads(_read_nofollow(d / "meta.json"))
            ext = "csv" if meta.get("format") == "csv" else "yaml"
            content = _read_nofollow(d / f"content.{ext}")
            files = json.loads(_read_nofollow(d / "files.json")) if meta.get("files") else {}
        except (OSError, ValueError):
            return None
        want = meta.get("bundle_sha256")
        if want is not None and bundle_digest(meta.get("format", "yaml"), meta.get("name", ""),
                                              content, files) != want:
            raise StoreError(f"job {job_id} changed on disk since it was checked; upload it again")
        return meta, content, files

    def count_jobs(self) -> int:
        return len(self.list_jobs())

    def delete_job(self, job_id: str, running: Callable[[str], list[str]]) -> str | None:
        """Remove a stored job (see the module docstring); returns its name (None when its
        record cannot be read: a job whose bytes changed is deleted too).

        ``running(job_id)`` names the runs of the job streaming now, asked under the store's
        lock. Raises NoSuchJob, JobRunning, or OSError when the directory cannot be renamed.
        """
        d = self.jobs_dir / job_id
        with self._lock:
            try:
                st = os.lstat(d / "meta.json") if valid_id(job_id) else None
                is_dir = valid_id(job_id) and stat.S_ISDIR(os.lstat(d).st_mode)
            except OSError:
                st, is_dir = None, False
            if st is None or not is_dir or not stat.S_ISREG(st.st_mode):
                raise NoSuchJob(job_id)
            runs = running(job_id)
            if runs:
                raise JobRunning(job_id, runs[0])
            try:
                name = json.loads((d / "meta.json").read_text()).get("name")
            except (OSError, ValueError, AttributeError):
                name = None
            hidden = self.jobs_dir / f".deleted-{job_id}-{os.getpid()}"
            if hidden.exists():
                shutil.rmtree(hidden)
            os.rename(d, hidden)
        shutil.rmtree(hidden, ignore_errors=True)
        return name

    # ------------------------------------------------------------------ runs

    def new_run_id(self) -> str:
        """A fresh run directory (0750; a name taken by anything, a dangling symlink too, is
        skipped)."""
        with self._lock:
            stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
            for _ in range(10000):
                self._run_counter += 1
                base = f"r{stamp}-{self._run_counter:03d}"
                try:
                    os.mkdir(self.runs_dir / base, DIR_MODE)
                    return base
                except FileExistsError:
                    continue
            raise OSError(errno.EEXIST, "no free run id")

    def run_dir(self, run_id: str) -> Path:
        return self.runs_dir / run_id

    def write_run_meta(self, run_id: str, meta: dict[str, Any]) -> None:
        """Write a run record (padded to RECORD_BYTES); on a full disk overwrite it in place."""
        path = self.runs_dir / run_id / "meta.json"
        data = json.dumps(meta, indent=1).encode()
        if len(data) < RECORD_BYTES:
            data += b" " * (RECORD_BYTES - 1 - len(data)) + b"\n"
        try:
            atomic_write(path, data)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT) or not _overwrite(path, data):
                raise
            log.warning("state directory full: run record %s rewritten in place", run_id)

    def read_run_meta(self, run_id: str) -> dict[str, Any] | None:
        if not valid_id(run_id):
            return None
        try:
            return json.loads(_read_nofollow(self.runs_dir / run_id / "meta.json"))
        except (OSError, ValueError):
            return None

    def telemetry_missing(self, run_id: str) -> bool:
        """True when a run's telemetry file is gone (deleted while or after it was written)."""
        return valid_id(run_id) and not os.path.lexists(self.runs_dir / run_id / "telemetry.csv")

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


def _read_nofollow(path: Path, limit: int = 64 << 20) -> str:
    """A file's text, refusing a symlink and anything but a regular file."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | _NOFOLLOW)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, f"{path} is not a regular file")
        with os.fdopen(os.dup(fd), "rb") as f:
            return f.read(limit).decode("utf-8")
    finally:
        os.close(fd)


def _overwrite(path: Path, data: bytes) -> bool:
    """Overwrite an existing regular file in place with ``data`` (no larger than it), fsync'ed.
    Uses the blocks the file already has, so it works on a full disk. False if it cannot."""
    try:
        fd = os.open(path, os.O_WRONLY | _NOFOLLOW)
    except OSError:
        return False
    try:
        size = os.fstat(fd).st_size
        if size < len(data):
            return False
        os.pwrite(fd, data + b" " * (size - len(data)), 0)
        os.fsync(fd)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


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
