"""Thread census: every thread the supervision layer creates is named and counted.

Every thread is named ``beambots-sup:<supervisor>`` (a supervisor's event loop) or
``beambots-sup:<supervisor>/<child id>`` (a worker), so a test can assert that none is
left after ``stop()``; threads abandoned past their ``shutdown_timeout`` are also listed
apart, because abandoning one is a deliberate, counted act (STYLE: every thread has an
owner that joins it or deliberately abandons it).
"""

from __future__ import annotations

import threading
import weakref
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ._supervisor import Supervisor

__all__ = ["THREAD_PREFIX", "supervision_threads", "abandoned_threads"]

#: Name prefix of every thread this layer starts.
THREAD_PREFIX = "beambots-sup:"

_abandoned: weakref.WeakSet[threading.Thread] = weakref.WeakSet()
_abandoned_lock = threading.Lock()

# The supervisor that owns the current thread (its event loop or one of its workers);
# used to refuse waits that would wait on the calling thread itself.
_local = threading.local()


def supervision_threads() -> list[threading.Thread]:
    """Return every live thread started by the supervision layer, abandoned ones included."""
    return [t for t in threading.enumerate()
            if t.name.startswith(THREAD_PREFIX) and t.is_alive()]


def abandoned_threads() -> list[threading.Thread]:
    """Return the live threads that were abandoned after their ``shutdown_timeout``."""
    with _abandoned_lock:
        return [t for t in _abandoned if t.is_alive()]


def _record_abandoned(thread: threading.Thread) -> None:
    with _abandoned_lock:
        _abandoned.add(thread)


def _set_owner(supervisor: Supervisor) -> None:
    _local.owner = supervisor


def _current_owner() -> Supervisor | None:
    return getattr(_local, "owner", None)
