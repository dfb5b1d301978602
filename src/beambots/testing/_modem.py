"""Modem control lines (RTS/DTR out, CTS/DSR/CD/RI in) for ptys.

A pty has no modem lines: pyserial's ``rts`` setter and ``cts`` getter fail with
ENOTTY. :func:`patch_modem_lines` substitutes the lowest layer pyserial uses for
them, ``fcntl.ioctl`` with TIOCMGET/TIOCMBIS/TIOCMBIC/TIOCMSET, for the ptys you
name, and keeps one line state per tty device (keyed by its device number, so a
second open of the same port sees the same lines, as on a real adapter). Every
other ioctl, and every other fd, goes to the real ``fcntl.ioctl``; pyserial's own
property code runs unchanged.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import struct
import termios
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["ModemLines", "patch_modem_lines"]

_BITS = {"rts": termios.TIOCM_RTS, "dtr": termios.TIOCM_DTR, "cts": termios.TIOCM_CTS,
         "dsr": termios.TIOCM_DSR, "cd": termios.TIOCM_CAR, "ri": termios.TIOCM_RNG}
_REQUESTS = {termios.TIOCMGET, termios.TIOCMBIS, termios.TIOCMBIC, termios.TIOCMSET}


class ModemLines:
    """Line states of the patched ptys; ``set(port, cts=False)``, ``get(port, "rts")``."""

    def __init__(self) -> None:
        self._state: dict[int, int] = {}
        self._cond = threading.Condition()

    def add(self, port: str, **lines: bool) -> None:
        """Give ``port`` (a tty path) modem lines, all low except those set here."""
        with self._cond:
            self._state[os.stat(port).st_rdev] = 0
        self.set(port, **lines)

    def set(self, port: str, **lines: bool) -> None:
        """Drive lines of ``port`` (the far end does this for CTS/DSR/CD/RI)."""
        rdev = os.stat(port).st_rdev
        with self._cond:
            bits = self._state[rdev]
            for name, on in lines.items():
                bits = bits | _BITS[name] if on else bits & ~_BITS[name]
            self._state[rdev] = bits
            self._cond.notify_all()

    def get(self, port: str, line: str) -> bool:
        """Current state of one line of ``port``."""
        with self._cond:
            return bool(self._state[os.stat(port).st_rdev] & _BITS[line])

    def wait_for(self, port: str, line: str, value: bool, timeout: float = 10.0) -> bool:
        """Wait until ``line`` of ``port`` is ``value``; False on timeout."""
        rdev = os.stat(port).st_rdev
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._state[rdev] & _BITS[line]) == value, timeout)

    def _ioctl(self, real: Any, fd: Any, request: int, arg: Any = 0, *rest: Any) -> Any:
        if request in _REQUESTS and isinstance(fd, int):
            rdev = os.fstat(fd).st_rdev
            with self._cond:
                if rdev in self._state:
                    bits = self._state[rdev]
                    if request == termios.TIOCMGET:
                        return struct.pack("I", bits)
                    (value,) = struct.unpack("I", arg)
                    if request == termios.TIOCMBIS:
                        bits |= value
                    elif request == termios.TIOCMBIC:
                        bits &= ~value
                    else:
                        bits = value
                    self._state[rdev] = bits
                    self._cond.notify_all()
                    return arg
        return real(fd, request, arg, *rest)


@contextlib.contextmanager
def patch_modem_lines(*ports: str) -> Iterator[ModemLines]:
    """Emulate modem lines on ``ports`` (tty paths, e.g. a simulator's ``.port``) in the block."""
    lines = ModemLines()
    for p in ports:
        lines.add(p)
    real = fcntl.ioctl

    def ioctl(fd: Any, request: int, arg: Any = 0, *rest: Any) -> Any:
        return lines._ioctl(real, fd, request, arg, *rest)

    fcntl.ioctl = ioctl  # type: ignore[assignment]
    try:
        yield lines
    finally:
        fcntl.ioctl = real  # type: ignore[assignment]
