"""The client half: find the robot processes' sockets, ask them, clean up stale ones."""

from __future__ import annotations

import json
import logging
import os
import socket
import stat
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._wire import connect_unix, loads_line
from ._folder import check_runtime_dir, runtime_dir
from ._protocol import MAX_RESPONSE, OperatorError, RESPONSE_DEPTH, SOCKET_RE

log = logging.getLogger("beambots.operator")


def process_alive(pid: int) -> bool:
    """True while process ``pid`` exists and has not exited.

    A zombie (exited, not yet reaped by its parent) still answers ``kill(pid, 0)`` but
    runs nothing: it is not alive. Its state letter in ``/proc/<pid>/stat`` says so.
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive or a zombie, someone else's: /proc tells which
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False  # gone between the two looks
    return state not in (b"Z", b"X")


def find_sockets(directory: Path | None = None) -> list[tuple[int, Path]]:
    """``(pid, socket path)`` of every live robot process in the runtime folder.

    Removes the sockets of processes that died without cleaning up (a SIGKILL).

    Raises:
        OperatorError: ``no_runtime_dir`` when the folder does not exist;
            ``unsafe_runtime_dir`` when it is not private (never trust its sockets).
    """
    d = check_runtime_dir(directory if directory is not None else runtime_dir(), create=False)
    out: list[tuple[int, Path]] = []
    for entry in sorted(os.scandir(d), key=lambda e: e.name):
        m = SOCKET_RE.fullmatch(entry.name)
        if m is None:
            continue
        pid = int(m.group(1))
        p = Path(entry.path)
        if process_alive(pid):
            out.append((pid, p))
            continue
        try:
            st = os.lstat(p)
            if stat.S_ISSOCK(st.st_mode) and st.st_uid == os.geteuid():
                os.unlink(p)
                log.info("operator: removed stale socket %s (process %d is gone)", p, pid)
        except FileNotFoundError:
            pass
    return out


def request(path: Path, msg: Mapping[str, Any], *, timeout: float = 30.0) -> dict[str, Any]:
    """Send one request to the operator socket at ``path``; return its JSON response.

    Raises:
        OperatorError: ``unreachable`` (nobody listens, or no answer within
            ``timeout``), ``permission_denied`` (the file system refused), or
            ``bad_response``.
    """
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        try:
            connect_unix(s, path, deadline)
        except PermissionError as exc:
            raise OperatorError("permission_denied", f"{path}: permission denied ({exc.strerror})",
                                path=path) from exc
        except (ConnectionRefusedError, FileNotFoundError) as exc:
            raise OperatorError("unreachable", f"{path}: no robot process listening ({exc.strerror})",
                                path=path) from exc
        except OSError as exc:
            raise OperatorError("unreachable", f"{path}: cannot connect: {exc}", path=path) from exc
        try:
            try:
                s.sendall(json.dumps(dict(msg), separators=(",", ":")).encode() + b"\n")
            except (BrokenPipeError, ConnectionResetError):
                pass  # a refusal (another uid) is answered before the request is read: read it
            buf = b""
            while b"\n" not in buf:
                chunk = s.recv(65536)
                if not chunk:
                    break
                buf += chunk
                if len(buf) > MAX_RESPONSE:
                    raise OperatorError("bad_response", f"{path}: response longer than {MAX_RESPONSE} bytes",
                                        path=path)
        except TimeoutError as exc:
            raise OperatorError("unreachable", f"{path}: no answer within {timeout:g} s", path=path) from exc
        except OSError as exc:
            raise OperatorError("unreachable", f"{path}: connection failed: {exc}", path=path) from exc
    if not buf:
        raise OperatorError("bad_response", f"{path}: the robot process closed the connection without an "
                            "answer", path=path)
    try:
        # Read by the same strict rules as a request: a duplicate "ok" is not an answer.
        resp = loads_line(buf.split(b"\n", 1)[0], max_depth=RESPONSE_DEPTH)
    except ValueError as exc:
        raise OperatorError("bad_response", f"{path}: response is {exc}", path=path) from exc
    if not isinstance(resp, dict) or not isinstance(resp.get("ok"), bool):
        raise OperatorError("bad_response", f"{path}: response is not an operator answer: {resp!r:.200}",
                            path=path)
    return resp


@dataclass
class ProcessStatus:
    """What one robot process answered to ``status`` (or why it did not)."""

    pid: int
    path: Path
    robots: list[dict[str, Any]] = field(default_factory=list)
    error: dict[str, Any] | None = None


def status_all(directory: Path | None = None, *, timeout: float = 10.0) -> list[ProcessStatus]:
    """Ask every live robot process in the runtime folder for the status of its robots.

    Raises:
        OperatorError: as :func:`find_sockets`.
    """
    out: list[ProcessStatus] = []
    for pid, path in find_sockets(directory):
        try:
            resp = request(path, {"op": "status"}, timeout=timeout)
        except OperatorError as exc:
            if exc.code == "unreachable" and not path.exists():
                continue  # the process stopped its server while we looked
            out.append(ProcessStatus(pid, path, error={"code": exc.code, "message": str(exc)}))
            continue
        if resp["ok"]:
            out.append(ProcessStatus(pid, path, robots=list(resp.get("robots", []))))
        else:
            out.append(ProcessStatus(pid, path, error=resp.get("error")))
    return out
