"""A hand-made robot process for tests/guardian/test_guardian_hung.py: ``python
held_lock_robot.py SOCKET FIFO``. It opens a session (window and timeout 0.3 s),
registers ``gcallbacks.mark``, takes its own drive lock (as its in-process run
would), reports armed, says ``ready`` and stops itself (SIGSTOP): a robot stopped in
the middle of its own disarm run."""

from __future__ import annotations

import json
import os
import signal
import socket
import sys

from ghelpers import send_runner_hello

from beambots.guardian import _protocol as P
from beambots.guardian._claim import DriveLock


def main() -> None:
    path, fifo = sys.argv[1], sys.argv[2]
    lock = DriveLock.create()
    control = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    control.connect(path)
    socket.send_fds(control, [P.encode({"type": "hello", "v": P.VERSION, "role": "control", "robot": "r1",
                                        "window": 0.3, "timeout": 0.3})], [lock.fd])
    reader = P.LineReader(control)
    session = P.decode(reader.read_line() or b"", {"welcome"})["session"]
    runner = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    runner.connect(path)
    claim = send_runner_hello(runner, P.encode({"type": "hello", "v": P.VERSION, "role": "runner", "robot": "r1",
                                                "session": session}))
    replies = P.LineReader(runner)
    P.decode(replies.read_line() or b"", {"welcome"})
    runner.sendall(P.encode({"type": "register", "id": 1, "path": ["base", "a"], "callback": "gcallbacks:mark",
                             "opts": {"fifo": fifo, "tag": "a"}}))
    P.decode(replies.read_line() or b"", {"registered"})
    assert lock.acquire(0.0)  # its own disarm run holds it
    control.sendall(json.dumps({"type": "transition", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                                "cause": "api"}).encode() + b"\n")
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    os.kill(os.getpid(), signal.SIGSTOP)
    claim.close()


if __name__ == "__main__":
    main()
