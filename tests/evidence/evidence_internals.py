"""The evidence tests' only reach below the public surface, kept in one place.

* :class:`RawGuardianSession` speaks the guardian's wire protocol (``hello``,
  ``transition``, ``heartbeat``) itself, so a test decides exactly when heartbeats
  arrive; the robot-side client beats on its own thread and cannot be paused.
* :class:`StandaloneGuardian` (borrowed from the guardian tests' helpers) runs
  ``python -m beambots.guardian`` and collects its log lines.

When the protocol or the guardian's command line changes, this is the file to adapt.
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from evidence_helpers import WAIT

from beambots.guardian import _protocol as P
from beambots.guardian._claim import Claim, DriveLock

# The guardian tests' helpers are one directory over; pytest puts that directory on
# sys.path only once it collects it, which is after this one.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "guardian"))
from ghelpers import StandaloneGuardian as StandaloneGuardian  # noqa: E402


class RawGuardianSession:
    """A robot's control connection, driven message by message by the test."""

    def __init__(self, sock_path: str, robot: str, *, window: float, timeout: float = 5.0) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(sock_path)
        self.reader = P.LineReader(self.sock)
        self.lock = DriveLock.create()  # a control hello carries its drive lock
        socket.send_fds(self.sock, [P.encode({"type": "hello", "v": P.VERSION, "role": "control", "robot": robot,
                                              "window": window, "timeout": timeout})], [self.lock.fd])
        self.sock.settimeout(WAIT)
        welcome = P.decode(self._line(), {"welcome"})
        self.session = welcome["session"]

    def _line(self) -> bytes:
        line = self.reader.read_line()
        assert line is not None, "guardian closed the control connection"
        return line

    def send(self, msg: dict[str, Any]) -> None:
        self.sock.sendall(P.encode(msg))

    def transition(self, src: str, dst: str, event: str, cause: str = "api") -> None:
        self.send({"type": "transition", "from_state": src, "to_state": dst, "event": event, "cause": cause})

    def heartbeat(self, seq: int) -> None:
        self.send({"type": "heartbeat", "seq": seq})

    def wait_message(self, timeout: float, ignore: frozenset[str] = frozenset({"alive"})) -> dict[str, Any] | None:
        """The guardian's next message not in ``ignore`` (its liveness beats), or None
        if none arrived within ``timeout``."""
        deadline = time.monotonic() + timeout
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.sock.settimeout(left)
                try:
                    line = self.reader.read_line()
                except TimeoutError:
                    return None
                assert line is not None, "guardian closed the control connection"
                msg = P.decode(line, P.TO_ROBOT["control"])
                if msg["type"] not in ignore:
                    return msg
        finally:
            self.sock.settimeout(WAIT)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> RawGuardianSession:
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class RawRunner:
    """A runner connection of a session: request/response, one request at a time."""

    def __init__(self, sock_path: str, robot: str, session: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(WAIT)
        self.sock.connect(sock_path)
        self.reader = P.LineReader(self.sock)
        self.claim = Claim()  # a runner passes its claim pipe with the hello
        socket.send_fds(self.sock, [P.encode({"type": "hello", "v": P.VERSION, "role": "runner", "robot": robot,
                                              "session": session})], [self.claim.read_fd])
        line = self.reader.read_line()
        assert line is not None, "guardian refused the runner connection"
        P.decode(line, {"welcome"})

    def disarm(self, request_id: int, timeout: float, entries: list[dict[str, Any]]) -> dict[str, Any]:
        self.claim.arm()  # this request's claim, for the guardian to take
        self.sock.sendall(P.encode({"type": "disarm", "id": request_id, "timeout": timeout, "entries": entries}))
        while True:  # an "accepted" acknowledgement may come first
            line = self.reader.read_line()
            assert line is not None, "guardian closed the runner connection"
            msg = P.decode(line, P.TO_ROBOT["runner"])
            if msg["type"] != "accepted":
                return msg

    def close(self) -> None:
        self.sock.close()
        self.claim.close()
