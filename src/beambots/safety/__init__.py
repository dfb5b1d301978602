"""The safety runtime: per-robot safety state, disarm registry, executor, shutdown.

Layout (docs/design.md "Layers"):

* ``_controller`` — :class:`SafetyController`: owns each robot (lifecycle, lock-free
  reads, arm gates, registration, requests, stop) and hands every state change to the
  engine.
* ``_routing`` — arm/disarm routed through a robot's flagged commands: the decision
  and the whole policy (the fast path, failures before/after the flip, the routing
  events, joining a stop), in front of the engine; ``ctx.safety`` of a command.
* ``_arming`` — an arm's admission (stopping, the machine, busy, gates, pre-arm
  checks) and its durable journal record, before the engine commits it.
* ``_engine`` — the step engine: decides with the generated ``step``
  (``beambots._generated``), runs the cell's actions in listed order, commits,
  announces.
* ``_announce`` — the one announcer seam (``Announcer``) and its fan-out to the
  guardian's view, the journal, the log and pub/sub, in a fixed order.
* ``_record`` — the per-robot record the three share; ``RobotRef`` (a name or an
  object with a ``.name``), what every ``robot`` argument is.
* ``_seams`` — the protocols it calls out through: :class:`CommandLauncher` (the
  robot runtime's flagged commands and their launch), :class:`RobotHooks`,
  :class:`Recorder` (journal), :class:`StateSync` (guardian).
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

import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

from beambots._generated import FAULT_STATES, OPERATIONAL_STATES, SAFE_STATES, TRANSIENT_STATES
from beambots._generated import ROUTING_EVENTS as ROUTING_EVENTS
from beambots._generated import RejectCode as RejectCode
from beambots._generated import SafetyState as SafetyState

from ..errors import SafetyError
from ..pubsub import Transition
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
from ._record import Named, RobotRef
from ._routing import DISARM_SUPERSEDED as DISARM_SUPERSEDED
from ._seams import CommandLauncher as CommandLauncher
from ._seams import FlaggedCommand as FlaggedCommand
from ._seams import Recorder as Recorder
from ._seams import RobotHooks as RobotHooks
from ._seams import RoutedHandle as RoutedHandle
from ._seams import StateSync as StateSync

__all__ = [
    "SafetyState", "SafetyController", "ThreadExecutor", "Runner", "Entry", "CallbackResult",
    "DisarmReport", "CAUSES", "ROUTING_EVENTS", "RejectCode", "ArmGate", "Blocker", "CommandLauncher",
    "FlaggedCommand", "RoutedHandle", "RobotHooks", "Recorder", "StateSync", "DISARM_SUPERSEDED",
    "default_controller",
    "arm", "disarm", "ensure_disarmed", "force_disarm", "state", "is_armed", "in_error", "is_disarming",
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


def _ctl(robot: RobotRef) -> SafetyController:
    if isinstance(robot, str):
        return _DEFAULT
    try:
        return _STATE_INDEX[robot].controller
    except (KeyError, TypeError):
        pass
    if isinstance(robot, _OnController):
        return robot.safety_controller
    return _DEFAULT


def state(robot: RobotRef) -> SafetyState:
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


def is_armed(robot: RobotRef) -> bool:
    return state(robot) in OPERATIONAL_STATES


def in_error(robot: RobotRef) -> bool:
    return state(robot) in FAULT_STATES


def is_disarming(robot: RobotRef) -> bool:
    return state(robot) in TRANSIENT_STATES


def arm(robot: RobotRef) -> None:
    """Arm the robot (through its flagged arm command if it has one).

    Raises:
        SafetyError: ``already_armed``, ``disarming``, ``in_error``, ``stopping``,
            ``busy``, ``prearm_failed``, ``journal_unavailable``, an arm gate's code,
            ``not_registered``.
    """
    _ctl(robot).arm(robot)


def disarm(robot: RobotRef, timeout: float | None = None) -> DisarmReport:
    """Disarm the robot: every callback at once, each within ``timeout`` seconds.

    Returns:
        The :class:`DisarmReport` of the disarm (routed through a flagged command or not).

    Raises:
        DisarmFailed: a callback failed; the robot is in ``error``.
        SafetyError: ``already_disarmed``, ``already_disarming``, ``already_in_error``,
            ``not_registered``.
    """
    return _ctl(robot).disarm(robot, timeout)


# Codes a disarm raises when another request changed the state between this call's read
# and its disarm, or a stop (which disarms) is under way: ensure_disarmed waits for the
# next transition and judges the new state instead of failing.
_RACED = frozenset({RejectCode.ALREADY_DISARMED, RejectCode.ALREADY_DISARMING, RejectCode.ALREADY_IN_ERROR,
                    RejectCode.STOPPING})


def ensure_disarmed(robot: RobotRef, timeout: float | None = None) -> DisarmReport | None:
    """Leave the robot disarmed whatever state it is in: the disarm for cleanup code.

    Where :func:`disarm` is strict (``already_disarmed`` on a disarmed robot), this is
    idempotent, for ``finally:`` blocks and shutdown handlers
    (docs/safety-runtime.md "Cleanup code: ensure_disarmed"):

    * armed: disarms it exactly as :func:`disarm` does (through the flagged disarm
      command if there is one) and returns that disarm's report;
    * disarming: waits until the disarm under way ends (at most ``timeout`` seconds
      when given), then judges the state it ended in;
    * disarmed: returns None at once;
    * error: raises. The hardware was not confirmed safe, and only an operator's
      ``force_disarm`` ends that state; cleanup code that ignores a return value must
      not be able to read such a robot as safe, so this is an exception, not a report.

    A request that changes the state meanwhile (another thread's disarm) is not an
    error: the call judges the new state. Never call it from a disarm callback: it
    would wait for the very disarm that runs the callback, until the callback's timeout
    fails that disarm.

    Args:
        robot: the robot object or its name.
        timeout: the per-callback timeout of the disarm it runs (default the robot's
            ``disarm_timeout``), and the longest it waits for a disarm already under way
            (default: until it ends; a disarm always ends, every callback has a timeout).

    Returns:
        The :class:`DisarmReport` of the disarm this call ran, None if it ran none.

    Raises:
        DisarmFailed: the disarm this call ran failed; the robot is in ``error``.
        SafetyError: ``in_error`` (the robot is, or ended, in error);
            ``already_disarming`` (the disarm under way did not end within ``timeout``);
            ``not_registered`` (an unknown robot, or one stopped before this call: its stop
            already disarmed it). A stop that finishes while this call waits is judged by
            the state it left the robot in.
    """
    ctl = _ctl(robot)
    name = robot if isinstance(robot, str) else robot.name if isinstance(robot, Named) else repr(robot)
    deadline = None if timeout is None else time.monotonic() + timeout
    # Subscribed before the first read: a transition committed after any read wakes the
    # wait below, so no end of a disarm can be missed between reading and waiting.
    with ctl.pubsub(robot).subscribe(("state_machine",), maxsize=64) as transitions:
        known: SafetyState | None = None  # the last state this call saw
        while True:
            try:
                now = known = ctl.state(robot)
            except SafetyError as exc:
                # Forgotten while this call waited: a stop (which disarms) finished. Only a
                # settled robot is forgotten; the last transition it announced says how.
                if known is None or exc.code != RejectCode.NOT_REGISTERED:
                    raise
                for m in transitions.drain():
                    if isinstance(m.payload, Transition):
                        known = SafetyState(m.payload.to_state)
                if known not in SAFE_STATES | FAULT_STATES:
                    raise
                now = known
            if now in SAFE_STATES:
                return None
            if now in FAULT_STATES:
                raise SafetyError(RejectCode.IN_ERROR, f"robot {name!r} is in {now.value}: its hardware was not "
                                  "confirmed safe; check it, then acknowledge with force_disarm", robot=name)
            if now in OPERATIONAL_STATES:
                try:
                    return ctl.disarm(robot, timeout)
                except SafetyError as exc:
                    if exc.code not in _RACED:
                        raise
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise SafetyError(RejectCode.ALREADY_DISARMING, f"robot {name!r} is still {now.value} after "
                                  f"{timeout} s (ensure_disarmed's timeout)", robot=name)
            msg = transitions.get(left)
            if msg is not None and isinstance(msg.payload, Transition):
                known = SafetyState(msg.payload.to_state)


def force_disarm(robot: RobotRef, *, operator: str | None = None, reason: str | None = None) -> None:
    """Acknowledge an error and return the robot to ``disarmed``.

    Raises:
        SafetyError: ``not_in_error``.
    """
    _ctl(robot).force_disarm(robot, operator=operator, reason=reason)


def register(robot: RobotRef, path: tuple[str, ...], disarm: Callable[[Mapping[str, Any]], object],
             opts: Mapping[str, Any] | None = None) -> None:
    """Register ``disarm(opts)`` for component ``path`` (replaces an earlier entry).

    Raises:
        RegistrationError: code ``invalid_registration``.
    """
    _ctl(robot).register(robot, path, disarm, opts)


def report_error(robot: RobotRef, path: tuple[str, ...], error: object) -> None:
    """Publish ``HardwareError(path, error)`` on ``("safety", "error")``; no state change."""
    _ctl(robot).report_error(robot, path, error)


def arm_blockers(robot: RobotRef) -> list[str]:
    """Every reason an arm would be refused now (machine rejection, pre-arm checks)."""
    return _ctl(robot).arm_blockers(robot)
