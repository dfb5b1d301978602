"""The typed seams between the safety controller and the layers around it.

The controller executes one step of the generated machine at a time and calls out
only through these protocols (and :class:`~beambots.safety.ArmGate`, the
:class:`~beambots.safety.Runner` that runs callbacks):

* :class:`CommandLauncher`: the robot runtime's flagged arm/disarm commands, its
  pre-arm checks, and launching a command (a :class:`RoutedHandle`). Whether a request
  is routed, and everything routing decides, is :mod:`._routing`'s, in front of the
  engine; the command's handler then flips through it (``ctx.safety``).
* :class:`RobotHooks`: the two actions that need the robot runtime
  (``cancel_commands``) and its pre-arm checks.
* :class:`Recorder`: the journal. Records toward safety are queued (the disarm path
  never waits for a disk); the record of an arm is written durably before the arm
  takes effect.
* :class:`StateSync`: the guardian's view of the robot, told of every transition and
  (de)registration synchronously, before it is published.
* :class:`Launching` / :class:`Launched`: a runner that starts a disarm run at once
  and is waited on later, so the callbacks start before the bookkeeping.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from ._executor import DisarmReport, Entry

__all__ = ["CommandLauncher", "FlaggedCommand", "Launched", "Launching", "Pooled", "Recorder", "RobotHooks",
           "RoutedHandle", "StateSync"]


class FlaggedCommand(Protocol):
    """A robot's flagged arm or disarm command, as routing reads it."""

    @property
    def name(self) -> str:
        """The command's name (what :meth:`CommandLauncher.launch_routed` is given)."""
        ...

    @property
    def timeout(self) -> float | None:
        """How long a routed caller waits for the command (None: the caller's wait)."""
        ...

    @property
    def flips_first(self) -> bool:
        """(The disarm command only) its handler's ``run`` begins with the flip and
        nothing before it: the routed disarm makes that flip on the caller's thread."""
        ...


class RoutedHandle(Protocol):
    """A launched command as routing sees it: its outcome, and the bookkeeping of its
    flip (docs/design.md "The flow of a disarm request").

    The bookkeeping fields are written by :mod:`._routing` only, guarded by
    ``flip_lock``: the handler flips under it, and a routed caller that gives up marks
    the handle ``abandoned`` under it, so "failed before the flip" is decided once.
    The handle is born with them at admission, before a fast-path flip on the
    caller's thread can need them.
    """

    name: str
    #: Set when the command is cancelled (a disarm's ``cancel_commands``, a stop).
    cancelled: threading.Event
    flip_lock: threading.Lock
    #: The handler flipped the safety state.
    flipped: bool
    #: The routed caller gave up: a later arm must not happen.
    abandoned: bool
    #: Another request was already doing what the flip asked for.
    superseded: BaseException | None
    #: The flip itself was refused (a gate, a pre-arm check, the machine).
    refused: BaseException | None
    #: The routed request's cause (recorded by the flip) and disarm timeout.
    cause: str
    timeout: float | None
    #: The report of the disarm the handler ran (what the routed caller returns).
    report: DisarmReport | None
    #: The outcome of the flip made on the caller's thread before the command thread
    #: started (the fast path): ``(None,)`` or ``(exception,)``, for the handler's first
    #: ``ctx.safety.disarm()``.
    preflip: tuple[BaseException | None] | None

    def result(self, timeout: float | None = None) -> Any:
        """The handler's value; raises what it raised, or ``TimeoutError``."""
        ...

    def cancel(self) -> bool:
        """Ask the command to stop (sets ``cancelled``)."""
        ...


@runtime_checkable
class CommandLauncher(Protocol):
    """The robot runtime's side of routing: which commands are flagged, the pre-arm
    checks, and launching a command on its thread. The routing policy itself (what
    runs when, what a failure means, the routing events) is :mod:`._routing`'s."""

    @property
    def routed_arm_command(self) -> FlaggedCommand | None:
        """The flagged arm command: ``arm`` runs it instead of flipping (None: none)."""
        ...

    @property
    def routed_disarm_command(self) -> FlaggedCommand | None:
        """The flagged disarm command: ``disarm`` runs it instead of flipping (None: none)."""
        ...

    def prearm_blockers(self) -> Sequence[str]:
        """Every failing pre-arm check's reason (empty: all pass)."""
        ...

    def launch_routed(self, name: str, goal: dict[str, Any], *, cause: str, timeout: float | None,
                      first: bool) -> RoutedHandle:
        """Admit command ``name`` with ``goal`` and start it on its own thread.

        Runs on the routed caller's thread, never under a controller lock. With
        ``first`` (the fast path, docs/safety-runtime.md "The routed disarm's fast
        path") the handler is made and flipped on this thread, through its
        ``ctx.safety``, after admission and before its command thread exists.

        Raises:
            CommandRejected: the command was not admitted (its code says why).
        """
        ...


@runtime_checkable
class RobotHooks(Protocol):
    """The robot runtime's side of two actions and of the pre-arm checks."""

    def cancel_commands(self) -> None:
        """Action ``cancel_commands``: cancel running commands.

        Runs under the robot's write lock on the thread applying the transition: it
        may only set events, never wait on the controller.
        """
        ...

    def prearm_blockers(self) -> Sequence[str]:
        """Every failing pre-arm check's reason (empty: all pass).

        Runs on the arming thread outside every controller lock.
        """
        ...


@runtime_checkable
class Recorder(Protocol):
    """Where the controller's records go (the journal)."""

    def record(self, kind: str, robot: str, /, **fields: Any) -> None:
        """Queue one record; must return at once (it is called on the disarm path)."""
        ...

    def record_durably(self, kind: str, robot: str, /, **fields: Any) -> None:
        """Write one record and every record queued before it; return once durable.

        Called before an arm takes effect, outside every controller lock.

        Raises:
            Exception: the record could not be made durable (the arm is refused with
                ``journal_unavailable``).
        """
        ...


@runtime_checkable
class StateSync(Protocol):
    """The guardian's view of the robot (``transition``, ``registration``,
    ``deregistration`` and the other journal kinds)."""

    def record(self, kind: str, robot: str, /, **fields: Any) -> None:
        """Deliver one record synchronously; called under the robot's write lock,
        before the transition is published (so it must be bounded in time)."""
        ...


@runtime_checkable
class Pooled(Protocol):
    """A runner with a worker pool the controller warms per robot (the in-process
    executor; the guardian's runner has none)."""

    def warm_up(self) -> None:
        """A robot that uses the runner was added."""
        ...

    def cool_down(self) -> None:
        """A robot that used the runner is gone (the last one drains the pool)."""
        ...


@runtime_checkable
class Launched(Protocol):
    """A disarm run already under way (see :class:`Launching`)."""

    def wait(self) -> DisarmReport:
        """Block until every callback returned or its timeout passed; the run's report."""
        ...


@runtime_checkable
class Launching(Protocol):
    """A runner that can start a run now and be waited on later.

    The controller starts a transient disarm with :meth:`launch` the moment the state
    is committed, inside the write lock and before it tells the guardian's view,
    journals, logs or publishes anything, so the callbacks (or the guardian's request)
    leave before the bookkeeping; it then waits with :meth:`Launched.wait` outside the
    lock. ``launch`` must not block, log or take a lock another thread may hold long:
    it runs with the robot's write lock held.
    """

    def launch(self, robot: str, entries: Sequence[Entry], timeout: float) -> Launched:
        """Start running every entry's callback, each within ``timeout``; do not wait."""
        ...
