"""Arm gates: outside parts refuse an arm through a declared seam, at every arm path."""

from __future__ import annotations

import threading

import pytest

from beambots import Command, CommandHandler, Robot, SafetyController, safety
from beambots._generated import RejectCode
from beambots.commands import Arm
from beambots.errors import SafetyError
from beambots.safety import ArmGate, Blocker, SafetyState


class Gate:
    def __init__(self, *blockers: Blocker) -> None:
        self.blockers = list(blockers)
        self.calls = 0

    def arm_blockers(self) -> list[Blocker]:
        self.calls += 1
        return list(self.blockers)


GUARDIAN_DOWN = Blocker("guardian_unavailable", "no live guardian")
ESTOP = Blocker("fleet_estop", "fleet e-stop held by console")


def test_blocker_takes_only_declared_codes():
    assert Blocker("fleet_estop", "x").code is RejectCode.FLEET_ESTOP
    with pytest.raises(ValueError, match="'no_such_code' is not a code of the spec"):
        Blocker("no_such_code", "x")
    with pytest.raises(TypeError):
        Blocker("busy", 3)  # type: ignore[arg-type]


def test_gate_is_a_protocol():
    assert isinstance(Gate(), ArmGate)
    ctl = SafetyController(install_shutdown_hooks=False)
    ctl.add_robot("r")
    with pytest.raises(TypeError, match="arm_blockers"):
        ctl.add_arm_gate("r", object())  # type: ignore[arg-type]


def test_direct_arm_refused_with_the_first_blockers_code(ctl):
    gate = Gate(ESTOP, GUARDIAN_DOWN)
    ctl.add_arm_gate("r", gate)
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "fleet_estop"
    assert "fleet e-stop held by console" in str(ei.value) and "no live guardian" in str(ei.value)
    assert ctl.state("r") is SafetyState.DISARMED
    assert ctl.arm_blockers("r") == ["fleet e-stop held by console", "no live guardian"]
    ctl.remove_arm_gate("r", gate)
    assert ctl.arm_blockers("r") == []
    ctl.arm("r")
    assert ctl.state("r") is SafetyState.ARMED


def test_machine_rejection_comes_before_the_gates(ctl):
    ctl.arm("r")
    ctl.add_arm_gate("r", Gate(GUARDIAN_DOWN))
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "already_armed"
    assert ctl.arm_blockers("r") == ["already_armed", "no live guardian"]


def test_a_gate_that_raises_refuses(ctl):
    class Broken:
        def arm_blockers(self):
            raise OSError("socket gone")

    ctl.add_arm_gate("r", Broken())
    with pytest.raises(SafetyError) as ei:
        ctl.arm("r")
    assert ei.value.code == "prearm_failed" and "socket gone" in str(ei.value)
    assert ctl.state("r") is SafetyState.DISARMED


def test_gates_do_not_refuse_disarm(ctl):
    ctl.arm("r")
    ctl.add_arm_gate("r", Gate(GUARDIAN_DOWN))
    ctl.disarm("r")
    assert ctl.state("r") is SafetyState.DISARMED


class WaitThenArm(CommandHandler):
    """Flips only when the test says so: a gate can close while it works."""

    started = threading.Event()
    go = threading.Event()

    def run(self, goal, ctx):
        WaitThenArm.started.set()
        assert WaitThenArm.go.wait(30)
        ctx.safety.arm()


class Routed(Robot):
    commands = [Command("arm", handler=Arm, allowed_states=["disarmed"])]


class SlowRouted(Robot):
    commands = [Command("arm", handler=WaitThenArm, allowed_states=["disarmed"], arm=True)]


def test_routed_arm_refused_before_its_command_runs(start):
    r = start(Routed)
    gate = Gate(GUARDIAN_DOWN)
    r.safety_controller.add_arm_gate(r.name, gate)
    sub = r.subscribe(("state_machine",))
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "guardian_unavailable"
    assert safety.state(r) == "disarmed" and sub.get(timeout=0.05) is None
    assert safety.arm_blockers(r) == ["no live guardian"]


def test_a_gate_closing_during_the_arm_command_stops_the_flip(start):
    WaitThenArm.started.clear()
    WaitThenArm.go.clear()
    r = start(SlowRouted)
    gate = Gate()
    r.safety_controller.add_arm_gate(r.name, gate)
    errors: list[BaseException] = []

    def arm() -> None:
        try:
            safety.arm(r)
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=arm)
    t.start()
    assert WaitThenArm.started.wait(30)
    gate.blockers.append(ESTOP)  # the fleet e-stop arrives while the arm command works
    WaitThenArm.go.set()
    t.join(30)
    assert not t.is_alive()
    assert safety.state(r) == "disarmed"
    # The flip was refused with the gate's code, and that is what the routed caller gets.
    assert len(errors) == 1 and isinstance(errors[0], SafetyError)
    assert errors[0].code == "fleet_estop", errors[0]
