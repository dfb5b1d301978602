"""A hung guardian never holds a disarm, and never becomes a second runner.

A disarm request the spawned guardian does not acknowledge within the
acknowledgement deadline (``ACK_SECONDS``, tens of ms) makes it lost at once: it is
SIGKILLed and reaped, and only then do the callbacks run in-process. The guardian is
SIGSTOPped just before ``safety.disarm(robot)`` (a routed robot, the default
timeout); each callback reports whether that guardian was still a live process when
it ran, so a run beside a guardian that could wake up is seen, not guessed.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import gcallbacks
import grobot
import pytest
from ghelpers import WAIT, LogWait, StandaloneGuardian, wait_exit

from beambots import safety
from beambots.errors import DisarmFailed
from beambots.guardian import GuardianClient
from beambots.guardian._client import ACK_SECONDS
from beambots.safety import SafetyController


def test_a_stopped_guardian_is_killed_then_the_callbacks_run_once_in_process(tmp_path, journal_path, fifo):
    gpid_file = tmp_path / "guardian.pid"
    robot = grobot.make_routed_robot(str(journal_path), fifo.path, str(gpid_file)).start()
    try:
        g = robot._guardian
        assert ACK_SECONDS <= g.ack_within(robot.settings.disarm_timeout) < 2 * ACK_SECONDS  # the default timeout
        gpid = g.guardian_pid
        gpid_file.write_text(str(gpid))
        safety.arm(robot)
        os.kill(gpid, signal.SIGSTOP)
        # Every thread of it stopped (a group stop is not instant: one thread takes the
        # signal and stops the others), so the request finds it stopped, as in the bench.
        os.waitid(os.P_PID, gpid, os.WSTOPPED | os.WNOWAIT)
        with LogWait("beambots.guardian.client") as said:
            safety.disarm(robot)
            # Stopped before it could accept: nothing ran there, and the log says so whole.
            said.wait(rf"^guardian runner: robot '{robot.name}': .+; it never accepted the request \(no callback ran "
                      r"there\): running this disarm in-process$")
        (line,) = fifo.lines(1)
        word, tag, pid, _stamp, alone = line.split()
        assert (word, tag, int(pid)) == ("ran", "servo", os.getpid())  # in-process
        assert alone == "guardian=gone"  # killed and reaped before the callback started
        assert safety.state(robot) == "disarmed"
        assert g.lost_reason is not None and g.lost_reason.startswith("killed: ")
        assert wait_exit(gpid)
    finally:
        robot.stop()
    assert fifo.drain() == []  # nothing ran it a second time


def test_a_shared_guardian_is_not_the_robots_to_kill(tmp_path):
    rundir = tmp_path / "run"
    rundir.mkdir(mode=0o700)
    sg = StandaloneGuardian(rundir / "guardian.sock")
    try:
        c = GuardianClient.connect(sg.socket, robot="shared")
        try:
            # The same short deadline as a spawned one (the request's claim, not a kill,
            # keeps a late shared guardian from running it too), but never killed.
            assert c.ack_within(5.0) == ACK_SECONDS < c.lost_after
            assert c._kill_unresponsive(None, c._gen, "test") is False
            assert sg.proc.poll() is None
        finally:
            c.close()
    finally:
        assert sg.stop() == 0


class SharedRobot:
    """Robot ``r1`` on a controller, served by a shared guardian (``beambots guardian``)."""

    def __init__(self, rundir, *, disarm_timeout: float = 5.0) -> None:
        self.guardian = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
        # A long window: only the disarm's own deadlines are at work here, never the
        # hang detector.
        self.g = GuardianClient.connect(self.guardian.socket, robot="r1", window=5.0, disarm_timeout=disarm_timeout)
        self.ctl = SafetyController(install_shutdown_hooks=False)
        self.ctl.add_robot("r1", runner=self.g.runner, state_sync=self.g.journal_proxy,
                           registration_validator=self.g.validate_registration, disarm_timeout=disarm_timeout)
        self.g.attach(self.ctl, "r1")
        self.pid = self.guardian.proc.pid

    def stop_guardian(self) -> None:
        os.kill(self.pid, signal.SIGSTOP)
        os.waitid(os.P_PID, self.pid, os.WSTOPPED | os.WNOWAIT)  # every thread of it stopped

    def close(self) -> None:
        if self.guardian.proc.poll() is None:
            os.kill(self.pid, signal.SIGCONT)
        self.ctl.shutdown()
        self.g.close()
        assert self.guardian.stop() == 0


def test_a_stopped_shared_guardian_never_runs_the_disarm_the_robot_took_back(rundir, fifo):
    """A shared guardian is not the robot's to kill. Stopped before it read the request:
    at the acknowledgement deadline the robot takes the request's claim and runs the
    callbacks in-process; the guardian, woken, finds the claim gone and drops the
    request. Then it serves the next disarm as before."""
    r = SharedRobot(rundir)
    try:
        assert r.g.ack_within(5.0) == ACK_SECONDS
        r.ctl.register("r1", ("base", "a"), gcallbacks.mark, {"fifo": fifo.path, "tag": "a"})
        r.ctl.arm("r1")
        r.stop_guardian()
        with LogWait("beambots.guardian.client") as said:
            r.ctl.disarm("r1")
            said.wait(r"^guardian runner: robot 'r1': .+; the shared guardian never took the request, and now cannot "
                      r"\(its claim is ours\): running this disarm in-process$")
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(os.getpid())]]
        assert r.ctl.state("r1").value == "disarmed"
        os.kill(r.pid, signal.SIGCONT)
        r.guardian.wait_log(r"robot 'r1' took disarm request \d+ back before this guardian took it \(it runs the "
                            r"callbacks itself\): not running it here")
        assert fifo.drain() == []  # the guardian dropped it: one run
        assert r.g.healthy and r.g.lost_reason is None  # late is not lost
        r.ctl.arm("r1")
        r.ctl.disarm("r1")  # a new runner connection, a new claim: the guardian runs it
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(r.pid)]]
    finally:
        r.close()


def test_a_shared_guardian_that_took_a_disarm_and_stopped_leaves_it_to_no_second_runner(rundir, fifo, tmp_path):
    """Stopped mid-callback after it took the claim: the callbacks may still be running
    there, so the robot does not run them too. At the answer deadline every one is
    reported failed and the robot goes to error, for an operator to acknowledge."""
    gate = tmp_path / "gate.fifo"
    os.mkfifo(gate)
    # Held by the test (read and write: opening never blocks), so the lines that let the
    # guardian's callbacks go wait in the pipe for whenever they open it.
    gate_fd = os.open(gate, os.O_RDWR)
    r = SharedRobot(rundir, disarm_timeout=3.0)
    failed: list[DisarmFailed] = []
    try:
        r.ctl.register("r1", ("base", "a"), gcallbacks.gate, {"fifo": fifo.path, "tag": "a", "gate": str(gate)})
        r.ctl.arm("r1")

        def disarm() -> None:
            with pytest.raises(DisarmFailed) as exc:
                r.ctl.disarm("r1")
            failed.append(exc.value)

        t = threading.Thread(target=disarm, name="test-disarm")
        started = time.monotonic()
        with LogWait("beambots.guardian.client") as said:
            t.start()
            assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(r.pid)]]  # it took it
            r.stop_guardian()  # mid-callback, long before the callback's own timeout (3 s)
            said.wait(r"^guardian runner: robot 'r1': the shared guardian pid \d+ took this disarm and did not answer "
                      r"within 4 s; it may still be running it, so it is not run in-process too: base/a run in neither "
                      r"process again \(two runners never drive them at once\), and the robot goes to error$")
            t.join(WAIT)
        assert not t.is_alive() and len(failed) == 1
        ((path, kind, detail),) = failed[0].failures
        assert (path, kind) == (("base", "a"), "timeout") and "took this disarm and did not answer" in detail
        report = r.ctl.last_report("r1")
        # It waited out the answer deadline (timeout 3 s + 1 s) from the request, no more
        # than the whole test took.
        assert 4.0 <= report.seconds == report.results[0].seconds < time.monotonic() - started
        assert r.ctl.state("r1").value == "error"
        assert fifo.drain() == []  # nothing ran in-process
    finally:
        # Every run of the gate the guardian may still start (its own, when the robot's
        # session ends at its stop, included) goes at once.
        os.write(gate_fd, b"go\n" * 8)
        t.join(WAIT)
        r.close()
        os.close(gate_fd)


def test_a_stopping_shared_guardian_leaves_the_callbacks_to_the_robots_own_run(rundir, fifo, tmp_path):
    """The robot runs a late disarm in-process (its guardian was stopped past the
    acknowledgement deadline); the guardian then stops (SIGTERM) and acts for every
    robot it serves. This robot holds its drive lock (its own run is under way), so
    the guardian does not run them beside it, nor wait for it: it leaves them to that
    run and exits (docs/guardian.md, "The drive lock")."""
    gate = tmp_path / "gate.fifo"
    os.mkfifo(gate)
    gate_fd = os.open(gate, os.O_RDWR)  # the test's own end: opening never blocks, lines wait in the pipe
    r = SharedRobot(rundir)
    done = threading.Event()
    try:
        r.ctl.register("r1", ("base", "a"), gcallbacks.gate, {"fifo": fifo.path, "tag": "a", "gate": str(gate)})
        r.ctl.arm("r1")
        r.stop_guardian()

        def disarm() -> None:
            try:
                r.ctl.disarm("r1")
            finally:
                done.set()

        t = threading.Thread(target=disarm, name="test-disarm")
        t.start()
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(os.getpid())]]  # in-process
        os.kill(r.pid, signal.SIGCONT)
        r.guardian.proc.send_signal(signal.SIGTERM)  # it acts for every robot it serves
        r.guardian.wait_log(r"robot 'r1' is running its disarm callbacks itself \(in-process\): the stopping "
                            r"guardian leaves them to that run")
        assert r.guardian.wait() == 0  # gone, without running them
        assert fifo.drain() == []
        os.write(gate_fd, b"go\n")  # the robot's run ends
        assert done.wait(WAIT)
        t.join(WAIT)
    finally:
        os.write(gate_fd, b"go\n" * 4)
        done.wait(WAIT)
        r.close()
        os.close(gate_fd)


def test_a_guardian_acting_for_a_lost_robot_waits_for_the_robots_own_run(rundir, fifo):
    """A robot found lost (silent past its window) while its own in-process run holds
    its drive lock: the guardian runs the callbacks only once the lock is free, never
    beside that run. The robot is a hand-made peer that holds the lock itself."""
    from test_guardian_server_paths import Conn

    from beambots.guardian._claim import DriveLock

    sg = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
    try:
        control = Conn(sg.socket, "r1", window=0.3)
        runner = Conn(sg.socket, "r1", "runner", control.session)
        assert runner.request({"type": "register", "id": 1, "path": ["base", "a"], "callback": "gcallbacks:mark",
                               "opts": {"fifo": fifo.path, "tag": "a"}})["type"] == "registered"
        mine = DriveLock(os.open(f"/proc/self/fd/{control.lock.fd}", os.O_RDWR))  # as its in-process run
        assert mine.acquire(0.0)
        control.send({"type": "transition", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                      "cause": "api"})  # then no heartbeat: lost after 0.3 s
        sg.wait_log(r"robot 'r1' is running its disarm callbacks itself \(in-process\): waiting for that run to end")
        assert fifo.drain() == []
        mine.release()  # its run ends
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(sg.proc.pid)]]
        sg.wait_log(r"robot 'r1': every callback succeeded")
        mine.close()
        runner.close()
        control.close()
    finally:
        assert sg.stop() == 0


def test_an_in_process_run_waits_for_the_guardians_run_and_never_runs_beside_it(fifo, caplog):
    """The other side of the drive lock: while the guardian holds it (running the
    callbacks of a robot it found lost), the robot's in-process run waits, and past
    its timeout reports every callback failed instead of running them beside it."""
    from beambots.guardian._claim import DriveLock
    from beambots.safety import Entry

    g = GuardianClient.spawn(robot="r1", window=5.0)
    theirs = DriveLock(os.open(f"/proc/self/fd/{g.drive_lock.fd}", os.O_RDWR))  # a description of its own
    try:
        entries = (Entry(("base", "a"), gcallbacks.mark, {"fifo": fifo.path, "tag": "a"}),)
        assert theirs.acquire(0.0)
        with caplog.at_level("CRITICAL", logger="beambots.guardian.client"):
            report = g.runner._in_process("r1", entries, 0.2)
        theirs.release()
        ((path, ok, kind, detail, _seconds),) = report.results
        assert (path, ok, kind) == (("base", "a"), False, "timeout")
        assert "has been running this robot's disarm callbacks" in detail and "not run in-process too" in detail
        assert "waiting for that run to end (at most 1.2 s) before running them here" in caplog.text
        assert fifo.drain() == []  # nothing ran here
        report = g.runner._in_process("r1", entries, 0.2)  # released: it runs
        assert report.ok and [x.split()[:3] for x in fifo.lines(1)] == [["ran", "a", str(os.getpid())]]
    finally:
        theirs.close()
        g.close()


def test_a_callback_abandoned_past_its_timeout_keeps_the_drive_lock_until_it_returns(fifo, tmp_path):
    """An in-process run returns at its timeout, but its late callback is still
    driving the hardware: the drive lock is released when that callback returns, not
    when the run's report does."""
    from beambots.guardian._claim import DriveLock
    from beambots.safety import Entry

    gate = tmp_path / "gate.fifo"
    os.mkfifo(gate)
    gate_fd = os.open(gate, os.O_RDWR)
    g = GuardianClient.spawn(robot="r1", window=5.0)
    theirs = DriveLock(os.open(f"/proc/self/fd/{g.drive_lock.fd}", os.O_RDWR))  # as the guardian would try it
    try:
        entries = (Entry(("base", "a"), gcallbacks.gate, {"fifo": fifo.path, "tag": "a", "gate": str(gate)}),)
        report = g.runner._in_process("r1", entries, 0.2)
        ((_path, ok, kind, _detail, _seconds),) = report.results
        assert (ok, kind) == (False, "timeout") and report.abandoned == (("base", "a"),)
        assert fifo.lines(1)  # it started, and is still blocked on the gate
        assert theirs.acquire(0.0) is False  # still the robot's: its callback still drives
        os.write(gate_fd, b"go\n")  # the late callback returns
        assert theirs.acquire(WAIT)  # and only now the lock is free
        theirs.release()
    finally:
        os.write(gate_fd, b"go\n" * 2)
        theirs.close()
        g.close()
        os.close(gate_fd)


def test_a_disarm_request_waits_for_the_robots_own_in_process_run(rundir, fifo):
    """A request the guardian took while the robot's own in-process run holds the
    drive lock (a topology failure during a disarm runs the callbacks again, and that
    run can go to a guardian that is back): it runs once that run is over."""
    from test_guardian_server_paths import Conn

    from beambots.guardian._claim import DriveLock

    sg = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
    try:
        control = Conn(sg.socket, "r1")
        runner = Conn(sg.socket, "r1", "runner", control.session)
        entry = {"path": ["base", "a"], "callback": "gcallbacks:mark", "opts": {"fifo": fifo.path, "tag": "a"}}
        mine = DriveLock(os.open(f"/proc/self/fd/{control.lock.fd}", os.O_RDWR))
        assert mine.acquire(0.0)  # the robot's in-process run
        runner.claim.arm()
        runner.send({"type": "disarm", "id": 5, "timeout": 5.0, "entries": [entry]})
        assert runner.next({"accepted"})["id"] == 5
        sg.wait_log(r"robot 'r1': disarm request 5 waits for the robot's own in-process run of its callbacks to end")
        assert fifo.drain() == []
        mine.release()
        assert runner.next({"result"})["results"][0]["ok"] is True
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(sg.proc.pid)]]
        mine.close()
        runner.close()
        control.close()
    finally:
        assert sg.stop() == 0


def test_a_guardian_runs_anyway_for_a_robot_stopped_in_its_own_run_but_never_beside_a_live_one(rundir, fifo):
    """Past the bound (its timeout + 1 s), the drive lock's holder decides: a robot
    process stopped in the middle of its own run drives nothing, so the guardian runs
    the callbacks anyway (fail safe); a live one is still driving (a callback past its
    timeout), so the guardian does not run them beside it, and the step ends failed."""
    import subprocess
    import sys

    from test_guardian_server_paths import Conn

    from beambots.guardian._claim import DriveLock

    sg = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
    child = None
    try:
        # A live holder: this process, silent past its window, holding its lock past the bound.
        control = Conn(sg.socket, "live", window=0.3, timeout=0.3)
        runner = Conn(sg.socket, "live", "runner", control.session)
        assert runner.request({"type": "register", "id": 1, "path": ["base", "a"], "callback": "gcallbacks:mark",
                               "opts": {"fifo": fifo.path, "tag": "live"}})["type"] == "registered"
        mine = DriveLock(os.open(f"/proc/self/fd/{control.lock.fd}", os.O_RDWR))
        assert mine.acquire(0.0)
        control.send({"type": "transition", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                      "cause": "api"})
        sg.wait_log(r"robot 'live' \(pid \d+\) is alive and still holds its drive lock after 1.3 s \(a callback past "
                    r"its timeout is still running there\): not running them beside it; the step ends failed")
        notice = control.next({"guardian_disarm"})
        assert notice["state"] == "error"  # told, and journaled as error: the disarm ended
        mine.release()
        assert fifo.drain() == []  # never run beside the live run
        # A stopped holder: a robot process that stopped itself in the middle of its run.
        here = os.path.dirname(__file__)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([here, *sys.path]))
        child = subprocess.Popen([sys.executable, os.path.join(here, "held_lock_robot.py"), sg.socket, fifo.path],
                                 stdout=subprocess.PIPE, text=True, env=env)
        assert child.stdout is not None and child.stdout.readline() == "ready\n"
        os.waitid(os.P_PID, child.pid, os.WSTOPPED | os.WNOWAIT)
        sg.wait_log(rf"robot 'r1' \(pid {child.pid}\) is stopped in the middle of its own disarm run and holds its "
                    r"drive lock: running the callbacks here anyway")
        assert [line.split()[:3] for line in fifo.lines(1)] == [["ran", "a", str(sg.proc.pid)]]
        mine.close()
        runner.close()
        control.close()
    finally:
        if child is not None:
            child.kill()
            child.wait()
            assert child.stdout is not None
            child.stdout.close()
        assert sg.stop() == 0
