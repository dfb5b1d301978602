"""Child specifications and the worker side of supervision.

A supervisor's children are described by :class:`ChildSpec`. The spec's ``start`` is a
factory called on every (re)start; it returns either a
:class:`~beambots.supervision.Supervisor` (not yet started) or a *worker*: any object with
``start(ctx)``, and optionally ``run(ctx)`` and ``stop(ctx)`` (the :class:`Worker`
protocol). Each worker incarnation gets a fresh :class:`WorkerContext`; the robot layer
subclasses it (``ChildSpec(context_class=...)``) and reads what it needs from ``extra``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

if TYPE_CHECKING:
    from ._supervisor import Supervisor

__all__ = ["RESTART_TYPES", "ChildSpec", "Restart", "Worker", "WorkerContext"]

Restart = Literal["permanent", "transient", "temporary"]

#: OTP restart types: ``permanent`` is always restarted, ``transient`` only after an
#: abnormal exit, ``temporary`` never.
RESTART_TYPES: tuple[str, ...] = ("permanent", "transient", "temporary")


class WorkerContext:
    """What a worker is given on each start.

    One context per incarnation: a restarted worker gets a new one (and a new
    ``stopping`` event), so a stale thread of an earlier incarnation can never be
    confused with the current one.

    Subclass it to add attributes (the robot layer adds ``options``, ``path``, ``robot``,
    ``register_disarm``) and pass the subclass as ``ChildSpec(context_class=...)``; the
    supervisor always calls it with the keyword arguments below.

    Attributes:
        child_id: the :attr:`ChildSpec.id` of this child.
        supervisor: the :class:`~beambots.supervision.Supervisor` that owns the worker.
        stopping: set when the worker must stop; ``run`` should return promptly
            (within the child's ``shutdown_timeout``) once it is set.
        incarnation: 0 for the first start of this child, then 1, 2, ... per restart.
        extra: read-only mapping given as ``ChildSpec(extra=...)``.
    """

    def __init__(self, *, child_id: str, supervisor: Supervisor, stopping: threading.Event,
                 incarnation: int, extra: Mapping[str, Any]) -> None:
        self.child_id = child_id
        self.supervisor = supervisor
        self.stopping = stopping
        self.incarnation = incarnation
        self.extra = extra

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(child_id={self.child_id!r}, "
                f"supervisor={self.supervisor.name!r}, incarnation={self.incarnation})")


@runtime_checkable
class Worker(Protocol):
    """A supervised unit of work that runs in its own thread.

    Only ``start`` is required. Every method runs on the worker's own thread, named
    ``beambots-sup:<supervisor>/<child id>``:

    - ``start(ctx)``: set up; the supervisor starts the next child only after it
      returns. Raising is a crash (counted against the restart budget).
    - ``run(ctx)`` (optional): the worker's loop. Returning is a *normal* exit (a
      permanent child is still restarted, a transient one is not); raising is a crash.
      Without ``run`` the worker stays up until ``ctx.stopping`` is set.
    - ``stop(ctx)`` (optional): clean-up, called after ``run`` ends for whatever reason,
      provided ``start`` succeeded. Raising is a crash unless the exit was already one.
    """

    def start(self, ctx: WorkerContext) -> None:
        """Set up the worker; runs on the worker's own thread."""


@dataclass(frozen=True)
class ChildSpec:
    """How a supervisor starts, restarts and stops one child.

    Attributes:
        id: unique among the supervisor's children; names the child in events, logs and
            its thread name.
        start: factory called on the supervisor's thread for every (re)start; returns a
            fresh, unstarted ``Supervisor`` or a worker (see :class:`Worker`). A factory
            that raises counts as a failed start.
        restart: ``"permanent"`` (default), ``"transient"`` or ``"temporary"`` (OTP).
        shutdown_timeout: seconds the child is given to stop once asked (a worker's
            thread to return after ``ctx.stopping`` is set; a supervisor child to stop its
            own children). Past it, a worker's thread is abandoned: counted, logged and
            reported as ``ChildTerminated(abandoned=True)``. ``None`` waits as long as it
            takes, which is what OTP recommends for supervisor children (their own
            children's timeouts already bound them).
        extra: mapping handed to the worker as ``ctx.extra`` (a read-only, shallow copy).
        context_class: :class:`WorkerContext` or a subclass, instantiated per worker start.

    Raises:
        ValueError: an empty id, an unknown restart type or a negative/NaN timeout.
        TypeError: ``start`` or ``context_class`` of the wrong kind.
    """

    id: str
    start: Callable[[], Any]
    restart: Restart = "permanent"
    shutdown_timeout: float | None = 2.0
    extra: Mapping[str, Any] = field(default_factory=dict)
    context_class: type[WorkerContext] = WorkerContext

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"ChildSpec id must be a non-empty str, got {self.id!r}")
        if not callable(self.start):
            raise TypeError(f"ChildSpec {self.id!r}: start must be a callable factory "
                            f"returning a Supervisor or a worker, got {self.start!r}")
        if self.restart not in RESTART_TYPES:
            raise ValueError(f"ChildSpec {self.id!r}: restart must be one of "
                             f"{', '.join(RESTART_TYPES)}; got {self.restart!r}")
        timeout = self.shutdown_timeout
        if timeout is not None and (isinstance(timeout, bool)
                                    or not isinstance(timeout, (int, float))
                                    or math.isnan(timeout) or timeout < 0):
            raise ValueError(f"ChildSpec {self.id!r}: shutdown_timeout must be None or a "
                             f"number of seconds >= 0, got {timeout!r}")
        if not (isinstance(self.context_class, type)
                and issubclass(self.context_class, WorkerContext)):
            raise TypeError(f"ChildSpec {self.id!r}: context_class must be WorkerContext or "
                            f"a subclass, got {self.context_class!r}")
        if not isinstance(self.extra, Mapping):
            raise TypeError(f"ChildSpec {self.id!r}: extra must be a mapping, "
                            f"got {type(self.extra).__name__}")
        # Frozen: copy so a caller mutating its dict later cannot change a running child.
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))
