"""The safety runtime: per-robot safety state, disarm registry, executor, shutdown.

Layout (docs/design.md "Layers"):

* ``_controller`` — :class:`SafetyController`: owns each robot's state, executes the
  generated machine (``beambots._generated``) one step at a time, publishes
  transitions; reads take no lock.
* ``_seams`` — the protocols it calls out through: :class:`Router`,
  :class:`RobotHooks`, :class:`Recorder` (journal), :class:`StateSync` (guardian).
* ``_gates`` — :class:`ArmGate` / :class:`Blocker`: outside parts refusing an arm.
* ``_registry`` — disarm callbacks keyed by (robot, component path).
* ``_executor`` — :class:`ThreadExecutor`: every callback of a disarm at once, each
  under its own timeout; :class:`DisarmReport`.
* ``_shutdown`` — process-wide atexit and SIGTERM/SIGINT hooks.

The module-level functions below are the public surface; they act on
``robot.safety_controller`` when ``robot`` is an object that has one, else on the
process-wide :func:`default_controller`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

from beambots._generated import FAULT_STATES, OPERATIONAL_STATES, TRANSIENT_STATES
from beambots._generated import ROUTING_EVENTS as ROUTING_EVENTS
from beambots._generated import RejectCode as RejectCode
from beambots._generated import SafetyState as SafetyState

from ._controller import CAUSES as CAUSES
from ._controller import STATE_INDEX as _STATE_INDEX
from ._controller import SafetyController as SafetyController
from ._executor import CallbackResult as CallbackResult
from ._executor import DisarmReport as DisarmReport
from ._executor import Entry as Entry
from ._executor import Runner as Runner
from ._executor import ThreadExecutor as ThreadExecutor
from ._gates import ArmGate as ArmGate
from ._gates import Blocker as Blocker
from ._seams import Recorder as Recorder
from ._seams import RobotHooks as RobotHooks
from ._seams import Router as Router
from ._seams import StateSync as StateSync

__all__ = [
    "SafetyState", "SafetyController", "ThreadExecutor", "Runner", "Entry", "CallbackResult",
    "DisarmReport", "CAUSES", "ROUTING_EVENTS", "RejectCode", "ArmGate", "Blocker", "Router", "RobotHooks",
    "Recorder", "StateSync", "default_controller",
    "arm", "disarm", "force_disarm", "state", "is_armed", "in_error", "is_disarming",
    "register", "report_error", "arm_blockers",
]

# Built eagerly (cheap: dicts and locks); its shutdown hooks are installed only when
# the first robot is added, so importing beambots changes no signal handler.
_DEFAULT = SafetyController(index_names=True)


def default_controller() -> SafetyController:
    """The process-wide controller that robots use unless given another."""
    return _DEFAULT


@runtime_checkable
class _OnController(Protocol):
    """A robot object that names its controller (``robot.safety_controller``)."""

    safety_controller: SafetyController


def _ctl(robot: Any) -> SafetyController:
    if isinstance(robot, str):
        return _DEFAULT
    try:
        return _STATE_INDEX[robot].controller
    except (KeyError, TypeError):
        pass
    if isinstance(robot, _OnController):
        return robot.safety_controller
    return _DEFAULT


def state(robot: Any) -> SafetyState:
    """The robot's safety state; never takes a lock, never waits behind a disarm.

    Raises:
        SafetyError: ``not_registered``.
    """
    try:
        # One lookup for a name of the default controller and for any running robot
        # object, whichever controller it is on.
        return _STATE_INDEX[robot].state
    except (KeyError, TypeError):
        return _ctl(robot).state(robot)


def is_armed(robot: Any) -> bool:
    return state(robot) in OPERATIONAL_STATES


def in_error(robot: Any) -> bool:
    return state(robot) in FAULT_STATES


def is_disarming(robot: Any) -> bool:
    return state(robot) in TRANSIENT_STATES


def arm(robot: Any) -> None:
    """Arm the robot (through its flagged arm command if it has one).

    Raises:
        SafetyError: ``already_armed``, ``disarming``, ``in_error``, ``stopping``,
            ``busy``, ``prearm_failed``, ``journal_unavailable``, an arm gate's code,
            ``not_registered``.
    """
    _ctl(robot).arm(robot)


def disarm(robot: Any, timeout: float | None = None) -> DisarmReport:
    """Disarm the robot: every callback at once, each within ``timeout`` seconds.

    Returns:
        The :class:`DisarmReport` of the disarm (routed through a flagged command or not).

    Raises:
        DisarmFailed: a callback failed; the robot is in ``error``.
        SafetyError: ``already_disarmed``, ``already_disarming``, ``already_in_error``,
            ``not_registered``.
    """
    return _ctl(robot).disarm(robot, timeout)


def force_disarm(robot: Any, *, operator: str | None = None, reason: str | None = None) -> None:
    """Acknowledge an error and return the robot to ``disarmed``.

    Raises:
        SafetyError: ``not_in_error``.
    """
    _ctl(robot).force_disarm(robot, operator=operator, reason=reason)


def register(robot: Any, path: tuple[str, ...], disarm: Callable[[Mapping[str, Any]], object],
             opts: Mapping[str, Any] | None = None) -> None:
    """Register ``disarm(opts)`` for component ``path`` (replaces an earlier entry).

    Raises:
        RegistrationError: code ``invalid_registration``.
    """
    _ctl(robot).register(robot, path, disarm, opts)


def report_error(robot: Any, path: tuple[str, ...], error: object) -> None:
    """Publish ``HardwareError(path, error)`` on ``("safety", "error")``; no state change."""
    _ctl(robot).report_error(robot, path, error)


def arm_blockers(robot: Any) -> list[str]:
    """Every reason an arm would be refused now (machine rejection, pre-arm checks)."""
    return _ctl(robot).arm_blockers(robot)
