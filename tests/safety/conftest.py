"""Fixtures of the safety runtime tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from safety_helpers import SPEC_PATH, Disarming

from beambots.safety import SafetyController
from beambots.spec import Spec, load_spec


@pytest.fixture(scope="session")
def spec() -> Spec:
    return load_spec(SPEC_PATH)


@pytest.fixture
def ctl() -> Iterator[SafetyController]:
    c = SafetyController(install_shutdown_hooks=False)
    c.add_robot("r")
    yield c


@pytest.fixture
def disarmings() -> Iterator[list[Disarming]]:
    """Collects Disarming helpers so a failing test never leaves a thread blocked."""
    made: list[Disarming] = []
    yield made
    for d in made:
        d.blocker.release.set()
        d.thread.join(60)


@pytest.fixture
def start() -> Iterator[Callable[..., Any]]:
    """``start(RobotClass)``: the robot started on its own controller, stopped after."""
    controller = SafetyController(install_shutdown_hooks=False)
    robots: list[Any] = []

    def _start(cls: Any, **kw: Any) -> Any:
        r = cls.start(safety_controller=controller, **kw)
        robots.append(r)
        return r

    yield _start
    for r in reversed(robots):
        r.stop()
    controller.shutdown()
