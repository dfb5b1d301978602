"""Hypothesis stateful test: requests from several threads at once; every published
transition sequence must be a path of the spec."""

from __future__ import annotations

import concurrent.futures
import threading

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule
from safety_helpers import SPEC_PATH

from beambots.errors import Failed, SafetyError
from beambots.pubsub import Transition
from beambots.safety import SafetyController
from beambots.spec import load_spec

SPEC = load_spec(SPEC_PATH)
EDGES = {(o.source, o.target) for o in SPEC.transitions() if not o.is_self_loop}
# Codes a request may legitimately answer: the spec's, plus the runtime's own.
CODES = set(SPEC.codes) | {"disarm_failed", "in_error"}


class Behaviour:
    """What the registered callback does next; rules change it from the test thread."""

    def __init__(self) -> None:
        self.kind = "ok"
        self.gate = threading.Event()
        self.gate.set()

    def __call__(self, opts) -> object:
        self.gate.wait(30)
        if self.kind == "failed":
            return Failed("simulated bus error")
        if self.kind == "raises":
            raise OSError("simulated I/O error")
        return None


class ConcurrentRequests(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.ctl = SafetyController(install_shutdown_hooks=False)
        self.ctl.add_robot("h", disarm_timeout=30)
        self.behaviour = Behaviour()
        self.ctl.register("h", ("base", "servo"), self.behaviour)
        self.ctl.register("h", ("base", "other"), lambda opts: None)
        self.sub = self.ctl.pubsub("h").subscribe(("state_machine",), maxsize=100_000)
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=4)
        self.futures: list[concurrent.futures.Future] = []
        self.last = SPEC.initial
        self.errors: list[BaseException] = []

    def _submit(self, fn, *args, **kwargs) -> None:
        def call() -> None:
            try:
                fn(*args, **kwargs)
            except SafetyError as exc:
                if exc.code not in CODES:
                    self.errors.append(exc)
            except BaseException as exc:  # anything else is a bug
                self.errors.append(exc)
        self.futures.append(self.pool.submit(call))

    @rule()
    def arm(self) -> None:
        self._submit(self.ctl.arm, "h")

    @rule()
    def disarm(self) -> None:
        self._submit(self.ctl.disarm, "h")

    @rule()
    def force_disarm(self) -> None:
        self._submit(self.ctl.force_disarm, "h", operator="hypothesis")

    @rule()
    def report_error(self) -> None:
        self._submit(self.ctl.report_error, "h", ("base", "servo"), "simulated")

    @rule()
    def escalate(self) -> None:
        self._submit(self.ctl.escalate, "h")

    @rule()
    def topology_down(self) -> None:
        self._submit(self.ctl.topology_down, "h", "simulated")

    @rule(kind=st.sampled_from(["ok", "failed", "raises"]))
    def callback_behaviour(self, kind: str) -> None:
        self.behaviour.kind = kind

    @rule(hold=st.booleans())
    def hold_callbacks(self, hold: bool) -> None:
        # Holding widens the window in which requests meet a running disarm.
        if hold:
            self.behaviour.gate.clear()
        else:
            self.behaviour.gate.set()

    @invariant()
    def published_transitions_are_a_path_of_the_spec(self) -> None:
        for msg in self.sub.drain():
            t = msg.payload
            assert isinstance(t, Transition)
            edge = (t.from_state.value, t.to_state.value)
            assert edge[0] == self.last, (self.last, edge)
            assert edge in EDGES, edge
            self.last = edge[1]
        assert not self.errors, self.errors

    def teardown(self) -> None:
        self.behaviour.gate.set()
        for f in self.futures:
            f.result(timeout=60)
        self.pool.shutdown(wait=True)
        self.published_transitions_are_a_path_of_the_spec()
        assert self.ctl.state("h").value == self.last


ConcurrentRequests.TestCase.settings = settings(
    max_examples=40, stateful_step_count=25, deadline=None,
    suppress_health_check=[HealthCheck.too_slow])
test_concurrent_requests_follow_the_spec = ConcurrentRequests.TestCase
