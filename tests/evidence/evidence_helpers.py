"""Public-surface helpers of the evidence tests: callbacks that block, threads that report.

Everything here goes through names a robot builder can use (``SafetyController``,
``safety``, ``Robot``); nothing reaches a private attribute (those few places live in
``evidence_internals.py``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

WAIT = 60.0  # bounds a broken run on a loaded 2-core machine; never reached when correct
PROBE = 0.5  # only gives a mutant the chance to show itself; no verdict on correct code depends on it


class Gated:
    """A disarm callback whose first ``n`` calls each block until released.

    ``started[i]`` is set when call ``i`` begins; ``release[i]`` lets it return.
    Calls past the first ``n`` return at once. ``done`` counts calls that returned.
    """

    def __init__(self, n: int = 1) -> None:
        self.started = [threading.Event() for _ in range(n)]
        self.release = [threading.Event() for _ in range(n)]
        self.calls = 0
        self.done = 0
        self._lock = threading.Lock()

    def __call__(self, opts: object) -> None:
        with self._lock:
            i = self.calls
            self.calls += 1
        if i < len(self.started):
            self.started[i].set()
            if not self.release[i].wait(WAIT):
                raise TimeoutError(f"gated callback call {i} was never released")
        with self._lock:
            self.done += 1

    def wait_started(self, i: int) -> None:
        assert self.started[i].wait(WAIT), f"disarm callback call {i} never started"

    def release_all(self) -> None:
        for e in self.release:
            e.set()


class Call:
    """Run ``fn(*args, **kwargs)`` on its own thread; keep its result or exception."""

    def __init__(self, fn: Callable[..., Any], *args: Any, name: str = "evidence-call", **kwargs: Any) -> None:
        self.result: Any = None
        self.error: BaseException | None = None
        self.returned = threading.Event()
        self._fn, self._args, self._kwargs = fn, args, kwargs
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.result = self._fn(*self._args, **self._kwargs)
        except BaseException as exc:  # the test inspects it
            self.error = exc
        finally:
            self.returned.set()

    def join(self) -> Any:
        """Wait for the call; re-raise its exception, else return its result."""
        self.thread.join(WAIT)
        assert not self.thread.is_alive(), "call did not return"
        if self.error is not None:
            raise self.error
        return self.result


class Events:
    """Collects events from any thread (a supervisor's ``on_event``); tests wait on them."""

    def __init__(self) -> None:
        self.items: list[object] = []
        self.cond = threading.Condition()

    def append(self, e: object) -> None:
        with self.cond:
            self.items.append(e)
            self.cond.notify_all()

    def wait_for(self, cls: type) -> list[object]:
        """Wait until an event of type ``cls`` arrived; returns every event so far."""
        with self.cond:
            assert self.cond.wait_for(lambda: any(isinstance(e, cls) for e in self.items), WAIT), self.items
            return list(self.items)


def noop(opts: object) -> None:
    """A disarm callback importable by reference (``evidence_helpers:noop``)."""
