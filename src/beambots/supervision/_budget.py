"""A restart budget shared by every supervisor of a subtree.

OTP counts restarts per supervisor, so a worker that crashes on every start, N
supervisors deep, needs ``(max_restarts + 1) ** N`` crashes inside every window before
the top of the tree gives up: with the default 3 in 5 s and a crash 0.1 s after each
start, a tree three deep never escalates at all. A :class:`RestartBudget` handed to
every supervisor of a subtree counts each restart granted ANYWHERE below its owner
as well: the first restart that overspends it makes the supervisor that asked fail
instead, and so does every ancestor in turn as its own restart is refused, so the
failure reaches the top within ``max_restarts + 1`` crashes whatever the depth
(docs/supervision.md "Bounded escalation").
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable

__all__ = ["RestartBudget"]


class RestartBudget:
    """A sliding-window restart counter that many supervisors charge (thread-safe).

    Args:
        name: names the budget in events and logs (the supervisor that owns it).
        max_restarts: restarts allowed within ``max_seconds``, this one included.
        max_seconds: the window, in seconds of ``clock``.
        clock: monotonic clock (tests pass a manual clock).

    Raises:
        ValueError: a budget below 0 or a window that is not a positive number.
    """

    def __init__(self, name: str, max_restarts: int, max_seconds: float, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if isinstance(max_restarts, bool) or not isinstance(max_restarts, int) or max_restarts < 0:
            raise ValueError(f"{name}: max_restarts must be an int >= 0, "
                             f"got {max_restarts!r}")
        if isinstance(max_seconds, bool) or not isinstance(max_seconds, (int, float)) \
                or math.isnan(max_seconds) or max_seconds <= 0:
            raise ValueError(f"{name}: max_seconds must be a number > 0, "
                             f"got {max_seconds!r}")
        self.name = name
        self.max_restarts = max_restarts
        self.max_seconds = float(max_seconds)
        self._clock = clock
        self._lock = threading.Lock()  # charged from every supervisor thread of the subtree
        self._restarts: collections.deque[float] = collections.deque()

    def __repr__(self) -> str:
        return (f"RestartBudget({self.name!r}, max_restarts={self.max_restarts}, "
                f"max_seconds={self.max_seconds})")

    def charge(self) -> int:
        """Count one restart (OTP ``add_restart``); return the count in the window.

        The restart is allowed while the returned count is at most ``max_restarts``.
        A refused restart is counted too, so a cascade that is refusing restarts keeps
        refusing them until the window has moved on.
        """
        with self._lock:
            now = self._clock()
            threshold = now - self.max_seconds
            while self._restarts and self._restarts[0] < threshold:
                self._restarts.popleft()
            self._restarts.append(now)
            return len(self._restarts)
