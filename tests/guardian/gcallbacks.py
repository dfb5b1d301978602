"""Disarm callbacks the guardian tests register (importable by reference).

Each writes one line to a FIFO the test holds open for reading, so the test waits on
the pipe (an event), never on a sleep.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Mapping
from typing import Any

from beambots.errors import Failed


def _tell(opts: Mapping[str, Any], word: str, extra: str = "") -> None:
    fd = os.open(opts["fifo"], os.O_WRONLY | os.O_NONBLOCK)
    try:
        line = f"{word} {opts.get('tag', '-')} {os.getpid()} {time.monotonic():.6f}"
        os.write(fd, (f"{line} {extra}" if extra else line).encode() + b"\n")
    finally:
        os.close(fd)


def mark(opts: Mapping[str, Any]) -> None:
    """Succeeds, after telling the FIFO which process ran it."""
    _tell(opts, "ran")


def fail(opts: Mapping[str, Any]) -> Failed:
    """Fails without raising (kind ``returned_error``)."""
    _tell(opts, "ran")
    return Failed("simulated: bus did not acknowledge")


def noop(opts: Mapping[str, Any]) -> None:
    """Does nothing (benchmarks)."""


class Servo:
    """A component-like class with a static disarm (the shape components use)."""

    @staticmethod
    def disarm(opts: Mapping[str, Any]) -> None:
        _tell(opts, "ran")

    def bound(self, opts: Mapping[str, Any]) -> None:  # an instance method: refused
        _tell(opts, "ran")


def raises(opts: Mapping[str, Any]) -> None:
    """Raises (kind ``exception``)."""
    _tell(opts, "ran")
    raise RuntimeError("simulated: servo bus unplugged")


def hang(opts: Mapping[str, Any]) -> None:
    """Outlives any short timeout (kind ``timeout``); returns after ``opts['seconds']``."""
    _tell(opts, "ran")
    time.sleep(opts["seconds"])


def gate(opts: Mapping[str, Any]) -> None:
    """Succeeds once the test lets it: tells the FIFO it started, then blocks until a
    line arrives on the FIFO ``opts['gate']`` (so the test acts while it runs)."""
    _tell(opts, "ran")
    with open(opts["gate"], "rb", buffering=0) as f:  # unbuffered: each caller takes one line
        f.readline()


# Set in the robot process when `block_here` started there (tests/guardian/lost_proc.py).
BLOCKED = threading.Event()


def block_here(opts: Mapping[str, Any]) -> None:
    """In process ``opts['pid']`` (the robot): say so and block for good, so the robot
    stays ``disarming`` until it is killed. Anywhere else (the guardian): like ``mark``."""
    if os.getpid() == opts["pid"]:
        BLOCKED.set()
        threading.Event().wait()
    _tell(opts, "ran")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except (OSError, IndexError):
        return False


def mark_runner_alone(opts: Mapping[str, Any]) -> None:
    """Like ``mark``, adding whether the guardian named in the file ``opts['guardian_pid']``
    (written by the test once it is known) is still a live process: a callback run
    in-process while that guardian could still wake up would be a second runner."""
    with open(opts["guardian_pid"]) as f:
        gpid = int(f.read())
    _tell(opts, "ran", f"guardian={'alive' if _alive(gpid) else 'gone'}")


def stop_in_guardian(opts: Mapping[str, Any]) -> None:
    """In process ``opts['pid']`` (the robot): like ``mark``. Anywhere else (the guardian):
    tell the FIFO, then SIGSTOP the whole process, so the guardian has accepted the
    request and started the callback, and never answers."""
    _tell(opts, "ran")
    if os.getpid() != opts["pid"]:
        # Sent to this thread, not the process: the kernel may hand a process-directed
        # SIGSTOP to another thread, and this one would return (and be answered) first.
        signal.pthread_kill(threading.get_ident(), signal.SIGSTOP)
