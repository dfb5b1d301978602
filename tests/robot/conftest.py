"""Fixtures for robot tests: an isolated safety controller per test, robots stopped after."""

from __future__ import annotations

import pytest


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
