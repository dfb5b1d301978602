"""Supervision error paths: temporary children under one_for_all / rest_for_one, and a
child whose start never returns once it is asked to stop."""

from __future__ import annotations

import threading
from collections import Counter

import pytest
from evidence_helpers import WAIT, Call, Events

from beambots.supervision import ChildExited, ChildRestarted, ChildSpec, Supervisor


class Crew:
    """Workers that count their starts and crash on request (on their own thread)."""

    def __init__(self) -> None:
        self.starts: Counter[str] = Counter()
        self.cond = threading.Condition()
        self.ctx: dict[str, object] = {}
        self.crashing: set[str] = set()

    def spec(self, cid: str, restart: str = "permanent") -> ChildSpec:
        crew = self

        class W:
            def start(self, ctx) -> None:
                with crew.cond:
                    crew.starts[cid] += 1
                    crew.ctx[cid] = ctx
                    crew.cond.notify_all()

            def run(self, ctx) -> None:
                ctx.stopping.wait()
                with crew.cond:
                    if cid in crew.crashing:
                        crew.crashing.discard(cid)
                        raise RuntimeError(f"{cid} crashed")

        return ChildSpec(cid, W, restart=restart, shutdown_timeout=WAIT)

    def crash(self, cid: str) -> None:
        """Wake the current incarnation's run(), which then raises."""
        with self.cond:
            self.crashing.add(cid)
            self.ctx[cid].stopping.set()

    def wait_starts(self, cid: str, n: int) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.starts[cid] >= n, WAIT), dict(self.starts)


@pytest.mark.parametrize(("strategy", "order", "crash", "restarted", "kept"), [
    ("one_for_all", ["a", "t", "b"], "a", ["a", "b"], ["a", "b"]),
    ("rest_for_one", ["a", "t", "b"], "a", ["a", "b"], ["a", "b"]),
    ("rest_for_one", ["t", "a", "b"], "a", ["a", "b"], ["t", "a", "b"]),  # t is before a: untouched
])
def test_a_temporary_child_terminated_by_a_siblings_crash_is_dropped_not_restarted(
        strategy, order, crash, restarted, kept):
    crew, events = Crew(), Events()
    specs = [crew.spec(c, "temporary" if c == "t" else "permanent") for c in order]
    sup = Supervisor("sup", specs, strategy=strategy, max_restarts=5, max_seconds=60.0, on_event=events.append)
    sup.start()
    try:
        crew.crash(crash)
        events.wait_for(ChildRestarted)
        for c in restarted:
            crew.wait_starts(c, 2)
        assert [c.id for c in sup.which_children()] == kept
    finally:
        assert sup.stop(WAIT)
    assert crew.starts["t"] == 1  # OTP: a temporary child is never restarted


class StartsForever:
    """start() ignores ``ctx.stopping`` until the test lets it go."""

    def __init__(self, entered: threading.Event, release: threading.Event) -> None:
        self.entered, self.release = entered, release

    def start(self, ctx) -> None:
        self.entered.set()
        self.release.wait(WAIT)


def test_a_child_whose_start_outlives_its_shutdown_timeout_is_abandoned_on_stop():
    entered, release = threading.Event(), threading.Event()
    events = Events()
    sup = Supervisor("sup", [ChildSpec("slow", lambda: StartsForever(entered, release), shutdown_timeout=0.2)],
                     max_restarts=0, on_event=events.append)
    starting = Call(sup.start)
    assert entered.wait(WAIT)
    try:
        assert sup.stop(WAIT), "the supervisor waited on a start that never returns"
        assert sup.abandoned_count == 1
    finally:
        release.set()
    assert starting.join() is None  # start() returns: the stop was asked for, not a failure
    assert not sup.is_alive
    assert not any(isinstance(e, ChildExited) and e.normal for e in events.items)
