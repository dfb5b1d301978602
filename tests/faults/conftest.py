"""Fixtures for the fault-injection suite: an isolated controller, robots stopped after."""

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
