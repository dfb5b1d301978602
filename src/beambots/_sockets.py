"""Unix-socket helpers shared by the operator socket and the guardian channel."""

from __future__ import annotations

import errno
import os
import socket
import time

__all__ = ["connect_unix"]


def connect_unix(sock: socket.socket, path: str | os.PathLike[str], deadline: float) -> None:
    """``sock.connect(path)``, retried while the server's listen queue is full, until ``deadline``.

    A Unix stream socket whose queue is full refuses at once with EAGAIN instead of
    queueing the client (unlike TCP). Our servers drain their queues continuously, so
    a short retry gets in; one that never does is reported as an ``OSError`` naming the
    full queue, not as a bare EAGAIN.

    Raises:
        OSError: whatever ``connect`` raised, or EAGAIN once ``deadline`` passed.
    """
    pause = 0.005
    while True:
        try:
            sock.connect(os.fspath(path))
            return
        except BlockingIOError:
            if time.monotonic() + pause >= deadline:
                raise OSError(errno.EAGAIN, f"{os.fspath(path)}: the server accepts no more connections "
                              "(listen queue full)") from None
            time.sleep(pause)  # the kernel gives no event for a free slot in the queue
            pause = min(pause * 2, 0.1)
