"""The in-process disarm executor: runs every callback of a disarm at once.

docs/safety-runtime.md ("How the executor is fast"): all callbacks start at once (no cap from the core
count), each with its own timeout; the disarm returns within timeout + a few ms even
when callbacks hang; every failure names its path and kind.

How "at once" is kept cheap. Starting a fresh thread costs ~100 us on the project
machine (``bench/bench_disarm.py``), so 100 fresh threads alone would take ~10 ms
against a 650 us goal. Instead the executor keeps warm parked workers and a shared
queue of the run's calls. Whoever dequeues a call first wakes (or, if none is idle,
spawns) one more worker when calls remain, so the pick-up chain never waits for a
call to *finish*: a slow or hung callback holds only its own worker while the next
worker takes the next call. No-op callbacks drain through a handful of workers
without waking a hundred threads. The pool grows without limit when callbacks
block; idle workers beyond ``max_idle`` exit.

A worker whose callback outlived its run's deadline is abandoned: the run reports
``timeout``, the executor counts it and logs CRITICAL, and when (if) the callback
ever returns the worker exits instead of rejoining the pool, so a thread that hung
once is never reused (every thread has an owner that joins it or deliberately abandons it).
"""

from __future__ import annotations

import _thread
import collections
import logging
import operator
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, cast

from beambots.errors import Failed

__all__ = ["CallbackResult", "DisarmReport", "Entry", "ThreadExecutor", "Runner",
           "RETURNED_ERROR", "EXCEPTION", "TIMEOUT", "describe"]

_log = logging.getLogger("beambots.safety.executor")

RETURNED_ERROR = "returned_error"
EXCEPTION = "exception"
TIMEOUT = "timeout"

Path = tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Entry:
    """One registered disarm callback: ``disarm(opts)`` for component ``path``."""

    path: Path
    disarm: Callable[[Mapping[str, Any]], object]
    opts: Mapping[str, Any]


class CallbackResult(NamedTuple):
    """How one callback of a disarm ended (immutable).

    A named tuple rather than a frozen dataclass: one is made per callback on the
    disarm path, and a tuple is made in a third of the time (docs/benchmarks.md,
    fan-out).

    Attributes:
        path: the component path it was registered under.
        ok: True when it returned None in time.
        kind: None when ok, else ``"returned_error"``, ``"exception"`` or ``"timeout"``.
        detail: human-readable detail ("" when ok).
        seconds: how long it ran (on the executor's clock); for a timeout, how long
            the run waited for it.
    """

    path: Path
    ok: bool
    kind: str | None
    detail: str
    seconds: float


@dataclass(frozen=True, slots=True)
class DisarmReport:
    """Result of one disarm run, in registration order.

    Attributes:
        robot: the robot's name.
        timeout: the per-callback timeout used.
        results: one :class:`CallbackResult` per callback.
        seconds: wall time of the whole run on the executor's clock.
    """

    robot: str
    timeout: float
    results: tuple[CallbackResult, ...] = ()
    seconds: float = 0.0
    abandoned: tuple[Path, ...] = field(default=())

    @property
    def ok(self) -> bool:
        """True when every callback succeeded (vacuously true with none)."""
        return all(map(_OK, self.results))  # C-level loop: read several times per disarm

    @property
    def failures(self) -> list[tuple[Path, str, str]]:
        """``(path, kind, detail)`` of every failed callback, as ``DisarmFailed`` carries."""
        return [(r.path, r.kind, r.detail) for r in self.results if not r.ok]  # type: ignore[misc]


_OK = operator.attrgetter("ok")


class Runner(Protocol):
    """What the controller needs from an executor; the guardian provides another."""

    def run(self, robot: str, entries: Sequence[Entry], timeout: float) -> DisarmReport: ...


def classify(value: object) -> tuple[str | None, str]:
    """Map a callback's return value to ``(kind, detail)``; kind None means success.

    ``None`` is success. ``Failed(reason)`` is the official failure
    (``returned_error``, detail = reason). Any other value is ALSO a
    ``returned_error``: a callback returning ``False`` or an error code must never
    report the hardware safe (invariant ``failed_callbacks_end_in_error``).
    """
    if value is None:
        return None, ""
    if isinstance(value, Failed):
        return RETURNED_ERROR, describe(value.reason, str)
    return RETURNED_ERROR, f"returned {describe(value, repr)}; a disarm callback must return None or Failed(reason)"


def describe(value: object, how: Callable[[object], str] = str) -> str:
    """``how(value)`` (``str`` or ``repr``), never raising.

    A callback's exception or return value is the user's object: its ``__str__`` or
    ``__repr__`` may itself raise, and a report that cannot be written must still be
    written (as the type's name and what went wrong) rather than take down the worker
    or the caller that was describing it.
    """
    try:
        text = how(value)
        if isinstance(text, str):
            return text
        problem = f"returned {type(text).__name__}"
    except BaseException as exc:  # noqa: BLE001 - any failure to describe is reported, not raised
        problem = f"raised {type(exc).__name__}"
    return f"<{type(value).__name__} object; its {how.__name__}() {problem}>"


class _Run:
    """Book-keeping of one disarm run, shared by the caller and the workers."""

    __slots__ = ("robot", "entries", "results", "remaining", "lock", "cond", "finalized", "deadline",
                 "started", "clock", "late", "on_settled")

    def __init__(self, robot: str, entries: Sequence[Entry], deadline: float, started: float,
                 clock: Callable[[], float]) -> None:
        self.robot = robot
        self.entries = entries
        self.results: list[CallbackResult | None] = [None] * len(entries)
        self.remaining = len(entries)
        # Workers take the plain lock (a C-level context manager, cheaper per call
        # than the condition's); the waiter waits on the condition over that lock.
        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self.finalized = False
        self.deadline = deadline
        self.started = started
        self.clock = clock
        # Callbacks abandoned at the deadline and not returned yet (a late one still
        # drives the hardware), and what to call once every callback of the run has
        # returned (LaunchedRun.when_settled). Counted apart from `remaining`, so the
        # common path (nothing late, nobody asking) costs nothing more.
        self.late = 0
        self.on_settled: Callable[[], None] | None = None


class _Call:
    """One queued callback of a run; executed by a worker."""

    __slots__ = ("run", "index")

    def __init__(self, run: _Run, index: int) -> None:
        self.run = run
        self.index = index

    def execute(self) -> bool:
        """Run the callback; return False when the run had already given up on it."""
        run = self.run
        entry = run.entries[self.index]
        clock = run.clock
        t0 = clock()
        try:
            value = entry.disarm(entry.opts)
            kind, detail = (None, "") if value is None else classify(value)  # the common case without a call
        except BaseException as exc:  # noqa: BLE001 - even SystemExit in a callback is a failure
            kind, detail = EXCEPTION, f"{type(exc).__name__}: {describe(exc)}"
            _log.error("disarm callback %s of robot %r raised", "/".join(entry.path), run.robot,
                       exc_info=True)
        t1 = clock()
        settled = None
        with run.lock:
            if run.finalized:
                late = True
                run.late -= 1
                if run.late == 0:
                    settled = run.on_settled
            else:
                late = False
                if t1 > run.deadline:
                    # Finished, but after its own timeout: the bound was broken, so it
                    # counts as a timeout (conservative: never report late hardware safe).
                    kind, detail = TIMEOUT, (f"returned after {t1 - t0:.3f} s, over its "
                                             f"{run.deadline - run.started:g} s timeout")
                run.results[self.index] = CallbackResult(entry.path, kind is None, kind, detail,
                                                         t1 - t0)
                run.remaining -= 1
                if run.remaining == 0:
                    run.cond.notify_all()
                    settled = run.on_settled
        if late:
            _log.warning("abandoned disarm callback %s of robot %r returned after %.3f s; "
                         "its thread exits", "/".join(entry.path), run.robot, t1 - t0)
        if settled is not None:
            try:
                settled()
            except Exception:  # noqa: BLE001 - the worker must outlive whatever its run's owner asked
                _log.error("disarm run of robot %r: its settled hook failed", run.robot, exc_info=True)
        return not late


class LaunchedRun:
    """A run of :meth:`ThreadExecutor.launch` under way; :meth:`wait` once for its report."""

    __slots__ = ("_executor", "_run", "_timeout")

    def __init__(self, executor: ThreadExecutor, run: _Run, timeout: float) -> None:
        self._executor = executor
        self._run = run
        self._timeout = timeout

    def wait(self) -> DisarmReport:
        """Block until every callback returned or its timeout passed (abandoning the late)."""
        return self._executor._wait(self._run, self._timeout)

    def when_settled(self, fn: Callable[[], None]) -> None:
        """Call ``fn`` once every callback of the run has returned, the abandoned ones
        included (now, on this thread, when they all have; else on the thread of the
        last to return). Once per run."""
        run = self._run
        with run.lock:
            if run.late if run.finalized else run.remaining:
                run.on_settled = fn
                return
        fn()


class ThreadExecutor:
    """Default :class:`Runner`: callbacks on warm, growable worker threads.

    Args:
        clock: monotonic clock for timeouts and durations (injectable in tests; the
            wait re-reads it at least every ``poll`` seconds so a manual clock works).
        warm: workers to pre-spawn on :meth:`warm_up`.
        max_idle: idle workers kept parked after a run; extra ones exit.
        poll: longest single wait between clock reads while callbacks are pending.

    Attributes:
        abandoned: count of callbacks whose thread was abandoned after a timeout.
        abandoned_paths: ``(robot, path)`` of each, oldest first.
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic, warm: int = 32,
                 max_idle: int = 1024, poll: float = 0.05) -> None:
        self._clock = clock
        self._warm = warm
        self._max_idle = max_idle
        self._poll = poll
        self._lock = threading.Lock()
        self._queue: collections.deque[_Call] = collections.deque()
        self._idle: list[_thread.LockType] = []  # parking locks of idle workers (held = parked)
        self._pending = 0  # workers woken or spawned that have not dequeued yet
        self._threads = 0
        self.abandoned = 0
        self.abandoned_paths: list[tuple[str, Path]] = []
        self._warmed = False
        self._users = 0        # robots (across controllers) that may call run()
        self._busy = 0         # workers inside a callback right now (hung ones included)
        self._draining = False  # no user left: idle workers exit instead of parking
        self._changed = threading.Condition(self._lock)

    # -- pool ---------------------------------------------------------------
    @property
    def threads(self) -> int:
        """Live worker threads (idle, busy and abandoned-but-still-blocked)."""
        return self._threads

    @property
    def idle(self) -> int:
        return len(self._idle)

    def warm_up(self) -> None:
        """A robot was added: pre-spawn ``warm`` parked workers if none are warm yet.

        Paired with :meth:`cool_down` when the robot goes; the first user warms the
        pool and the last one drains it, so no worker outlives the last robot.
        """
        with self._lock:
            self._users += 1
            self._draining = False
            if self._warmed:
                return
            self._warmed = True
            n = max(0, self._warm - len(self._idle))
        for _ in range(n):
            park = _thread.allocate_lock()
            park.acquire()
            with self._lock:
                self._idle.append(park)
            self._spawn(park, parked=True)

    def cool_down(self, timeout: float = 2.0) -> None:
        """A robot went: when it was the last, idle workers exit and are waited for.

        Workers still inside a callback (a hung one, abandoned by its run) cannot be
        joined; they exit when their callback returns. Waits at most ``timeout``.
        """
        with self._lock:
            self._users = max(0, self._users - 1)
            if self._users:
                return
            self._draining = True
            self._warmed = False
            parks, self._idle = self._idle, []
            self._pending += len(parks)
        for park in parks:
            park.release()
        deadline = time.monotonic() + timeout
        with self._changed:
            while self._draining and self._threads > self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    _log.warning("disarm executor: %d idle worker(s) still running after %.1f s",
                                 self._threads - self._busy, timeout)
                    break
                self._changed.wait(left)

    def _spawn(self, park: _thread.LockType, *, parked: bool) -> None:
        with self._lock:
            self._threads += 1
        t = threading.Thread(target=self._worker, args=(park, parked),
                             name="beambots-disarm-worker", daemon=True)
        try:
            t.start()
        except BaseException:
            with self._lock:
                self._threads -= 1
                self._changed.notify_all()
            raise

    def _signal_one(self) -> None:
        """Wake an idle worker or spawn one; the caller has counted it in _pending."""
        with self._lock:
            park = self._idle.pop() if self._idle else None
        if park is not None:
            park.release()
        else:
            park = _thread.allocate_lock()
            park.acquire()
            try:
                self._spawn(park, parked=False)
            except BaseException:
                with self._lock:
                    self._pending -= 1  # nobody is coming: the next launch must signal again
                raise

    def _worker(self, park: _thread.LockType, parked: bool) -> None:
        fresh = not parked
        # Bound once: this loop runs once per callback of every run (never rebound).
        lock, queue = self._lock, self._queue
        try:
            while True:
                if parked:
                    park.acquire()  # parked until _signal_one releases it
                    fresh = True
                    parked = False
                with lock:
                    if fresh:
                        self._pending -= 1
                        fresh = False
                    if not queue:
                        if self._draining or len(self._idle) >= self._max_idle:
                            return
                        self._idle.append(park)
                        parked = True
                        continue
                    call = queue.popleft()
                    chain = bool(queue) and self._pending == 0
                    if chain:
                        self._pending += 1
                    self._busy += 1
                if chain:
                    # Before running our call: someone else takes the next one, so a
                    # hanging callback never delays the start of another.
                    try:
                        self._signal_one()
                    except Exception:  # noqa: BLE001 - no thread to start: this one still runs its call
                        _log.error("could not start another disarm worker; the queued callbacks wait for this one",
                                   exc_info=True)
                try:
                    reusable = call.execute()
                finally:
                    with lock:
                        self._busy -= 1
                if not reusable:
                    return  # abandoned once: never reused
        finally:
            with self._lock:
                self._threads -= 1
                self._changed.notify_all()

    # -- runs ---------------------------------------------------------------
    def run(self, robot: str, entries: Sequence[Entry], timeout: float) -> DisarmReport:
        """Run every entry's ``disarm(opts)`` concurrently, each within ``timeout``.

        Returns within ``timeout`` plus a few ms whatever the callbacks do. Runs on the
        caller's thread (it only waits); callbacks run on executor workers.

        Returns:
            The :class:`DisarmReport`; failures are in ``report.failures``.
        """
        return self.launch(robot, entries, timeout).wait()

    def launch(self, robot: str, entries: Sequence[Entry], timeout: float) -> LaunchedRun:
        """Start every entry's callback now and return at once; ``.wait()`` gives the report.

        Queues the calls and wakes one parked worker (the pick-up chain does the rest),
        so the controller can launch inside its write lock before any bookkeeping.
        """
        clock = self._clock
        started = clock()
        entries = tuple(entries)
        run = _Run(robot, entries, started + timeout, started, clock)
        if entries:
            calls = [_Call(run, i) for i in range(len(entries))]
            with self._lock:
                self._queue.extend(calls)
                signal = self._pending == 0
                if signal:
                    self._pending += 1
            if signal:
                try:
                    self._signal_one()
                except Exception as exc:  # noqa: BLE001 - e.g. RLIMIT_NPROC: fail those calls, strand none
                    self._strand(run, calls, exc)
        return LaunchedRun(self, run, timeout)

    def _strand(self, run: _Run, calls: list[_Call], exc: Exception) -> None:
        """No worker could be started for ``calls``: take back those still queued and
        report them failed now (left queued, nothing might ever run them, and their run
        would never settle)."""
        with self._lock:
            taken_back = []
            for call in calls:
                try:
                    self._queue.remove(call)
                except ValueError:
                    continue  # a worker already has it
                taken_back.append(call)
        detail = f"no disarm worker thread could be started: {type(exc).__name__}: {exc}"
        _log.critical("robot %r: %s; %d disarm callbacks not run", run.robot, detail, len(taken_back))
        with run.lock:
            for call in taken_back:
                entry = run.entries[call.index]
                run.results[call.index] = CallbackResult(entry.path, False, EXCEPTION, detail, 0.0)
                run.remaining -= 1
            if run.remaining == 0:
                run.cond.notify_all()

    def _wait(self, run: _Run, timeout: float) -> DisarmReport:
        """Wait for a launched run: every callback returned or the deadline passed."""
        robot, entries, clock, started = run.robot, run.entries, run.clock, run.started
        if not entries:
            return DisarmReport(robot, timeout, (), 0.0)
        abandoned: list[Path] = []
        with run.cond:
            while run.remaining:
                now = clock()
                if now >= run.deadline:
                    break
                run.cond.wait(min(run.deadline - now, self._poll))
            run.finalized = True
            run.late = run.remaining  # abandoned: each still counts until it returns
            end = clock()
            if run.remaining:
                for i, r in enumerate(run.results):
                    if r is None:
                        path = entries[i].path
                        run.results[i] = CallbackResult(
                            path, False, TIMEOUT, f"did not return within {timeout:g} s",
                            end - started)
                        abandoned.append(path)
        if abandoned:
            with self._lock:
                self.abandoned += len(abandoned)
                self.abandoned_paths.extend((robot, p) for p in abandoned)
            for p in abandoned:
                _log.critical("disarm callback %s of robot %r did not return within %g s; its "
                              "thread is abandoned and the hardware may not be safe",
                              "/".join(p), robot, timeout)
        results = cast("tuple[CallbackResult, ...]", tuple(run.results))  # every slot is filled by now
        return DisarmReport(robot, timeout, results, end - started, tuple(abandoned))
