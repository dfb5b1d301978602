"""A component may read its robot's safety state until it has stopped.

``Robot.stop`` disarms the robot, then stops its component tree. A driver's thread
that reads ``ctx.safety.is_armed`` (or ``safety.state(robot)``) on its way out, after
its ``stopping`` event is set, must get the state the stop left the robot in, not an
exception: the robot is forgotten by the safety controller only once every component
has stopped (docs/safety-runtime.md "Stopping").
"""

from __future__ import annotations

import threading
from typing import Any

from beambots import Controller, Robot, safety


class Reads:
    """What the component's thread read after its stopping event was set."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Start empty: the test may run more than once in one interpreter (mutmut
        runs the suite twice in its own process before it mutates anything)."""
        self.values: list[tuple[str, Any]] = []
        self.started = threading.Event()
        self.done = threading.Event()


READS = Reads()


class ReadsOnStop(Controller):
    """A driver whose run loop reads the robot's state from its own thread as it stops
    (as a heartbeat that drops its enable line when the robot is not armed)."""

    def run(self, ctx: Any) -> None:
        READS.started.set()
        ctx.stopping.wait()
        try:
            for what, read in (("ctx.safety.is_armed", lambda: ctx.safety.is_armed),
                               ("ctx.safety.state", lambda: ctx.safety.state.value),
                               ("safety.is_armed", lambda: safety.is_armed(ctx.robot)),
                               ("safety.state", lambda: safety.state(ctx.robot).value)):
                try:
                    READS.values.append((what, read()))
                except Exception as exc:  # the defect: the robot was forgotten before we stopped
                    READS.values.append((what, exc))
        finally:
            READS.done.set()


class StopReader(Robot):
    controllers = [Controller("reader", ReadsOnStop)]


def test_a_component_reads_the_robots_state_from_its_own_thread_while_it_stops(controller) -> None:
    READS.reset()
    r = StopReader.start(safety_controller=controller)
    try:
        assert READS.started.wait(30)
        safety.arm(r)
        r.stop()
        assert READS.done.is_set()  # the stop joined the component's thread
        assert READS.values == [("ctx.safety.is_armed", False), ("ctx.safety.state", "disarmed"),
                                ("safety.is_armed", False), ("safety.state", "disarmed")]
        # Once stopped, the robot is forgotten as before.
        assert r.name not in controller.robots()
    finally:
        r.stop()
