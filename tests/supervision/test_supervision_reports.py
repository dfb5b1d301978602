"""What a supervisor reports is exact: the start error, the start-failure event and log
line, the rows of ``which_children``, and the reason a retried start is charged with.

An operator reads these (a log, ``beambots status``, an ``on_event`` subscriber) to
find which child of which supervisor failed and why; a report that names the wrong
child, drops the fault or gets the reason wrong sends them to the wrong hardware.
"""

from __future__ import annotations

import logging

import pytest

from beambots.supervision import (
    CRASHED,
    MAX_RESTART_INTENSITY,
    START_FAILED,
    ChildExited,
    ChildInfo,
    ChildRestarted,
    ChildSpec,
    ChildStarted,
    Supervisor,
    SupervisorStartError,
)

from .sup_helpers import Boom, Journal, ManualClock, Monitor, Workers, stop_all


class FailsToStart:
    def start(self, ctx):
        raise Boom("no bus")


def test_a_start_error_names_the_supervisor_the_child_the_reason_and_the_fault():
    monitor = Monitor()
    sup = Supervisor("arm", [ChildSpec("servo", FailsToStart)], max_restarts=0, clock=ManualClock())
    sup.monitor(monitor)
    with pytest.raises(SupervisorStartError) as err:
        sup.start()
    e = err.value
    assert str(e) == f"supervisor 'arm' could not start child 'servo': {MAX_RESTART_INTENSITY} (Boom('no bus'))"
    assert e.supervisor == "arm"
    assert e.child == "servo"
    assert e.info is monitor.infos[0]
    assert (e.info.name, e.info.reason, e.info.normal, e.info.child) == ("arm", MAX_RESTART_INTENSITY, False, "servo")
    assert isinstance(e.__cause__, Boom)


def test_a_start_that_fails_the_supervisor_itself_names_its_children_not_one_child():
    """A factory raising a BaseException (not a child's failure: it is not caught as
    one) fails the supervisor; the error cannot blame one child, so it says so."""

    def interrupted():
        raise KeyboardInterrupt

    sup = Supervisor("arm", [ChildSpec("servo", interrupted)], max_restarts=3)
    with pytest.raises(SupervisorStartError) as err:
        sup.start()
    assert str(err.value) == f"supervisor 'arm' could not start its children: {CRASHED} (KeyboardInterrupt())"
    assert err.value.child is None
    assert err.value.info.reason == CRASHED


def test_a_failed_start_is_logged_and_published_naming_the_supervisor_child_and_fault(caplog):
    events = Journal()
    attempts = []

    def flaky():
        attempts.append(1)
        if len(attempts) == 1:
            raise Boom("bus busy")
        return Workers().spec("x").start()

    sup = Supervisor("arm", [ChildSpec("servo", flaky)], max_restarts=3, clock=ManualClock(),
                     on_event=events.append)
    with caplog.at_level(logging.WARNING, logger="beambots.supervision"):
        sup.start()
    try:
        exited = events.of_type(ChildExited)
        assert len(exited) == 1
        ev = exited[0]
        assert (ev.supervisor, ev.child, ev.reason, ev.normal) == ("arm", "servo", START_FAILED, False)
        assert isinstance(ev.exc, Boom)
        lines = [r for r in caplog.records if r.getMessage() == "supervisor 'arm': child 'servo' failed to start"]
        assert len(lines) == 1
        assert lines[0].levelno == logging.WARNING
        assert lines[0].exc_info is not None and isinstance(lines[0].exc_info[1], Boom)
    finally:
        stop_all(sup)


def test_which_children_reports_every_field_of_running_and_stopped_children():
    workers, events = Workers(), Journal()
    inner = Supervisor("inner", [workers.spec("leaf")])
    sup = Supervisor("outer", [workers.spec("a"), workers.spec("once", restart="transient"),
                               ChildSpec("inner", lambda: inner, restart="permanent")],
                     on_event=events.append)
    sup.start()
    try:
        rows = sup.which_children()
        assert rows[0] == ChildInfo(id="a", running=True, kind="worker", restart="permanent", starts=1,
                                    child=workers.current["a"])
        assert rows[2] == ChildInfo(id="inner", running=True, kind="supervisor", restart="permanent", starts=1,
                                    child=inner)
        workers.crash("once", normal=True)  # a transient child that returns is not restarted
        # The slot is cleared before the exit is published (Supervisor._on_exit).
        events.wait_type(ChildExited, where=lambda e: e.child == "once")
        assert sup.which_children()[1] == ChildInfo(id="once", running=False, kind=None, restart="transient",
                                                    starts=1, child=None)
    finally:
        stop_all(sup)


def test_a_restart_whose_start_fails_is_retried_and_charged_as_a_start_failure():
    events = Journal()
    workers = Workers()
    fail_next = []

    def factory():
        if fail_next:
            fail_next.pop()
            raise Boom("still resetting")
        return workers.spec("servo").start()

    sup = Supervisor("arm", [ChildSpec("servo", factory)], max_restarts=5, clock=ManualClock(),
                     on_event=events.append)
    sup.start()
    try:
        fail_next.append(1)
        workers.crash("servo")
        events.wait_type(ChildRestarted, 2)
        events.wait_type(ChildStarted, 2)  # published once the slot holds the new incarnation
        restarted = events.of_type(ChildRestarted)
        assert [(r.child, r.reason) for r in restarted[:2]] == [("servo", "exception"), ("servo", START_FAILED)]
        assert sup.which_children()[0].running
        assert sup.restart_count == 2
    finally:
        stop_all(sup)


def test_a_workers_context_names_the_child_its_supervisor_and_the_incarnation():
    workers = Workers()
    sup = Supervisor("arm", [workers.spec("servo")], clock=ManualClock())
    sup.start()
    try:
        ctx = workers.current["servo"].ctx
        assert repr(ctx) == "WorkerContext(child_id='servo', supervisor='arm', incarnation=0)"
    finally:
        stop_all(sup)
