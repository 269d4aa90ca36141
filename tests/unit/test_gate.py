"""The gate (rakcd/daemon/gate/process.py): stop, hold and estop served without the service.

The pure parts: what the gate serves itself, the line it writes. Through real processes (the
service frozen while the gate answers ``stop``): tests/e2e/test_gate_daemon.py.
"""

from __future__ import annotations

import json

import pytest

from rakcd.daemon.gate.process import PEEK_BYTES, classify, response
from rakcd.daemon.service.server import _dumps
from rakcd.ipc.messages import Reply


# ------------------------------------------------------------------------------ pure

@pytest.mark.parametrize("line, want", [
    (b'{"cmd": "stop"}', ("stop", None)),
    (b'{"id": 7, "cmd": "hold"}', ("hold", 7)),
    (b'{"id": "a-1", "cmd": "estop"}', ("estop", "a-1")),
    (b'  {"cmd":"stop","id":2.5}  ', ("stop", 2.5)),
])
def test_plain_priority_requests_are_served_by_the_gate(line: bytes, want: tuple) -> None:
    assert classify(line) == want


@pytest.mark.parametrize("line", [
    b'{"cmd": "status"}',                       # not a priority command
    b'{"cmd": "stop", "why": "x"}',             # extra keys: the service validates them
    b'{"cmd": "stop", "id": [1]}',              # an id that is not a scalar
    b'{"cmd": "stop", "id": "' + b"x" * 200 + b'"}',
    b'[{"cmd": "stop"}]', b"stop", b'{"cmd": 5}', b"\xff\xfe",
    b'{"cmd": "stop", "id": NaN}',
    b'{"cmd": "stop", "pad": "' + b"y" * PEEK_BYTES + b'"}',
])
def test_anything_else_goes_to_the_service(line: bytes) -> None:
    assert classify(line) is None


def test_the_gate_writes_the_line_the_service_would_write() -> None:
    ok = Reply(id=3, ok=True, result={"state": "STOPPING"})
    assert response(9, ok) == _dumps({"id": 9, "ok": True, "result": {"state": "STOPPING"}})
    err = Reply(id=3, ok=False, error={"code": "BAD_STATE", "message": "cannot hold: state is IDLE"})
    assert json.loads(response("h", err)) == {"id": "h", "ok": False, "error": err.error}


# ------------------------------------------------------------------------------ never blocking

def test_a_client_that_does_not_read_its_answers_never_holds_up_another(tmp_path) -> None:
    """The gate writes each answer without waiting: one client pipelines stops and reads none
    (its socket's buffer fills), another's stop is still answered at once. (Writing with a
    2 s timeout had held the gate, and every stop behind it, for 2 s per answer.)"""
    import pickle
    import socket
    import threading
    import time

    from rakcd.daemon.gate.process import Gate
    from rakcd.ipc.channel import loads
    from rakcd.ipc.messages import LoopChannel

    path = str(tmp_path / "s.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(16)
    svc_gate, svc_test = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    loop_gate, loop_test = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    gate = Gate(listener, svc_gate)
    socket.send_fds(svc_test, [pickle.dumps(LoopChannel())], [loop_gate.fileno()])
    stop = threading.Event()

    def loop_side() -> None:           # the loop: answer every request at once
        loop_test.settimeout(0.1)
        while not stop.is_set():
            try:
                req = loads(loop_test.recv(1 << 16))
            except (TimeoutError, OSError):
                continue
            loop_test.send(pickle.dumps(Reply(id=req.id, ok=True, result={"state": "IDLE"})))

    threads = [threading.Thread(target=gate.run, daemon=True),
               threading.Thread(target=loop_side, daemon=True)]
    for t in threads:
        t.start()
    hog = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    hog.connect(path)
    time.sleep(0.1)
    for c in gate.conns.values():      # the gate's end of the hog: a small send buffer
        c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    hog.setblocking(False)
    sent = 0
    try:
        for _ in range(3000):
            hog.send(b'{"id": 1, "cmd": "stop"}\n')
            sent += 1
    except BlockingIOError:
        pass
    time.sleep(0.3)                    # the gate answers until the hog's buffer is full
    other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    other.settimeout(5)
    t0 = time.monotonic()
    other.connect(path)
    other.sendall(b'{"id": 9, "cmd": "stop"}\n')
    answer = json.loads(other.makefile("rb").readline())
    waited = time.monotonic() - t0
    stop.set()
    svc_test.close()                   # the gate exits on its service's EOF
    threads[0].join(3)
    assert answer == {"id": 9, "ok": True, "result": {"state": "IDLE"}}
    assert sent > 100 and waited < 1.0, (sent, waited)
    for s in (hog, other, loop_test):
        s.close()
