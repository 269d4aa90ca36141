"""The emulator's end of the serial link: a pty pair it creates, or an existing tty.

Both kinds expose a non-blocking file descriptor served with ``os.read`` / ``os.write``:

- :class:`PtyLink` (``--pty LINK``): ``os.openpty()``, the slave is put in raw mode at once
  (a fresh slave is cooked: echo, ICANON, ISIG would eat 0x03/0x04/0x13 and turn \\n into
  \\r\\n), LINK becomes a symlink to the slave's name, and the slave fd stays open here so
  that reads of the master never fail with EIO when the controller closes its end. A closed
  peer is therefore not visible as such: it is silence, which the watchdog handles.
- :class:`PortLink` (``--port PATH``): opens an existing tty (one end of a socat pty pair or
  a real UART) with pyserial (raw, exclusive, 8N1, no flow control) and serves its fd. When
  the device goes away (socat killed: EIO or "readable but no data"), the link closes and
  reopens PATH every ``REOPEN_INTERVAL_S`` until it is back.

Writes never block the servo: what the kernel does not take now is kept (up to
``MAX_OUT_BYTES``) and written when the fd is writable; beyond that the oldest is dropped
and counted (a peer that is not reading).
"""

from __future__ import annotations

import errno
import os
import tty
from pathlib import Path

import serial

from sim_puma.errors import SimPumaError

REOPEN_INTERVAL_S = 0.2
MAX_OUT_BYTES = 65536
READ_CHUNK = 4096


class LinkSetupError(SimPumaError, OSError):
    """The link cannot be set up; the message names the path and the reason."""


class LinkDropped(SimPumaError, OSError):
    """The device behind the link went away (EIO, hang-up); the shell may reopen it."""


class _FdLink:
    """Common non-blocking read/write with an output backlog."""

    path: str

    def __init__(self) -> None:
        self._fd: int | None = None
        self._out = bytearray()
        self.tx_dropped_bytes = 0

    def fileno(self) -> int | None:
        """The fd to poll, or None while the device is absent."""
        return self._fd

    def read(self) -> bytes:
        """Whatever bytes are available now (b"" if none). Raises LinkDropped if the device is gone."""
        if self._fd is None:
            return b""
        try:
            data = os.read(self._fd, READ_CHUNK)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno in (errno.EIO, errno.ENXIO, errno.EBADF, errno.ENODEV):
                raise LinkDropped(e.errno, f"{self.path}: {e.strerror}") from e
            raise
        if not data:
            raise LinkDropped(errno.EIO, f"{self.path}: device reports readiness to read but returned no data")
        return data

    def write(self, data: bytes) -> None:
        """Queue ``data`` and write as much as the kernel takes now. Raises LinkDropped."""
        if self._fd is None:
            self.tx_dropped_bytes += len(data)
            return
        if self._out:
            self._out += data
            self.flush_out()
            return
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            n = 0
        except OSError as e:
            if e.errno in (errno.EIO, errno.ENXIO, errno.EBADF, errno.ENODEV):
                raise LinkDropped(e.errno, f"{self.path}: {e.strerror}") from e
            raise
        if n < len(data):
            self._out += data[n:]
            self._trim()

    def want_write(self) -> bool:
        """True when bytes wait for the fd to become writable."""
        return bool(self._out) and self._fd is not None

    def flush_out(self) -> None:
        """Write queued bytes the kernel takes now. Raises LinkDropped."""
        if self._fd is None or not self._out:
            return
        try:
            n = os.write(self._fd, self._out)
        except BlockingIOError:
            n = 0
        except OSError as e:
            if e.errno in (errno.EIO, errno.ENXIO, errno.EBADF, errno.ENODEV):
                raise LinkDropped(e.errno, f"{self.path}: {e.strerror}") from e
            raise
        del self._out[:n]
        self._trim()

    def _trim(self) -> None:
        extra = len(self._out) - MAX_OUT_BYTES
        if extra > 0:
            del self._out[:extra]
            self.tx_dropped_bytes += extra

    def discard_output(self) -> None:
        """Forget queued output (after the device was lost)."""
        self.tx_dropped_bytes += len(self._out)
        self._out.clear()


class PtyLink(_FdLink):
    """A pty pair owned by the emulator; ``LINK`` is a symlink to the slave.

    Args:
        link: path of the symlink to create (an existing symlink is replaced; any other
            existing file is refused).
    """

    def __init__(self, link: str | os.PathLike[str]) -> None:
        super().__init__()
        self.link = Path(link)
        if self.link.exists() and not self.link.is_symlink():
            raise LinkSetupError(errno.EEXIST, f"--pty {self.link}: exists and is not a symlink; refusing to replace it")
        if not self.link.parent.is_dir():
            raise LinkSetupError(errno.ENOENT, f"--pty {self.link}: directory {self.link.parent} does not exist")
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._fd = master
        self._slave = slave
        self.slave_name = os.ttyname(slave)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        try:
            if tmp.is_symlink():
                tmp.unlink()
            os.symlink(self.slave_name, tmp)
            os.replace(tmp, self.link)
        except OSError as e:
            self.close()
            raise LinkSetupError(e.errno, f"--pty {self.link}: cannot create symlink: {e.strerror}") from e
        self.path = str(self.link)

    def lost(self) -> None:
        """A pty master is never lost while the slave fd is held here."""

    def try_reopen(self) -> bool:
        """Nothing to reopen for a pty we own."""
        return self._fd is not None

    def close(self) -> None:
        """Close both fds and remove the symlink if it still points at our slave."""
        try:
            if self.link.is_symlink() and os.readlink(self.link) == self.slave_name:
                self.link.unlink()
        except OSError:
            pass
        for fd in (self._fd, getattr(self, "_slave", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._fd = None
        self._slave = None


class PortLink(_FdLink):
    """An existing tty opened with pyserial (raw, exclusive), served through its fd.

    Args:
        path: device path (e.g. one end of a socat pty pair, /dev/ttyUSB0).
        baud: line speed in baud (ignored by ptys).
    """

    def __init__(self, path: str, baud: int) -> None:
        super().__init__()
        self.path = path
        self.baud = baud
        self._ser: serial.Serial | None = None
        try:
            self._open()
        except (OSError, serial.SerialException, ValueError) as e:
            raise LinkSetupError(errno.ENODEV, f"--port {path}: cannot open: {e}") from e

    def _open(self) -> None:
        ser = serial.Serial(self.path, self.baud, bytesize=8, parity="N", stopbits=1, timeout=0,
                            write_timeout=0, xonxoff=False, rtscts=False, dsrdtr=False, exclusive=True)
        self._ser = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)

    def lost(self) -> None:
        """Drop the device after LinkDropped; :meth:`try_reopen` brings it back."""
        self.discard_output()
        if self._ser is not None:
            try:
                self._ser.close()
            except (OSError, serial.SerialException):
                pass
        self._ser = None
        self._fd = None

    def try_reopen(self) -> bool:
        """Try to open PATH again; True when the link is up."""
        if self._fd is not None:
            return True
        try:
            self._open()
        except (OSError, serial.SerialException, ValueError):
            self._ser = None
            self._fd = None
            return False
        return True

    def close(self) -> None:
        """Close the device."""
        self.lost()


Link = PtyLink | PortLink
