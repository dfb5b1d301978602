"""A deterministic scheduler for replaying chosen interleavings on the real code.

Threads of the real controller and robot runtime are paused at named points by
event-gated shims that a test installs: :class:`GatedLock` wraps a lock (the
controller's per-robot write lock, the robot runtime's own lock), :func:`gated`
wraps a callable (a disarm callback). The test then moves one actor at a time, exactly as a model trace does
(proofs/concurrency/): "A until its gate", "B to the end", "release A". Nothing
sleeps: every wait is on an event or on a condition of the threads themselves, and
the only bound (:data:`WAIT`) turns a schedule the code cannot follow into a
failure that names the step, instead of a hang.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import Any

# Upper bound on any single scheduling wait; reached only when the code cannot
# follow the schedule (a deadlock, or a point that is never reached).
WAIT = 60.0

_tick = threading.Event()  # never set: its wait() is the scheduler's polling pause


class ScheduleError(RuntimeError):
    """The real code could not follow the schedule (not an assertion about its outcome)."""


def wait_until(pred: Callable[[], bool], what: str) -> None:
    """Wait until ``pred()`` holds (polled on the threads' own state, not a guess)."""
    deadline = time.monotonic() + WAIT
    while not pred():
        if time.monotonic() > deadline:
            raise ScheduleError(f"scheduler: {what} did not happen within {WAIT} s")
        _tick.wait(0.0005)


class Gate:
    """A named point where one thread stops until the test releases it."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.reached = threading.Event()
        self._release = threading.Event()
        self.thread: threading.Thread | None = None

    def pause(self) -> None:
        self.thread = threading.current_thread()
        self.reached.set()
        if not self._release.wait(WAIT):
            raise ScheduleError(f"scheduler: gate {self.name!r} was never released")

    def release(self) -> None:
        self._release.set()

    def __repr__(self) -> str:
        return f"<Gate {self.name}>"


class GatedLock:
    """A lock that pauses chosen threads on their way in, before they acquire it.

    ``gate(rule, gate, nth=1)``: the ``nth`` acquisition by a thread for which
    ``rule(thread)`` holds pauses at ``gate`` (each rule fires once). Everything else is the wrapped
    lock's behaviour.
    """

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self._rules: list[list[Any]] = []  # [rule, gate, acquisitions left before the pause]
        self._guard = threading.Lock()

    def gate(self, rule: Callable[[threading.Thread], bool], gate: Gate, *, nth: int = 1) -> None:
        """Pause the ``nth`` acquisition by a thread matching ``rule`` at ``gate``."""
        with self._guard:
            self._rules.append([rule, gate, nth])

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        me = threading.current_thread()
        hit: Gate | None = None
        with self._guard:
            for rule in self._rules:
                if rule[0](me):
                    rule[2] -= 1
                    if rule[2] == 0:
                        hit = rule[1]
                        self._rules.remove(rule)
                    break
        if hit is not None:
            hit.pause()
        return self._inner.acquire(blocking, timeout)

    def release(self) -> None:
        self._inner.release()

    def locked(self) -> bool:
        return self._inner.locked()

    def __enter__(self) -> bool:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def gated(fn: Callable[..., Any], gate: Gate, rule: Callable[[threading.Thread], bool]) -> Callable[..., Any]:
    """``fn`` with a pause at ``gate`` the first time a thread matching ``rule`` calls it."""
    fired = threading.Lock()
    state = {"armed": True}

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with fired:
            hit = state["armed"] and rule(threading.current_thread())
            if hit:
                state["armed"] = False
        if hit:
            gate.pause()
        return fn(*args, **kwargs)

    return wrapper


def on(thread_of: Callable[[], threading.Thread | None]) -> Callable[[threading.Thread], bool]:
    """Rule: the thread is the one ``thread_of()`` names (an actor's, once started)."""
    return lambda t: t is thread_of()


def named(prefix: str) -> Callable[[threading.Thread], bool]:
    """Rule: the thread's name starts with ``prefix`` (the runtime's command threads)."""
    return lambda t: t.name.startswith(prefix)


class Actor:
    """One request of a schedule, on its own thread; keeps what the caller got."""

    def __init__(self, name: str, fn: Callable[[], Any]) -> None:
        self.name = name
        self._fn = fn
        self.value: Any = None
        self.exc: BaseException | None = None
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._body, name=f"replay:{name}", daemon=True)

    def _body(self) -> None:
        try:
            self.value = self._fn()
        except BaseException as exc:  # the test inspects it
            self.exc = exc
        finally:
            self.done.set()

    def start(self) -> Actor:
        self.thread.start()
        return self

    @property
    def code(self) -> str | None:
        """``None`` when the call returned, else the error's ``code`` (or its repr)."""
        if self.exc is None:
            return None
        return str(getattr(self.exc, "code", repr(self.exc)))

    def until(self, gate: Gate) -> None:
        """Let the actor run until something reaches ``gate``.

        Raises:
            ScheduleError: the actor ended first (the code no longer passes that point).
        """
        wait_until(lambda: gate.reached.is_set() or self.done.is_set(),
                   f"{self.name} reaching {gate.name!r}")
        if not gate.reached.is_set():
            raise ScheduleError(f"scheduler: {self.name} ended ({self.code or 'ok'}) before "
                                f"reaching {gate.name!r}")

    def to_end(self) -> None:
        if not self.done.wait(WAIT):
            raise ScheduleError(f"scheduler: {self.name} did not finish")
        self.thread.join(WAIT)

    def as_far_as_it_goes(self, within: frozenset[str] = frozenset()) -> None:
        """Run until the actor ends or parks in a wait (it waits for another actor).

        Args:
            within: names of functions one of which the wait must be inside (the
                point the schedule means), so a brief wait elsewhere on the way (a
                journal write) is not taken for it.
        """
        wait_until(lambda: self.done.is_set() or parked(self.thread, within),
                   f"{self.name} ending or parking")


def parked(thread: threading.Thread, within: frozenset[str] = frozenset()) -> bool:
    """True while ``thread`` waits on a condition, an event or a gate (inside one of
    the functions named in ``within``, when given)."""
    frame = sys._current_frames().get(thread.ident or -1)
    waits = (threading.Condition.wait.__code__, Gate.pause.__code__)
    waiting = False
    while frame is not None:
        waiting = waiting or frame.f_code in waits
        if waiting and (not within or frame.f_code.co_name in within):
            return True
        frame = frame.f_back
    return False
