"""Fixtures for hardware tests: a fake running robot (see hardware_helpers)."""

from __future__ import annotations

import pytest
from hardware_helpers import FakeRobot


@pytest.fixture
def robot():
    r = FakeRobot()
    yield r
    r.pubsub.close()
