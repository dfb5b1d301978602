"""Disarm callbacks the guardian tests register (importable by reference).

Each writes one line to a FIFO the test holds open for reading, so the test waits on
the pipe (an event), never on a sleep.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from typing import Any

from beambots.errors import Failed


def _tell(opts: Mapping[str, Any], word: str) -> None:
    fd = os.open(opts["fifo"], os.O_WRONLY | os.O_NONBLOCK)
    try:
        os.write(fd, f"{word} {opts.get('tag', '-')} {os.getpid()} {time.monotonic():.6f}\n".encode())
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
    with open(opts["gate"], "rb") as f:
        f.readline()
