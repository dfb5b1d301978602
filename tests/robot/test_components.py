"""Components through a running robot: context, registration, audit, error reports."""

from __future__ import annotations

import logging
import threading

import pytest

from beambots import Actuator, Controller, Joint, Limits, Link, Robot, Sensor, safety
from beambots.errors import RegistrationError, StartFailed
from beambots.pubsub import HardwareError
from beambots.robot import RegistrationAudit
from beambots.robot._audit import AUDIT_SECONDS
from beambots.testing import ManualClock

SEEN: dict = {}
READY = threading.Event()


class Probe(Actuator):
    def start(self, ctx):
        SEEN["options"] = ctx.options
        SEEN["path"] = ctx.path
        SEEN["robot"] = ctx.robot
        SEEN["joint"] = ctx.joint
        ctx.register_disarm({"pin": ctx.options["pin"]})
        READY.set()

    @staticmethod
    def disarm(opts):
        SEEN.setdefault("disarmed", []).append(opts)


class Board(Controller):
    def start(self, ctx):
        ctx.register_disarm({"bus": 1})

    @staticmethod
    def disarm(opts):
        SEEN.setdefault("disarmed", []).append(opts)


class Forgetful(Sensor):
    """Implements disarm but never registers it: the audit must say so."""

    @staticmethod
    def disarm(opts):
        pass


class NoDisarm(Actuator):
    def start(self, ctx):
        ctx.register_disarm({})


GO = threading.Event()


class Faulty(Sensor):
    def run(self, ctx):
        GO.wait(10)
        ctx.report_error(OSError("I2C NAK at 0x40"))
        ctx.stopping.wait()


@pytest.fixture(autouse=True)
def _clear():
    SEEN.clear()
    READY.clear()
    GO.clear()  # a second run in one process (mutmut) must not find it already set


def test_context_carries_options_path_robot_and_joint(start):
    class R(Robot):
        controllers = [Controller("board", Board)]
        topology = Link("base", Joint("j1", Actuator("servo", Probe, pin=18),
                                      limits=Limits(lower=-1.0, upper=1.0)))

    r = start(R)
    assert READY.wait(5)
    assert SEEN["options"] == {"pin": 18}
    assert SEEN["path"] == ("base", "j1", "servo")
    assert SEEN["robot"] is r
    assert SEEN["joint"].limits.upper == 1.0
    paths = sorted(e.path for e in r.safety_controller.registrations(r))
    assert paths == [("base", "j1", "servo"), ("controller", "board")]
    assert isinstance(r.controller("board"), Board)
    with pytest.raises(LookupError, match="no running controller 'nope'"):
        r.controller("nope")
    safety.arm(r)
    safety.disarm(r)
    assert sorted(map(str, SEEN["disarmed"])) == sorted(map(str, [{"pin": 18}, {"bus": 1}]))


def test_registering_without_a_static_disarm_is_a_crash_with_a_clear_error(start):
    class R(Robot):
        topology = Link("base", Joint("j", Actuator("servo", NoDisarm)))

    with pytest.raises(StartFailed, match="base/j/servo") as ei:
        start(R)
    chain, e = [], ei.value
    while e is not None:
        chain.append(e)
        e = e.__cause__ or e.__context__
    refused = [x for x in chain if isinstance(x, RegistrationError)]
    assert refused and "has no @staticmethod disarm(opts)" in str(refused[0])
    assert "base/j/servo" in str(refused[0])


def test_registration_audit_reports_a_component_that_never_registers(start, caplog):
    class R(Robot):
        sensors = [Sensor("imu", Forgetful)]

    caplog.set_level(logging.WARNING, logger="beambots.robot")
    clock = ManualClock()
    r = start(R, clock=clock)  # the audit runs on this clock: no real second to wait
    sub = r.subscribe(("safety", "audit"))
    assert r.wait_running(30)
    clock.advance(AUDIT_SECONDS)
    msg = sub.get(timeout=30)
    assert msg is not None and isinstance(msg.payload, RegistrationAudit)
    assert msg.payload.path == ("sensor", "imu")
    assert (msg.payload.component, msg.payload.seconds) == ("Forgetful", AUDIT_SECONDS)
    warned = [rec for rec in caplog.records if rec.name == "beambots.robot" and "did not register" in rec.getMessage()]
    assert [rec.getMessage() for rec in warned] == [
        f"robot {r.name!r}: component sensor/imu (Forgetful) implements disarm but did not register it within "
        f"{AUDIT_SECONDS:.1f} s of starting: the controller cannot make its hardware safe"]


def test_report_error_publishes_and_changes_nothing(start):
    class R(Robot):
        sensors = [Sensor("faulty", Faulty)]

    r = start(R)
    sub = r.subscribe(("safety", "error"))
    GO.set()
    msg = sub.get(timeout=5)
    assert msg.path == ("safety", "error")
    assert isinstance(msg.payload, HardwareError) and msg.payload.path == ("sensor", "faulty")
    assert "NAK" in str(msg.payload.error)
    assert safety.state(r) == "disarmed"


def test_registration_audit_on_a_manual_clock_waits_for_the_clock_not_real_time():
    from beambots.robot._audit import RegistrationAuditor

    clock = ManualClock()
    reports = []
    got = threading.Event()
    audit = RegistrationAuditor("r", lambda rep: (reports.append(rep), got.set()), clock=clock)
    try:
        audit.expect(("sensor", "late"), "Late")
        audit.expect(("sensor", "prompt"), "Prompt")
        audit.registered(("sensor", "prompt"))
        clock.advance(AUDIT_SECONDS / 2)
        audit.expect(("sensor", "later"), "Later")
        clock.advance(AUDIT_SECONDS / 2)  # "late" is due; "later" has half its time left
        assert got.wait(30)
        assert [rep.path for rep in reports] == [("sensor", "late")]
        got.clear()
        clock.advance(AUDIT_SECONDS / 2)
        assert got.wait(30)
        assert [rep.path for rep in reports] == [("sensor", "late"), ("sensor", "later")]
    finally:
        audit.close()
