"""The command channel between the service process and the real-time loop.

A ``SOCK_SEQPACKET`` Unix socket pair: one message per packet, in order, reliable. Messages are
the typed messages of :mod:`rakcd.ipc.messages`, pickled (both ends are this program, under one
user, on a private socket pair; nothing from a client is ever unpickled); the receiver
dispatches on their class. A file descriptor can travel with a message (``SCM_RIGHTS``): a
compiled job's trajectory samples go that way.

Unpickling never imports (:class:`NoImportUnpickler`): a message may only name classes and
functions of modules the receiver has already loaded, so the real-time loop cannot be made to
import a module (and run its top level) by what it receives. Each end reads into one buffer
allocated at its start (``recvmsg_into``): receiving allocates nothing the size of a message.

The loop's end never blocks: :meth:`Channel.poll` returns what has arrived, :meth:`Channel.send`
queues what the socket cannot take now (bounded; beyond it messages are dropped and counted)
and :meth:`Channel.flush` retries each cycle.
"""

from __future__ import annotations

import array
import collections
import io
import os
import pickle
import socket
import sys

from rakcd.errors import RakcdError
from rakcd.ipc.messages import Message

#: largest message (bytes); a compiled job's samples travel in a memfd, not in the message
MAX_MESSAGE = 1 << 20
#: messages the loop keeps when the service does not read (then drops, counting)
OUTBOX = 4096
#: descriptors one message may carry
MAX_FDS = 4
_ANC_BYTES = socket.CMSG_SPACE(MAX_FDS * array.array("i").itemsize)


class NoImportUnpickler(pickle.Unpickler):
    """An unpickler that resolves names only in modules already imported: it never imports."""

    def find_class(self, module: str, name: str) -> object:
        mod = sys.modules.get(module)
        if mod is None:
            raise pickle.UnpicklingError(f"the message names {module}.{name}, and {module} is "
                                         f"not loaded here (unpickling never imports)")
        obj: object = mod
        for part in name.split("."):
            obj = getattr(obj, part)
        return obj


def loads(data: bytes | memoryview) -> object:
    """A message's object from its pickled bytes, never importing (:class:`NoImportUnpickler`)."""
    return NoImportUnpickler(io.BytesIO(data)).load()


class ChannelClosed(RakcdError):
    """The other process closed its end (it exited or died)."""


def pair() -> tuple[socket.socket, socket.socket]:
    """(service end, loop end); the loop end is inheritable (passed to the child)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    a.set_inheritable(False)
    b.set_inheritable(True)
    return a, b


class Channel:
    """One end of the pair. ``blocking`` ends (the service's reader thread) wait in recv."""

    def __init__(self, sock: socket.socket, blocking: bool) -> None:
        self.sock = sock
        self.sock.setblocking(blocking)
        self.blocking = blocking
        self._out: collections.deque[tuple[bytes, list[int]]] = collections.deque()
        self.dropped = 0
        self.closed = False
        self._buf = bytearray(MAX_MESSAGE)   # every message is read into this one buffer
        self._view = memoryview(self._buf)

    def fileno(self) -> int:
        return self.sock.fileno()

    # ---------------------------------------------------------------- sending

    def send(self, msg: Message, fds: list[int] | None = None) -> bool:
        """Send (or queue) ``msg``; False when it was dropped (outbox full or closed)."""
        if self.closed:
            return False
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) > MAX_MESSAGE:
            raise ValueError(f"channel message of {len(data)} bytes (max {MAX_MESSAGE})")
        if self._out:
            return self._queue(data, fds or [])
        if self.blocking:
            self._write(data, fds or [])
            return True
        try:
            self._write(data, fds or [])
            return True
        except BlockingIOError:
            return self._queue(data, fds or [])

    def _queue(self, data: bytes, fds: list[int]) -> bool:
        if len(self._out) >= OUTBOX:
            self.dropped += 1
            return False
        self._out.append((data, fds))
        return True

    def _write(self, data: bytes, fds: list[int]) -> None:
        try:
            if fds:
                socket.send_fds(self.sock, [data], fds)
            else:
                self.sock.send(data)
        except (BrokenPipeError, ConnectionResetError):
            self.closed = True
            raise ChannelClosed("the other process closed the channel") from None

    def flush(self) -> None:
        """Send what was queued, as far as the socket takes it (loop: once per cycle)."""
        out = self._out
        while out:
            data, fds = out[0]
            try:
                self._write(data, fds)
            except BlockingIOError:
                return
            out.popleft()

    @property
    def backlog(self) -> int:
        return len(self._out)

    # ---------------------------------------------------------------- receiving

    def recv(self) -> tuple[object, list[int]] | None:
        """One message and the descriptors that came with it; None when nothing is waiting
        (non-blocking end). Raises :class:`ChannelClosed` at EOF. The message is what the other
        end sent: the receiver checks its class."""
        try:
            n, anc, _flags, _addr = self.sock.recvmsg_into([self._buf], _ANC_BYTES)
        except BlockingIOError:
            return None
        except (ConnectionResetError, OSError) as exc:
            self.closed = True
            raise ChannelClosed(str(exc)) from None
        fds: list[int] = []
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                got = array.array("i")
                got.frombytes(data[:len(data) - len(data) % got.itemsize])
                fds.extend(got)
        if not n:
            self.closed = True
            for fd in fds:
                os.close(fd)
            raise ChannelClosed("the other process closed the channel")
        return loads(self._view[:n]), fds

    def poll(self, most: int = 8) -> list[tuple[object, list[int]]]:
        """Up to ``most`` waiting messages without blocking (the loop's end)."""
        got = []
        for _ in range(most):
            m = self.recv()
            if m is None:
                break
            got.append(m)
        return got

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass
