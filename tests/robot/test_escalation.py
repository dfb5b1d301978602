"""The reference's four escalation steps, through a running robot."""

from __future__ import annotations

import threading

import pytest

from beambots import Actuator, Controller, Joint, Link, Robot, Settings, safety
from beambots.supervision import supervision_threads


class Switch:
    """Lets a test make a component crash on demand, and count starts and disarms."""

    def __init__(self):
        self.lock = threading.Lock()
        self.starts: dict[str, int] = {}
        self.disarms: list[dict] = []
        self.started = threading.Condition(self.lock)
        self.disarmed = threading.Condition(self.lock)

    def reset(self):
        with self.lock:
            self.starts.clear()
            self.disarms.clear()

    def wait_starts(self, name, n, timeout=10.0):
        with self.started:
            return self.started.wait_for(lambda: self.starts.get(name, 0) >= n, timeout)


SW = Switch()


class Part:
    """The shared disarm callback: records its opts."""

    @staticmethod
    def disarm(opts):
        with SW.disarmed:
            SW.disarms.append(dict(opts))
            SW.disarmed.notify_all()


class Bus(Controller):
    def start(self, ctx):
        ctx.register_disarm({"name": "bus"})

    @staticmethod
    def disarm(opts):
        Part.disarm(opts)


@pytest.fixture(autouse=True)
def _reset():
    SW.reset()
    yield
    SW.reset()


def test_transient_crash_is_restarted_and_robot_stays_armed(start):
    class Flaky(Actuator):
        def start(self, ctx):
            ctx.register_disarm({"name": "flaky"})
            with SW.started:
                SW.starts["flaky"] = SW.starts.get("flaky", 0) + 1
                SW.started.notify_all()

        def run(self, ctx):
            if SW.starts["flaky"] == 1:
                raise RuntimeError("transient glitch")
            ctx.stopping.wait()

        @staticmethod
        def disarm(opts):
            Part.disarm(opts)

    class R(Robot):
        topology = Link("base", Joint("j", Actuator("flaky", Flaky)))

    r = start(R)
    safety.arm(r)
    assert SW.wait_starts("flaky", 2)
    assert safety.state(r) == "armed"
    # the restarted component replaced its registration: one entry for its path
    assert [e.path for e in r.safety_controller.registrations(r)] == [("base", "j", "flaky")]


def _crashing(name, crash_runs, gate=None):
    """A component class whose run() raises for its first ``crash_runs`` starts
    (waiting for ``gate`` first, when given, so the test can arm before the fault)."""

    class Crashing(Actuator):
        def start(self, ctx):
            ctx.register_disarm({"name": name})
            with SW.started:
                SW.starts[name] = SW.starts.get(name, 0) + 1
                self.n = SW.starts[name]
                SW.started.notify_all()

        def run(self, ctx):
            if gate is not None:
                gate.wait(30)
            if self.n <= crash_runs:
                raise RuntimeError(f"{name}: fault #{self.n}")
            ctx.stopping.wait()

        @staticmethod
        def disarm(opts):
            Part.disarm(opts)

    Crashing.__qualname__ = f"Crashing_{name}"
    return Crashing


class Steady(Actuator):
    def start(self, ctx):
        ctx.register_disarm({"name": ctx.options["name"]})
        with SW.started:
            SW.starts[ctx.options["name"]] = SW.starts.get(ctx.options["name"], 0) + 1
            SW.started.notify_all()

    @staticmethod
    def disarm(opts):
        Part.disarm(opts)


def test_exhausting_a_subtree_leaves_siblings_running(start):
    # The elbow's joint supervisor tolerates 1 restart; its second crash takes the
    # elbow subtree down, and the upper link restarts it: the shoulder is untouched.
    # Two restarts below the topology stay within its shared budget of 3.
    Elbow = _crashing("elbow", crash_runs=2)

    class R(Robot):
        settings = Settings(supervisor_max_restarts=1, supervisor_max_seconds=60.0,
                            topology_max_restarts=3, topology_max_seconds=60.0)
        topology = Link("base",
                        Joint("shoulder", Actuator("servo", Steady, name="shoulder"),
                              Link("upper", Joint("elbow", Actuator("servo", Elbow)))))

    r = start(R)
    safety.arm(r)
    assert SW.wait_starts("elbow", 3)
    assert safety.state(r) == "armed"
    assert SW.starts["shoulder"] == 1  # an elbow fault never restarts the shoulder


def test_exhausting_the_topology_budget_force_disarms_into_error(safety_transitions, start):
    go = threading.Event()
    Bad = _crashing("bad", crash_runs=10_000, gate=go)

    class R(Robot):
        settings = Settings(topology_max_restarts=2, topology_max_seconds=60.0)
        topology = Link("base", Joint("j", Actuator("servo", Bad)),
                        Joint("k", Actuator("servo", Steady, name="steady")))

    r = start(R)
    sub = safety_transitions(r)
    safety.arm(r)
    assert sub.get(timeout=5).payload.to_state == "armed"
    go.set()
    msg = sub.get(timeout=30)
    assert msg is not None, "topology budget never ran out"
    assert (msg.payload.from_state, msg.payload.to_state, msg.payload.cause) == ("armed", "error", "topology_failure")
    assert safety.state(r) == "error"
    # every callback ran, including those of components that were dead at that moment
    with SW.lock:
        names = {d["name"] for d in SW.disarms}
    assert {"bad", "steady"} <= names
    safety.force_disarm(r, operator="tester", reason="replaced the servo")
    assert safety.state(r) == "disarmed"


@pytest.mark.parametrize("budget", [0, 2, 4])
def test_budget_settings_change_how_many_crashes_are_tolerated(start, budget):
    class Counting(Actuator):
        def start(self, ctx):
            ctx.register_disarm({"name": "c"})
            with SW.started:
                SW.starts["c"] = SW.starts.get("c", 0) + 1
                SW.started.notify_all()
            raise RuntimeError("always fails")

        @staticmethod
        def disarm(opts):
            Part.disarm(opts)

    class R(Robot):
        settings = Settings(topology_max_restarts=budget, topology_max_seconds=60.0)
        topology = Link("base", Joint("j", Actuator("servo", Counting)))

    with pytest.raises(Exception):
        # A component that can never start exhausts the tree while the robot starts.
        start(R)
    # every restart below the topology is charged to its budget, so each topology
    # incarnation ends after `budget + 1` crashes whatever the depth, and the root
    # restarts the topology root_max_restarts (3) times:
    assert SW.starts["c"] == (budget + 1) * (3 + 1)


def test_callbacks_of_dead_components_still_run(safety_transitions, start, controller):
    go = threading.Event()
    Dead = _crashing("dead", crash_runs=10_000, gate=go)

    class R(Robot):
        settings = Settings(topology_max_restarts=0, topology_max_seconds=60.0)
        topology = Link("base", Joint("j", Actuator("servo", Steady, name="alive")),
                        Joint("k", Actuator("servo", Dead)))

    r = start(R)
    sub = safety_transitions(r)
    safety.arm(r)
    go.set()
    while True:
        m = sub.get(timeout=30)
        assert m is not None
        if m.payload.to_state == "error":
            break
    with SW.lock:
        names = [d["name"] for d in SW.disarms]
    assert "dead" in names and "alive" in names


def test_stopping_a_robot_is_not_a_topology_failure(safety_transitions, start, controller):
    class R(Robot):
        topology = Link("base", Joint("j", Actuator("servo", Steady, name="s")))

    r = R.start(safety_controller=controller)
    sub = safety_transitions(r)
    safety.arm(r)
    assert sub.get(timeout=5).payload.to_state == "armed"
    r.stop()
    seen = []
    while (m := sub.get(timeout=0.5)) is not None:
        seen.append((m.payload.to_state, m.payload.cause))
    assert ("error", "topology_failure") not in seen
    assert seen == [("disarming", "shutdown"), ("disarmed", "callbacks")]


def test_no_thread_left_behind_after_stop(controller):
    class R(Robot):
        controllers = [Controller("bus", Bus)]
        topology = Link("base", Joint("j", Actuator("servo", Steady, name="s")))

    before = set(threading.enumerate())
    r = R.start(safety_controller=controller)
    safety.arm(r)
    safety.disarm(r)
    safety.arm(r)
    r.stop()
    left = [t for t in supervision_threads() if t.is_alive()]
    assert left == []
    # Nothing at all outlives the robot: supervisors, components, commands, the audit,
    # pub/sub dispatch, the operator socket and the disarm executor's warm workers.
    extra = [t.name for t in set(threading.enumerate()) - before if t.is_alive()]
    assert extra == []
