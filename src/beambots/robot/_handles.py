"""Command handles: the caller's view of a running command."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..safety import DisarmReport


class CommandHandle:
    """A running (or finished) command.

    ``result(timeout)`` returns the handler's value or raises its exception;
    ``done()``; ``cancel()`` asks the handler to stop (sets ``ctx.cancelled``).
    """

    def __init__(self, name: str, *, cause: str = "command", timeout: float | None = None) -> None:
        self.name = name
        self.cancelled = threading.Event()
        self._done = threading.Event()
        self._value: Any = None
        self._exc: BaseException | None = None
        # Routing bookkeeping (docs/design.md "The flow of a disarm request"): the
        # fields of beambots.safety.RoutedHandle, written only by the safety layer's
        # routing (safety/_routing.py), guarded by `flip_lock`: the handler flips under
        # it, and a routed caller that gives up marks the handle abandoned under it, so
        # "failed before the flip" is decided exactly once. They live on the handle,
        # not on an object of their own, because the handle is the one thing the
        # routed caller, the fast-path flip on the caller's thread and the command
        # thread all hold from admission on: a second object would have to be made
        # and handed through the launch on the disarm path for no gain.
        self.flip_lock = threading.Lock()
        self.flipped = False      # the handler flipped the safety state
        self.abandoned = False    # the routed caller gave up: a later arm must not happen
        self.superseded: BaseException | None = None  # another request was already doing it
        self.refused: BaseException | None = None  # the flip itself was refused (gate, pre-arm, machine)
        # A routed request's cause (recorded by the flip) and disarm timeout, and the
        # report of the disarm the handler ran (what the routed caller returns).
        self.cause = cause
        self.timeout = timeout
        self.report: DisarmReport | None = None
        # The outcome of the flip a routed disarm made on the caller's thread before
        # the command thread started (a ``flips_first`` handler): ``(None,)`` or
        # ``(exception,)``, handed to the handler's first ``ctx.safety.disarm()``.
        self.preflip: tuple[BaseException | None] | None = None

    def _finish(self, value: Any = None, exc: BaseException | None = None) -> None:
        self._value, self._exc = value, exc
        self._done.set()

    def done(self) -> bool:
        """True once the handler has returned or raised."""
        return self._done.is_set()

    def cancel(self) -> bool:
        """Ask the command to stop; returns False if it had already finished."""
        if self._done.is_set():
            return False
        self.cancelled.set()
        return True

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def result(self, timeout: float | None = None) -> Any:
        """The handler's return value.

        Raises:
            TimeoutError: the command did not finish within ``timeout`` seconds (it keeps running).
            Exception: whatever the handler raised.
        """
        if not self._done.wait(timeout):
            raise TimeoutError(f"command {self.name!r} did not finish within {timeout} s")
        if self._exc is not None:
            raise self._exc
        return self._value

    def exception(self, timeout: float | None = None) -> BaseException | None:
        if not self._done.wait(timeout):
            raise TimeoutError(f"command {self.name!r} did not finish within {timeout} s")
        return self._exc

    def __repr__(self) -> str:
        state = "done" if self.done() else ("cancelling" if self.cancelled.is_set() else "running")
        return f"<CommandHandle {self.name} {state}>"
