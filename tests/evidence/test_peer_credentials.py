"""SO_PEERCRED with an unprivileged guardian: its own uid is let in, root is not.

The guardian tests check that another uid is refused by a guardian running as root;
here the guardian (a real :class:`beambots.guardian.Guardian`, serving on its own
threads) belongs to an unprivileged user, uid 65534, and a client that dropped to
that uid in a forked process is welcomed while root itself is refused. So the check
compares against the configured uid, not "root or not", and holds when nobody is root.
Needs root to drop privileges (CI runs as root; a skip there fails the run).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from evidence_helpers import WAIT

from beambots.guardian import Guardian

NOBODY = 65534
pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="dropping a client to another uid needs root")


def _hello(robot: str) -> bytes:
    return (json.dumps({"type": "hello", "v": 1, "role": "control", "robot": robot, "window": 5.0}) + "\n").encode()


def _ask_as(uid: int, sock: str, data: bytes) -> str:
    """Fork; the child drops to ``uid``, connects, sends ``data``; returns its first answer line."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: only syscalls on already-imported modules, then _exit
        os.close(r)
        try:
            os.setgroups([])
            os.setgid(uid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(WAIT)
            s.connect(sock)
            socket.send_fds(s, [data], [os.memfd_create("drive-lock")])  # a control hello carries its drive lock
            os.write(w, s.makefile("rb").readline() or b"EOF")
        except BaseException as exc:  # say what went wrong instead of returning nothing
            os.write(w, f"child error: {exc!r}".encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        got = f.read()
    os.waitpid(pid, 0)
    return got.decode()


@pytest.fixture
def guardian_of_nobody() -> Iterator[Guardian]:
    base = Path(tempfile.mkdtemp(prefix="beambots-peercred-"))
    os.chmod(base, 0o755)  # traversable by uid 65534, writable only by us (bind() insists)
    g = Guardian(str(base / "g.sock"), allowed_uid=NOBODY)
    g.bind()
    os.chmod(g.socket_path, 0o777)  # the file mode lets anyone connect: only SO_PEERCRED decides
    t = threading.Thread(target=g.serve, name="test-guardian-serve")
    t.start()
    try:
        yield g
    finally:
        g.stop_async()
        t.join(WAIT)
        shutil.rmtree(base, ignore_errors=True)
    assert not t.is_alive()


def test_an_unprivileged_guardian_welcomes_its_own_uid_and_refuses_root(guardian_of_nobody, caplog):
    g = guardian_of_nobody
    caplog.set_level(logging.WARNING, logger="beambots.guardian")
    answer = _ask_as(NOBODY, g.socket_path, _hello("nb"))
    assert json.loads(answer)["type"] == "welcome", answer
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(WAIT)
    s.connect(g.socket_path)
    try:
        s.sendall(_hello("root"))
    except (BrokenPipeError, ConnectionResetError):
        pass  # refused at accept(), before anything was read
    with s:
        try:
            answer = s.recv(4096)
        except ConnectionResetError:
            answer = b""  # closed with our hello unread: the kernel resets the connection
    assert answer == b"", answer  # closed without a word
    assert any(f"uid 0: only uid {NOBODY} may connect" in r.getMessage() for r in caplog.records), caplog.text
