"""Supervision trees: the part of OTP that beambots' escalation model needs.

Layout:
- ``_child``: :class:`ChildSpec` (how to start/restart/stop a child), the :class:`Worker`
  protocol and the per-start :class:`WorkerContext`.
- ``_budget``: :class:`RestartBudget`, a sliding window shared by a whole subtree so
  that escalation needs a bounded number of crashes at any depth.
- ``_supervisor``: :class:`Supervisor` (strategies, sliding-window restart budget,
  ordered start/stop, monitors) and its one event-loop thread per supervisor.
- ``_events``: :class:`StopInfo` for monitors and the restart events given to
  ``on_event`` (the robot layer publishes them on ``("supervisor", ...)``).
- ``_census``: thread naming (``beambots-sup:``) and the census used by tests.

This layer knows nothing of robots or safety: the robot layer builds each robot's tree
from its definition with it, and the safety controller watches the topology supervisor
through :meth:`Supervisor.monitor`. See ``docs/supervision.md``.
"""

from ._budget import RestartBudget as RestartBudget
from ._census import THREAD_PREFIX as THREAD_PREFIX
from ._census import abandoned_threads as abandoned_threads
from ._census import supervision_threads as supervision_threads
from ._child import RESTART_TYPES as RESTART_TYPES
from ._child import ChildSpec as ChildSpec
from ._child import Restart as Restart
from ._child import Worker as Worker
from ._child import WorkerContext as WorkerContext
from ._events import CRASHED as CRASHED
from ._events import EXCEPTION as EXCEPTION
from ._events import MAX_RESTART_INTENSITY as MAX_RESTART_INTENSITY
from ._events import NORMAL as NORMAL
from ._events import SHUTDOWN as SHUTDOWN
from ._events import START_FAILED as START_FAILED
from ._events import ChildExited as ChildExited
from ._events import ChildRestarted as ChildRestarted
from ._events import ChildStarted as ChildStarted
from ._events import ChildTerminated as ChildTerminated
from ._events import StopInfo as StopInfo
from ._events import SupervisionEvent as SupervisionEvent
from ._events import SupervisorStopped as SupervisorStopped
from ._supervisor import STRATEGIES as STRATEGIES
from ._supervisor import ChildInfo as ChildInfo
from ._supervisor import MonitorHandle as MonitorHandle
from ._supervisor import Strategy as Strategy
from ._supervisor import Supervisor as Supervisor
from ._supervisor import SupervisorStartError as SupervisorStartError

__all__ = [
    "RestartBudget", "THREAD_PREFIX", "abandoned_threads", "supervision_threads",
    "RESTART_TYPES", "ChildSpec", "Restart", "Worker", "WorkerContext",
    "CRASHED", "EXCEPTION", "MAX_RESTART_INTENSITY", "NORMAL", "SHUTDOWN", "START_FAILED",
    "ChildExited", "ChildRestarted", "ChildStarted", "ChildTerminated", "StopInfo",
    "SupervisionEvent", "SupervisorStopped",
    "STRATEGIES", "ChildInfo", "MonitorHandle", "Strategy", "Supervisor",
    "SupervisorStartError",
]
