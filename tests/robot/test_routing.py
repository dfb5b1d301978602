"""Arm/disarm routed through flagged commands (docs/design.md "The flow of a disarm request")."""

from __future__ import annotations

import threading

import pytest

from beambots import Command, CommandHandler, Robot, safety
from beambots.commands import Arm, Disarm
from beambots.errors import DisarmFailed, Failed, SafetyError


class Calls:
    def __init__(self):
        self.names = []
        self.lock = threading.Lock()

    def add(self, name):
        with self.lock:
            self.names.append(name)


CALLS = Calls()


class HomeAndArm(CommandHandler):
    def run(self, goal, ctx):
        CALLS.add("home")
        ctx.safety.arm()
        CALLS.add("armed")
        return "homed"


class FailBeforeArm(CommandHandler):
    def run(self, goal, ctx):
        raise RuntimeError("self-check failed")


class ArmThenFail(CommandHandler):
    def run(self, goal, ctx):
        ctx.safety.arm()
        raise RuntimeError("after arming")


class FailBeforeDisarm(CommandHandler):
    def run(self, goal, ctx):
        raise RuntimeError("could not reach home pose")


class DisarmThenFail(CommandHandler):
    def run(self, goal, ctx):
        ctx.safety.disarm()
        raise RuntimeError("after disarming")


class Lazy(CommandHandler):
    def run(self, goal, ctx):
        return None  # forgets to flip


class BuiltinRobot(Robot):
    commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                Command("disarm", handler=Disarm, allowed_states=["idle"])]


def test_builtin_arm_and_disarm_route_through_commands(start, safety_transitions):
    r = start(BuiltinRobot)
    sub = safety_transitions(r)
    safety.arm(r)
    assert safety.state(r) == "armed" and safety.is_armed(r)
    assert r.operational_state == "idle"
    msg = sub.get(timeout=5)
    assert msg.payload.from_state == "disarmed" and msg.payload.to_state == "armed"
    assert msg.payload.cause == "api"  # routing keeps the caller's cause
    safety.disarm(r)
    assert safety.state(r) == "disarmed"
    assert r.operational_state == "disarmed"


def test_custom_flagged_arm_runs_the_command_and_lands_idle(start):
    class R(Robot):
        commands = [Command("home_and_arm", handler=HomeAndArm, arm=True, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle"])]

    r = start(R)
    CALLS.names.clear()
    safety.arm(r)
    assert CALLS.names == ["home", "armed"]
    assert safety.state(r) == "armed" and r.operational_state == "idle"


def test_arm_command_failing_before_flip_leaves_disarmed(start):
    class R(Robot):
        commands = [Command("arm", handler=FailBeforeArm, arm=True, allowed_states=["disarmed"])]

    r = start(R)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "arm_command_failed"
    assert isinstance(ei.value.reason, RuntimeError) and "self-check failed" in str(ei.value.reason)
    assert safety.state(r) == "disarmed"


def test_arm_command_flipped_then_failed_keeps_armed(start):
    class R(Robot):
        commands = [Command("arm", handler=ArmThenFail, arm=True, allowed_states=["disarmed"])]

    r = start(R)
    with pytest.raises(RuntimeError, match="after arming"):
        safety.arm(r)
    assert safety.state(r) == "armed"


def test_arm_command_that_never_flips_is_a_failure(start):
    class R(Robot):
        commands = [Command("arm", handler=Lazy, arm=True, allowed_states=["disarmed"])]

    r = start(R)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "arm_command_failed"
    assert safety.state(r) == "disarmed"


def test_disarm_command_failing_before_flip_escalates_to_error(start):
    ran = threading.Event()

    class Cb:
        @staticmethod
        def disarm(opts):
            ran.set()

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("soft_disarm", handler=FailBeforeDisarm, disarm=True, allowed_states=["idle"])]

    r = start(R)
    safety.register(r, ("base", "servo"), Cb.disarm)
    safety.arm(r)
    with pytest.raises(SafetyError) as ei:
        safety.disarm(r)
    assert ei.value.code == "disarm_command_failed"
    assert isinstance(ei.value.reason, RuntimeError)
    assert safety.state(r) == "error" and safety.in_error(r)
    assert ran.is_set()  # stricter than the original system: callbacks still ran (best effort)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "in_error"
    safety.force_disarm(r)
    assert safety.state(r) == "disarmed"


def test_disarm_command_flipped_then_failed_keeps_state(start):
    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=DisarmThenFail, disarm=True, allowed_states=["idle"])]

    r = start(R)
    safety.arm(r)
    with pytest.raises(RuntimeError, match="after disarming"):
        safety.disarm(r)
    assert safety.state(r) == "disarmed"


def test_routed_disarm_with_failing_callback_raises_disarm_failed(start):
    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle"])]

    r = start(R)
    safety.register(r, ("base", "bad"), lambda opts: Failed("bus NAK"))
    safety.arm(r)
    with pytest.raises(DisarmFailed) as ei:
        safety.disarm(r)
    assert ei.value.failures[0][:2] == (("base", "bad"), "returned_error")
    assert safety.state(r) == "error"


def test_without_flagged_commands_arm_and_disarm_flip_directly(start):
    class R(Robot):
        pass

    r = start(R)
    safety.arm(r)
    assert safety.state(r) == "armed" and r.operational_state == "idle"
    safety.disarm(r)
    assert safety.state(r) == "disarmed"


def test_routed_arm_is_reentrant_and_returns(start):
    # The handler's ctx.safety.arm() flips directly: no recursion into routing, no deadlock.
    class R(Robot):
        commands = [Command("arm", handler=HomeAndArm, arm=True, allowed_states=["disarmed"])]

    r = start(R)
    done = threading.Event()
    errors = []

    def go():
        try:
            safety.arm(r)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)
        done.set()

    t = threading.Thread(target=go)
    t.start()
    assert done.wait(1.0), "routed arm did not return within a second"
    t.join()
    assert not errors and safety.is_armed(r)


def test_rejections_come_from_the_machine_before_routing(start):
    r = start(BuiltinRobot)
    with pytest.raises(SafetyError) as ei:
        safety.disarm(r)
    assert ei.value.code == "already_disarmed"
    safety.arm(r)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "already_armed"
    assert safety.state(r) == "armed"


def test_prearm_checks_report_every_reason(start):
    state = {"battery": False, "estop": False}

    def battery_ok(robot):
        return None if state["battery"] else "battery at 9.1 V, need 11.0 V"

    def estop_released(robot):
        return state["estop"] or "e-stop pressed"

    class R(Robot):
        prearm_checks = [battery_ok, estop_released]
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"])]

    r = start(R)
    blockers = safety.arm_blockers(r)
    assert len(blockers) == 2
    assert any("battery at 9.1 V" in b for b in blockers) and any("e-stop pressed" in b for b in blockers)
    with pytest.raises(SafetyError) as ei:
        safety.arm(r)
    assert ei.value.code == "prearm_failed"
    assert "battery" in str(ei.value) and "e-stop" in str(ei.value)
    assert safety.state(r) == "disarmed"
    state.update(battery=True, estop=True)
    assert safety.arm_blockers(r) == []
    safety.arm(r)
    assert safety.is_armed(r)
    assert safety.arm_blockers(r) == ["already_armed"]


def test_routed_disarm_while_a_command_runs_is_admitted_by_the_state_it_started_in(start):
    # The built-in Disarm allowed only in "idle" still disarms while a command that
    # started in idle is executing: a motion in progress never turns a disarm into an
    # escalation. The running command is cancelled.
    entered = threading.Event()

    class Move(CommandHandler):
        def run(self, goal, ctx):
            entered.set()
            ctx.cancelled.wait(30)
            return "stopped"

    class R(Robot):
        commands = [Command("arm", handler=Arm, allowed_states=["disarmed"]),
                    Command("disarm", handler=Disarm, allowed_states=["idle"]),
                    Command("move", handler=Move)]

    r = start(R)
    safety.arm(r)
    h = r.move()
    assert entered.wait(5) and r.operational_state == "executing"
    safety.disarm(r)
    assert safety.state(r) == "disarmed"
    assert h.result(timeout=5) == "stopped" and h.cancelled.is_set()
