"""Every supervision test must leave no supervision thread behind (census by prefix)."""

from __future__ import annotations

import pytest

from beambots.supervision import supervision_threads


@pytest.fixture(autouse=True)
def no_thread_left_behind():
    before = set(supervision_threads())
    yield
    # stop()/join() return only after every thread was joined, so the census is exact
    # right away; no grace period (that would hide a leak).
    leaked = [t.name for t in supervision_threads() if t not in before]
    assert not leaked, f"supervision threads left running: {leaked}"
