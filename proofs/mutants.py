"""The mutation catalogue: plausible single mistakes in the safety spec.

Each :class:`Mutant` is a function ``Spec -> Spec`` that edits the real spec's model
directly (``dataclasses.replace``), bypassing the loader, so mistakes the loader
would reject (a missing or doubled pair) can be built too. Every mutant must be
caught ("killed") by at least one obligation; :func:`beambots_proofs.mutation_score`
counts them.

Left out on purpose, because they are not bugs (equivalent or merely conservative
mutants, see docs/proofs.md): ``(armed, callbacks_ok) -> armed`` (a self-loop changes
nothing), ``initial = error`` (an operator must acknowledge at start-up), and
``(disarmed, disarm_command_failed) -> error`` (escalating from safe is conservative).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from beambots.spec import Outcome, Spec


class MutantNotApplicable(LookupError):
    """A mutant edits a state, event or pair the spec does not have."""


@dataclass(frozen=True)
class Mutant:
    """One plausible mistake.

    Attributes:
        name: short identifier, used in reports.
        doc: the mistake, in words.
        apply: builds the mutated spec from a valid one.
    """

    name: str
    doc: str
    apply: Callable[[Spec], Spec]

    def __call__(self, spec: Spec) -> Spec:
        return self.apply(spec)


Edit = Callable[[Spec], Spec]
"""One change to a spec; a mutant is one edit or several in turn (:func:`_then`)."""


def _need(spec: Spec, state: str, event: str) -> None:
    if (state, event) not in spec.outcomes:
        raise MutantNotApplicable(f"the spec has no pair ({state}, {event})")


def _need_state(spec: Spec, state: str) -> None:
    if state not in spec.state_names:
        raise MutantNotApplicable(f"the spec has no state {state!r}")


def _cell(state: str, event: str, new: Callable[[Spec, Outcome], Outcome]) -> Edit:
    """The edit putting ``new(spec, old cell)`` in the cell of ``(state, event)``."""
    def edit(spec: Spec) -> Spec:
        _need(spec, state, event)
        cell = new(spec, spec.outcomes[(state, event)])
        return dataclasses.replace(spec, outcomes={**spec.outcomes, (state, event): cell})
    return edit


def _to(state: str, event: str, target: str, actions: tuple[str, ...] = ()) -> Edit:
    def new(spec: Spec, old: Outcome) -> Outcome:
        _need_state(spec, target)
        return Outcome(state, event, target=target, actions=actions)
    return _cell(state, event, new)


def _reject(state: str, event: str, code: str) -> Edit:
    return _cell(state, event, lambda spec, old: Outcome(state, event, reject=code))


def _actions(state: str, event: str, actions: tuple[str, ...]) -> Edit:
    return _cell(state, event, lambda spec, old: dataclasses.replace(old, actions=actions))


def _copy_into(state: str, event: str, from_event: str) -> Edit:
    # The cell for `event` holds a copy of the `from_event` cell, event name included:
    # the copy-paste leaves `event` undefined and `from_event` defined twice.
    def new(spec: Spec, old: Outcome) -> Outcome:
        _need(spec, state, from_event)
        return spec.outcomes[(state, from_event)]
    return _cell(state, event, new)


def _ambiguous(state: str, event: str, target: str) -> Edit:
    return _cell(state, event, lambda spec, old: Outcome(state, event, target=target,
                                                         reject=old.reject or "ambiguous"))


def _admits(state: str, value: bool) -> Edit:
    def edit(spec: Spec) -> Spec:
        _need_state(spec, state)
        states = tuple(dataclasses.replace(s, admits_commands=value) if s.name == state else s
                       for s in spec.states)
        return dataclasses.replace(spec, states=states)
    return edit


def _drop(state: str, event: str) -> Edit:
    def edit(spec: Spec) -> Spec:
        _need(spec, state, event)
        return dataclasses.replace(spec, outcomes={k: v for k, v in spec.outcomes.items()
                                                   if k != (state, event)})
    return edit


def _initial(state: str) -> Edit:
    def edit(spec: Spec) -> Spec:
        _need_state(spec, state)
        return dataclasses.replace(spec, initial=state)
    return edit


def _then(*edits: Edit) -> Edit:
    """The edits applied in turn (a mistake made in two cells)."""
    def edit(spec: Spec) -> Spec:
        for e in edits:
            spec = e(spec)
        return spec
    return edit


CRC = ("cancel_commands", "run_callbacks")

# The catalogue, one row a mistake: its name, its doc, and the edit that makes it.
MUTANTS: tuple[Mutant, ...] = (
    Mutant("arm_from_error", "arm is accepted in error and arms the robot",
           _to("error", "arm", "armed")),
    Mutant("arm_in_error_is_noop", "arm in error is accepted as a self-loop (caller told it worked)",
           _to("error", "arm", "error")),
    Mutant("callbacks_failed_to_disarmed", "a failed callback reports the robot disarmed",
           _to("disarming", "callbacks_failed", "disarmed")),
    Mutant("callbacks_failed_rejected", "callbacks_failed is rejected in disarming (robot stuck disarming)",
           _reject("disarming", "callbacks_failed", "no_disarm_in_progress")),
    Mutant("disarming_admits_commands", "commands are admitted while disarming",
           _admits("disarming", True)),
    Mutant("error_admits_commands", "commands are admitted in error",
           _admits("error", True)),
    Mutant("missing_pair", "the (armed, escalate) pair is left out",
           _drop("armed", "escalate")),
    Mutant("duplicated_pair", "the (armed, arm) cell is a copy-paste of (armed, disarm)",
           _copy_into("armed", "arm", "disarm")),
    Mutant("ambiguous_pair", "(error, arm) is both a rejection and a transition to armed",
           _ambiguous("error", "arm", "armed")),
    Mutant("force_disarm_from_armed", "force_disarm is accepted in armed and disarms without callbacks",
           _to("armed", "force_disarm", "disarmed", ("acknowledge",))),
    Mutant("force_disarm_lands_armed", "force_disarm in error lands in armed",
           _to("error", "force_disarm", "armed", ("acknowledge",))),
    Mutant("force_disarm_rejected_in_error", "force_disarm is rejected in error (no way out)",
           _reject("error", "force_disarm", "not_in_error")),
    Mutant("topology_down_to_disarmed", "topology_down in armed runs callbacks and lands in disarmed",
           _to("armed", "topology_down", "disarmed", CRC)),
    Mutant("topology_down_without_callbacks", "topology_down in armed skips run_callbacks",
           _actions("armed", "topology_down", ("cancel_commands",))),
    Mutant("topology_down_rejected_in_disarmed", "topology_down is ignored in disarmed",
           _reject("disarmed", "topology_down", "already_disarmed")),
    Mutant("escalate_armed_to_disarmed", "escalate in armed lands in disarmed",
           _to("armed", "escalate", "disarmed", ("cancel_commands",))),
    Mutant("escalate_error_to_armed", "escalate in error lands in armed",
           _to("error", "escalate", "armed")),
    Mutant("escalate_disarming_to_disarmed", "escalate in disarming lands in disarmed",
           _to("disarming", "escalate", "disarmed")),
    Mutant("escalate_error_to_disarmed", "escalate in error clears the error",
           _to("error", "escalate", "disarmed")),
    Mutant("arm_command_failed_to_error", "a failed arm command escalates to error",
           _to("disarmed", "arm_command_failed", "error")),
    Mutant("disarm_command_failed_to_disarmed", "a failed disarm command reports the robot disarmed",
           _to("armed", "disarm_command_failed", "disarmed", ("cancel_commands",))),
    Mutant("command_failed_after_flip_to_disarmed", "a command failing after its flip disarms",
           _to("armed", "command_failed_after_flip", "disarmed")),
    Mutant("disarm_from_disarming_to_armed", "disarm while disarming re-arms",
           _to("disarming", "disarm", "armed")),
    Mutant("arm_from_disarming", "arm overtakes a disarm in progress",
           _to("disarming", "arm", "armed")),
    Mutant("callbacks_ok_to_armed", "callbacks_ok lands in armed instead of disarmed",
           _to("disarming", "callbacks_ok", "armed")),
    Mutant("callbacks_ok_clears_error", "a late callbacks_ok in error reports the robot disarmed",
           _to("error", "callbacks_ok", "disarmed")),
    Mutant("disarmed_unreachable", "callbacks_ok and force_disarm both go to error",
           _then(_to("disarming", "callbacks_ok", "error"),
                 _to("error", "force_disarm", "error", ("acknowledge",)))),
    Mutant("disarming_unreachable", "disarm, controller_shutdown and process_lost in armed go straight to error",
           _then(_to("armed", "disarm", "error", CRC), _to("armed", "controller_shutdown", "error", CRC),
                 _to("armed", "process_lost", "error", CRC))),
    Mutant("arm_rejected_in_disarmed", "arm is rejected in disarmed (armed unreachable)",
           _reject("disarmed", "arm", "already_disarmed")),
    Mutant("disarm_skips_callbacks", "disarm in armed enters disarming without run_callbacks",
           _actions("armed", "disarm", ("cancel_commands",))),
    Mutant("disarm_straight_to_disarmed", "disarm in armed runs callbacks and lands in disarmed directly",
           _to("armed", "disarm", "disarmed", CRC)),
    Mutant("disarm_rejected_in_armed", "disarm is rejected in armed",
           _reject("armed", "disarm", "already_armed")),
    Mutant("shutdown_leaves_armed", "controller_shutdown leaves an armed robot armed",
           _reject("armed", "controller_shutdown", "already_armed")),
    Mutant("robot_down_to_disarmed", "robot_down in armed runs callbacks and lands in disarmed",
           _to("armed", "robot_down", "disarmed", CRC)),
    Mutant("initial_armed", "the robot starts armed",
           _initial("armed")),
)
