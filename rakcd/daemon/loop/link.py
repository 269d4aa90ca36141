"""The serial link to the servo: opened with pyserial, read and written without blocking.

Device paths (ttys, ptys) are opened with pyserial (raw mode, baud, exclusive flock) and then
driven through the file descriptor with ``os.read``/``os.write`` on O_NONBLOCK, so the loop
never waits on the port. pyserial URLs (``socket://``, ``rfc2217://``, ``loop://``) use
pyserial's own calls with ``timeout=0`` / ``write_timeout=0``.

A vanished port (EIO, hangup, "readiness to read but returned no data", socket closed)
raises :class:`LinkLost`; the daemon closes the link and reopens it later.
"""

from __future__ import annotations

import errno
import logging
import os
import select

import serial

from rakcd.errors import RakcdError
from rakcd.daemon.loop.ports import is_pty_path, is_url

log = logging.getLogger("rakcd.link")

READ_CHUNK = 65536
MAX_PENDING_OUT = 4096  # bytes; beyond this the peer is not reading: drop, never burst


class LinkError(RakcdError):
    """The port cannot be opened (names the port and the reason)."""


class LinkLost(LinkError):
    """The open port went away (device unplugged, pty closed, socket dropped)."""


class SerialLink:
    """One open connection to the servo's port."""

    def __init__(self, port: str, baud: int, exclusive: bool = True) -> None:
        self.port = port
        self.baud = baud
        self.is_url = is_url(port)
        self.is_pty = False
        self._ser: serial.SerialBase | None = None
        self._fd: int | None = None
        self._pending = b""
        self._rbuf = bytearray(READ_CHUNK)
        self._rview = memoryview(self._rbuf)
        self._poll: select.poll | None = None
        self.bytes_in = 0
        self.bytes_out = 0
        self.write_drops = 0
        self._exclusive = exclusive and not self.is_url

    def open(self) -> None:
        """Open and configure the port; raise LinkError with a clear reason."""
        if not self.is_url and not os.path.exists(self.port):
            raise LinkError(f"{self.port} does not exist")
        try:
            kw = dict(baudrate=self.baud, timeout=0, write_timeout=0, do_not_open=True)
            ser = serial.serial_for_url(self.port, **kw)
            if self._exclusive:
                ser.exclusive = True
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.port}: {exc}") from None
        self._ser = ser
        fd = getattr(ser, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            self._fd = fd
            self.is_pty = is_pty_path(self.port)
        else:
            self._fd = None
        self._pending = b""

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def fileno(self) -> int | None:
        """A descriptor select() can wait on, or None (some URL transports)."""
        if self._fd is not None:
            return self._fd
        sock = getattr(self._ser, "_socket", None)
        if sock is not None:
            try:
                return sock.fileno()
            except OSError:
                return None
        return None

    def read_available(self) -> bytes:
        """Everything that has arrived, without blocking (b'' when nothing)."""
        if self._ser is None:
            raise LinkLost(f"{self.port} is not open")
        if self._fd is not None:
            chunks = []
            buf, view = self._rbuf, self._rview   # read into one buffer: no 64 KiB a call
            while True:
                try:
                    n = os.readv(self._fd, (buf,))
                except BlockingIOError:
                    break
                except InterruptedError:
                    continue
                except OSError as exc:
                    raise LinkLost(f"{self.port}: read failed: {exc.strerror}") from None
                if not n:
                    # With VMIN=0 a tty returns b"" when empty; only a hangup is fatal.
                    if not chunks and self._hung_up():
                        raise LinkLost(f"{self.port}: the other end closed the line")
                    break
                chunks.append(bytes(view[:n]))
                if n < READ_CHUNK:
                    break
            data = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        else:
            try:
                data = self._ser.read(READ_CHUNK)
            except (serial.SerialException, OSError) as exc:
                raise LinkLost(f"{self.port}: read failed: {exc}") from None
        self.bytes_in += len(data)
        return data

    def _hung_up(self) -> bool:
        if self._poll is None:
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN | select.POLLHUP | select.POLLERR)
        try:
            ev = self._poll.poll(0)
        except OSError:
            return True
        return any(e & (select.POLLHUP | select.POLLERR | select.POLLNVAL) for _, e in ev)

    def write(self, data: bytes) -> bool:
        """Queue ``data`` and write what the port takes now; never blocks.

        If earlier bytes are still pending beyond MAX_PENDING_OUT (the peer is not reading),
        the backlog is dropped rather than sent late (returns False).
        """
        if self._ser is None:
            raise LinkLost(f"{self.port} is not open")
        ok = True
        if len(self._pending) > MAX_PENDING_OUT:
            self._pending = b""
            self.write_drops += 1
            ok = False
        buf = self._pending + data if self._pending else data
        try:
            if self._fd is not None:
                try:
                    n = os.write(self._fd, buf)
                except BlockingIOError:
                    n = 0
            else:
                try:
                    n = self._ser.write(buf) or 0
                except serial.SerialTimeoutException:
                    n = 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.ENXIO, errno.EBADF, errno.EPIPE, errno.ENODEV):
                raise LinkLost(f"{self.port}: write failed: {exc.strerror}") from None
            raise LinkLost(f"{self.port}: write failed: {exc}") from None
        except serial.SerialException as exc:
            raise LinkLost(f"{self.port}: write failed: {exc}") from None
        self.bytes_out += n
        self._pending = buf[n:]
        return ok

    def close(self) -> None:
        ser, self._ser = self._ser, None
        self._fd = None
        self._poll = None
        self._pending = b""
        if ser is not None:
            try:
                ser.close()
            except Exception:  # closing a vanished port may fail; it is gone either way
                pass
