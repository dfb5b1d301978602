"""Real workers and synchronisation helpers for the supervision tests.

Nothing here fakes the supervisor: workers are real objects run on the supervisor's
real threads. Tests synchronise on conditions (never sleeps): every wait has a timeout
and fails loudly with what was seen so far.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from beambots.supervision import ChildSpec, StopInfo, Supervisor, WorkerContext
from beambots.testing import ManualClock as _ManualClock

WAIT = 10.0  # generous bound for a loaded 2-core machine; never reached when correct


class Boom(Exception):
    """The fault a test worker crashes with."""


class ManualClock(_ManualClock):
    """The restart window's clock (beambots.testing's), started where these tests expect."""

    def __init__(self, start: float = 1000.0) -> None:
        super().__init__(start)


class Journal:
    """Thread-safe append-only record that tests can wait on."""

    def __init__(self) -> None:
        self._items: list[Any] = []
        self._cond = threading.Condition()

    def append(self, item: Any) -> None:
        with self._cond:
            self._items.append(item)
            self._cond.notify_all()

    def snapshot(self) -> list[Any]:
        with self._cond:
            return list(self._items)

    def wait_for(self, predicate: Callable[[list[Any]], bool], what: str,
                 timeout: float = WAIT) -> list[Any]:
        with self._cond:
            if not self._cond.wait_for(lambda: predicate(self._items), timeout):
                raise AssertionError(f"timed out waiting for {what}; saw {self._items!r}")
            return list(self._items)

    def wait_count(self, item: Any, n: int, timeout: float = WAIT) -> list[Any]:
        return self.wait_for(lambda items: items.count(item) >= n,
                             f"{n} x {item!r}", timeout)

    def wait_type(self, cls: type, n: int = 1, timeout: float = WAIT,
                  where: Callable[[Any], bool] = lambda e: True) -> list[Any]:
        return self.wait_for(
            lambda items: sum(isinstance(i, cls) and where(i) for i in items) >= n,
            f"{n} x {cls.__name__}", timeout)

    def of_type(self, cls: type) -> list[Any]:
        return [i for i in self.snapshot() if isinstance(i, cls)]


class Workers:
    """Builds recording workers and lets a test crash the current incarnation of one.

    Records go to ``self.log`` as ``("start", id)``, ``("crash", id)``, ``("return", id)``
    and ``("stop", id)``; ``starts[id]`` counts calls of ``start``.
    """

    def __init__(self) -> None:
        self.log = Journal()
        self._lock = threading.Lock()
        self.current: dict[str, RecordingWorker] = {}
        self.starts: dict[str, int] = {}

    def spec(self, child_id: str, *, restart: str = "permanent", **kw: Any) -> ChildSpec:
        return ChildSpec(child_id, lambda: RecordingWorker(self), restart=restart, **kw)

    def _started(self, child_id: str, worker: RecordingWorker) -> None:
        with self._lock:
            self.current[child_id] = worker
            self.starts[child_id] = self.starts.get(child_id, 0) + 1
        self.log.append(("start", child_id))

    def crash(self, child_id: str, *, normal: bool = False) -> None:
        """Make the running incarnation of ``child_id`` raise (or return if ``normal``)."""
        with self._lock:
            worker = self.current.pop(child_id)
        worker.end(normal=normal)


class RecordingWorker:
    """Records its lifecycle; its run waits for stopping or for a test-ordered crash.

    A crash order sets the incarnation's own ``ctx.stopping`` after raising a flag:
    that wakes ``run`` without polling, and ``stopping`` is per incarnation.
    """

    def __init__(self, owner: Workers) -> None:
        self.owner = owner
        self.ctx: WorkerContext | None = None
        self.ending: str | None = None

    def start(self, ctx: WorkerContext) -> None:
        self.ctx = ctx
        self.owner._started(ctx.child_id, self)

    def run(self, ctx: WorkerContext) -> None:
        ctx.stopping.wait()
        if self.ending == "crash":
            self.owner.log.append(("crash", ctx.child_id))
            raise Boom(f"{ctx.child_id} fault")
        if self.ending == "return":
            self.owner.log.append(("return", ctx.child_id))

    def stop(self, ctx: WorkerContext) -> None:
        self.owner.log.append(("stop", ctx.child_id))

    def end(self, *, normal: bool) -> None:
        assert self.ctx is not None
        self.ending = "return" if normal else "crash"
        self.ctx.stopping.set()


class Monitor:
    """Collects StopInfo deliveries with the thread that delivered each."""

    def __init__(self) -> None:
        self.calls = Journal()

    def __call__(self, info: StopInfo) -> None:
        self.calls.append((info, threading.current_thread().name))

    def wait(self, timeout: float = WAIT) -> StopInfo:
        return self.calls.wait_for(lambda c: len(c) >= 1, "a monitor call", timeout)[0][0]

    @property
    def infos(self) -> list[StopInfo]:
        return [i for i, _ in self.calls.snapshot()]


def stop_all(*sups: Supervisor) -> None:
    for sup in sups:
        assert sup.stop(timeout=WAIT), f"{sup.name} did not stop"
