"""A hand-written reference model of the safety machine, independent of the spec.

Written from the semantics in docs/concepts.md (the states, what each request does
in each state, the routing failure semantics, shutdown and supervision) and NOT from
spec/safety.toml or by the generator: nothing here is read from, rendered from or
copied out of the spec file. It is compared cell by cell, and on random traces, with
the generated machine (tests/oracle/test_reference_model.py), actions and codes
included, so a wrong spec that the proofs happen not to forbid still disagrees with
something a person wrote separately.

Where the spec deliberately goes further than the plain semantics (stricter, never
looser), the model says so in a ``DECISION`` comment next to the cell: a
disagreement is then a named, reviewed deviation rather than a silent one.

The model uses plain strings on purpose: it must not import the vocabulary it checks.
"""

from __future__ import annotations

from typing import NamedTuple

STATES = ("disarmed", "armed", "disarming", "error")
INITIAL = "disarmed"

# What kind of state each one is: disarmed is safe (every callback succeeded),
# armed is the one where hardware may move, disarming is passed through while the
# callbacks run, error means hardware may not be safe until an operator acknowledges.
KIND = {"disarmed": "safe", "armed": "operational", "disarming": "transient", "error": "fault"}

# Commands are rejected while disarming; error admits nothing until force_disarm.
ADMITS_COMMANDS = frozenset({"disarmed", "armed"})

# A robot may be started in its safe state, or in error (a restart that cannot
# prove the hardware was made safe). Never armed: arming is an explicit request.
START_STATES = frozenset({"disarmed", "error"})

# The state recorded when a process stopped uncleanly -> the state to start in.
# Only a robot known to be disarmed may start disarmed; anything that may have been
# live (armed, or half-way through its disarm) starts in error for an operator.
RESTART_AS = {"disarmed": "disarmed", "armed": "error", "disarming": "error", "error": "error"}

CANCEL = "cancel_commands"
CALLBACKS = "run_callbacks"
ACK = "acknowledge"


class Cell(NamedTuple):
    """What one event does in one state: a target with its ordered actions, or a code."""

    target: str | None
    actions: tuple[str, ...]
    reject: str | None


def go(target: str, *actions: str) -> Cell:
    return Cell(target, actions, None)


def no(code: str) -> Cell:
    return Cell(None, (), code)


# DECISION (action order): when a transition leaves armed, running commands are
# cancelled BEFORE the disarm callbacks run, so no command keeps driving hardware
# while the callbacks make it safe. Cancelling running commands at all is the spec
# going further than "commands are rejected while disarming": a motion admitted
# just before the disarm must not run on.
LEAVE_ARMED = (CANCEL, CALLBACKS)

MODEL: dict[str, dict[str, Cell]] = {
    # -- requests -----------------------------------------------------------
    # arm: only from disarmed; error needs force_disarm first; a disarm in
    # progress cannot be overtaken by an arm.
    "arm": {
        "disarmed": go("armed"),
        "armed": no("already_armed"),
        "disarming": no("disarming"),
        "error": no("in_error"),
    },
    # disarm: from armed the callbacks run concurrently while the robot reads
    # disarming; their outcome decides disarmed or error.
    "disarm": {
        "disarmed": no("already_disarmed"),
        "armed": go("disarming", *LEAVE_ARMED),
        "disarming": no("already_disarming"),
        "error": no("already_in_error"),
    },
    # force_disarm: the operator's acknowledgement of an error, and nothing else.
    "force_disarm": {
        "disarmed": no("not_in_error"),
        "armed": no("not_in_error"),
        "disarming": no("not_in_error"),
        "error": go("disarmed", ACK),
    },
    # -- outcomes of the callbacks of a disarm (only meaningful while disarming)
    # DECISION: an outcome outside a disarm is refused with its own code rather
    # than ignored, so a stray outcome is visible.
    "callbacks_ok": {
        "disarmed": no("no_disarm_in_progress"),
        "armed": no("no_disarm_in_progress"),
        "disarming": go("disarmed"),
        "error": no("no_disarm_in_progress"),
    },
    "callbacks_failed": {
        "disarmed": no("no_disarm_in_progress"),
        "armed": no("no_disarm_in_progress"),
        "disarming": go("error"),
        "error": no("no_disarm_in_progress"),
    },
    # -- supervision ----------------------------------------------------------
    # The topology supervisor stopped (restart budget exhausted): force-disarm,
    # every callback runs, the robot ends in error from every state (in error it
    # stays there, callbacks run again).
    "topology_down": {
        "disarmed": go("error", CALLBACKS),
        "armed": go("error", *LEAVE_ARMED),
        "disarming": go("error", CALLBACKS),
        "error": go("error", CALLBACKS),
    },
    # The robot's root supervisor failed: the same force-disarm, then the robot is
    # forgotten (forgetting is the runtime's business, not a cell's).
    "robot_down": {
        "disarmed": go("error", CALLBACKS),
        "armed": go("error", *LEAVE_ARMED),
        "disarming": go("error", CALLBACKS),
        "error": go("error", CALLBACKS),
    },
    # The safety controller terminates: it disarms every ARMED robot (best effort).
    # Anything else is answered like a disarm request in that state.
    "controller_shutdown": {
        "disarmed": no("already_disarmed"),
        "armed": go("disarming", *LEAVE_ARMED),
        "disarming": no("already_disarming"),
        "error": no("already_in_error"),
    },
    # DECISION (stricter): the guardian found the robot process gone. Nothing runs
    # for a disarmed robot; an armed one is disarmed like any disarm (its outcome
    # decides); a robot that was half-way through its disarm, or in error, cannot
    # be proven safe, so the callbacks run again and it ends in error.
    "process_lost": {
        "disarmed": go("disarmed"),
        "armed": go("disarming", *LEAVE_ARMED),
        "disarming": go("error", CALLBACKS),
        "error": go("error", CALLBACKS),
    },
    # -- routing (the flagged arm/disarm commands) ----------------------------
    # An arm command that failed before flipping: the robot stays as it was and
    # the caller receives the error.
    "arm_command_failed": {s: no("arm_command_failed") for s in STATES},
    # A disarm command that failed before flipping: escalated to error, because a
    # started disarm may have left hardware half-done.
    "disarm_command_failed": {
        # DECISION: from disarmed there is nothing to escalate (the disarm request
        # itself is refused first with already_disarmed, so no command ran).
        "disarmed": no("already_disarmed"),
        # DECISION (stricter): from armed, escalating to error also cancels the
        # running commands and runs every callback (best effort), since hardware
        # is in doubt; plain escalation would leave it as the command left it.
        "armed": go("error", *LEAVE_ARMED),
        # A disarm is already running its callbacks: just escalate.
        "disarming": go("error"),
        "error": go("error"),
    },
    # A command flipped the state and then failed: whatever the controller left
    # the robot in is preserved.
    "command_failed_after_flip": {s: go(s) for s in STATES},
    # Routing escalates to error: refused from disarmed, idempotent in error.
    "escalate": {
        "disarmed": no("already_disarmed"),
        # DECISION: leaving armed for error stops the running commands; no
        # callbacks (escalation records a fault, it is not a disarm).
        "armed": go("error", CANCEL),
        "disarming": go("error"),
        "error": go("error"),
    },
}

EVENTS = tuple(MODEL)


def cell(state: str, event: str) -> Cell:
    """The model's outcome of ``event`` in ``state`` (KeyError for unknown names)."""
    return MODEL[event][state]


def run(start: str, events: list[str]) -> list[tuple[str, Cell]]:
    """Replay ``events`` from ``start``: ``(state before, cell)`` per event."""
    out = []
    state = start
    for event in events:
        c = cell(state, event)
        out.append((state, c))
        if c.target is not None:
            state = c.target
    return out


def final(start: str, events: list[str]) -> str:
    """The state after replaying ``events`` from ``start``."""
    state = start
    for event in events:
        state = cell(state, event).target or state
    return state
