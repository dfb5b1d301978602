"""Hypothesis stateful test of the controller against the generated table.

Every request's outcome (the state after it, and the rejection code or error it
raised) is predicted from ``beambots._generated.step`` alone and checked; a disarm can
be held on another thread (its callback blocked) while later requests meet it, and
released in any later step, so the outcome of a run that was overtaken (escalated,
force-disarmed, re-armed and disarmed again) is checked too. Every published
transition must also be an edge of the spec, in order.

Runs derandomized (a fixed example sequence, so CI sees the same run every time),
plus committed seed sequences (``SEEDS``) replayed through the same rules on every run;
``make stateful-long`` (``BEAMBOTS_STATEFUL=long``) runs many more random examples.
"""

from __future__ import annotations

import os
import threading

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule
from safety_helpers import SPEC_PATH

from beambots._generated.safety_machine import Event, SafetyState, step
from beambots.errors import DisarmFailed, Failed, SafetyError
from beambots.pubsub import Transition
from beambots.safety import SafetyController
from beambots.spec import load_spec

SPEC = load_spec(SPEC_PATH)
EDGES = {(o.source, o.target) for o in SPEC.transitions() if not o.is_self_loop}
WAIT = 60.0
DISARMING = SafetyState.DISARMING
OK, FAILED = Event("callbacks_ok"), Event("callbacks_failed")


class Behaviour:
    """The servo's disarm callback: what it does is set by the rules.

    With ``hold`` set, the next call blocks until :meth:`release` (only that call:
    callbacks run by later requests meanwhile return at once).
    """

    def __init__(self) -> None:
        self.kind = "ok"
        self._lock = threading.Lock()
        self._hold: threading.Event | None = None
        self.started = threading.Event()

    def hold_next(self) -> threading.Event:
        with self._lock:
            self._hold = threading.Event()
            self.started.clear()
            return self._hold

    def __call__(self, opts) -> object:
        with self._lock:
            gate, self._hold = self._hold, None
        if gate is not None:
            self.started.set()
            assert gate.wait(WAIT), "held callback never released"
        if self.kind == "failed":
            return Failed("simulated bus error")
        if self.kind == "raises":
            raise OSError("simulated I/O error")
        return None


class Held:
    """A disarm running on its own thread, its servo callback blocked."""

    def __init__(self, ctl: SafetyController, behaviour: Behaviour) -> None:
        self.gate = behaviour.hold_next()
        self.error: BaseException | None = None
        self.report = None
        self.thread = threading.Thread(target=self._run, args=(ctl,), name="stateful-held-disarm")
        self.thread.start()
        assert behaviour.started.wait(WAIT), "held disarm's callback never started"

    def _run(self, ctl: SafetyController) -> None:
        try:
            self.report = ctl.disarm("h")
        except BaseException as exc:  # the rule checks it
            self.error = exc


class TableDrivenRequests(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.ctl = SafetyController(install_shutdown_hooks=False)
        self.ctl.add_robot("h", disarm_timeout=WAIT)
        self.behaviour = Behaviour()
        self.ctl.register("h", ("base", "servo"), self.behaviour)
        self.ctl.register("h", ("base", "other"), lambda opts: None)
        self.sub = self.ctl.pubsub("h").subscribe(("state_machine",), maxsize=100_000)
        self.model = SafetyState(SPEC.initial)
        self.last = SPEC.initial
        self.held: list[Held] = []  # at most two, oldest first
        self.owner: Held | None = None  # the held run whose disarming period this is

    # ----------------------------------------------------------- predictions
    def _outcome_of_callbacks(self) -> Event:
        return OK if self.behaviour.kind == "ok" else FAILED

    def _expect(self, event: Event, call, *args, **kwargs) -> None:
        """Fire ``call`` (which requests ``event``) and check it against the table."""
        st_ = step(self.model, event)
        if st_.reject is not None:
            try:
                call(*args, **kwargs)
            except SafetyError as exc:
                assert exc.code == st_.reject, (self.model, event, exc.code, st_.reject)
            else:
                raise AssertionError(f"{event} in {self.model} was accepted; the table rejects it "
                                     f"with {st_.reject}")
            assert self.ctl.state("h") is self.model
            return
        target = st_.target
        assert target is not None
        raised: BaseException | None = None
        try:
            call(*args, **kwargs)
        except (SafetyError, DisarmFailed) as exc:
            raised = exc
        if target is DISARMING:  # the table's transient target: the callbacks' outcome decides
            final = step(DISARMING, self._outcome_of_callbacks()).target
            assert final is not None
            if self.behaviour.kind == "ok":
                assert raised is None, raised
            else:
                assert isinstance(raised, DisarmFailed) and raised.code == "disarm_failed", raised
            target = final
        else:
            assert raised is None, raised
        if target is not self.model:
            self.owner = None  # the disarming period (if any) ended here
        self.model = target
        assert self.ctl.state("h") is self.model, (event, self.ctl.state("h"), self.model)

    # ----------------------------------------------------------------- rules
    @rule()
    def arm(self) -> None:
        self._expect(Event.ARM, self.ctl.arm, "h")

    # Every rule that may run callbacks draws what the servo's callback does this time.
    KIND = st.sampled_from(["ok", "failed", "raises"])

    @rule(kind=KIND)
    def disarm(self, kind: str) -> None:
        self.behaviour.kind = kind
        self._expect(Event.DISARM, self.ctl.disarm, "h")

    @rule()
    def force_disarm(self) -> None:
        self._expect(Event.FORCE_DISARM, self.ctl.force_disarm, "h", operator="hypothesis", reason="test")

    @rule()
    def escalate(self) -> None:
        self._expect(Event.ESCALATE, self.ctl.escalate, "h")

    @rule(kind=KIND)
    def topology_down(self, kind: str) -> None:
        self.behaviour.kind = kind
        self._expect(Event.TOPOLOGY_DOWN, self.ctl.topology_down, "h", "simulated")

    @rule()
    def report_error(self) -> None:
        self.ctl.report_error("h", ("base", "servo"), "simulated")
        assert self.ctl.state("h") is self.model  # publishes, changes nothing

    @precondition(lambda self: len(self.held) < 2 and step(self.model, Event.DISARM).target is DISARMING)
    @rule()
    def hold_a_disarm(self) -> None:
        h = Held(self.ctl, self.behaviour)
        self.held.append(h)
        self.owner = h
        self.model = DISARMING
        assert self.ctl.state("h") is DISARMING

    @precondition(lambda self: bool(self.held) and self.model is DISARMING)
    @rule()
    def overtake_the_held_disarm(self) -> None:
        """Escalate, acknowledge and re-arm while a disarm's callback still hangs: the
        sequence after which that run's late outcome must be ignored."""
        self.escalate()
        self.force_disarm()
        self.arm()

    @precondition(lambda self: bool(self.held))
    @rule(kind=KIND, which=st.integers(0, 1))
    def release_a_held_disarm(self, kind: str = "ok", which: int = 0) -> None:
        self.behaviour.kind = kind  # what the held callback does once released
        held = self.held.pop(which % len(self.held))
        # Only the run that began the current disarming period may end it; an older
        # run (overtaken by an escalation, a force_disarm and a newer disarm) may not.
        still_mine = self.model is DISARMING and self.owner is held
        if still_mine:
            self.owner = None
        held.gate.set()
        held.thread.join(WAIT)
        assert not held.thread.is_alive()
        ok = self.behaviour.kind == "ok"
        if still_mine:
            self.model = step(DISARMING, OK if ok else FAILED).target
        # else: an escalation, a topology_down or a newer disarm decided; this run's
        # outcome must change nothing.
        assert self.ctl.state("h") is self.model, (still_mine, self.ctl.state("h"), self.model)
        if not ok:
            assert isinstance(held.error, DisarmFailed) and held.error.code == "disarm_failed", held.error
        elif self.model is SafetyState.ERROR:
            assert isinstance(held.error, SafetyError) and held.error.code == "in_error", held.error
        else:
            assert held.error is None, held.error

    # ------------------------------------------------------------ invariants
    @invariant()
    def published_transitions_are_a_path_of_the_spec(self) -> None:
        for msg in self.sub.drain():
            t = msg.payload
            assert isinstance(t, Transition)
            edge = (t.from_state.value, t.to_state.value)
            assert edge[0] == self.last, (self.last, edge)
            assert edge in EDGES, edge
            self.last = edge[1]
        assert self.last == self.model.value

    def teardown(self) -> None:
        try:
            while self.held:
                self.release_a_held_disarm()
        finally:
            for h in self.held:  # a failed check above must not leave a callback blocked
                h.gate.set()
                h.thread.join(WAIT)
        self.published_transitions_are_a_path_of_the_spec()
        assert self.ctl.state("h").value == self.last == self.model.value
        self.ctl.shutdown()


if os.environ.get("BEAMBOTS_STATEFUL") == "long":
    _settings = settings(max_examples=2000, stateful_step_count=60, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow])
else:
    # Derandomized: the same examples on every run, no example database needed.
    _settings = settings(max_examples=200, stateful_step_count=30, deadline=None, derandomize=True,
                         database=None, suppress_health_check=[HealthCheck.too_slow])
TableDrivenRequests.TestCase.settings = _settings
test_requests_follow_the_generated_table = TableDrivenRequests.TestCase


# Sequences worth replaying on every run whatever hypothesis draws: each once found
# a bug or kills a known mutant (docs/testing.md). They go through the same rules and
# the same table checks as the generated examples.
SEEDS = {
    "overtaken_run_is_ignored": [("arm",), ("hold_a_disarm",), ("overtake_the_held_disarm",),
                                 ("hold_a_disarm",), ("release_a_held_disarm", "ok", 0),
                                 ("release_a_held_disarm", "ok", 0)],
    "topology_down_overtakes_then_rearm": [("arm",), ("hold_a_disarm",), ("topology_down", "ok"),
                                           ("force_disarm",), ("arm",), ("hold_a_disarm",),
                                           ("release_a_held_disarm", "failed", 0),
                                           ("release_a_held_disarm", "failed", 0)],
    "failed_disarm_then_acknowledge": [("arm",), ("disarm", "raises"), ("arm",), ("force_disarm",),
                                       ("arm",), ("disarm", "failed"), ("escalate",), ("force_disarm",)],
}


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_seed_sequences_follow_the_generated_table(name: str) -> None:
    machine = TableDrivenRequests()
    try:
        for rule_name, *args in SEEDS[name]:
            getattr(machine, rule_name)(*args)
            machine.published_transitions_are_a_path_of_the_spec()
    finally:
        machine.teardown()
