"""RestartBudget: one window charged by every supervisor of a subtree."""

from __future__ import annotations

import contextlib
import threading

import pytest

from beambots.supervision import ChildSpec, RestartBudget, Supervisor, SupervisorStartError


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_budget_counts_within_its_window():
    clock = Clock()
    b = RestartBudget("t", 2, 10.0, clock=clock)
    assert [b.charge(), b.charge(), b.charge()] == [1, 2, 3]
    clock.t = 10.5
    assert b.charge() == 1


def test_budget_rejects_bad_arguments():
    with pytest.raises(ValueError, match="max_restarts"):
        RestartBudget("t", -1, 1.0)
    with pytest.raises(ValueError, match="max_seconds"):
        RestartBudget("t", 1, 0)
    with pytest.raises(TypeError, match="shared_budget"):
        Supervisor("s", shared_budget=3)  # type: ignore[arg-type]


def test_nested_crash_loop_fails_the_top_within_the_shared_budget():
    crashes = []
    lock = threading.Lock()

    class Crasher:
        def start(self, ctx):
            pass

        def run(self, ctx):
            with lock:
                crashes.append(ctx.incarnation)
            raise RuntimeError("boom")

    budget = RestartBudget("top", 3, 600.0)

    def level(n):
        if n == 0:
            return ChildSpec("w", Crasher)
        return ChildSpec(f"s{n}", lambda: Supervisor(f"s{n}", [level(n - 1)], max_restarts=3, max_seconds=600.0,
                                                     shared_budget=budget), shutdown_timeout=None)

    top = Supervisor("top", [level(3)], max_restarts=3, max_seconds=600.0, shared_budget=budget)
    down = threading.Event()
    info = []
    top.monitor(lambda i: (info.append(i), down.set()))
    # The loop may spend the budget while start() still runs; the monitor says so either way.
    with contextlib.suppress(SupervisorStartError):
        top.start()
    assert down.wait(30.0)
    assert top.join(30.0)
    assert not info[0].normal
    assert len(crashes) == 4
