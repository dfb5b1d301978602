"""The guardian process's less travelled paths, driven over its socket message by message.

A standalone ``python -m beambots.guardian`` (ghelpers.StandaloneGuardian) is fed by
raw connections the test controls, so it decides exactly when the robot reads, hangs
up or goes silent: a control hello carrying a session token, a robot that never reads
the answers, one that hangs up with answers unread, a runner that hangs up before its
request is acknowledged or answered, a loss while a requested disarm runs, and a hello
that arrives while the guardian stops. Waits are on sockets, FIFOs and log lines.
"""

from __future__ import annotations

import os
import select
import signal
import socket
from pathlib import Path
from typing import Any

import pytest
from ghelpers import WAIT, StandaloneGuardian, send_control_hello

from beambots.guardian import _protocol as P
from beambots.guardian._claim import Claim


@pytest.fixture
def guardian(rundir, journal_path):
    g = StandaloneGuardian(rundir / "guardian.sock", journal_path, window=30.0)
    yield g
    g.stop()


def _connect(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(WAIT)
    s.connect(path)
    return s


class Conn:
    """One connection to the guardian, after its hello was welcomed."""

    def __init__(self, path: str, robot: str, role: str = "control", session: str | None = None, *,
                 window: float = 30.0, timeout: float = 5.0) -> None:
        self.sock = _connect(path)
        self.reader = P.LineReader(self.sock)
        hello: dict[str, Any] = {"type": "hello", "v": P.VERSION, "role": role, "robot": robot}
        self.claim: Claim | None = None
        if role == "control":
            hello.update(window=window, timeout=timeout)
            self.lock = send_control_hello(self.sock, P.encode(hello))  # with its drive lock
        else:
            hello["session"] = session
            self.claim = Claim()  # a runner passes its claim pipe with the hello, armed
            self.claim.arm()
            socket.send_fds(self.sock, [P.encode(hello)], [self.claim.read_fd])
        self.session = str(self.next({"welcome"})["session"])

    def send(self, msg: dict[str, Any]) -> None:
        self.sock.sendall(P.encode(msg))

    def next(self, allowed: set[str]) -> dict[str, Any]:
        line = self.reader.read_line()
        assert line is not None, "the guardian closed the connection"
        return P.decode(line, allowed)

    def request(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Send a runner request; its answer (after any ``accepted``)."""
        if msg["type"] == "disarm" and self.claim is not None:
            self.claim.arm()  # this request's claim, for the guardian to take
        self.send(msg)
        while (reply := self.next(set(P.TO_ROBOT["runner"])))["type"] == "accepted":
            pass
        return reply

    def close(self) -> None:
        self.sock.close()
        if self.claim is not None:
            self.claim.close()


def _entry(path: str, callback: str, **opts: Any) -> dict[str, Any]:
    return {"path": ["base", path], "callback": callback, "opts": opts}


def _armed_robot(guardian: StandaloneGuardian, robot: str, *entries: dict[str, Any],
                 window: float = 30.0) -> tuple[Conn, Conn]:
    """A control session for ``robot`` with ``entries`` registered, reported armed; and its runner."""
    control = Conn(guardian.socket, robot, window=window)
    runner = Conn(guardian.socket, robot, "runner", control.session)
    for i, e in enumerate(entries, 1):
        assert runner.request({"type": "register", "id": i, **e})["type"] == "registered"
    control.send({"type": "transition", "from_state": "disarmed", "to_state": "armed", "event": "arm",
                  "cause": "api"})
    return control, runner


def _gate(tmp_path: Path) -> str:
    path = tmp_path / "gate.fifo"
    os.mkfifo(path)
    return str(path)


def _open_gate(path: str) -> None:
    """Let one ``gcallbacks.gate`` caller return (it reads one line)."""
    with open(path, "wb", buffering=0) as f:
        f.write(b"go\n")


def _words(line: str) -> tuple[str, int]:
    w = line.split()
    return w[1], int(w[2])


def test_a_control_hello_carrying_a_session_token_is_refused(guardian):
    s = _connect(guardian.socket)
    try:
        send_control_hello(s, P.encode({"type": "hello", "v": P.VERSION, "role": "control", "robot": "r1",
                                        "session": "0" * 32}))
        assert s.recv(65536) == b""  # dropped without a welcome
    finally:
        s.close()
    guardian.wait_log(r"a control connection carries no session token")


def test_a_robot_that_hangs_up_with_answers_unread_counts_as_a_closed_channel(guardian, fifo):
    control, runner = _armed_robot(guardian, "r1", _entry("mark", "gcallbacks:mark", fifo=fifo.path, tag="m"))
    control.send({"type": "heartbeat", "seq": 1})
    r, _, _ = select.select([control.sock], [], [], WAIT)
    assert r  # the guardian's "alive" is waiting, unread: closing now resets the connection
    runner.close()
    control.close()
    assert [_words(x) for x in fifo.lines(1)] == [("m", guardian.proc.pid)]
    guardian.wait_log(r"robot 'r1' session ended \(channel_closed\)")


def test_a_robot_that_never_reads_does_not_stall_the_guardian(guardian, fifo):
    control, runner = _armed_robot(guardian, "r1", _entry("mark", "gcallbacks:mark", fifo=fifo.path, tag="m"))
    # Far more answers than the socket buffers hold: each one the guardian cannot send
    # at once is skipped. Were it to block instead, these sends would block too (the
    # guardian would stop reading) and the test would fail on its socket timeout.
    beats = b"".join(P.encode({"type": "heartbeat", "seq": i}) for i in range(20_000))
    control.sock.sendall(beats)
    control.send({"type": "transition", "from_state": "armed", "to_state": "disarming", "event": "disarm",
                  "cause": "api"})
    runner.close()
    control.close()
    # It read every line: the loss it acts on is from the last state reported.
    assert [_words(x) for x in fifo.lines(1)] == [("m", guardian.proc.pid)]
    guardian.wait_log(r"robot 'r1' lost while disarming \(channel_closed\)")


def test_a_runner_that_stops_reading_before_its_request_is_acknowledged_is_dropped(guardian, fifo):
    control, runner = _armed_robot(guardian, "r1")
    try:
        # No longer reading before the request goes: the guardian's "accepted" cannot be
        # delivered (a peer that shut its read side refuses every send at once).
        runner.sock.shutdown(socket.SHUT_RD)
        # Laid out as the robot's client does (id last), so it is acknowledged before it is checked.
        runner.send({"type": "disarm", "timeout": 5.0,
                     "entries": [_entry("mark", "gcallbacks:mark", fifo=fifo.path, tag="early")], "id": 7})
        guardian.wait_log(r"robot 'r1': cannot send accepted")
        runner.close()
        # The session goes on: a new runner's request runs.
        again = Conn(guardian.socket, "r1", "runner", control.session)
        reply = again.request({"type": "disarm", "id": 8, "timeout": 5.0,
                               "entries": [_entry("mark", "gcallbacks:mark", fifo=fifo.path, tag="later")]})
        assert reply["type"] == "result" and [r["ok"] for r in reply["results"]] == [True]
        assert [_words(x) for x in fifo.lines(1)] == [("later", guardian.proc.pid)]
        again.close()
    finally:
        control.close()


def test_a_runner_that_hangs_up_while_its_callbacks_run_does_not_take_the_session_down(guardian, fifo, tmp_path):
    gate = _gate(tmp_path)
    control, runner = _armed_robot(guardian, "r1")
    try:
        runner.send({"type": "disarm", "id": 7, "timeout": 30.0,
                     "entries": [_entry("gate", "gcallbacks:gate", fifo=fifo.path, tag="g", gate=gate)]})
        assert runner.next({"accepted"})["id"] == 7
        assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]
        runner.close()
        _open_gate(gate)
        guardian.wait_log(r"robot 'r1': cannot send result")
        control.send({"type": "heartbeat", "seq": 1})
        assert control.next({"alive"})["seq"] == 1  # the session is untouched
    finally:
        control.close()


def test_a_loss_during_a_requested_disarm_waits_for_it_then_runs_the_callbacks(guardian, fifo, tmp_path):
    gate = _gate(tmp_path)
    entry = _entry("gate", "gcallbacks:gate", fifo=fifo.path, tag="g", gate=gate)
    control, runner = _armed_robot(guardian, "r1", entry)
    runner.send({"type": "disarm", "id": 9, "timeout": 30.0, "entries": [entry]})
    assert runner.next({"accepted"})["id"] == 9
    assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]  # the request's run
    control.close()  # lost while the request's callback runs
    guardian.wait_log(r"robot 'r1' lost while armed \(channel_closed\)")
    _open_gate(gate)  # the request ends: only now may the loss run the callbacks again
    assert runner.next({"result"})["results"][0]["ok"] is True
    assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]  # the loss's run
    _open_gate(gate)
    guardian.wait_log(r"robot 'r1': every callback succeeded")
    runner.close()


def test_a_session_that_ends_while_a_taken_disarm_runs_closes_that_runner_only_after_its_answer(guardian, fifo,
                                                                                               tmp_path):
    """The robot takes a runner connection closed after ``accepted`` for a run that is
    over, and runs the callbacks again in-process. So the guardian never closes one
    under a running request: here the robot is silent (no heartbeats: the watch acts
    and waits for the request), then its control connection closes, which ends the
    session while that request still runs."""
    gate = _gate(tmp_path)
    entry = _entry("gate", "gcallbacks:gate", fifo=fifo.path, tag="g", gate=gate)
    control, runner = _armed_robot(guardian, "r1", entry, window=0.3)
    runner.send({"type": "disarm", "id": 9, "timeout": 30.0, "entries": [entry]})
    assert runner.next({"accepted"})["id"] == 9
    assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]  # the request's run
    guardian.wait_log(r"robot 'r1' lost while armed \(heartbeat_lost\)")  # it waits for the request
    control.close()  # the session ends, the loss already being acted on
    guardian.wait_log(r"robot 'r1': session over; 1 runner connection\(s\) with a disarm running close after its "
                      r"answer")
    _open_gate(gate)  # the request ends
    assert runner.next({"result"})["results"][0]["ok"] is True  # answered, not cut off
    assert runner.reader.read_line() is None  # and closed after it
    assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]  # the loss's own run, after it
    _open_gate(gate)
    guardian.wait_log(r"robot 'r1': every callback succeeded")
    runner.close()


def test_a_hello_that_arrives_while_the_guardian_stops_is_refused(guardian, fifo, tmp_path):
    gate = _gate(tmp_path)
    control, runner = _armed_robot(
        guardian, "r1", _entry("gate", "gcallbacks:gate", fifo=fifo.path, tag="g", gate=gate))
    late = _connect(guardian.socket)
    hello = P.encode({"type": "hello", "v": P.VERSION, "role": "control", "robot": "late", "window": 30.0})
    lock = send_control_hello(late, hello[:10])  # connected, hello not complete yet (its drive lock came)
    # Accepted in order: once this later connection is welcomed, `late` was accepted too.
    Conn(guardian.socket, "r1", "runner", control.session).close()
    guardian.proc.send_signal(signal.SIGTERM)
    # The stop disarms the armed robot: its callback runs, so the guardian is stopping.
    assert [_words(x) for x in fifo.lines(1)] == [("g", guardian.proc.pid)]
    late.sendall(hello[10:])
    assert late.recv(65536) == b""
    guardian.wait_log(r"hello: robot 'late': the guardian is stopping")
    lock.close()
    _open_gate(gate)
    assert guardian.wait() == 0
    late.close()
    runner.close()
    control.close()
