"""The files an uploaded job refers to (``samples: file:``, ``robot: <path>``), read once.

A client cannot make the daemon read an arbitrary file of its host:

- a referenced file is taken from the upload itself (``files: {ref: text}`` in the request);
- otherwise, only when the daemon is configured with a ``jobs_dir``, from that directory:
  the reference is resolved under it (symlinks included, ``..`` and absolute paths outside it
  refused), opened ``O_NOFOLLOW | O_NONBLOCK`` (a FIFO or device never blocks), must be a
  regular file no larger than :data:`MAX_FILE_BYTES` (checked with ``fstat`` before reading);
- every refusal gives the same sentence (:data:`REFUSED`): missing, unreadable, not a regular
  file and outside the directory cannot be told apart, and no byte of the file is quoted.

:class:`UploadFiles` is the reader the job parser calls (``parse_job(files=...)``); it records
what it served, and that record is stored with the job, so ``start`` runs the bytes that were
checked (:class:`StoredFiles` serves them back and nothing else).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
from typing import Any

from rakcd.errors import RakcdError

#: largest referenced file (bytes), as the job file itself (rakcd.core.job.parse.MAX_JOB_BYTES)
MAX_FILE_BYTES = 4 * 1024 * 1024
#: most referenced files per upload
MAX_FILES = 16
#: the one answer for a file that cannot be used
REFUSED = ("not available to the daemon: send it with the upload ('files'), or place it "
           "under the daemon's jobs_dir as a regular file")


class FileRefused(RakcdError, OSError):
    """A referenced file cannot be used (``strerror`` is the sentence for the client)."""

    def __init__(self, message: str = REFUSED) -> None:
        super().__init__(errno.EACCES, message)


def _under(root: str, path: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def jobs_dir_path(jobs_dir: str, ref: str) -> str:
    """The file ``ref`` names under ``jobs_dir``: the real path (symlinks and ``..`` resolved),
    relative references relative to ``jobs_dir``; raises FileRefused outside it."""
    root = os.path.realpath(jobs_dir)
    if "\0" in ref or not ref:
        raise FileRefused()
    full = os.path.realpath(os.path.join(root, ref))     # absolute refs must lie under root
    if not _under(root, full) or full == root:
        raise FileRefused()
    return full


def read_jobs_dir_file(jobs_dir: str, ref: str, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The text of ``ref`` under ``jobs_dir`` (see the module docstring); raises FileRefused."""
    full = jobs_dir_path(jobs_dir, ref)
    try:
        fd = os.open(full, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
                     | getattr(os, "O_NOCTTY", 0))
    except OSError:
        raise FileRefused() from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused()
        if st.st_size > max_bytes:
            raise FileRefused(f"larger than {max_bytes} bytes ({st.st_size} bytes)")
        chunks, got = [], 0
        while True:
            b = os.read(fd, 1 << 20)
            if not b:
                break
            got += len(b)
            if got > max_bytes:          # grew while being read
                raise FileRefused(f"larger than {max_bytes} bytes")
            chunks.append(b)
    except FileRefused:
        raise
    except OSError:
        raise FileRefused() from None
    finally:
        os.close(fd)
    try:
        return b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError:
        raise FileRefused("not UTF-8 text") from None


def check_files_arg(files: Any) -> dict[str, str]:
    """The upload's ``files`` argument, checked: a mapping of reference -> text."""
    if files is None:
        return {}
    if not isinstance(files, dict) or len(files) > MAX_FILES:
        raise ValueError(f"'files' must be an object of at most {MAX_FILES} entries "
                         "{\"name as the job refers to it\": \"its text\"}")
    for k, v in files.items():
        if not isinstance(v, str) or not k or len(k) > 1000:
            raise ValueError("each 'files' entry maps a reference (at most 1000 characters) "
                             "to the file's text")
        if len(v.encode("utf-8", "replace")) > MAX_FILE_BYTES:
            raise ValueError(f"'files' entry {k[:80]!r} is larger than {MAX_FILE_BYTES} bytes")
    return dict(files)


#: where a referenced file sent with the upload was read from (:attr:`UploadFiles.sources`)
FROM_UPLOAD = "upload"


class UploadFiles:
    """The reader of an upload's references: its own files first, then the jobs directory.

    ``used``: reference -> text of every file served; ``sources``: reference -> where it was read,
    :data:`FROM_UPLOAD` or its real path under the jobs directory."""

    def __init__(self, provided: dict[str, str] | None, jobs_dir: str | None) -> None:
        self.provided = dict(provided or {})
        self.jobs_dir = jobs_dir
        self.used: dict[str, str] = {}
        self.sources: dict[str, str] = {}

    def __call__(self, ref: str) -> str:
        if ref in self.used:
            return self.used[ref]
        if len(self.used) >= MAX_FILES:
            raise FileRefused(f"a job may refer to at most {MAX_FILES} files")
        if ref in self.provided:
            text, source = self.provided[ref], FROM_UPLOAD
        elif self.jobs_dir:
            text, source = read_jobs_dir_file(self.jobs_dir, ref), jobs_dir_path(self.jobs_dir, ref)
        else:
            raise FileRefused()
        self.used[ref] = text
        self.sources[ref] = source
        return text


class StoredFiles:
    """The reader at ``start``: only the files stored with the job."""

    def __init__(self, files: dict[str, str]) -> None:
        self.files = files

    def __call__(self, ref: str) -> str:
        try:
            return self.files[ref]
        except KeyError:
            raise FileRefused("not stored with the job (upload it again)") from None


def bundle_digest(fmt: str, name: str, content: str, files: dict[str, str]) -> str:
    """SHA-256 over everything a stored job runs from (format, name, text, referenced files)."""
    h = hashlib.sha256()
    for part in (fmt, name, content, json.dumps(files, sort_keys=True, ensure_ascii=False)):
        b = part.encode("utf-8")
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()
