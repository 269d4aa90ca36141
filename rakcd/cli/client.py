"""The control-socket client moved to :mod:`rakcd.client` (the documented Python client); this
name stays for older imports."""
from __future__ import annotations

from rakcd.client import (DEFAULT_SOCKET, ENV_INSTANCE, ENV_SOCKET, INSTANCE_SOCKET,  # noqa: F401
                          MAX_LINE, Client, ClientError, DaemonUnreachable, ProtocolError,
                          RequestRefused, resolve_socket, running_instances)
