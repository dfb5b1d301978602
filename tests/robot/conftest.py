"""Fixtures for robot tests: an isolated safety controller per test, robots stopped after."""

from __future__ import annotations

import pytest

from beambots import SafetyController


@pytest.fixture
def controller():
    ctl = SafetyController(install_shutdown_hooks=False)
    yield ctl
    ctl.shutdown()


@pytest.fixture
def start(controller):
    robots = []

    def _start(cls, **kw):
        r = cls.start(safety_controller=controller, **kw)
        robots.append(r)
        return r

    yield _start
    for r in reversed(robots):
        r.stop()


class SafetyTransitions:
    """A ``("state_machine",)`` subscription that yields only the safety transitions
    (operational ones are published under the same prefix, with their own payload)."""

    def __init__(self, robot):
        from beambots.pubsub import Transition

        self._kind = Transition
        self.sub = robot.subscribe(("state_machine",))

    def get(self, timeout=None):
        while True:
            m = self.sub.get(timeout=timeout)
            if m is None or isinstance(m.payload, self._kind):
                return m


@pytest.fixture
def safety_transitions():
    """``safety_transitions(robot)``: a subscription to the robot's safety transitions."""
    return SafetyTransitions
