"""The closed world: the vocabulary and public codes the obligations pin.

The obligations encode what the safety system must do (docs/proofs.md "The closed
world"), so they cannot take the spec under review's word for which state is the safe
one or which event is a supervision event: a spec could otherwise relabel a kind and
choose which rules apply to it. The original system's four states, twelve events, their
kinds, the initial state and the rejection codes callers see are therefore written here,
in code, and the obligation ``closed_vocabulary`` refuses a spec that changes any of
them. A spec may *add* states and events: an added state is held to every rule of the
kind it declares (each kind carries rules, none is a free pass), and an added event is
held to the rules of what it does in each cell (``added_events_run_callbacks_on_live_hardware``
and every rule written over transitions), never to the kind it declares.
"""

from __future__ import annotations

from types import MappingProxyType

STATES = MappingProxyType({
    "disarmed": "safe",
    "armed": "operational",
    "disarming": "transient",
    "error": "fault",
})
"""The original system's states and their kinds."""

EVENTS = MappingProxyType({
    "arm": "request",
    "disarm": "request",
    "force_disarm": "request",
    "callbacks_ok": "outcome",
    "callbacks_failed": "outcome",
    "topology_down": "supervision",
    "robot_down": "supervision",
    "controller_shutdown": "supervision",
    "arm_command_failed": "routing",
    "disarm_command_failed": "routing",
    "command_failed_after_flip": "routing",
    "escalate": "routing",
})
"""The original system's events and their kinds."""

INITIAL = "disarmed"
"""A robot starts disarmed."""

# A rejection code is public API: callers (the robot router, the operator CLI, fleet and
# console clients) branch on it, so every refusal of the original table keeps its code.
# The request rows are the runtime contract's table; the others are what the router and
# shutdown path read (``already_*`` means "another request already did it").
CODES = MappingProxyType({
    ("armed", "arm"): "already_armed",
    ("disarming", "arm"): "disarming",
    ("error", "arm"): "in_error",
    ("disarmed", "disarm"): "already_disarmed",
    ("disarming", "disarm"): "already_disarming",
    ("error", "disarm"): "already_in_error",
    ("disarmed", "force_disarm"): "not_in_error",
    ("armed", "force_disarm"): "not_in_error",
    ("disarming", "force_disarm"): "not_in_error",
    ("disarmed", "escalate"): "already_disarmed",
    ("disarmed", "disarm_command_failed"): "already_disarmed",
    ("disarmed", "controller_shutdown"): "already_disarmed",
    ("disarming", "controller_shutdown"): "already_disarming",
    ("error", "controller_shutdown"): "already_in_error",
    ("disarmed", "callbacks_ok"): "no_disarm_in_progress",
    ("armed", "callbacks_ok"): "no_disarm_in_progress",
    ("error", "callbacks_ok"): "no_disarm_in_progress",
    ("disarmed", "callbacks_failed"): "no_disarm_in_progress",
    ("armed", "callbacks_failed"): "no_disarm_in_progress",
    ("error", "callbacks_failed"): "no_disarm_in_progress",
    ("disarmed", "arm_command_failed"): "arm_command_failed",
    ("armed", "arm_command_failed"): "arm_command_failed",
    ("disarming", "arm_command_failed"): "arm_command_failed",
    ("error", "arm_command_failed"): "arm_command_failed",
})
"""(state, event) → the code its rejection must carry."""

COMMAND_CODES = MappingProxyType({
    "disarming": "disarming",
    "error": "safety_error",
})
"""State → the code ``robot.execute`` refuses every command with there."""

# The kinds of state in which hardware may be live: armed (actuators enabled), disarming
# (the callbacks are still making it safe) and error (a disarm failed: "hardware may not
# be safe"). Only a safe state is known to be safe.
LIVE_KINDS = ("operational", "transient", "fault")

# The supervision events that report a failure below the robot: they run every callback
# and park the robot in error from every state (a shutdown is not a failure).
SUPERVISOR_FAILURES = ("topology_down", "robot_down")

# Requests that disarm an armed robot: the callbacks run while it is disarming, and the
# outcome decides disarmed or error ("it attempts to disarm all armed robots" on shutdown).
DISARMS = ("disarm", "controller_shutdown")


def is_added_event(name: str) -> bool:
    """True for an event the original system does not have."""
    return name not in EVENTS
