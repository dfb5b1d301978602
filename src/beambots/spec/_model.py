"""The neutral model of a safety spec: plain frozen dataclasses.

Loader → :class:`Spec` → checks (z3, in ``proofs/``) → templates (``generator/``).
Renderers and proofs take this model, never the raw TOML.
"""

from __future__ import annotations

from dataclasses import dataclass, field

STATE_KINDS = ("safe", "operational", "transient", "fault")
EVENT_KINDS = ("request", "outcome", "supervision", "routing")
ACTIONS = ("run_callbacks", "acknowledge", "cancel_commands")


@dataclass(frozen=True)
class StateDef:
    name: str
    kind: str
    admits_commands: bool
    doc: str = ""


@dataclass(frozen=True)
class EventDef:
    name: str
    kind: str
    doc: str = ""


@dataclass(frozen=True)
class Outcome:
    """What an event does in a state: a transition (``target``) or a rejection (``reject``)."""

    source: str
    event: str
    target: str | None = None
    actions: tuple[str, ...] = ()
    reject: str | None = None

    @property
    def is_transition(self) -> bool:
        return self.target is not None

    @property
    def is_self_loop(self) -> bool:
        return self.target == self.source


@dataclass(frozen=True)
class Invariant:
    name: str
    rationale: str


@dataclass(frozen=True)
class Spec:
    """A validated safety spec.

    ``states`` and ``events`` keep file order; ``outcomes`` maps every
    ``(state, event)`` pair to its single :class:`Outcome`.
    """

    name: str
    initial: str
    doc: str
    states: tuple[StateDef, ...]
    events: tuple[EventDef, ...]
    outcomes: dict[tuple[str, str], Outcome] = field(hash=False)
    invariants: tuple[Invariant, ...] = ()
    sha256: str = ""
    source: str = "spec/safety.toml"

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def event_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.events)

    def state(self, name: str) -> StateDef:
        for s in self.states:
            if s.name == name:
                return s
        raise KeyError(name)

    def event(self, name: str) -> EventDef:
        for e in self.events:
            if e.name == name:
                return e
        raise KeyError(name)

    def outcome(self, state: str, event: str) -> Outcome:
        return self.outcomes[(state, event)]

    def transitions(self) -> list[Outcome]:
        """Every transition, in state then event file order."""
        return [self.outcomes[(s, e)] for s in self.state_names for e in self.event_names
                if self.outcomes[(s, e)].is_transition]

    def rejections(self) -> list[Outcome]:
        return [self.outcomes[(s, e)] for s in self.state_names for e in self.event_names
                if not self.outcomes[(s, e)].is_transition]

    @property
    def codes(self) -> tuple[str, ...]:
        """Every rejection code, sorted and unique."""
        return tuple(sorted({o.reject for o in self.outcomes.values() if o.reject}))
