"""Reads never wait behind a disarm; two robots never block each other."""

from __future__ import annotations

import threading

from safety_helpers import Blocker, Disarming, expect_code

from beambots import safety
from beambots.safety import SafetyController, SafetyState


def test_reads_and_requests_answer_during_a_long_disarm(ctl: SafetyController, disarmings) -> None:
    d = Disarming(ctl, "r")
    disarmings.append(d)
    # The callback is blocked on an Event we hold; every read answers now.
    assert ctl.state("r") is SafetyState.DISARMING
    assert ctl.is_disarming("r") and not ctl.is_armed("r") and not ctl.in_error("r")
    expect_code("already_disarming", ctl.disarm, "r")
    expect_code("disarming", ctl.arm, "r")
    assert ctl.arm_blockers("r") == ["disarming"]
    assert d.thread.is_alive() and not d.blocker.release.is_set()
    d.finish()
    assert d.error is None and d.report.ok
    assert ctl.state("r") is SafetyState.DISARMED


def test_reads_answer_while_callbacks_run_under_the_write_lock(ctl: SafetyController) -> None:
    blocker = Blocker()
    ctl.register("r", ("servo",), blocker)
    ctl.arm("r")
    t = threading.Thread(target=ctl.topology_down, args=("r", "budget exhausted"))
    t.start()
    assert blocker.started.wait(30)
    # topology_down holds r's write lock while its callbacks run: reads still answer,
    # and show the state from before the commit ("callbacks, then error").
    assert ctl.state("r") is SafetyState.ARMED
    blocker.release.set()
    t.join(30)
    assert ctl.state("r") is SafetyState.ERROR


def test_two_robots_are_independent(ctl: SafetyController, disarmings) -> None:
    ctl.add_robot("other")
    ctl.register("other", ("servo",), lambda o: None)
    blocker = Blocker()
    ctl.register("r", ("servo",), blocker)
    ctl.arm("r")
    t = threading.Thread(target=ctl.topology_down, args=("r", "budget exhausted"))
    t.start()
    assert blocker.started.wait(30)
    # r's write lock is held by a blocked callback; "other" goes its full cycle.
    ctl.arm("other")
    assert ctl.disarm("other").ok
    ctl.arm("other")
    ctl.escalate("other")
    ctl.force_disarm("other", operator="op")
    assert ctl.state("other") is SafetyState.DISARMED
    assert t.is_alive()
    blocker.release.set()
    t.join(30)
    assert ctl.state("r") is SafetyState.ERROR


def test_module_level_reads_during_a_disarm(disarmings) -> None:
    dc = safety.default_controller()
    dc.add_robot("reads-robot")
    try:
        d = Disarming(dc, "reads-robot")
        disarmings.append(d)
        assert safety.state("reads-robot") == "disarming"
        assert safety.is_disarming("reads-robot")
        d.finish()
        assert safety.state("reads-robot") is SafetyState.DISARMED
    finally:
        dc.remove_robot("reads-robot")
