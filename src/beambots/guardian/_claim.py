"""Who runs a disarm request: one byte in a pipe that the robot and the guardian both read.

A robot can SIGKILL a guardian it spawned before it runs a late request's callbacks
itself; a shared guardian (``beambots guardian`` serving several robots) is not its
to kill, so without an arbiter a stopped shared guardian that wakes up with the
request in its socket would drive the same hardware as the robot's in-process run.

The arbiter is the kernel: each runner connection carries a pipe (its read end passed
to the guardian with the hello, ``SCM_RIGHTS``) that holds exactly one byte while a
disarm request is outstanding on it. The guardian takes the byte before it says
``accepted`` and before any callback starts; a robot whose deadline passed takes it
before it runs the callbacks in-process. A read of one byte from a pipe is atomic,
so exactly one of them gets it, and the other knows it did not: the guardian drops
the request, the robot waits for the guardian's answer instead of running them too.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import stat
from typing import Any

__all__ = ["Claim", "take", "adopt"]

# One-byte reads and writes of a non-blocking pipe through libc with ctypes.PyDLL,
# which keeps the GIL: os.read/os.write release it around the syscall, and with
# CPU-bound threads in the robot getting it back costs a switch interval (5 ms) or
# more, on the disarm's path (the claim is re-armed before the report is returned).
try:
    _libc: Any = ctypes.PyDLL(None, use_errno=True)
    _read, _write = _libc.read, _libc.write
    for _f in (_read, _write):
        _f.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
        _f.restype = ctypes.c_ssize_t
except (OSError, AttributeError):  # pragma: no cover -- not glibc/musl: os.read/os.write below
    _read = _write = None


def take(fd: int) -> bool:
    """Take the claim byte from pipe ``fd`` without waiting: True when this caller got it.

    Raises:
        OSError: the read failed for another reason than an empty pipe.
    """
    if _read is None:  # pragma: no cover -- without glibc/musl
        try:
            return len(os.read(fd, 1)) == 1
        except BlockingIOError:
            return False
    buf = ctypes.create_string_buffer(1)
    n: int = _read(fd, buf, 1)
    if n < 0:
        err = ctypes.get_errno()
        if err == errno.EAGAIN:
            return False  # empty: the other side took it
        raise OSError(err, os.strerror(err))
    return n == 1  # 0: end of file, every writer gone (the robot ended): not ours either


def adopt(fd: int) -> None:
    """Check that ``fd`` (from a robot's hello) is a pipe, and make reads of it never wait.

    Raises:
        ValueError: it is not a pipe.
    """
    if not stat.S_ISFIFO(os.fstat(fd).st_mode):
        raise ValueError("the descriptor passed with the hello is not a pipe")
    fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)


class Claim:
    """The robot's end of a runner connection's claim pipe (both of its ends)."""

    def __init__(self) -> None:
        self.read_fd, self._write_fd = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)

    def arm(self) -> None:
        """Leave exactly one byte in the pipe: the next request's claim.

        Called when no request is outstanding on the connection (a new one, or one
        whose last disarm was answered), so nobody else is reading meanwhile; a byte
        left by a request the guardian answered without taking it is read first.
        """
        while take(self.read_fd):
            pass
        if _write is None:  # pragma: no cover -- without glibc/musl
            os.write(self._write_fd, b"\x01")
        elif _write(self._write_fd, b"\x01", 1) != 1:
            err = ctypes.get_errno()  # pragma: no cover -- one byte into our own empty pipe
            raise OSError(err, os.strerror(err))  # pragma: no cover

    def take(self) -> bool:
        """Take the outstanding request's claim: True when the guardian never took it
        (and now never will), False when the guardian has it."""
        return take(self.read_fd)

    def close(self) -> None:
        for fd in (self.read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:  # pragma: no cover -- close(2) of a pipe end we own does not fail
                pass
