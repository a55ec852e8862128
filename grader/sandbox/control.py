"""The zygote's control messages: one JSON object per datagram, with file descriptors attached.

Shared by the grader side (:mod:`grader.sandbox.host`) and the zygote
(:mod:`grader.sandbox.zygote`). Kept apart from both so that importing the
grader side never imports the zygote's Linux-only modules.
"""

from __future__ import annotations

import array
import json
import socket
from typing import Any

MAX_CONTROL_MESSAGE = 1 << 20


def send_message(sock: socket.socket, message: dict[str, Any], fds: list[int] | None = None) -> None:
    """Send one control message, passing ``fds`` along with it (``SCM_RIGHTS``)."""
    data = json.dumps(message).encode()
    if fds:
        sock.sendmsg([data], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", fds))])
    else:
        sock.send(data)


def recv_message(sock: socket.socket, max_fds: int = 4) -> tuple[dict[str, Any] | None, list[int]]:
    """Receive one control message and the descriptors passed with it; ``(None, fds)`` at end of stream."""
    fds = array.array("i")
    msg, ancdata, _flags, _addr = sock.recvmsg(MAX_CONTROL_MESSAGE, socket.CMSG_SPACE(max_fds * fds.itemsize))
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            fds.frombytes(data[: len(data) - (len(data) % fds.itemsize)])
    if not msg:
        return None, list(fds)
    return json.loads(msg.decode()), list(fds)
