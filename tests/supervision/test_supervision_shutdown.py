"""Ordered shutdown: every thread joined or deliberately abandoned and counted."""

from __future__ import annotations

import logging
import threading

import pytest

from beambots.supervision import (
    THREAD_PREFIX,
    ChildSpec,
    ChildTerminated,
    StopInfo,
    Supervisor,
    abandoned_threads,
    supervision_threads,
)

from .sup_helpers import WAIT, Journal, Monitor, Workers, stop_all


def tree(workers: Workers) -> Supervisor:
    def leaf(name: str) -> ChildSpec:
        return ChildSpec(name, lambda: Supervisor(name, [workers.spec(f"{name}_servo")]),
                         shutdown_timeout=None)
    return Supervisor("robot", [workers.spec("bus"), leaf("shoulder"), leaf("elbow")])


def test_stop_joins_every_thread_of_a_nested_tree():
    workers = Workers()
    root = tree(workers)
    root.start()
    names = sorted(t.name for t in supervision_threads())
    assert names == sorted(THREAD_PREFIX + n for n in [
        "robot", "robot/bus", "shoulder", "shoulder/shoulder_servo", "elbow",
        "elbow/elbow_servo"])
    workers.crash("elbow_servo")        # an exited incarnation's thread is joined too
    workers.log.wait_count(("start", "elbow_servo"), 2)
    assert root.stop(timeout=WAIT)
    assert supervision_threads() == []
    assert workers.log.snapshot()[-3:] == [("stop", "elbow_servo"), ("stop", "shoulder_servo"),
                                          ("stop", "bus")]


class IgnoresStopping:
    """A hung hardware loop: it only returns when the test releases it."""

    def __init__(self, release: threading.Event) -> None:
        self.release = release

    def start(self, ctx):
        pass

    def run(self, ctx):
        assert self.release.wait(WAIT), "test never released the hung worker"


def test_a_worker_ignoring_stopping_is_abandoned_after_its_timeout_and_counted(caplog):
    release, events, monitor = threading.Event(), Journal(), Monitor()
    workers = Workers()
    sup = Supervisor("sup", [workers.spec("first"),
                             ChildSpec("hung", lambda: IgnoresStopping(release),
                                       shutdown_timeout=0.05)],
                     on_event=events.append)
    sup.monitor(monitor)
    sup.start()
    with caplog.at_level(logging.WARNING, logger="beambots.supervision"):
        assert sup.stop(timeout=WAIT)
    assert sup.abandoned_count == 1
    assert [(e.child, e.abandoned) for e in events.of_type(ChildTerminated)] == \
        [("hung", True), ("first", False)]
    # shutdown went on in reverse order despite the hung child, and is a normal stop
    assert workers.log.snapshot()[-1] == ("stop", "first")
    assert monitor.infos == [StopInfo("sup", "shutdown", True)]
    assert "abandoned" in caplog.text and "'hung'" in caplog.text
    (hung,) = abandoned_threads()
    assert hung.name == f"{THREAD_PREFIX}sup/hung"
    release.set()
    hung.join(WAIT)
    assert not hung.is_alive() and abandoned_threads() == []


class StopsItsOwnSupervisor:
    def start(self, ctx):
        pass

    def run(self, ctx):
        # From inside its own tree stop() only requests: waiting would wait on itself.
        ctx.extra["result"].append(ctx.supervisor.stop(timeout=WAIT))
        ctx.stopping.wait()


def test_a_worker_stopping_its_own_supervisor_does_not_deadlock():
    result: list[bool] = []
    sup = Supervisor("sup", [ChildSpec("w", StopsItsOwnSupervisor, extra={"result": result})])
    monitor = Monitor()
    sup.monitor(monitor)
    sup.start()
    assert monitor.wait().normal
    assert sup.join(WAIT)
    assert result == [False]


class BlocksInStartUntilStopping:
    def __init__(self, entered: threading.Event) -> None:
        self.entered = entered

    def start(self, ctx):
        self.entered.set()
        ctx.stopping.wait()


def test_stop_during_start_stops_the_starting_child_and_start_returns():
    entered, workers, monitor = threading.Event(), Workers(), Monitor()
    sup = Supervisor("sup", [workers.spec("a"),
                             ChildSpec("slow", lambda: BlocksInStartUntilStopping(entered)),
                             workers.spec("never")])
    sup.monitor(monitor)
    errors: list[BaseException] = []

    def starter():
        try:
            sup.start()
        except BaseException as exc:  # recorded for the assertion below
            errors.append(exc)

    t = threading.Thread(target=starter, name="test-starter")
    t.start()
    assert entered.wait(WAIT)
    assert sup.stop(timeout=WAIT)
    t.join(WAIT)
    assert not t.is_alive() and errors == []
    assert monitor.infos == [StopInfo("sup", "shutdown", True)]
    assert "never" not in workers.starts and workers.log.snapshot()[-1] == ("stop", "a")


def test_a_supervisor_runs_once():
    sup = Supervisor("sup", [Workers().spec("a")])
    sup.start()
    with pytest.raises(RuntimeError, match="'sup' was already started"):
        sup.start()
    stop_all(sup)
    with pytest.raises(RuntimeError, match="runs once"):
        sup.start()


def test_an_on_event_hook_that_raises_is_logged_and_supervision_goes_on(caplog):
    workers = Workers()

    def hook(event):
        raise RuntimeError("publisher down")

    sup = Supervisor("sup", [workers.spec("a")], on_event=hook)
    with caplog.at_level(logging.ERROR, logger="beambots.supervision"):
        sup.start()
        workers.crash("a")
        workers.log.wait_count(("start", "a"), 2)
        stop_all(sup)
    assert "on_event hook raised" in caplog.text


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"strategy": "one_for_most"}, "strategy must be one of"),
    ({"max_restarts": -1}, "max_restarts must be an int >= 0"),
    ({"max_restarts": True}, "max_restarts must be an int >= 0"),
    ({"max_seconds": 0}, "max_seconds must be a number > 0"),
])
def test_bad_supervisor_arguments_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Supervisor("arm", [], **kwargs)


def test_bad_children_are_refused_by_name():
    with pytest.raises(ValueError, match="duplicate child id 'a'"):
        Supervisor("arm", [Workers().spec("a"), Workers().spec("a")])
    with pytest.raises(TypeError, match="children must be ChildSpec"):
        Supervisor("arm", [object()])
    with pytest.raises(ValueError, match="'a': restart must be one of"):
        ChildSpec("a", object, restart="sometimes")
    with pytest.raises(ValueError, match="'a': shutdown_timeout"):
        ChildSpec("a", object, shutdown_timeout=-1)
    with pytest.raises(TypeError, match="'a': start must be a callable"):
        ChildSpec("a", None)
    with pytest.raises(ValueError, match="non-empty str"):
        ChildSpec("", object)


def test_a_monitor_stopping_the_whole_tree_from_a_failed_subtree_does_not_deadlock():
    # What a safety controller may do when the topology supervisor fails: stop the
    # robot's root from the monitor, which runs on the topology supervisor's thread.
    workers, results = Workers(), []
    root_holder: list[Supervisor] = []

    def topology():
        sup = Supervisor("topology", [workers.spec("servo")], max_restarts=0)
        sup.monitor(lambda info: results.append((info.normal,
                                                 root_holder[0].stop(timeout=WAIT))))
        return sup

    root = Supervisor("root", [workers.spec("pubsub"),
                               ChildSpec("topology", topology, shutdown_timeout=None)],
                      max_restarts=5)
    root_holder.append(root)
    monitor = Monitor()
    root.monitor(monitor)
    root.start()
    workers.crash("servo")
    assert monitor.wait().normal         # root was stopped, not failed
    assert root.join(WAIT)
    # stop() from inside the tree only requested the stop (False: not yet finished);
    # the restarted topology's monitor reports the stop too, also without waiting.
    assert results[0] == (False, False)
    assert all(stopped is False for _, stopped in results)


def test_each_abandoned_worker_is_counted_and_logged_naming_it_and_its_thread(caplog):
    release = threading.Event()
    sup = Supervisor("sup", [ChildSpec(n, lambda: IgnoresStopping(release), shutdown_timeout=0.05)
                             for n in ("left", "right")])
    sup.start()
    try:
        with caplog.at_level(logging.WARNING, logger="beambots.supervision"):
            assert sup.stop(timeout=WAIT)
        assert sup.abandoned_count == 2
        lines = [r.getMessage() for r in caplog.records if "abandoned" in r.getMessage()]
        # reverse start order: the last child is stopped (and given up on) first
        assert lines == [
            f"supervisor 'sup': child 'right' did not stop within its shutdown_timeout; its thread "
            f"'{THREAD_PREFIX}sup/right' is abandoned (1 so far)",
            f"supervisor 'sup': child 'left' did not stop within its shutdown_timeout; its thread "
            f"'{THREAD_PREFIX}sup/left' is abandoned (2 so far)"]
    finally:
        release.set()
        for t in abandoned_threads():
            t.join(WAIT)
