"""Fault: a component that crashes on every start, 1 to 4 joints deep.

Every restart below the topology is charged to the topology's budget as well, so the
robot reaches ``error`` after ``topology_max_restarts + 1`` crashes whatever the depth
(docs/supervision.md "Bounded escalation"); per-supervisor OTP budgets alone would
need ``(max_restarts + 1) ** depth`` crashes within one window.
"""

from __future__ import annotations

import threading

import pytest

from beambots import Actuator, Joint, Link, Robot, Settings, safety

CRASHES = {"n": 0, "at_disarm": []}
LOCK = threading.Lock()
ARMED = threading.Event()  # the loop starts once the robot is armed


class Looping(Actuator):
    """Crashes as soon as it runs once the robot is armed, on every incarnation."""

    def start(self, ctx):
        ctx.register_disarm({"name": "looping"})

    def run(self, ctx):
        while not ARMED.wait(0.05):
            if ctx.stopping.is_set():
                return
        with LOCK:
            CRASHES["n"] += 1
        raise RuntimeError("servo does not answer")

    @staticmethod
    def disarm(opts):
        # Runs at topology_down, before the root restarts the topology: the crash count
        # here is the count that escalated.
        with LOCK:
            CRASHES["at_disarm"].append(CRASHES["n"])


def _chain(depth: int):
    """``Link base → Joint j1 → Link l1 → … → Joint j<depth> → Looping``."""
    node = Joint(f"j{depth}", Actuator("servo", Looping))
    for level in range(depth - 1, 0, -1):
        node = Joint(f"j{level}", Link(f"l{level}", node))
    return Link("base", node)


@pytest.fixture(autouse=True)
def _reset():
    ARMED.clear()
    with LOCK:
        CRASHES["n"] = 0
        CRASHES["at_disarm"].clear()


@pytest.mark.parametrize("depth", [1, 2, 3, 4])
def test_crash_loop_reaches_error_within_a_bound_independent_of_depth(start, depth):
    class R(Robot):
        # A window no loaded machine can outlast: the test is about the count.
        settings = Settings(topology_max_restarts=3, topology_max_seconds=600.0)
        topology = _chain(depth)

    robot = start(R)
    sub = robot.subscribe(("state_machine",))
    safety.arm(robot)
    ARMED.set()
    seen = []
    while True:
        msg = sub.get(timeout=60.0)
        assert msg is not None, f"depth {depth}: no transition to error (transitions {seen}, {CRASHES})"
        if msg.path != ("state_machine",):
            continue  # an operational transition (a subtopic)
        seen.append(msg.payload.to_state)
        if msg.payload.to_state == "error":
            break
    assert safety.in_error(robot)
    assert robot.safety_controller.last_causes(robot.name)["state"] == "topology_failure"
    with LOCK:
        at = CRASHES["at_disarm"][0]
    # max_restarts granted restarts, then the crash that overspends the budget.
    assert at == R.settings.topology_max_restarts + 1


def test_a_single_crash_is_still_absorbed(start):
    runs = {"n": 0}
    restarted = threading.Event()

    class Once(Actuator):
        def start(self, ctx):
            ctx.register_disarm({})

        def run(self, ctx):
            runs["n"] += 1
            if runs["n"] == 1:
                raise RuntimeError("one glitch")
            restarted.set()
            ctx.stopping.wait()

        @staticmethod
        def disarm(opts):
            return None

    class R(Robot):
        topology = Link("base", Joint("j1", Link("l1", Joint("j2", Link("l2", Joint("j3", Actuator("s", Once)))))))

    robot = start(R)
    safety.arm(robot)
    assert restarted.wait(30.0)
    assert robot.wait_running(30.0)
    assert safety.is_armed(robot)


def test_intermediate_budget_is_a_setting():
    s = Settings(supervisor_max_restarts=1, supervisor_max_seconds=2.0)
    assert (s.supervisor_max_restarts, s.supervisor_max_seconds) == (1, 2.0)
    assert (Settings().supervisor_max_restarts, Settings().supervisor_max_seconds) == (3, 5.0)
    from beambots.errors import DefinitionError
    with pytest.raises(DefinitionError, match="supervisor_max_restarts"):
        Settings(supervisor_max_restarts=-1)
    with pytest.raises(DefinitionError, match="supervisor_max_seconds"):
        Settings(supervisor_max_seconds=float("inf"))
