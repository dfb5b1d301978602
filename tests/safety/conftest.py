"""Fixtures of the safety runtime tests."""

from __future__ import annotations

from collections.abc import Iterator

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
