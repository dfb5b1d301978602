"""Fixtures of the evidence tests: an isolated safety controller per test, robots stopped after."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from beambots import Robot, SafetyController


@pytest.fixture
def ctl() -> Iterator[SafetyController]:
    c = SafetyController(install_shutdown_hooks=False)
    yield c
    c.shutdown()


@pytest.fixture
def start(ctl: SafetyController) -> Iterator[Callable[..., Any]]:
    """Start a robot class on the test's controller; every robot is stopped afterwards."""
    robots: list[Robot] = []

    def _start(cls: type[Robot], **kw: Any) -> Robot:
        r = cls.start(safety_controller=ctl, **kw)
        robots.append(r)
        return r

    yield _start
    for r in reversed(robots):
        r.stop()
