"""The wire rules shared by the operator socket and the guardian channel.

Both speak JSON lines over Unix stream sockets to peers they do not trust, so both
read a line the same strict way (:func:`loads_line`): UTF-8, nesting bounded before
the recursive parser runs (:func:`json_depth`), no duplicate keys (which value would
win is a parser's choice, so a forger could show one value to a validator and
another to the code that acts), no ``NaN``/``Infinity``. Names on the wire follow
one rule (:data:`NAME`), and the peer is identified by the kernel
(:func:`peer_credentials`), never by what it says.
"""

from __future__ import annotations

import errno
import json
import os
import re
import socket
import struct
import time
from typing import Any

__all__ = ["NAME", "connect_unix", "json_depth", "loads_line", "peer_credentials"]

#: A robot (or operator) name on the wire.
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:-]{0,127}")

_UCRED = struct.Struct("3i")  # struct ucred {pid_t pid; uid_t uid; gid_t gid;} on Linux


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """``(pid, uid, gid)`` of the process that connected (or created) the peer socket.

    Linux ``SO_PEERCRED``: the kernel records the credentials at ``connect()``, so a
    client cannot forge them with its messages.
    """
    pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
    return pid, uid, gid


def json_depth(data: bytes | str) -> int:
    """The deepest bracket nesting of a JSON text, counted without parsing it.

    Brackets inside strings do not count (escaped quotes are skipped). Linear time, no
    recursion: safe on any input, so it can run before the recursive parser.
    """
    text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def loads_line(line: bytes, *, max_depth: int) -> Any:
    """Parse one JSON line strictly.

    Raises:
        ValueError: not UTF-8, nested deeper than ``max_depth``, not JSON, a duplicate
            key in any object, or ``NaN``/``Infinity``; the message says which.
    """
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("not UTF-8") from None
    # Counting brackets in C first keeps the exact scan off ordinary lines.
    if text.count("[") + text.count("{") > max_depth:
        depth = json_depth(text)
        if depth > max_depth:
            # json.loads recurses once per level: refuse before it can raise RecursionError.
            raise ValueError(f"nested {depth} levels deep (the limit is {max_depth})")
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constant)
    except ValueError as exc:
        raise ValueError(f"not valid JSON: {exc}") from None


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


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
