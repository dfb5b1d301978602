"""The neutral model of a safety spec: plain frozen dataclasses.

Loader → :class:`Spec` → checks (z3, in ``proofs/``) → templates (``generator/``).
Renderers and proofs take this model, never the raw TOML.
"""

from __future__ import annotations

from dataclasses import dataclass, field

STATE_KINDS = ("safe", "operational", "transient", "fault")
EVENT_KINDS = ("request", "outcome", "supervision", "routing")
#: The actions the runtime implements; a spec may declare (and use) only these.
ACTIONS = ("run_callbacks", "acknowledge", "cancel_commands")
#: How a transition's actions are ordered; the runtime implements only "listed" (one
#: after the other, in the order the cell lists them).
ACTION_ORDERS = ("listed",)


@dataclass(frozen=True)
class StateDef:
    """One state.

    Attributes:
        start: a robot may be started in this state.
        restart_as: the state a robot starts in when the journal's last record for it
            is this state (the process stopped uncleanly); ``""`` only in models built
            by hand, never from the loader.
        command_reject: the code ``robot.execute`` refuses with in this state (set
            exactly when ``admits_commands`` is false).
    """

    name: str
    kind: str
    admits_commands: bool
    doc: str = ""
    start: bool = False
    restart_as: str = ""
    command_reject: str | None = None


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
class ActionDef:
    name: str
    doc: str = ""


@dataclass(frozen=True)
class CodeDef:
    """A code a caller can see: a cell's rejection or a runtime refusal outside the table."""

    name: str
    doc: str = ""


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
    actions: tuple[ActionDef, ...] = ()
    code_defs: tuple[CodeDef, ...] = ()
    action_order: str = "listed"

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
    def cell_codes(self) -> tuple[str, ...]:
        """Every rejection code a cell uses, sorted and unique."""
        return tuple(sorted({o.reject for o in self.outcomes.values() if o.reject}))

    @property
    def codes(self) -> tuple[str, ...]:
        """Every code a caller can see (cells' and declared ones), sorted and unique."""
        return tuple(sorted({*self.cell_codes, *(c.name for c in self.code_defs)}))

    @property
    def action_names(self) -> tuple[str, ...]:
        """Declared actions in file order, then any used by a cell but not declared."""
        declared = [a.name for a in self.actions]
        used = [a for o in self.outcomes.values() for a in o.actions if a not in declared]
        return tuple(dict.fromkeys([*declared, *used]))

    def states_of_kind(self, kind: str) -> tuple[str, ...]:
        return tuple(s.name for s in self.states if s.kind == kind)

    def events_of_kind(self, kind: str) -> tuple[str, ...]:
        return tuple(e.name for e in self.events if e.kind == kind)

    def code_doc(self, code: str) -> str:
        for c in self.code_defs:
            if c.name == code:
                return c.doc
        return ""

    def action_doc(self, action: str) -> str:
        for a in self.actions:
            if a.name == action:
                return a.doc
        return ""
