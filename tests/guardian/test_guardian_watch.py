"""The guardian disarms a robot whose process died or stopped (issue 7 "Watch", "Restart").

Real processes and real signals: ``robot_proc.py`` runs a safety controller whose
runner is the guardian it spawned, registers callbacks, arms and blocks. The test
kills or stops it and waits on the callbacks' FIFO, the simulated servo bus and the
guardian's pidfd; then it restarts the robot and reads the state it starts in.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import time

import gcallbacks
import pytest
from ghelpers import WAIT, RobotProc, StandaloneGuardian, read_journal, wait_exit

from beambots.guardian import GuardianClient
from beambots.safety import SafetyController
from beambots.testing import SimulatedDynamixelBus

pytestmark = pytest.mark.slow


def _guardian_records(path):
    recs = read_journal(path)
    transitions = [r for r in recs if r.kind == "transition"]
    return recs, transitions


def _restart_state(tmp_path, journal_path, fifo) -> str:
    r = RobotProc(tmp_path, journal_path, fifo, "restart")
    try:
        line = r.result_line()
        assert r.proc.wait(WAIT) == 0, r.log.read_text()
    finally:
        r.cleanup()
    return line


def test_kill9_of_armed_robot_guardian_turns_torque_off(tmp_path, journal_path, fifo):
    with SimulatedDynamixelBus([1, 2]) as bus:
        bus.set_torque(1, True)
        bus.set_torque(2, True)
        r = RobotProc(tmp_path, journal_path, fifo, "arm", port=bus.port)
        try:
            r.ready()
            assert bus.torque() == {1: True, 2: True}
            os.kill(r.proc.pid, signal.SIGKILL)
            (line,) = fifo.lines(1)
            assert line.split()[:2] == ["ran", "mark"]
            assert int(line.split()[2]) == r.guardian_pid  # run by the guardian, not the dead robot
            assert bus.wait_for(lambda: not any(s.torque_enabled for s in bus.servos.values()), WAIT)
            assert wait_exit(r.guardian_pid), "the spawned guardian exits after its robot's session"
        finally:
            r.cleanup()
    recs, transitions = _guardian_records(journal_path)
    # The table's process_lost cell of armed, executed by the guardian: disarming, the
    # callbacks, then their outcome event.
    assert [(t.fields["from_state"], t.fields["to_state"], t.fields["event"], t.fields["cause"])
            for t in transitions] == [("disarmed", "armed", "arm", "api"),
                                      ("armed", "disarming", "process_lost", "guardian"),
                                      ("disarming", "disarmed", "callbacks_ok", "guardian")]
    (run,) = [x for x in recs if x.kind == "disarm_run"]
    assert run.fields["runner"] == "guardian" and run.fields["trigger"] == "channel_closed" and run.fields["ok"]
    assert sorted(tuple(res[0]) for res in run.fields["results"]) == [("base", "mark"), ("controller", "bus")]
    (lost,) = [x for x in recs if x.kind == "guardian"]
    assert lost.fields["process_gone"] is True and lost.fields["pid"] == r.proc.pid
    assert lost.fields["event"] == "process_lost" and lost.fields["actions"] == ["cancel_commands", "run_callbacks"]
    assert _restart_state(tmp_path, journal_path, fifo) == "state disarmed guardian"


def test_sigstop_heartbeat_loss_triggers_the_same(tmp_path, journal_path, fifo):
    with SimulatedDynamixelBus([1, 2]) as bus:
        bus.set_torque(1, True)
        bus.set_torque(2, True)
        r = RobotProc(tmp_path, journal_path, fifo, "arm", window=0.3, port=bus.port)
        try:
            r.ready()
            os.kill(r.proc.pid, signal.SIGSTOP)
            (line,) = fifo.lines(1)
            assert int(line.split()[2]) == r.guardian_pid
            assert bus.wait_for(lambda: not any(s.torque_enabled for s in bus.servos.values()), WAIT)
            assert r.proc.poll() is None  # still there, only stopped
            # Resumed, the robot reads the guardian's notice and goes to error itself.
            r.proc.send_signal(signal.SIGCONT)
            assert r.result_line() == "transition error guardian"
            r.proc.kill()
            r.proc.wait()
            assert wait_exit(r.guardian_pid)
        finally:
            r.cleanup()
    recs, transitions = _guardian_records(journal_path)
    # The guardian executes the same cell for a silent robot as for a dead one; the
    # robot, resumed, escalates itself (armed -> error) on the guardian's notice.
    assert [(t.fields["from_state"], t.fields["to_state"], t.fields["event"], t.fields["cause"])
            for t in transitions] == [("disarmed", "armed", "arm", "api"),
                                      ("armed", "disarming", "process_lost", "guardian"),
                                      ("disarming", "disarmed", "callbacks_ok", "guardian"),
                                      ("armed", "error", "escalate", "guardian")]
    lost, killed = [x for x in recs if x.kind == "guardian"]
    assert lost.fields["reason"] == "heartbeat_lost" and lost.fields["process_gone"] is False
    assert (killed.fields["reason"], killed.fields["state"], killed.fields["process_gone"]) == (
        "channel_closed", "error", True)
    # Two guardian runs: the silent robot's, then (process_lost in error runs the
    # callbacks too) the killed one's; the error self-loop records no transition.
    assert [(x.fields["trigger"], x.fields["ok"]) for x in recs if x.kind == "disarm_run"] == [
        ("heartbeat_lost", True), ("channel_closed", True)]
    # A stopped robot may still hold hardware when it resumes: error until acknowledged.
    assert _restart_state(tmp_path, journal_path, fifo) == "state error guardian"


def test_guardian_disarm_with_a_failing_callback_records_error(tmp_path, journal_path, fifo):
    r = RobotProc(tmp_path, journal_path, fifo, "arm-fail")
    try:
        r.ready()
        os.kill(r.proc.pid, signal.SIGKILL)
        lines = fifo.lines(2)
        assert sorted(x.split()[1] for x in lines) == ["fail", "mark"]
        assert wait_exit(r.guardian_pid)
    finally:
        r.cleanup()
    recs, transitions = _guardian_records(journal_path)
    assert (transitions[-1].fields["to_state"], transitions[-1].fields["cause"]) == ("error", "guardian")
    (run,) = [x for x in recs if x.kind == "disarm_run"]
    assert not run.fields["ok"]
    failed = [res for res in run.fields["results"] if not res[1]]
    assert [(tuple(f[0]), f[2]) for f in failed] == [(("base", "fail"), "returned_error")]
    assert "bus did not acknowledge" in failed[0][3]
    assert _restart_state(tmp_path, journal_path, fifo) == "state error guardian"


def test_clean_stop_then_restart_starts_disarmed(tmp_path, journal_path, fifo):
    # First run: armed, then its stdin closes: the script returns without disarming,
    # so the guardian sees an armed robot close its channel (not a clean stop).
    r = RobotProc(tmp_path, journal_path, fifo, "arm")
    try:
        r.ready()
        r.proc.stdin.close()
        assert r.proc.wait(WAIT) == 0
        fifo.lines(1)
        assert wait_exit(r.guardian_pid)
    finally:
        r.cleanup()
    assert _restart_state(tmp_path, journal_path, fifo) == "state disarmed guardian"
    # The restart itself stopped cleanly: a clean_stop record after its own state.
    recs = read_journal(journal_path)
    assert recs[-1].kind == "clean_stop"
    assert _restart_state(tmp_path, journal_path, fifo) == "state disarmed guardian"


def test_a_process_lost_during_callbacks_toward_error_ends_in_error(tmp_path, journal_path, fifo):
    # topology_down of a disarmed robot: every callback runs under the write lock, THEN
    # error is committed. The robot dies between the two (a callback is still running
    # in the guardian). The controller told the guardian the step before the callbacks,
    # so the guardian commits it, executes process_lost in error (the callbacks again)
    # and the next start is error, not the disarmed the robot had last committed.
    gate = tmp_path / "gate.fifo"
    os.mkfifo(gate)
    r = RobotProc(tmp_path, journal_path, fifo, "topology", port=str(gate))
    try:
        r.ready()
        first = fifo.lines(3)  # mark, fail and gate are running in the guardian
        assert sorted(x.split()[1] for x in first) == ["fail", "gate", "mark"]
        assert {int(x.split()[2]) for x in first} == {r.guardian_pid}
        os.kill(r.proc.pid, signal.SIGKILL)
        # The guardian lets the robot's run end before its own (never the same callbacks
        # twice at once): nothing more runs until this gate opens. (Each open for writing
        # waits for that run's gate to be reading.)
        with open(gate, "wb", buffering=0) as g:
            g.write(b"go\n")
        again = fifo.lines(3)  # the guardian's own run, for the loss
        assert sorted(x.split()[1] for x in again) == ["fail", "gate", "mark"]
        with open(gate, "wb", buffering=0) as g:
            g.write(b"go\n")
        assert wait_exit(r.guardian_pid)
    finally:
        r.cleanup()
    recs, transitions = _guardian_records(journal_path)
    assert [(t.fields["from_state"], t.fields["to_state"], t.fields["event"]) for t in transitions] == [
        ("disarmed", "error", "topology_down")]
    (lost,) = [x for x in recs if x.kind == "guardian"]
    assert (lost.fields["state"], lost.fields["reason"]) == ("error", "channel_closed")
    assert [x.fields["trigger"] for x in recs if x.kind == "disarm_run" and x.fields.get("runner") == "guardian"] == [
        "channel_closed"]
    assert _restart_state(tmp_path, journal_path, fifo).split()[:2] == ["state", "error"]


def test_a_guardian_stopped_past_the_window_does_not_take_its_own_stall_for_a_lost_robot(rundir, fifo):
    """The robot heartbeats all along; the guardian is SIGSTOPped for longer than the
    window (and less than the robot's own hang detector). When it wakes, the beats are
    waiting unread in its socket: the silence was the guardian's, so it acts for nobody
    and the robot stays armed."""
    sg = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
    g = GuardianClient.connect(sg.socket, robot="r1", window=2.0)  # lost_after 6 s: the robot keeps trusting it
    ctl = SafetyController(install_shutdown_hooks=False)
    try:
        ctl.add_robot("r1", runner=g.runner, state_sync=g.journal_proxy,
                      registration_validator=g.validate_registration)
        g.attach(ctl, "r1")
        ctl.register("r1", ("base", "a"), gcallbacks.mark, {"fifo": fifo.path, "tag": "a"})
        ctl.arm("r1")
        os.kill(sg.proc.pid, signal.SIGSTOP)
        os.waitid(os.P_PID, sg.proc.pid, os.WSTOPPED | os.WNOWAIT)
        stopped_at = g.alive_seen
        time.sleep(3.0)  # the stall itself: 1.5 windows (well inside the robot's 6 s)
        os.kill(sg.proc.pid, signal.SIGCONT)
        # Its watch or its reader goes first (the kernel's choice); either way, two more
        # windows of answered heartbeats later the watch has decided again since.
        deadline = time.monotonic() + WAIT
        while g.alive_seen < stopped_at + 20:
            assert time.monotonic() < deadline, "the guardian never answered heartbeats again"
            select.select([], [], [], 0.05)
        assert ctl.state("r1").value == "armed"
        assert fifo.drain() == []
        assert "lost while" not in sg.log_text()
        assert g.healthy and g.guardian_disarms == 0
    finally:
        os.kill(sg.proc.pid, signal.SIGCONT)
        ctl.shutdown()
        g.close()
        assert sg.stop() == 0


class SessionPair:
    """A real session of an in-process guardian's kind around one end of a socketpair."""

    def __init__(self):
        from beambots.guardian import _protocol as P
        from beambots.guardian import _server

        self.robot_end, guardian_end = socket.socketpair()
        self.s = _server._Session("r1", "t" * 32, guardian_end, _server._Process(os.getpid()), os.getuid(),
                                  window=0.5, timeout=5.0)
        self.s.reader = P.LineReader(guardian_end)
        self.s.last_beat = 100.0

    def close(self):
        self.robot_end.close()
        self.s.control.close()
        self.s.nowait.close()
        self.s.process.close()


@pytest.fixture
def session():
    s = SessionPair()
    yield s
    s.close()


def test_a_silence_is_the_robots_only_when_nothing_it_said_is_waiting(session, caplog):
    from beambots.guardian._server import CATCH_UP, _silence

    s = session.s
    assert _silence(s, 100.4, late=False) == 100.5  # inside the window: look again at its end
    assert _silence(s, 100.6, late=False) == 100.6 + CATCH_UP  # silent past it: confirmed once, a moment later
    assert _silence(s, 100.7, late=False) is None  # still silent, nothing waiting: lost
    s.postponed_beat = None  # a new silence, for what follows
    session.robot_end.sendall(b'{"type":"heartbeat","seq":1}\n')  # a beat the reader has not read yet
    with caplog.at_level("INFO", logger="beambots.guardian"):
        assert _silence(s, 100.6, late=False) == 100.6 + CATCH_UP
    assert "this guardian was late (stopped or starved: its words are waiting unread), not the robot" in caplog.text
    s.reader.read_line()  # read, not handled yet
    assert s.reader.lines_out > s.lines_handled
    assert _silence(s, 100.6, late=False) == 100.6 + CATCH_UP
    s.lines_handled += 1  # handled, and it was not a heartbeat (a transition, say)
    assert _silence(s, 100.6, late=False) is None  # still silent: lost


def test_half_a_line_is_not_words_waiting(session):
    """A robot that stopped in the middle of a line says nothing more: its half line
    must not put its loss off, once or forever."""
    from beambots.guardian._server import CATCH_UP, _silence

    s = session.s
    session.robot_end.sendall(b'{"type":"heartbeat","seq":1}\n{"type":"heartbeat","se')
    assert s.reader.read_line() is not None  # the whole line; the half stays in the buffer
    s.lines_handled += 1
    assert _silence(s, 100.6, late=False) == 100.6 + CATCH_UP  # confirmed once
    assert _silence(s, 100.7, late=False) is None  # and lost: half a line puts nothing off
    session.robot_end.sendall(b'q":2}\n')  # the rest comes: that is progress
    assert _silence(s, 100.8, late=False) == 100.8 + CATCH_UP


def test_a_robot_that_said_something_else_and_then_hung_is_lost(rundir):
    """Words handled are not words waiting: a robot that reports armed and then never
    heartbeats is lost after one window, however recent its last message."""
    from test_guardian_server_paths import Conn

    sg = StandaloneGuardian(rundir / "guardian.sock", window=30.0)
    try:
        control = Conn(sg.socket, "r1", window=0.3)
        control.send({"type": "transition", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                      "cause": "api"})
        sg.wait_log(r"robot 'r1' lost while armed \(heartbeat_lost\)")
        control.close()
    finally:
        assert sg.stop() == 0


def test_a_late_watch_puts_an_action_off_once_per_silence(session):
    from beambots.guardian._server import CATCH_UP, _silence

    s = session.s
    assert _silence(s, 101.0, late=True) == 101.0 + CATCH_UP  # the readers catch up first
    assert _silence(s, 101.2, late=True) is None  # and then, still silent: lost (a late guardian still acts)
    s.last_beat = 102.0  # a new silence after the robot was heard again
    assert _silence(s, 103.0, late=True) == 103.0 + CATCH_UP
