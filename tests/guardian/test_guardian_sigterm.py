"""SIGTERM always stops the standalone guardian promptly, and in order.

Regression: the accept loop waits in ``epoll_wait`` without a timeout, and a Python
signal handler runs only on the main thread between bytecodes. When the kernel gave
SIGTERM to another thread (or to the main thread just before it entered
``epoll_wait``), the C-level handler only set a flag and the guardian never looked
at it again: ``StandaloneGuardian.stop()`` timed out under load. ``tgkill`` picks the
thread that gets the signal, so every case here is deterministic. With a live robot
connected, stopping still disarms it first (docs/guardian.md "Running it on its own").
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket

import pytest
from ghelpers import WAIT, StandaloneGuardian, read_journal, send_control_hello, send_runner_hello, tgkill


def _which(g: StandaloneGuardian, target: str) -> int:
    tids = g.threads()
    # tids[1:]: the other threads (executor workers, the watch thread, readers), oldest first.
    return {"main": tids[0], "first_other": tids[1], "last_other": tids[-1]}[target]


@pytest.mark.parametrize("attempt", range(5))
def test_sigterm_right_after_ready_exits_0(rundir, journal_path, attempt):
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path)
    assert g.stop() == 0
    assert "signal 15: stopping" in g.log_text()
    assert not os.path.exists(rundir / "guardian.sock")


@pytest.mark.parametrize("target", ["main", "first_other", "last_other"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_signal_delivered_to_any_thread_stops_the_guardian(rundir, journal_path, target, sig):
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path)
    try:
        tgkill(g.proc.pid, _which(g, target), sig)
        assert g.wait() == 0
    finally:
        g.stop()
    assert f"signal {int(sig)}: stopping" in g.log_text()


class _Robot:
    """A robot speaking the protocol by hand: control + runner connections, one callback."""

    def __init__(self, path: str, robot: str, opts: dict, callback: str = "gcallbacks:mark") -> None:
        self.robot = robot
        # A long window: no heartbeat loss in this test, only the stop acts.
        self.ctl = self._open(path, {"role": "control", "window": 3600, "timeout": WAIT})
        self.ctl_file = self.ctl.makefile("rb")
        welcome = json.loads(self.ctl_file.readline())
        assert welcome["type"] == "welcome", welcome
        self.session = welcome["session"]
        self.run = self._open(path, {"role": "runner", "session": welcome["session"]})
        run_file = self.run.makefile("rb")
        assert json.loads(run_file.readline())["type"] == "welcome"
        self.run.sendall(json.dumps({"type": "register", "id": 1, "path": ["arm", "servo"], "callback": callback,
                                     "opts": opts}).encode() + b"\n")
        assert json.loads(run_file.readline()) == {"type": "registered", "id": 1}
        run_file.close()

    def _open(self, path: str, hello: dict) -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(WAIT)
        s.connect(path)
        line = json.dumps({"type": "hello", "v": 1, "robot": self.robot, **hello}).encode() + b"\n"
        if hello["role"] == "runner":
            send_runner_hello(s, line)  # its claim stays open for the test's life
        else:
            send_control_hello(s, line)  # and its drive lock
        return s

    def arm(self) -> None:
        # Once sendall returns the line is in the guardian's receive queue: a stop from
        # now on must see the robot armed (stop() drains what was already received).
        self.ctl.sendall(json.dumps({"type": "transition", "from_state": "disarmed", "to_state": "armed",
                                     "event": "arm", "cause": "api"}).encode() + b"\n")

    def notices(self) -> list[dict]:
        """Every message the guardian sent on the control connection until it closed it."""
        return [json.loads(line) for line in self.ctl_file]

    def close(self) -> None:
        self.ctl_file.close()
        self.ctl.close()
        self.run.close()


def _stop_records(journal_path, robot):
    recs = [r for r in read_journal(journal_path) if r.robot == robot]
    return ([r for r in recs if r.kind == "guardian"], [r for r in recs if r.kind == "disarm_run"],
            [(r.fields["from_state"], r.fields["to_state"], r.fields["cause"]) for r in recs
             if r.kind == "transition"])


@pytest.mark.parametrize("target", ["main", "first_other", "last_other"])
def test_sigterm_with_an_armed_robot_disarms_it_tells_it_and_exits(rundir, journal_path, fifo, target):
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path)
    robot = _Robot(g.socket, "r9", {"fifo": fifo.path, "tag": "servo"})
    try:
        robot.arm()
        tgkill(g.proc.pid, _which(g, target), signal.SIGTERM)
        (line,) = fifo.lines(1)
        assert line.split()[:3] == ["ran", "servo", str(g.proc.pid)]  # run by the guardian
        (notice,) = robot.notices()
        # The table's process_lost cell of armed: disarming, callbacks, then callbacks_ok
        # -> disarmed. The robot process (this test) is still running: the guardian tells
        # it (a robot's own controller then escalates itself, as it may hold live hardware).
        assert notice == {"type": "guardian_disarm", "state": "disarmed", "reason": "guardian_stopping",
                          "failures": []}
        assert g.wait() == 0
    finally:
        robot.close()
        g.stop()
    lost, runs, transitions = _stop_records(journal_path, "r9")
    assert [r.fields["reason"] for r in lost] == ["guardian_stopping"]
    assert [(r.fields["trigger"], r.fields["ok"]) for r in runs] == [("guardian_stopping", True)]
    assert transitions == [("disarmed", "armed", "api"), ("armed", "disarming", "guardian"),
                           ("disarming", "disarmed", "guardian")]


def test_more_stop_signals_during_the_stop_disarm_change_nothing(rundir, journal_path, fifo, tmp_path):
    gate_path = tmp_path / "gate.fifo"
    os.mkfifo(gate_path)
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path)
    robot = _Robot(g.socket, "r10", {"fifo": fifo.path, "tag": "servo", "gate": str(gate_path)},
                   callback="gcallbacks:gate")
    try:
        robot.arm()
        g.proc.terminate()
        (line,) = fifo.lines(1)  # the callback is running in the guardian's stop
        assert line.split()[:2] == ["ran", "servo"]
        for tid in g.threads():  # every thread, the main one too: none may wedge the stop
            with contextlib.suppress(ProcessLookupError):  # a reader that has just finished
                tgkill(g.proc.pid, tid, signal.SIGTERM)
        g.proc.send_signal(signal.SIGINT)
        with open(gate_path, "wb") as gate:  # let the callback return
            gate.write(b"go\n")
        (notice,) = robot.notices()
        assert notice["state"] == "disarmed" and notice["reason"] == "guardian_stopping"
        assert g.wait() == 0
    finally:
        robot.close()
        g.stop()
    lost, runs, transitions = _stop_records(journal_path, "r10")
    assert len(lost) == 1 and [r.fields["ok"] for r in runs] == [True]
    assert transitions == [("disarmed", "armed", "api"), ("armed", "disarming", "guardian"),
                           ("disarming", "disarmed", "guardian")]


def test_sigterm_of_a_robots_spawned_guardian_leaves_the_robot_disarmed_or_in_error(tmp_path, journal_path, fifo):
    # docs/guardian.md "Running it on its own": the guardian executes process_lost for the
    # armed robot and tells it; the robot, losing its guardian at the same time, escalates
    # on the notice or disarms itself (guardian_lost). Either way: never left armed.
    from ghelpers import RobotProc, wait_exit

    r = RobotProc(tmp_path, journal_path, fifo, "arm")
    try:
        r.ready()
        os.kill(r.guardian_pid, signal.SIGTERM)
        assert wait_exit(r.guardian_pid)
        seen = []
        while not seen or seen[-1].split()[1] not in ("disarmed", "error"):
            line = r.result_line()
            assert line.startswith("transition "), (seen, line, r.log.read_text())
            seen.append(line)
        assert seen in (["transition error guardian"],
                        ["transition disarming guardian_lost", "transition disarmed callbacks"],
                        ["transition disarming guardian_lost", "transition error callbacks"]), seen
    finally:
        r.cleanup()
    # The guardian's own run is there only if it finished before the robot, noticing the
    # loss, killed it (it kills a lost guardian it spawned before disarming itself).
    guardian_runs = [x for x in read_journal(journal_path) if x.kind == "disarm_run" and x.fields.get("runner")]
    assert [x.fields["trigger"] for x in guardian_runs] in ([], ["guardian_stopping"])
