# Generated from spec/safety.toml sha256:1968902fcbac15b1ef05a8975c37e1ca8018b7dee0256df1577577ddeaf2e104 — do not edit
"""The `safety` state machine as plain tables (generated; stdlib only).

Per-robot safety state: whether hardware may move.

Every (state, event) pair of the spec is one line of ``_TABLE`` below: a transition
(``Step.target`` set, ``Step.actions`` to run) or a rejection (``Step.reject``, the
``SafetyError.code`` the caller gets). Dispatch is two dict lookups on prebuilt,
immutable ``Step`` objects. This module imports nothing of beambots (DESIGN.md
"Generated code"); edit the spec and run ``make generate`` instead of editing it.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

__all__ = [
    "ADMITS_COMMANDS",
    "Event",
    "INITIAL",
    "REJECTION_CODES",
    "SPEC_SHA256",
    "STATE_KIND",
    "SafetyMachine",
    "SafetyState",
    "Step",
    "TRANSIENT",
    "step",
]

SPEC_SHA256 = "1968902fcbac15b1ef05a8975c37e1ca8018b7dee0256df1577577ddeaf2e104"


class SafetyState(str, enum.Enum):
    """A robot's safety state; a ``str``, so ``SafetyState.ARMED == "armed"``."""

    # safe: Robot is safe; every disarm callback succeeded (or it was never armed).
    DISARMED = "disarmed"
    # operational: Robot is ready to operate; actuators may move.
    ARMED = "armed"
    # transient: Disarm in progress; callbacks are running concurrently.
    DISARMING = "disarming"
    # fault: A disarm failed or the robot faulted; hardware may not be safe until an
    # operator force-disarms.
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


class Event(str, enum.Enum):
    """An event the machine reacts to; a ``str``, so ``Event.ARM == "arm"``."""

    # request: Arm the robot (direct, or from inside the flagged arm command).
    ARM = "arm"
    # request: Disarm the robot: run every disarm callback.
    DISARM = "disarm"
    # request: Operator acknowledges an error; the robot returns to disarmed.
    FORCE_DISARM = "force_disarm"
    # outcome: Every disarm callback returned in time without failing.
    CALLBACKS_OK = "callbacks_ok"
    # outcome: At least one disarm callback returned an error, raised or timed out.
    CALLBACKS_FAILED = "callbacks_failed"
    # supervision: The robot's topology supervisor stopped for a reason other than the
    # robot stopping.
    TOPOLOGY_DOWN = "topology_down"
    # supervision: The robot's root supervisor failed; the robot is disarmed and then
    # forgotten.
    ROBOT_DOWN = "robot_down"
    # supervision: The safety controller is stopping (robot stop, interpreter exit,
    # SIGTERM/SIGINT).
    CONTROLLER_SHUTDOWN = "controller_shutdown"
    # routing: The flagged arm command failed before it flipped the state.
    ARM_COMMAND_FAILED = "arm_command_failed"
    # routing: The flagged disarm command failed before it flipped the state.
    DISARM_COMMAND_FAILED = "disarm_command_failed"
    # routing: A flagged command flipped the state and then failed.
    COMMAND_FAILED_AFTER_FLIP = "command_failed_after_flip"
    # routing: Routing escalates the robot to error.
    ESCALATE = "escalate"

    def __str__(self) -> str:
        return self.value


INITIAL = SafetyState.DISARMED

# "safe" | "operational" | "transient" | "fault", per state.
STATE_KIND: dict[SafetyState, str] = {
    SafetyState.DISARMED: "safe",
    SafetyState.ARMED: "operational",
    SafetyState.DISARMING: "transient",
    SafetyState.ERROR: "fault",
}

# States in which the robot admits commands (spec `admits_commands = true`).
ADMITS_COMMANDS: frozenset[SafetyState] = frozenset({
    SafetyState.DISARMED,
    SafetyState.ARMED,
})

# States the runtime only passes through: their outcome event decides where they go.
TRANSIENT: frozenset[SafetyState] = frozenset({
    SafetyState.DISARMING,
})

# Every rejection code of the spec (the ``SafetyError.code`` values), sorted.
REJECTION_CODES: frozenset[str] = frozenset({
    "already_armed",
    "already_disarmed",
    "already_disarming",
    "already_in_error",
    "arm_command_failed",
    "disarming",
    "in_error",
    "no_disarm_in_progress",
    "not_in_error",
})


class Step(NamedTuple):
    """The outcome of one event in one state.

    Attributes:
        target: the state to commit, or ``None`` when the event is rejected. A target
            equal to the current state is accepted and changes nothing.
        actions: action names to perform, in order (``run_callbacks``,
            ``acknowledge``, ``cancel_commands``).
        reject: the rejection code, or ``None`` for a transition.
    """

    target: SafetyState | None
    actions: tuple[str, ...]
    reject: str | None


_S = SafetyState
_E = Event

# The transition relation: one (state, event) pair per line, in spec order.
# Step(target, actions, reject); a rejection has no target and names its code.
_TABLE: dict[SafetyState, dict[Event, Step]] = {
    _S.DISARMED: {
        _E.ARM:                       Step(_S.ARMED, (), None),  # disarmed -arm-> armed
        _E.DISARM:                    Step(None, (), "already_disarmed"),  # disarmed -disarm-> rejected: already_disarmed
        _E.FORCE_DISARM:              Step(None, (), "not_in_error"),  # disarmed -force_disarm-> rejected: not_in_error
        _E.CALLBACKS_OK:              Step(None, (), "no_disarm_in_progress"),  # disarmed -callbacks_ok-> rejected: no_disarm_in_progress
        _E.CALLBACKS_FAILED:          Step(None, (), "no_disarm_in_progress"),  # disarmed -callbacks_failed-> rejected: no_disarm_in_progress
        _E.TOPOLOGY_DOWN:             Step(_S.ERROR, ("run_callbacks",), None),  # disarmed -topology_down-> error
        _E.ROBOT_DOWN:                Step(_S.ERROR, ("run_callbacks",), None),  # disarmed -robot_down-> error
        _E.CONTROLLER_SHUTDOWN:       Step(None, (), "already_disarmed"),  # disarmed -controller_shutdown-> rejected: already_disarmed
        _E.ARM_COMMAND_FAILED:        Step(None, (), "arm_command_failed"),  # disarmed -arm_command_failed-> rejected: arm_command_failed
        _E.DISARM_COMMAND_FAILED:     Step(None, (), "already_disarmed"),  # disarmed -disarm_command_failed-> rejected: already_disarmed
        _E.COMMAND_FAILED_AFTER_FLIP: Step(_S.DISARMED, (), None),  # disarmed -command_failed_after_flip-> disarmed (self-loop: accepted, no change)
        _E.ESCALATE:                  Step(None, (), "already_disarmed"),  # disarmed -escalate-> rejected: already_disarmed
    },
    _S.ARMED: {
        _E.ARM:                       Step(None, (), "already_armed"),  # armed -arm-> rejected: already_armed
        _E.DISARM:                    Step(_S.DISARMING, ("cancel_commands", "run_callbacks"), None),  # armed -disarm-> disarming
        _E.FORCE_DISARM:              Step(None, (), "not_in_error"),  # armed -force_disarm-> rejected: not_in_error
        _E.CALLBACKS_OK:              Step(None, (), "no_disarm_in_progress"),  # armed -callbacks_ok-> rejected: no_disarm_in_progress
        _E.CALLBACKS_FAILED:          Step(None, (), "no_disarm_in_progress"),  # armed -callbacks_failed-> rejected: no_disarm_in_progress
        _E.TOPOLOGY_DOWN:             Step(_S.ERROR, ("cancel_commands", "run_callbacks"), None),  # armed -topology_down-> error
        _E.ROBOT_DOWN:                Step(_S.ERROR, ("cancel_commands", "run_callbacks"), None),  # armed -robot_down-> error
        _E.CONTROLLER_SHUTDOWN:       Step(_S.DISARMING, ("cancel_commands", "run_callbacks"), None),  # armed -controller_shutdown-> disarming
        _E.ARM_COMMAND_FAILED:        Step(None, (), "arm_command_failed"),  # armed -arm_command_failed-> rejected: arm_command_failed
        _E.DISARM_COMMAND_FAILED:     Step(_S.ERROR, ("cancel_commands", "run_callbacks"), None),  # armed -disarm_command_failed-> error
        _E.COMMAND_FAILED_AFTER_FLIP: Step(_S.ARMED, (), None),  # armed -command_failed_after_flip-> armed (self-loop: accepted, no change)
        _E.ESCALATE:                  Step(_S.ERROR, ("cancel_commands",), None),  # armed -escalate-> error
    },
    _S.DISARMING: {
        _E.ARM:                       Step(None, (), "disarming"),  # disarming -arm-> rejected: disarming
        _E.DISARM:                    Step(None, (), "already_disarming"),  # disarming -disarm-> rejected: already_disarming
        _E.FORCE_DISARM:              Step(None, (), "not_in_error"),  # disarming -force_disarm-> rejected: not_in_error
        _E.CALLBACKS_OK:              Step(_S.DISARMED, (), None),  # disarming -callbacks_ok-> disarmed
        _E.CALLBACKS_FAILED:          Step(_S.ERROR, (), None),  # disarming -callbacks_failed-> error
        _E.TOPOLOGY_DOWN:             Step(_S.ERROR, ("run_callbacks",), None),  # disarming -topology_down-> error
        _E.ROBOT_DOWN:                Step(_S.ERROR, ("run_callbacks",), None),  # disarming -robot_down-> error
        _E.CONTROLLER_SHUTDOWN:       Step(None, (), "already_disarming"),  # disarming -controller_shutdown-> rejected: already_disarming
        _E.ARM_COMMAND_FAILED:        Step(None, (), "arm_command_failed"),  # disarming -arm_command_failed-> rejected: arm_command_failed
        _E.DISARM_COMMAND_FAILED:     Step(_S.ERROR, (), None),  # disarming -disarm_command_failed-> error
        _E.COMMAND_FAILED_AFTER_FLIP: Step(_S.DISARMING, (), None),  # disarming -command_failed_after_flip-> disarming (self-loop: accepted, no change)
        _E.ESCALATE:                  Step(_S.ERROR, (), None),  # disarming -escalate-> error
    },
    _S.ERROR: {
        _E.ARM:                       Step(None, (), "in_error"),  # error -arm-> rejected: in_error
        _E.DISARM:                    Step(None, (), "already_in_error"),  # error -disarm-> rejected: already_in_error
        _E.FORCE_DISARM:              Step(_S.DISARMED, ("acknowledge",), None),  # error -force_disarm-> disarmed
        _E.CALLBACKS_OK:              Step(None, (), "no_disarm_in_progress"),  # error -callbacks_ok-> rejected: no_disarm_in_progress
        _E.CALLBACKS_FAILED:          Step(None, (), "no_disarm_in_progress"),  # error -callbacks_failed-> rejected: no_disarm_in_progress
        _E.TOPOLOGY_DOWN:             Step(_S.ERROR, ("run_callbacks",), None),  # error -topology_down-> error (self-loop: accepted, no change)
        _E.ROBOT_DOWN:                Step(_S.ERROR, ("run_callbacks",), None),  # error -robot_down-> error (self-loop: accepted, no change)
        _E.CONTROLLER_SHUTDOWN:       Step(None, (), "already_in_error"),  # error -controller_shutdown-> rejected: already_in_error
        _E.ARM_COMMAND_FAILED:        Step(None, (), "arm_command_failed"),  # error -arm_command_failed-> rejected: arm_command_failed
        _E.DISARM_COMMAND_FAILED:     Step(_S.ERROR, (), None),  # error -disarm_command_failed-> error (self-loop: accepted, no change)
        _E.COMMAND_FAILED_AFTER_FLIP: Step(_S.ERROR, (), None),  # error -command_failed_after_flip-> error (self-loop: accepted, no change)
        _E.ESCALATE:                  Step(_S.ERROR, (), None),  # error -escalate-> error (self-loop: accepted, no change)
    },
}

del _S, _E


class UnknownStateOrEvent(KeyError, ValueError):
    """``step`` or ``fire`` got a state or event that the spec does not declare."""

    def __str__(self) -> str:
        return str(self.args[0])


def _unknown(state: object, event: object) -> UnknownStateOrEvent:
    try:
        known = state in _TABLE
    except TypeError:
        known = False
    if not known:
        return UnknownStateOrEvent(
            f"unknown safety state {state!r} (expected one of: {', '.join(_TABLE)})")
    return UnknownStateOrEvent(
        f"unknown safety event {event!r} (expected one of: {', '.join(Event)})")


def step(state: SafetyState | str, event: Event | str) -> Step:
    """The outcome of ``event`` in ``state``: O(1), pure, never mutates anything.

    Args:
        state: a :class:`SafetyState` or its value (``"armed"``).
        event: an :class:`Event` or its value (``"arm"``).

    Returns:
        The prebuilt :class:`Step` for the pair.

    Raises:
        UnknownStateOrEvent: (a ``KeyError`` and ``ValueError``) naming the state or
            event the spec does not declare.
    """
    try:
        return _TABLE[state][event]
    except (KeyError, TypeError):
        raise _unknown(state, event) from None


class SafetyMachine:
    """One robot's safety state, driven by :meth:`fire`.

    ``state`` is a plain slot attribute so readers never call anything. The machine
    holds no lock: its owner (the safety controller) serialises ``fire`` calls.
    """

    __slots__ = ("state",)

    state: SafetyState

    def __init__(self, state: SafetyState | str = INITIAL) -> None:
        """Start in ``state`` (default :data:`INITIAL`).

        Raises:
            UnknownStateOrEvent: ``state`` is not a state of the spec.
        """
        try:
            self.state = SafetyState(state)
        except ValueError:
            raise _unknown(state, None) from None

    def fire(self, event: Event | str) -> Step:
        """Apply ``event``: commit ``Step.target`` when it is not ``None``.

        Returns:
            The :class:`Step`; a rejection leaves ``state`` unchanged.

        Raises:
            UnknownStateOrEvent: ``event`` is not an event of the spec.
        """
        try:
            outcome = _TABLE[self.state][event]
        except (KeyError, TypeError):
            raise _unknown(self.state, event) from None
        if outcome.target is not None:
            self.state = outcome.target
        return outcome

    def __repr__(self) -> str:
        return f"SafetyMachine(state={self.state.value!r})"
