"""What supervisors tell the outside world: stop notices and restart events.

Plain frozen dataclasses so the robot layer can publish them as message payloads on
``("supervisor", ...)`` unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "NORMAL",
    "SHUTDOWN",
    "START_FAILED",
    "EXCEPTION",
    "MAX_RESTART_INTENSITY",
    "CRASHED",
    "StopInfo",
    "ChildStarted",
    "ChildExited",
    "ChildRestarted",
    "ChildTerminated",
    "SupervisorStopped",
    "SupervisionEvent",
]

#: A worker's ``run`` returned (or a child supervisor was stopped by someone else).
NORMAL = "normal"
#: A supervisor stopped because it was asked to (``stop()`` or its parent stopping it).
SHUTDOWN = "shutdown"
#: A child could not be started: its factory or ``start(ctx)`` raised, or a child
#: supervisor's own start failed.
START_FAILED = "start_failed"
#: A worker's ``run`` (or ``stop``) raised.
EXCEPTION = "exception"
#: A supervisor exhausted its restart budget (OTP's ``reached_max_restart_intensity``).
MAX_RESTART_INTENSITY = "reached_max_restart_intensity"
#: A supervisor's own thread failed unexpectedly (a bug); treated like exhaustion.
CRASHED = "crashed"


@dataclass(frozen=True)
class StopInfo:
    """How and why a supervisor stopped; given once to every monitor.

    Attributes:
        name: the supervisor's name.
        reason: ``"shutdown"`` when it was asked to stop, ``"reached_max_restart_intensity"``
            when its budget ran out, ``"crashed"`` on an internal failure.
        normal: True only for an orderly, requested stop. Budget exhaustion is a
            failure for every restart type (OTP would let a ``transient`` parent treat it
            as ``shutdown``; we do not, because a subtree that gave up is a fault).
        exc: the exception behind a failure (the last child crash), else None.
        child: id of the child whose exit exhausted the budget, when there is one.
    """

    name: str
    reason: str
    normal: bool
    exc: BaseException | None = None
    child: str | None = None


@dataclass(frozen=True)
class ChildStarted:
    """A child finished starting (a worker's ``start`` returned / a supervisor started).

    Attributes:
        supervisor: name of the supervisor.
        child: the child's id.
        incarnation: 0 for the first start, then one more per start of that child.
    """

    supervisor: str
    child: str
    incarnation: int


@dataclass(frozen=True)
class ChildExited:
    """A child ended on its own or failed to start (not when its supervisor stopped it).

    Attributes:
        supervisor: name of the supervisor.
        child: the child's id.
        reason: ``"normal"``, ``"exception"``, ``"start_failed"``, or a child supervisor's
            :attr:`StopInfo.reason`.
        normal: whether OTP would call the exit normal (decides transient restarts).
        exc: the exception, if any.
    """

    supervisor: str
    child: str
    reason: str
    normal: bool
    exc: BaseException | None = None


@dataclass(frozen=True)
class ChildRestarted:
    """A restart was granted by the budget (emitted before the children are restarted).

    Attributes:
        supervisor: name of the supervisor.
        child: id of the child whose exit caused the restart.
        reason: that exit's reason.
        restart_count: restarts inside the current window, this one included; the next
            exit that would push it past ``max_restarts`` stops the supervisor.
        max_restarts: the supervisor's budget.
        window_seconds: the sliding window (``max_seconds``).
    """

    supervisor: str
    child: str
    reason: str
    restart_count: int
    max_restarts: int
    window_seconds: float


@dataclass(frozen=True)
class ChildTerminated:
    """The supervisor stopped a child (for a restart strategy or its own shutdown).

    Attributes:
        supervisor: name of the supervisor.
        child: the child's id.
        abandoned: True when the child did not stop within its ``shutdown_timeout`` and
            its thread was left running (counted in ``Supervisor.abandoned_count``).
    """

    supervisor: str
    child: str
    abandoned: bool = False


@dataclass(frozen=True)
class SupervisorStopped:
    """The supervisor stopped; same facts as the :class:`StopInfo` its monitors get.

    Attributes:
        supervisor: name of the supervisor.
        reason: see :attr:`StopInfo.reason`.
        normal: see :attr:`StopInfo.normal`.
        exc: see :attr:`StopInfo.exc`.
        restart_count: restarts the supervisor performed in its lifetime.
    """

    supervisor: str
    reason: str
    normal: bool
    exc: BaseException | None = None
    restart_count: int = 0


SupervisionEvent = ChildStarted | ChildExited | ChildRestarted | ChildTerminated | SupervisorStopped
