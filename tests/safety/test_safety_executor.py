"""The disarm executor: concurrency, failure kinds with paths, timeouts, hung threads."""

from __future__ import annotations

import threading

import pytest
from safety_helpers import Blocker

from beambots.errors import DisarmFailed, Failed
from beambots.safety import CallbackResult, DisarmReport, Entry, SafetyController, SafetyState, ThreadExecutor


class ManualClock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def entry(path: tuple[str, ...], fn, opts=None) -> Entry:
    return Entry(path, fn, opts or {})


def test_all_callbacks_start_at_once_beyond_the_core_count() -> None:
    n = 50  # far above this machine's 2 cores: a core-capped pool would deadlock here
    barrier = threading.Barrier(n, timeout=60)

    def meet(opts) -> None:
        barrier.wait()

    ex = ThreadExecutor()
    report = ex.run("r", [entry(("c", str(i)), meet) for i in range(n)], timeout=120)
    assert report.ok, report.failures
    assert len(report.results) == n and not barrier.broken


def test_failure_kinds_name_their_paths() -> None:
    def raises(opts):
        raise OSError(5, "I/O error on /dev/i2c-1")

    ex = ThreadExecutor()
    report = ex.run("r", [
        entry(("base", "ok"), lambda o: None),
        entry(("base", "failed"), lambda o: Failed("no ack from 0x40")),
        entry(("base", "false"), lambda o: False),
        entry(("base", "raises"), raises),
    ], timeout=30)
    by_path = {r.path: r for r in report.results}
    assert by_path[("base", "ok")].ok and by_path[("base", "ok")].kind is None
    assert report.failures[0] == (("base", "failed"), "returned_error", "no ack from 0x40")
    path, kind, detail = report.failures[1]
    assert (path, kind) == (("base", "false"), "returned_error") and "False" in detail
    path, kind, detail = report.failures[2]
    assert (path, kind) == (("base", "raises"), "exception")
    assert "OSError" in detail and "I/O error on /dev/i2c-1" in detail
    assert all(isinstance(r, CallbackResult) and r.seconds >= 0 for r in report.results)


def test_opts_given_at_registration_reach_the_callback(ctl: SafetyController) -> None:
    seen = []
    opts = {"bus": 1, "address": 0x40}
    ctl.register("r", ("pca",), seen.append, opts)
    opts["bus"] = 99  # later mutation by the component must not leak in
    ctl.arm("r")
    ctl.disarm("r")
    assert seen == [{"bus": 1, "address": 0x40}]


def test_hung_callback_times_out_while_still_blocked(ctl: SafetyController) -> None:
    hung = Blocker(every_call=True)
    ctl.register("r", ("base", "j1", "servo"), hung)
    ctl.register("r", ("base", "ok"), lambda o: None)
    ctl.arm("r")
    abandoned_before = ctl.executor.abandoned
    with pytest.raises(DisarmFailed) as info:
        ctl.disarm("r", timeout=0.2)
    # The call returned while the callback is still blocked on an Event we hold.
    assert hung.started.is_set() and not hung.release.is_set()
    assert info.value.failures == [(("base", "j1", "servo"), "timeout",
                                    "did not return within 0.2 s")]
    assert ctl.state("r") is SafetyState.ERROR
    assert ctl.executor.abandoned == abandoned_before + 1
    assert ctl.abandoned_callbacks() == [("r", ("base", "j1", "servo"))]
    hung.release.set()


def test_many_hung_callbacks_do_not_add_up(ctl: SafetyController) -> None:
    hung = Blocker(every_call=True)
    for i in range(20):
        ctl.register("r", ("hung", str(i)), hung)
    clock_reads = []
    ctl.register("r", ("ok",), lambda o: clock_reads.append(ctl.clock()))
    ctl.arm("r")
    t0 = ctl.clock()
    with pytest.raises(DisarmFailed) as info:
        ctl.disarm("r", timeout=0.3)
    elapsed = ctl.clock() - t0
    assert [k for _, k, _ in info.value.failures] == ["timeout"] * 20
    # Sanity bound only (generous): sequential waits would be 20 x 0.3 s.
    assert elapsed < 3.0
    hung.release.set()


def test_a_hung_callback_never_delays_a_later_disarm(ctl: SafetyController) -> None:
    hung = Blocker(every_call=True)
    ctl.register("r", ("servo",), hung)
    ctl.arm("r")
    with pytest.raises(DisarmFailed):
        ctl.disarm("r", timeout=0.1)
    ctl.force_disarm("r", operator="op", reason="servo replaced")
    ctl.register("r", ("servo",), lambda o: None)  # restarted component replaces its entry
    ctl.arm("r")
    assert ctl.disarm("r", timeout=30).ok
    assert not hung.release.is_set()  # the old callback is still hung meanwhile
    hung.release.set()


def test_a_thread_that_hung_is_never_reused() -> None:
    ex = ThreadExecutor(warm=2)
    ex.warm_up()
    hung_thread = []
    returned = threading.Event()
    release = threading.Event()

    def hang(opts):
        hung_thread.append(threading.current_thread())
        release.wait()
        returned.set()

    report = ex.run("r", [entry(("hung",), hang)], timeout=0.1)
    assert report.failures[0][1] == "timeout" and report.abandoned == (("hung",),)
    release.set()
    assert returned.wait(30)
    hung_thread[0].join(30)  # the abandoned worker exits instead of rejoining the pool
    assert not hung_thread[0].is_alive()
    used = []
    for _ in range(20):
        ex.run("r", [entry(("c", str(i)), lambda o: used.append(threading.current_thread()))
                     for i in range(10)], timeout=30)
    assert hung_thread[0] not in used


def test_timeouts_run_on_the_injected_clock() -> None:
    clock = ManualClock()
    ex = ThreadExecutor(clock=clock, poll=0.01)
    hung = Blocker(every_call=True)
    out: list[DisarmReport] = []
    t = threading.Thread(target=lambda: out.append(
        ex.run("r", [entry(("servo",), hung), entry(("ok",), lambda o: None)], timeout=3600)))
    t.start()
    assert hung.started.wait(30)
    clock.advance(3601)  # an hour on the injected clock, no real waiting
    t.join(30)
    assert not t.is_alive()
    (report,) = out
    assert report.failures == [(("servo",), "timeout", "did not return within 3600 s")]
    assert report.seconds == pytest.approx(3601)
    hung.release.set()


def test_a_callback_returning_after_its_timeout_counts_as_timeout() -> None:
    clock = ManualClock()
    ex = ThreadExecutor(clock=clock, poll=0.01)

    def slow(opts):
        clock.advance(10)  # "takes" 10 s on the injected clock, then returns fine

    report = ex.run("r", [entry(("slow",), slow)], timeout=5)
    (path, kind, detail), = report.failures
    assert (path, kind) == (("slow",), "timeout") and "5 s timeout" in detail


def test_no_entries_is_a_clean_disarm(ctl: SafetyController) -> None:
    ctl.arm("r")
    report = ctl.disarm("r")
    assert report.ok and report.results == () and ctl.state("r") is SafetyState.DISARMED


def test_default_timeout_is_five_seconds_and_settable(ctl: SafetyController) -> None:
    ctl.register("r", ("c",), lambda o: None)
    ctl.arm("r")
    assert ctl.disarm("r").timeout == 5.0
    ctl.add_robot("quick", disarm_timeout=0.25)
    ctl.arm("quick")
    assert ctl.disarm("quick").timeout == 0.25
    ctl.arm("quick")
    assert ctl.disarm("quick", timeout=2).timeout == 2.0
    with pytest.raises(ValueError, match="positive"):
        ctl.disarm("quick", timeout=0)


def test_per_callback_durations_are_reported(ctl: SafetyController) -> None:
    ctl.register("r", ("a",), lambda o: None)
    ctl.register("r", ("b",), lambda o: None)
    ctl.arm("r")
    report = ctl.disarm("r")
    assert [r.path for r in report.results] == [("a",), ("b",)]
    assert all(r.seconds >= 0 for r in report.results) and report.seconds >= 0
    assert ctl.last_report("r") is report


def test_a_replacement_runner_is_used(ctl: SafetyController) -> None:
    calls = []

    class RecordingRunner:
        def run(self, robot, entries, timeout):
            calls.append((robot, [e.path for e in entries], timeout))
            return DisarmReport(robot, timeout, (CallbackResult(("x",), True, None, "", 0.0),))

    ctl.add_robot("g", runner=RecordingRunner(), disarm_timeout=1.5)
    ctl.register("g", ("x",), lambda o: None)
    ctl.arm("g")
    ctl.disarm("g")
    assert calls == [("g", [("x",)], 1.5)] and ctl.state("g") is SafetyState.DISARMED


def test_a_run_is_settled_only_when_its_abandoned_callbacks_have_returned():
    """``LaunchedRun.when_settled``: the report comes at the timeout, but a late
    callback still drives the hardware until it returns (the guardian's drive lock is
    released then)."""
    import threading as _threading

    from beambots.safety import Entry, ThreadExecutor

    go = _threading.Event()
    started = _threading.Event()
    settled = _threading.Event()

    def slow(opts):
        started.set()
        go.wait(60)

    ex = ThreadExecutor(warm=1)
    try:
        run = ex.launch("r", [Entry(("a",), slow, {})], 0.05)
        report = run.wait()
        assert report.abandoned == (("a",),) and started.is_set()
        run.when_settled(settled.set)
        assert not settled.is_set()  # still running
        go.set()
        assert settled.wait(60)
        done = _threading.Event()
        run.when_settled(done.set)  # asked after it settled: called at once
        assert done.is_set()
    finally:
        go.set()


def test_a_worker_that_cannot_be_started_fails_its_callbacks_and_strands_nothing(monkeypatch):
    """No thread can be started (RLIMIT_NPROC, say): the run reports those callbacks
    failed at once, settles, and the next run starts normally."""
    import threading as _threading

    from beambots.safety import Entry, ThreadExecutor

    ran: list[str] = []
    ex = ThreadExecutor(warm=0)
    real_start = _threading.Thread.start
    calls = {"n": 0}

    def failing_start(self):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("can't start new thread")
        return real_start(self)

    monkeypatch.setattr(_threading.Thread, "start", failing_start)
    run = ex.launch("r", [Entry(("a",), lambda o: ran.append("a"), {})], 5.0)
    report = run.wait()
    ((path, ok, kind, detail, _),) = report.results
    assert (path, ok, kind) == (("a",), False, "exception") and "no disarm worker thread could be started" in detail
    settled = _threading.Event()
    run.when_settled(settled.set)
    assert settled.is_set()  # nothing left running or queued
    report = ex.run("r", [Entry(("b",), lambda o: ran.append("b"), {})], 5.0)
    assert report.ok and ran == ["b"]
