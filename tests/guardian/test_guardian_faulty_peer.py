"""The robot side against a guardian that answers wrongly (tests/guardian/fakeguardian.py).

A wrong request id, the wrong number of results, a connection closed mid-request, an
invalid control line: each must leave the robot safe (the callbacks run, here if not
there; a registration the guardian did not take is refused) and say why. A notice
that the guardian disarmed on its own sends the robot to ``error``.

The robot is a real :class:`~beambots.safety.SafetyController` in this process with a
:class:`GuardianClient` connected to the fake; callbacks tell a FIFO which process ran
them. Nothing sleeps: waits are on the FIFO, the fake's condition or published messages.
"""

from __future__ import annotations

import logging
import os
import subprocess

import fakeguardian as fg
import gcallbacks
import pytest
from ghelpers import PY, WAIT, LogWait, wait_health

from beambots._generated import SafetyState
from beambots.errors import DisarmFailed, RegistrationError
from beambots.guardian import HEALTH_TOPIC, GuardianClient
from beambots.safety import SafetyController


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "run"
    d.mkdir(mode=0o700)
    return d


class Robot:
    """A controller for robot ``r1`` whose runner is a client of the guardian at ``sock``."""

    def __init__(self, sock: str) -> None:
        self.g = GuardianClient.connect(sock, robot="r1", window=5.0, disarm_timeout=5.0)
        self.ctl = SafetyController(install_shutdown_hooks=False)
        self.ctl.add_robot("r1", runner=self.g.runner, state_sync=self.g.journal_proxy,
                           registration_validator=self.g.validate_registration)
        self.health = self.ctl.pubsub("r1").subscribe(HEALTH_TOPIC)
        self.g.attach(self.ctl, "r1")

    def wait_health(self, healthy: bool):
        return wait_health(self.health, healthy)

    def close(self) -> None:
        self.g.close()
        self.ctl.shutdown()


@pytest.fixture
def robot():
    made: list[tuple[Robot, fg.FakeGuardian]] = []

    def make(folder, script=fg.honest) -> tuple[Robot, fg.FakeGuardian]:
        fake = fg.FakeGuardian(folder, script)
        r = Robot(fake.socket)
        made.append((r, fake))
        return r, fake

    yield make
    for r, fake in made:
        r.close()
        fake.close()


def _ran_in(fifo) -> int:
    (line,) = fifo.lines(1)
    return int(line.split()[2])


def test_a_registration_answered_for_another_request_is_refused_and_the_guardian_kept(folder, robot, fifo):
    def script(req):
        if req["type"] == "register" and req["path"] == ["base", "liar"]:
            return [fg.line({"type": "registered", "id": req["id"] + 1000})]
        return fg.honest(req)

    r, _ = robot(folder, script)
    with pytest.raises(RegistrationError, match=r"answer to the registration of base/liar was refused: "
                                                r"reply for request \d+, expected \d+"):
        r.ctl.register("r1", ("base", "liar"), gcallbacks.mark, {"fifo": fifo.path})
    assert r.g.healthy  # one bad answer is that request's failure, not a lost guardian
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path})
    assert [e.path for e in r.ctl.registrations("r1")] == [("base", "mark")]


def test_a_registration_whose_connection_closes_unanswered_is_refused_while_the_guardian_lives(folder, robot,
                                                                                              fifo):
    def script(req):
        return None if req["path"] == ["base", "dropped"] else fg.honest(req)

    r, _ = robot(folder, script)
    with pytest.raises(RegistrationError, match="the guardian did not answer the registration of base/dropped: "
                                                "guardian closed the connection"):
        r.ctl.register("r1", ("base", "dropped"), gcallbacks.mark, {"fifo": fifo.path})
    assert r.g.healthy  # it still answers heartbeats: this registration failed, nothing else
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path})
    assert [e.path for e in r.ctl.registrations("r1")] == [("base", "mark")]


@pytest.mark.parametrize("answer, words", [
    (lambda req: [fg.accepted(req), fg.result(req, [])],
     "guardian runner: robot 'r1': the guardian answered 0 results for 1 callbacks"),
    (lambda req: [fg.accepted(req), fg.result(req, fg.failed(req, "x"), request_id=req["id"] + 1)],
     "guardian runner: robot 'r1': the guardian's answer was refused ("),
], ids=["too-few-results", "wrong-id"])
def test_an_unusable_disarm_answer_runs_the_callbacks_in_process(folder, robot, fifo, caplog, answer, words):
    def script(req):
        return answer(req) if req["type"] == "disarm" else fg.honest(req)

    r, _ = robot(folder, script)
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path, "tag": "mark"})
    r.ctl.arm("r1")
    with caplog.at_level(logging.CRITICAL, logger="beambots.guardian.client"):
        report = r.ctl.disarm("r1", timeout=4.0)
    assert report.timeout == 4.0  # the in-process run keeps the caller's timeout
    assert _ran_in(fifo) == os.getpid()  # here, since the guardian's word was unusable
    assert r.ctl.state("r1") is SafetyState.DISARMED
    assert words in caplog.text
    assert r.g.healthy  # the guardian still answers heartbeats: it is not lost


def test_a_disarm_on_a_pooled_connection_the_guardian_closed_goes_on_a_new_one(folder, robot, fifo):
    def script(req):
        if req["type"] == "register":
            return [*fg.registered(req), fg.CLOSE]  # the connection the pool keeps closes at the far end
        return fg.honest(req)

    r, fake = robot(folder, script)
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path, "tag": "mark"})
    fake.wait_for(lambda: fake.closed_runners == 1)
    r.ctl.arm("r1")
    # The request cannot leave on the pooled connection, so the run goes on a fresh
    # one, and the (fake) guardian's report is the answer: nothing runs here.
    with pytest.raises(DisarmFailed, match="fake guardian: not run"):
        r.ctl.disarm("r1")
    assert [q["type"] for q in fake.requests] == ["register", "disarm"]
    assert r.ctl.state("r1") is SafetyState.ERROR  # a failed disarm ends in error, as with any runner
    assert r.g.healthy
    assert fifo.drain() == []


def test_a_disarm_whose_connection_drops_after_accepting_runs_here_and_the_guardian_is_reconnected(
        folder, robot, fifo):
    dropped = []

    def script(req):
        if req["type"] == "disarm" and not dropped:
            dropped.append(req["id"])
            return [fg.accepted(req), fg.CLOSE]
        return fg.honest(req)

    r, fake = robot(folder, script)
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path, "tag": "mark"})
    r.ctl.arm("r1")
    r.ctl.disarm("r1")
    assert _ran_in(fifo) == os.getpid()
    assert r.ctl.state("r1") is SafetyState.DISARMED
    lost = r.wait_health(False)
    assert "disarm request failed" in lost.reason
    back = r.wait_health(True)  # the recovery thread reconnected and registered everything again
    assert back.restarts == 1
    assert [q["type"] for q in fake.requests] == ["register", "disarm", "register"]
    assert fake.requests[-1]["path"] == ["base", "mark"]


def test_a_guardian_disarm_notice_sends_the_robot_to_error(folder, robot, fifo):
    r, fake = robot(folder)
    r.ctl.register("r1", ("base", "mark"), gcallbacks.mark, {"fifo": fifo.path, "tag": "mark"})
    r.ctl.arm("r1")
    sub = r.ctl.pubsub("r1").subscribe(("state_machine",))
    with LogWait("beambots.guardian.client") as said, LogWait("beambots.safety") as safety_log:
        fake.control().sendall(fg.line({"type": "guardian_disarm", "state": "error", "reason": "heartbeat",
                                        "failures": []}))
        while True:
            msg = sub.get(timeout=WAIT)
            assert msg is not None, "the robot did not go to error after the guardian's notice"
            if msg.payload.to_state is SafetyState.ERROR:
                break
        said.wait(r"^guardian: robot 'r1': the guardian ran every disarm callback on its own \(heartbeat\) and "
                  r"recorded error; this process goes to error$")
        # The escalation names the guardian's reason (the log line of a step into error).
        safety_log.wait(r"^robot 'r1': \S+ -> \S+ \(escalate, cause guardian, guardian disarmed: heartbeat\); ")
    assert msg.payload.cause == "guardian"
    assert r.g.guardian_disarms == 1
    assert r.g.healthy  # the guardian acted; it is not lost
    with LogWait("beambots.guardian.client") as said:
        fake.control().sendall(fg.line({"type": "guardian_disarm", "state": "error", "reason": "window",
                                        "failures": []}))
        said.wait(r"^guardian: robot 'r1': the guardian ran every disarm callback on its own \(window\) and "
                  r"recorded error; this process goes to error$")
    assert r.g.guardian_disarms == 2  # every notice counted, not only the first
    assert r.ctl.state("r1") is SafetyState.ERROR  # already there: escalation is idempotent in error


def test_an_invalid_line_on_the_control_connection_is_a_lost_guardian(folder, robot, fifo):
    r, fake = robot(folder)
    fake.control().sendall(b'{"type": "alive"}\n')  # no seq
    lost = r.wait_health(False)
    assert "guardian sent an invalid message" in lost.reason and "missing field 'seq'" in lost.reason
    assert r.wait_health(True).restarts == 1  # reconnected to the same socket


def test_a_guardian_disarm_notice_about_a_disarmed_robot_changes_nothing(folder, robot):
    r, fake = robot(folder)
    with LogWait("beambots.guardian.client") as logs:
        fake.control().sendall(fg.line({"type": "guardian_disarm", "state": "disarmed", "reason": "heartbeat",
                                        "failures": []}))
        logs.wait(r"^guardian: robot 'r1': escalation after the guardian's disarm: already_disarmed$")
    assert r.ctl.state("r1") is SafetyState.DISARMED
    assert r.g.guardian_disarms == 1 and r.g.healthy


def test_a_guardian_disarm_notice_before_the_robot_is_attached_is_counted(folder):
    fake = fg.FakeGuardian(folder)
    g = GuardianClient.connect(fake.socket, robot="r1", window=5.0)
    try:
        with LogWait("beambots.guardian.client") as logs:
            fake.control().sendall(fg.line({"type": "guardian_disarm", "state": "error", "reason": "heartbeat",
                                            "failures": []}))
            logs.wait(r"robot 'r1': the guardian ran every disarm callback on its own \(heartbeat\)")
        assert g.guardian_disarms == 1 and g.healthy
    finally:
        g.close()
        fake.close()


def test_a_socket_served_by_another_process_than_the_spawned_guardian_is_refused(folder):
    fake = fg.FakeGuardian(folder)
    other = subprocess.Popen([PY, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        with pytest.raises(PermissionError, match=rf"served by pid {os.getpid()}, not the guardian we spawned "
                                                  rf"\({other.pid}\)"):
            GuardianClient("r1", fake.socket, process=other)
    finally:
        other.stdin.close()
        other.wait()
        fake.close()
