"""A manual monotonic clock for deterministic timing tests (after trio's MockClock)."""

from __future__ import annotations

import threading
from collections.abc import Callable

__all__ = ["ManualClock"]


class ManualClock:
    """A monotonic clock that moves only when told to.

    Pass the instance wherever a ``clock=time.monotonic`` is accepted: calling it
    returns the current time. ``advance(dt)`` moves time forward and calls every
    listener added with :meth:`on_advance` (on the advancing thread, after the move),
    and wakes threads blocked in :meth:`wait_until`.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._cond = threading.Condition()
        self._listeners: list[Callable[[float], None]] = []

    def __call__(self) -> float:
        with self._cond:
            return self._now

    def advance(self, seconds: float) -> float:
        """Move the clock forward by ``seconds`` (>= 0) and return the new time."""
        if seconds < 0:
            raise ValueError(f"ManualClock.advance({seconds!r}): a monotonic clock cannot go back")
        with self._cond:
            self._now += seconds
            now = self._now
            listeners = list(self._listeners)
            self._cond.notify_all()
        for fn in listeners:
            fn(now)
        return now

    def on_advance(self, fn: Callable[[float], None]) -> None:
        """Call ``fn(now)`` after every :meth:`advance`."""
        with self._cond:
            self._listeners.append(fn)

    def wait_until(self, when: float, timeout: float | None = None) -> bool:
        """Block until the clock reaches ``when`` (real ``timeout`` seconds at most); True if it did."""
        with self._cond:
            return self._cond.wait_for(lambda: self._now >= when, timeout)

    def __repr__(self) -> str:
        return f"ManualClock(now={self._now!r})"
